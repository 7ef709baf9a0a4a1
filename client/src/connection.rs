//! A connection to the map service: typed calls over the generated gRPC client.

use std::time::Duration;

use hrmap_core::{decompress_exact, LocalRaster, Policy, PolicyKind, Pose2, TileKey, CHANNELS};
use hrmap_proto::v1::map_service_client::MapServiceClient;
use hrmap_proto::v1::{self, get_tiles_request::Selector};
use hrmap_proto::{policy_from_wire, policy_to_wire};
use tonic::transport::{Channel, Endpoint};

use crate::error::{ClientError, Result};

/// Largest reply accepted (a region of 4096 x 4096 x 3 compresses to less).
const MAX_REPLY_BYTES: usize = 64 << 20;

/// A map as the server describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct MapInfo {
    /// Name.
    pub name: String,
    /// Policy and parameters.
    pub policy: Policy,
    /// Uploads applied.
    pub uploads: u64,
    /// Tiles stored.
    pub tiles: u64,
    /// Sequence number of the last upload applied.
    pub last_seq: u64,
    /// Why the server quarantined the map (its stored rows did not decode); it serves nothing.
    pub quarantined: Option<String>,
}

impl TryFrom<v1::Map> for MapInfo {
    type Error = ClientError;
    fn try_from(m: v1::Map) -> Result<Self> {
        let policy = policy_from_wire(m.policy.as_ref())
            .map_err(|e| ClientError::Protocol(format!("map '{}': {e}", m.name)))?;
        Ok(Self {
            name: m.name,
            policy,
            uploads: m.uploads,
            tiles: m.tiles,
            last_seq: m.last_seq,
            quarantined: (!m.quarantined.is_empty()).then_some(m.quarantined),
        })
    }
}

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

/// The server's answer to an upload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UploadAck {
    /// Commit sequence number.
    pub seq: u64,
    /// The id had been applied before; nothing changed.
    pub duplicate: bool,
}

/// Which tiles to fetch.
#[derive(Debug, Clone)]
pub enum TileSelector {
    /// Those covering the local window at a pose.
    Pose(Pose2),
    /// These.
    Keys(Vec<TileKey>),
}

/// Tiles the server sent: `(key, version, zstd planes)`, and every selected tile's version.
#[derive(Debug, Clone, Default)]
pub struct TilesReply {
    /// Tiles newer than the versions held.
    pub tiles: Vec<(TileKey, u64, Vec<u8>)>,
    /// Current version of every selected tile (0 = never written).
    pub versions: Vec<(TileKey, u64)>,
}

/// An error and its causes, `outer: inner: ...` (tonic's own message is only "transport error").
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

fn connect_error(url: &str, reason: String) -> ClientError {
    ClientError::Connect {
        url: url.to_owned(),
        reason,
    }
}

/// The endpoint of a server URL, checked, with the connection settings both ways of
/// connecting share.
fn endpoint(url: &str) -> Result<Endpoint> {
    if !(url.starts_with("http://") || url.starts_with("https://")) {
        return Err(connect_error(
            url,
            "the server URL must look like http://HOST:PORT".into(),
        ));
    }
    Ok(Endpoint::from_shared(url.to_owned())
        .map_err(|e| connect_error(url, format!("invalid URL: {e}")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true))
}

/// A connection to one server.
#[derive(Clone)]
pub struct MapConnection {
    inner: MapServiceClient<Channel>,
}

impl MapConnection {
    /// Connects to `url` (`http://HOST:PORT`).
    pub async fn connect(url: &str) -> Result<Self> {
        let channel = endpoint(url)?
            .connect()
            .await
            .map_err(|e| connect_error(url, error_chain(&e)))?;
        Ok(Self::from_channel(channel))
    }

    /// A connection that is made on first use and remade after failures: for vehicles that
    /// start while the server is unreachable (calls fail as unavailable until it answers).
    pub fn connect_lazy(url: &str) -> Result<Self> {
        Ok(Self::from_channel(endpoint(url)?.connect_lazy()))
    }

    /// Uses an existing channel.
    pub fn from_channel(channel: Channel) -> Self {
        Self {
            inner: MapServiceClient::new(channel).max_decoding_message_size(MAX_REPLY_BYTES),
        }
    }

    /// Creates a map with `policy`.
    pub async fn create_map(&mut self, name: &str, policy: &Policy) -> Result<MapInfo> {
        let req = v1::CreateMapRequest {
            name: name.to_owned(),
            policy: Some(policy_to_wire(policy)),
        };
        self.inner.create_map(req).await?.into_inner().try_into()
    }

    /// Creates a map with a rule's default parameters.
    pub async fn create_map_default(&mut self, name: &str, kind: PolicyKind) -> Result<MapInfo> {
        self.create_map(name, &Policy::default_for(kind)).await
    }

    /// Describes a map.
    pub async fn get_map(&mut self, name: &str) -> Result<MapInfo> {
        let req = v1::GetMapRequest {
            name: name.to_owned(),
        };
        self.inner.get_map(req).await?.into_inner().try_into()
    }

    /// All maps.
    pub async fn list_maps(&mut self) -> Result<Vec<MapInfo>> {
        let reply = self.inner.list_maps(v1::ListMapsRequest {}).await?;
        reply
            .into_inner()
            .maps
            .into_iter()
            .map(TryInto::try_into)
            .collect()
    }

    /// Uploads a raster (bit-packed, zstd-compressed when `compress`); returns once durable.
    pub async fn upload(&mut self, upload: &Upload<'_>, compress: bool) -> Result<UploadAck> {
        let packed = upload.raster.to_packed();
        let raster = if compress {
            hrmap_core::compress(&packed, 1)
        } else {
            packed
        };
        self.upload_encoded(upload, raster, compress).await
    }

    /// Uploads an already encoded raster payload.
    pub async fn upload_encoded(
        &mut self,
        upload: &Upload<'_>,
        raster: Vec<u8>,
        zstd: bool,
    ) -> Result<UploadAck> {
        let req = v1::UploadRequest {
            map: upload.map.to_owned(),
            vehicle_id: upload.vehicle_id.to_owned(),
            upload_id: upload.upload_id.to_owned(),
            timestamp_ns: upload.timestamp_ns,
            pose: Some(upload.pose.into()),
            raster,
            zstd,
        };
        let r = self.inner.upload(req).await?.into_inner();
        Ok(UploadAck {
            seq: r.seq,
            duplicate: r.duplicate,
        })
    }

    /// Sends a wire upload request as given, without the client's own checks: for tools and
    /// tests that must send what [`MapConnection::upload`] would not build.
    pub async fn upload_raw(&mut self, req: v1::UploadRequest) -> Result<UploadAck> {
        let r = self.inner.upload(req).await?.into_inner();
        Ok(UploadAck {
            seq: r.seq,
            duplicate: r.duplicate,
        })
    }

    /// Fetches the selected tiles newer than the versions in `have`.
    pub async fn get_tiles(
        &mut self,
        map: &str,
        selector: &TileSelector,
        have: &[(TileKey, u64)],
    ) -> Result<TilesReply> {
        let selector = match selector {
            TileSelector::Pose(p) => Selector::Pose((*p).into()),
            TileSelector::Keys(keys) => Selector::Tiles(v1::TileList {
                keys: keys.iter().map(|k| (*k).into()).collect(),
            }),
        };
        let req = v1::GetTilesRequest {
            map: map.to_owned(),
            selector: Some(selector),
            have: have
                .iter()
                .map(|(k, v)| v1::TileVersion {
                    key: Some((*k).into()),
                    version: *v,
                })
                .collect(),
        };
        let r = self.inner.get_tiles(req).await?.into_inner();
        let key_of = |k: Option<v1::TileKey>| {
            k.map(|k| TileKey::from(&k))
                .ok_or_else(|| ClientError::Protocol("tile without key".into()))
        };
        Ok(TilesReply {
            tiles: r
                .tiles
                .into_iter()
                .map(|t| Ok((key_of(t.key)?, t.version, t.data_zstd)))
                .collect::<Result<_>>()?,
            versions: r
                .versions
                .into_iter()
                .map(|v| Ok((key_of(v.key)?, v.version)))
                .collect::<Result<_>>()?,
        })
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
        let req = v1::GetRegionRequest {
            map: map.to_owned(),
            i0,
            j0,
            width,
            height,
        };
        let r = self.inner.get_region(req).await?.into_inner();
        if (r.width, r.height) != (width, height) {
            return Err(ClientError::Protocol(format!(
                "asked for a {width}x{height} region, got {}x{}",
                r.width, r.height
            )));
        }
        let len = CHANNELS * width as usize * height as usize;
        Ok(decompress_exact(&r.data_zstd, len, "zstd region")?)
    }
}
