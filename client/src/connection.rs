//! A connection to the map service: typed calls over the generated gRPC client.

use std::time::Duration;

use hrmap_core::{decompress_exact, LocalRaster, Policy, PolicyKind, Pose2, TileKey, CHANNELS};
use hrmap_proto::v1::map_service_client::MapServiceClient;
use hrmap_proto::v1::{self, GetMapRequest, ListMapsRequest};
use hrmap_proto::{
    Bytes, CreateMap, ImportChunk, MapInfo, RegionReply, RegionRequest, TileSelector, TileVersions,
    TilesReply, TilesRequest, UploadAck, UploadRequest,
};
use tonic::transport::{Channel, Endpoint};

use crate::error::{error_chain, ClientError, Result};
use crate::tls::ConnectOptions;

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
    /// Connects to `url` (`http://HOST:PORT`).
    pub async fn connect(url: &str) -> Result<Self> {
        Self::connect_with(url, &ConnectOptions::default()).await
    }

    /// Connects to `url` with `options`: `https://HOST:PORT` is TLS, verified against
    /// `options.ca_cert_pem` (and presenting the client certificate, if any); the token, if
    /// any, goes with every call.
    pub async fn connect_with(url: &str, options: &ConnectOptions) -> Result<Self> {
        let channel = endpoint(url, options)?
            .connect()
            .await
            .map_err(|e| connect_error(url, error_chain(&e)))?;
        Self::from_channel(channel).with_options(options)
    }

    /// A connection that is made on first use and remade after failures: for vehicles that
    /// start while the server is unreachable (calls fail as unavailable until it answers).
    pub fn connect_lazy(url: &str) -> Result<Self> {
        Self::connect_lazy_with(url, &ConnectOptions::default())
    }

    /// [`Self::connect_lazy`] with `options` (as [`Self::connect_with`]).
    pub fn connect_lazy_with(url: &str, options: &ConnectOptions) -> Result<Self> {
        Self::from_channel(endpoint(url, options)?.connect_lazy()).with_options(options)
    }

    fn with_options(self, options: &ConnectOptions) -> Result<Self> {
        match &options.token {
            Some(t) => self.with_token(t),
            None => Ok(self),
        }
    }

    /// Uses an existing channel.
    pub fn from_channel(channel: Channel) -> Self {
        Self {
            inner: MapServiceClient::new(channel).max_decoding_message_size(MAX_REPLY_BYTES),
            authorization: None,
        }
    }

    /// Sends `token` (from `hrmap-server token create`) with every call, as
    /// `authorization: Bearer <token>`.
    pub fn with_token(mut self, token: &str) -> Result<Self> {
        let value = format!("Bearer {}", token.trim()).parse().map_err(|_| {
            ClientError::Config("a token is printable ASCII (hrmap_<id>_<secret>)".into())
        })?;
        self.authorization = Some(value);
        Ok(self)
    }

    /// `message` as a request carrying the token, if any.
    fn request<T>(&self, message: T) -> tonic::Request<T> {
        let mut req = tonic::Request::new(message);
        if let Some(a) = &self.authorization {
            req.metadata_mut().insert("authorization", a.clone());
        }
        req
    }

    /// Creates a map with `policy`.
    pub async fn create_map(&mut self, name: &str, policy: &Policy) -> Result<MapInfo> {
        let req = CreateMap {
            name: name.to_owned(),
            policy: *policy,
        };
        let req = self.request(v1::CreateMapRequest::from(req));
        let reply = self.inner.create_map(req).await?;
        Ok(reply.into_inner().try_into()?)
    }

    /// Creates a map with a rule's default parameters.
    pub async fn create_map_default(&mut self, name: &str, kind: PolicyKind) -> Result<MapInfo> {
        self.create_map(name, &Policy::default_for(kind)).await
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
        self.upload_raw(request.into()).await
    }

    /// Sends a wire upload request as given, without the checks the domain types make: for
    /// conformance tools and tests that must send what [`MapConnection::upload`] cannot
    /// build (a missing pose, an out-of-range timestamp, a malformed raster).
    pub async fn upload_raw(&mut self, req: v1::UploadRequest) -> Result<UploadAck> {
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

    /// Every tile of map `name` holding a written value, with its version.
    pub async fn list_tiles(&mut self, name: &str) -> Result<Vec<(TileKey, u64)>> {
        let req = self.request(v1::ListTilesRequest {
            map: name.to_owned(),
        });
        let reply = self.inner.list_tiles(req).await?;
        Ok(TileVersions::try_from(reply.into_inner())?.0)
    }

    /// Creates a map from `chunks` (the first names the map and its policy), all or nothing.
    pub async fn import_map(&mut self, chunks: Vec<ImportChunk>) -> Result<MapInfo> {
        let messages: Vec<v1::ImportMapChunk> = chunks.into_iter().map(Into::into).collect();
        let stream = tonic::codegen::tokio_stream::iter(messages);
        let req = self.request(stream);
        let reply = self.inner.import_map(req).await?;
        Ok(reply.into_inner().try_into()?)
    }
}
