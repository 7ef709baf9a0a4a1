//! A connection to the map service: typed calls over the generated gRPC client. One way to
//! make one ([`MapConnection::builder`]); the calls a vehicle makes (read tiles, upload) on
//! [`MapConnection`], those that change which maps exist on [`MapConnection::admin`]; the
//! wire types they take and return.

mod admin;
mod builder;

use std::time::Duration;

use hrmap_core::{
    decompress_exact, ElementClass, LocalRaster, Pose2, TileKey, VectorElement, CHANNELS,
};
use hrmap_proto::v1::map_service_client::MapServiceClient;
use hrmap_proto::v1::{self, GetMapRequest, ListMapsRequest};
use hrmap_proto::{RegionReply, RegionRequest, TileVersions, TilesRequest};
use tonic::transport::{Channel, Endpoint};

pub use admin::Admin;
pub use builder::Connector;
pub use hrmap_proto::{
    Bytes, CreateMap, ImportChunk, MapInfo, TileSelector, TilesReply, UploadAck, UploadRequest,
};

use crate::error::{error_chain, ClientError, Result};
pub use crate::tls::ConnectOptions;

/// Largest reply accepted (a region of 4096 x 4096 x 3 compresses to less).
const MAX_REPLY_BYTES: usize = 64 << 20;

/// One upload: who, which, when, where, what.
#[derive(Debug, Clone)]
pub struct Upload<'a> {
    /// Map name.
    pub map: &'a str,
    /// Vehicle id.
    pub vehicle_id: &'a str,
    /// Client-chosen id; retries reuse it.
    pub upload_id: &'a str,
    /// Timestamp, ns.
    pub timestamp_ns: i64,
    /// Pose of the ego in the map.
    pub pose: Pose2,
    /// The binary local raster.
    pub raster: &'a LocalRaster,
}

impl Upload<'_> {
    /// The request with `raster` as its encoded payload.
    fn request(&self, raster: Bytes, zstd: bool) -> UploadRequest {
        UploadRequest {
            map: self.map.to_owned(),
            vehicle_id: self.vehicle_id.to_owned(),
            upload_id: self.upload_id.to_owned(),
            timestamp_ns: self.timestamp_ns,
            pose: self.pose,
            raster,
            zstd,
            compact: false,
        }
    }
}

fn connect_error(url: &str, reason: String) -> ClientError {
    ClientError::Connect {
        url: url.to_owned(),
        reason,
    }
}

/// The endpoint of a server URL, checked, with the connection settings both ways of
/// connecting share (TLS for `https://`).
fn endpoint(url: &str, options: &ConnectOptions) -> Result<Endpoint> {
    if !(url.starts_with("http://") || url.starts_with("https://")) {
        return Err(connect_error(
            url,
            "the server URL must look like http://HOST:PORT (or https://HOST:PORT for TLS)".into(),
        ));
    }
    let endpoint = Endpoint::from_shared(url.to_owned())
        .map_err(|e| connect_error(url, format!("invalid URL: {e}")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    match options.tls_config(url)? {
        Some(tls) => endpoint
            .tls_config(tls)
            .map_err(|e| connect_error(url, error_chain(&e))),
        None => Ok(endpoint),
    }
}

/// A connection to one server.
#[derive(Clone)]
pub struct MapConnection {
    inner: MapServiceClient<Channel>,
    /// `authorization: Bearer <token>` sent with every call (servers with `--auth tokens`).
    authorization: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
}

impl MapConnection {
    /// Connects to `url` now with `options`: `https://HOST:PORT` is TLS, verified against
    /// `options.ca_cert_pem` (and presenting the client certificate, if any); the token, if
    /// any, goes with every call.
    async fn connect_eager(url: &str, options: &ConnectOptions) -> Result<Self> {
        let channel = endpoint(url, options)?
            .connect()
            .await
            .map_err(|e| connect_error(url, error_chain(&e)))?;
        Self::from_channel(channel).with_options(options)
    }

    /// A connection made on first use and remade after failures.
    fn connect_lazy(url: &str, options: &ConnectOptions) -> Result<Self> {
        Self::from_channel(endpoint(url, options)?.connect_lazy()).with_options(options)
    }

    fn with_options(mut self, options: &ConnectOptions) -> Result<Self> {
        if let Some(token) = &options.token {
            let value = format!("Bearer {}", token.trim()).parse().map_err(|_| {
                ClientError::Config("a token is printable ASCII (hrmap_<id>_<secret>)".into())
            })?;
            self.authorization = Some(value);
        }
        Ok(self)
    }

    fn from_channel(channel: Channel) -> Self {
        Self {
            inner: MapServiceClient::new(channel).max_decoding_message_size(MAX_REPLY_BYTES),
            authorization: None,
        }
    }

    /// `message` as a request carrying the token, if any.
    fn request<T>(&self, message: T) -> tonic::Request<T> {
        let mut req = tonic::Request::new(message);
        if let Some(a) = &self.authorization {
            req.metadata_mut().insert("authorization", a.clone());
        }
        req
    }

    /// Describes a map.
    pub async fn get_map(&mut self, name: &str) -> Result<MapInfo> {
        let req = self.request(GetMapRequest::from(name));
        let reply = self.inner.get_map(req).await?;
        Ok(reply.into_inner().try_into()?)
    }

    /// All maps (quarantined ones with [`MapInfo::quarantined`] set).
    pub async fn list_maps(&mut self) -> Result<Vec<MapInfo>> {
        let req = self.request(ListMapsRequest {});
        let reply = self.inner.list_maps(req).await?;
        Ok(reply.into_inner().try_into()?)
    }

    /// Uploads a raster (bit-packed, zstd-compressed when `compress`); returns once durable.
    pub async fn upload(&mut self, upload: &Upload<'_>, compress: bool) -> Result<UploadAck> {
        let packed = upload.raster.to_packed();
        let raster = if compress {
            hrmap_core::compress(&packed, 1)
        } else {
            packed
        };
        self.send_upload(upload.request(raster.into(), compress))
            .await
    }

    /// Sends an upload request whose raster is already encoded.
    pub async fn send_upload(&mut self, request: UploadRequest) -> Result<UploadAck> {
        self.send_wire(request.into()).await
    }

    /// Sends a wire upload request as given, without the checks the domain types make: for
    /// conformance tools and tests that must send what [`MapConnection::upload`] cannot
    /// build (a missing pose, an out-of-range timestamp, a malformed raster). Only with the
    /// `conformance` feature: a vehicle never needs it.
    #[cfg(feature = "conformance")]
    pub async fn upload_raw(&mut self, req: v1::UploadRequest) -> Result<UploadAck> {
        self.send_wire(req).await
    }

    async fn send_wire(&mut self, req: v1::UploadRequest) -> Result<UploadAck> {
        let req = self.request(req);
        Ok(self.inner.upload(req).await?.into_inner().into())
    }

    /// Fetches the selected tiles newer than the versions in `have`.
    pub async fn get_tiles(
        &mut self,
        map: &str,
        selector: &TileSelector,
        have: &[(TileKey, u64)],
    ) -> Result<TilesReply> {
        let req = TilesRequest {
            map: map.to_owned(),
            selector: selector.clone(),
            have: have.to_vec(),
        };
        let req = self.request(v1::GetTilesRequest::from(req));
        let reply = self.inner.get_tiles(req).await?;
        Ok(reply.into_inner().try_into()?)
    }

    /// Raw values of a region, `[3, height, width]` (one request, at most 4096 x 4096).
    pub async fn get_region(
        &mut self,
        map: &str,
        i0: i64,
        j0: i64,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>> {
        let req = RegionRequest {
            map: map.to_owned(),
            i0,
            j0,
            width,
            height,
        };
        let req = self.request(v1::GetRegionRequest::from(req));
        let reply = self.inner.get_region(req).await?;
        let r = RegionReply::from(reply.into_inner());
        if (r.width, r.height) != (width, height) {
            return Err(ClientError::Protocol(format!(
                "asked for a {width}x{height} region, got {}x{}",
                r.width, r.height
            )));
        }
        let len = CHANNELS * width as usize * height as usize;
        Ok(decompress_exact(&r.data_zstd, len, "zstd region")?)
    }

    /// Map `map`'s anchor spec (docs/DESIGN.md "Georeference"), if it has one.
    pub async fn get_map_anchor(&mut self, map: &str) -> Result<Option<String>> {
        let req = self.request(v1::MapAnchorRequest {
            map: map.to_owned(),
        });
        let a = self.inner.get_map_anchor(req).await?.into_inner().anchor;
        Ok((!a.is_empty()).then_some(a))
    }

    /// Sets map `map`'s anchor (admin; a map that has one keeps it unless `force`); returns
    /// the canonical spec stored.
    pub async fn set_map_anchor(&mut self, map: &str, anchor: &str, force: bool) -> Result<String> {
        let req = self.request(v1::SetMapAnchorRequest {
            map: map.to_owned(),
            anchor: anchor.to_owned(),
            force,
        });
        Ok(self.inner.set_map_anchor(req).await?.into_inner().anchor)
    }

    /// The vector elements of a region of global pixels `(i0, j0, width, height)` (at most 2048
    /// x 2048) and the region's version (its tiles' largest); no elements when `known_version`
    /// (the version of an earlier reply for this same region, 0 for none) is still the region's.
    pub async fn get_vectors(
        &mut self,
        map: &str,
        (i0, j0, width, height): (i64, i64, u32, u32),
        known_version: u64,
    ) -> Result<RegionVectors> {
        self.vectors(v1::GetVectorsRequest {
            map: map.to_owned(),
            i0,
            j0,
            width,
            height,
            known_version,
            around: None,
        })
        .await
    }

    /// The vector elements of the whole tiles that the square of half side `radius_m` around
    /// map point `(x_m, y_m)` reaches (`hrmap_core::tiles_around`; at most 230.4 m always
    /// fits), as [`MapConnection::get_vectors`] gives a region's: pass the reply's
    /// `region_version` back as `known_version` while the reply's `region` is unchanged.
    pub async fn get_vectors_around(
        &mut self,
        map: &str,
        (x_m, y_m): (f64, f64),
        radius_m: f64,
        known_version: u64,
    ) -> Result<RegionVectors> {
        self.vectors(v1::GetVectorsRequest {
            map: map.to_owned(),
            known_version,
            around: Some(v1::AroundPose { x_m, y_m, radius_m }),
            ..Default::default()
        })
        .await
    }

    async fn vectors(&mut self, req: v1::GetVectorsRequest) -> Result<RegionVectors> {
        let req = self.request(req);
        let r = self.inner.get_vectors(req).await?.into_inner();
        let region = (r.i0, r.j0, r.width, r.height);
        if r.unchanged {
            return Ok(RegionVectors {
                region,
                region_version: r.region_version,
                elements: None,
            });
        }
        let elements = r
            .elements
            .into_iter()
            .map(|e| {
                let class = ElementClass::ALL
                    .into_iter()
                    .find(|c| c.channel() as u32 == e.class_id)
                    .ok_or_else(|| ClientError::Protocol(format!("vector class {}", e.class_id)))?;
                if e.points_map_m.len() % 2 != 0 || e.points_map_m.is_empty() {
                    return Err(ClientError::Protocol(format!(
                        "a vector element of {} coordinates",
                        e.points_map_m.len()
                    )));
                }
                Ok(VectorElement {
                    class,
                    points_map_m: e.points_map_m.chunks(2).map(|p| [p[0], p[1]]).collect(),
                    confidence: e.confidence,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(RegionVectors {
            region,
            region_version: r.region_version,
            elements: Some(elements),
        })
    }

    /// Every tile of map `name` holding a written value, with its version.
    pub async fn list_tiles(&mut self, name: &str) -> Result<Vec<(TileKey, u64)>> {
        let req = self.request(v1::ListTilesRequest {
            map: name.to_owned(),
        });
        let reply = self.inner.list_tiles(req).await?;
        Ok(TileVersions::try_from(reply.into_inner())?.0)
    }
}

/// A `GetVectors` reply: the region vectorized, its version, and its elements (`None` when the
/// caller's `known_version` was still the region's).
#[derive(Debug, Clone, PartialEq)]
pub struct RegionVectors {
    /// `(i0, j0, width, height)` in global pixels.
    pub region: (i64, i64, u32, u32),
    /// The largest version of the region's tiles (0: none written).
    pub region_version: u64,
    /// The region's elements, or `None` when unchanged.
    pub elements: Option<Vec<VectorElement>>,
}
