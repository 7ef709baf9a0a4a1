//! The `hrmap.v1.MapService` gRPC service: validation, then the ingest pipeline or the tiles.

use std::collections::HashMap;
use std::sync::Arc;

use hrmap_core::{
    covering_tiles, decode_raster_payload, read_region, region_tiles, PixelMasks, TileKey, Update,
};
use hrmap_proto::v1::map_service_server::MapService;
use hrmap_proto::{
    v1, CreateMap, MapInfo, RegionReply, RegionRequest, TileSelector, TilesReply, TilesRequest,
    UploadAck, UploadRequest,
};
use tonic::{Request, Response, Status};

use crate::auth::{scoped_upload_id, Authenticator, Credentials, Need, Principal};
use crate::catalog;
use crate::error::{Result, ServerError};
use crate::ingest::Ingest;
use crate::metrics::{Metrics, UploadResult};
use crate::residency::{self, ReadPlanes};
use crate::state::{MapState, Registry, Snapshot, TileCell};
use crate::store::{raster_sha256, Committed, NewUpload, Store};
use crate::tls::PeerCertificate;

/// Longest map name, upload id or vehicle id, bytes.
pub const MAX_ID_LEN: usize = 256;
/// Most tiles one `GetTiles` by list may ask for.
pub const MAX_TILES_PER_REQUEST: usize = 256;

/// The service state.
pub struct MapServiceImpl {
    /// Maps.
    pub registry: Arc<Registry>,
    /// Database.
    pub store: Store,
    /// Upload pipeline.
    pub ingest: Ingest,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// Most maps the server holds (`--max-maps`).
    pub max_maps: usize,
    /// The bound of `uploads_in_flight`.
    pub max_inflight_uploads: usize,
    /// Serializes map creation (the bound and the name check hold under concurrency).
    pub create_lock: tokio::sync::Mutex<()>,
    /// Uploads being handled (validated, committed, merged) at once, at most
    /// `--max-inflight-uploads`; one more is refused before it is decoded.
    pub uploads_in_flight: tokio::sync::Semaphore,
    /// A cluster node: maps are looked up in the database, reads go through the log
    /// (`cluster::reads`), map counters come from the log.
    pub cluster: bool,
    /// Who may call what (`--auth`).
    pub auth: Arc<Authenticator>,
    /// Per-vehicle rate, plausibility and compact-update budget (`--vehicle-rate`,
    /// `--max-speed-mps`, `--vehicle-compact-rate`).
    pub limits: crate::limits::VehicleLimits,
    /// Where compact updates are decoded (`--compact-decode-workers`).
    pub compact_pool: crate::compact_admission::DecodePool,
}

/// What a request brings to authenticate with: its `authorization` metadata (when ASCII)
/// and its connection's client certificate.
fn credentials<T>(request: &Request<T>) -> Credentials {
    Credentials {
        authorization: request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned),
        peer: request
            .extensions()
            .get::<PeerCertificate>()
            .and_then(|p| p.0.clone()),
    }
}

/// Checks a map name: 1-128 characters of `[A-Za-z0-9._-]`, the first a letter or digit (it
/// appears in URLs and file names: `.`, `..`, `-x` or `.hidden` would be misread there).
pub fn validate_map_name(name: &str) -> Result<()> {
    if name.is_empty() {
        return Err(ServerError::InvalidArgument("map name is empty".into()));
    }
    if name.len() > 128 {
        return Err(ServerError::InvalidArgument(format!(
            "map name is {} bytes; at most 128",
            name.len()
        )));
    }
    if let Some(ch) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(ServerError::InvalidArgument(format!(
            "map name '{name}' has '{ch}'; use letters, digits, '.', '_' and '-'"
        )));
    }
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        return Err(ServerError::InvalidArgument(format!(
            "map name '{name}' must start with a letter or a digit"
        )));
    }
    Ok(())
}

fn validate_id(field: &str, value: &str) -> Result<()> {
    if value.is_empty() {
        return Err(ServerError::InvalidArgument(format!("{field} is empty")));
    }
    if value.len() > MAX_ID_LEN {
        return Err(ServerError::InvalidArgument(format!(
            "{field} is {} bytes; at most {MAX_ID_LEN}",
            value.len()
        )));
    }
    Ok(())
}

impl MapServiceImpl {
    /// The map `name` (on a cluster node, also one another node created).
    async fn map(&self, name: &str) -> Result<Arc<MapState>> {
        catalog::find(&self.store, &self.registry, self.cluster, name).await
    }

    /// A map's info (`catalog::info`).
    async fn info(&self, map: &MapState) -> Result<MapInfo> {
        catalog::info(&self.store, map, self.cluster).await
    }

    fn fail<T>(&self, e: ServerError) -> std::result::Result<T, Status> {
        self.metrics.error(e.code());
        Err(e.into())
    }

    async fn create_map(&self, req: v1::CreateMapRequest) -> Result<MapInfo> {
        validate_map_name(&req.name)?;
        let req = CreateMap::try_from(req)?;
        let policy = req.policy;
        policy.validate_for_new_map()?;
        let _creating = self.create_lock.lock().await;
        if self.cluster {
            crate::cluster::maps::refresh(&self.store, &self.registry).await?;
        }
        if self.registry.contains(&req.name) {
            return Err(ServerError::MapExists(req.name));
        }
        if self.registry.count() >= self.max_maps {
            return Err(ServerError::TooManyMaps {
                limit: self.max_maps,
            });
        }
        let row = self.store.create_map(&req.name, &policy).await?;
        let map = Arc::new(MapState::new(
            row.id,
            row.name,
            policy,
            HashMap::new(),
            0,
            0,
        ));
        self.registry.insert(map.clone());
        tracing::info!(map = %map.name, policy = policy.kind.as_str(), "map created");
        self.info(&map).await
    }

    async fn upload(&self, req: v1::UploadRequest, auth: Credentials) -> Result<UploadAck> {
        // Admission first: past capacity a refusal costs no decoding, and the uploads
        // accepted wait behind at most this many.
        let _slot = self
            .uploads_in_flight
            .try_acquire()
            .map_err(|_| ServerError::Overloaded {
                what: "in flight",
                limit: self.max_inflight_uploads,
                retry_after_ms: crate::ingest::OVERLOAD_RETRY_AFTER_MS,
            })?;
        validate_id("upload_id", &req.upload_id)?;
        validate_id("vehicle_id", &req.vehicle_id)?;
        let principal = self
            .auth
            .authorize(
                &auth,
                Need::Upload {
                    map: &req.map,
                    vehicle_id: &req.vehicle_id,
                },
            )
            .await?;
        let map = self.map(&req.map).await?;
        let req = UploadRequest::try_from(req)?;
        if let Err(e) = self
            .limits
            .admit(map.id, &req.vehicle_id, req.timestamp_ns, &req.pose)
        {
            if matches!(e, ServerError::Implausible(_)) {
                self.metrics.implausible.inc();
            }
            return Err(e);
        }
        let voter = hrmap_core::Voter::of(&req.vehicle_id, req.timestamp_ns);
        let (update, content_sha256, buckets) = if req.compact {
            let (keys, content_sha256, kept) = self.decode_compact(&req, &map).await?;
            let buckets = crate::cluster::partition::tiles_mask(map.id, keys);
            let kept = kept.map(|update| Update::Compact { update, voter });
            (kept, content_sha256, buckets)
        } else {
            let bits = decode_raster_payload(&req.raster, req.zstd)?;
            let update = Update::Window {
                pose: req.pose,
                masks: PixelMasks::from_packed(&bits)?,
                voter,
            };
            let buckets = crate::cluster::partition::upload_mask(map.id, &req.pose);
            (Some(update), raster_sha256(&bits), buckets)
        };
        let row = NewUpload {
            map_id: map.id,
            upload_id: scoped_upload_id(principal.as_ref(), &req.upload_id),
            vehicle_id: req.vehicle_id,
            timestamp_ns: req.timestamp_ns,
            pose: req.pose,
            raster: req.raster,
            raster_zstd: req.zstd,
            raster_sha256: content_sha256,
            buckets,
            compact: req.compact,
        };
        let upload_id = row.upload_id.clone();
        match self.ingest.submit(map.clone(), row, update).await? {
            Committed::New(seq) => Ok(UploadAck {
                seq,
                duplicate: false,
            }),
            Committed::Duplicate(seq) => Ok(UploadAck {
                seq,
                duplicate: true,
            }),
            Committed::Conflict(seq) => Err(ServerError::UploadConflict {
                map: map.name.clone(),
                upload_id,
                seq,
            }),
        }
    }
}

impl MapServiceImpl {
    /// A compact upload's payload bounded, charged, decoded on the pool and checked against
    /// the map's policy (DESIGN.md "Compact uploads"): the tiles it lists, the SHA-256 of the
    /// content its idempotency is judged by, and the decoded update when it is small enough to
    /// wait for its merge decoded (`compact_admission::keep_decoded`; else the merger decodes
    /// it again, so a queued upload holds little more than its payload).
    async fn decode_compact(
        &self,
        req: &UploadRequest,
        map: &MapState,
    ) -> Result<(Vec<TileKey>, [u8; 32], Option<hrmap_core::CompactUpdate>)> {
        if !req.zstd {
            return Err(ServerError::InvalidArgument(
                "raster: a compact update is always zstd-compressed; set zstd".into(),
            ));
        }
        let cost = hrmap_core::CompactUpdate::cost(&req.raster)?;
        crate::compact_admission::check_request_cost(cost, req.raster.len())?;
        if let Err(e) = self
            .limits
            .charge_compact(map.id, &req.vehicle_id, cost.units)
        {
            // Answered after a delay: a caller that sends again as soon as it is refused
            // would otherwise make the refusals themselves the load.
            tokio::time::sleep(crate::limits::refusal_delay(&e)).await;
            return Err(e);
        }
        self.metrics.compact_cost_units.inc_by(cost.units);
        let (payload, policy) = (req.raster.clone(), map.policy);
        self.compact_pool
            .run(move || {
                let (update, content) = hrmap_core::CompactUpdate::decode_with_content(&payload)?;
                update.check_policy(&policy)?;
                let keys = update.keys();
                let kept = crate::compact_admission::keep_decoded(&update).then_some(update);
                Ok((keys, raster_sha256(&content), kept))
            })
            .await?
    }
}

/// The tiles a GetTiles request names.
fn requested_keys(req: &TilesRequest) -> Result<Vec<TileKey>> {
    match &req.selector {
        TileSelector::Pose(pose) => Ok(covering_tiles(pose)),
        TileSelector::Keys(keys) => {
            if keys.len() > MAX_TILES_PER_REQUEST {
                return Err(ServerError::InvalidArgument(format!(
                    "{} tiles requested; at most {MAX_TILES_PER_REQUEST} per request",
                    keys.len()
                )));
            }
            Ok(keys.clone())
        }
    }
}

/// GetTiles over the tiles read (blocking work: compression of changed tiles). A tile's
/// compressed planes are shared with the tile's cache, not copied; tiles only in the store are
/// served as stored.
fn get_tiles(keys: Vec<TileKey>, have: Vec<(TileKey, u64)>, read: ReadPlanes) -> TilesReply {
    let have: HashMap<TileKey, u64> = have.into_iter().collect();
    let mut reply = TilesReply::default();
    for key in keys {
        let (version, zstd) = match (read.cells.get(&key), read.stored.get(&key)) {
            (Some(c), _) => {
                let version = c.version();
                let wanted = version > 0 && have.get(&key) != Some(&version);
                (version, wanted.then(|| c.zstd().1))
            }
            (None, Some((version, zstd))) => {
                let wanted = have.get(&key) != Some(version);
                (*version, wanted.then(|| zstd.clone()))
            }
            (None, None) => (0, None),
        };
        if let Some(zstd) = zstd {
            reply.tiles.push((key, version, zstd));
        }
        reply.versions.push((key, version));
    }
    reply
}

/// GetRegion over read cells (blocking work: reading and compressing the region).
fn get_region(
    map: &MapState,
    req: RegionRequest,
    cells: Vec<(TileKey, Arc<TileCell>)>,
) -> Result<RegionReply> {
    let values = {
        let snapshot = Snapshot::new(&cells);
        read_region(
            &snapshot,
            req.i0,
            req.j0,
            req.width,
            req.height,
            map.policy.params.initial,
        )?
    };
    Ok(RegionReply {
        width: req.width,
        height: req.height,
        data_zstd: hrmap_core::compress(&values, 1).into(),
    })
}

/// Runs CPU-bound request work on tokio's blocking pool, so the handlers work on any runtime an
/// embedder gives them (a current-thread one included) and never stall the I/O threads.
async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T> + Send + 'static,
) -> Result<T> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| ServerError::Serve(format!("request task failed: {e}")))?
}

#[tonic::async_trait]
impl MapService for MapServiceImpl {
    async fn create_map(
        &self,
        request: Request<v1::CreateMapRequest>,
    ) -> std::result::Result<Response<v1::Map>, Status> {
        let auth = credentials(&request);
        let created = async {
            self.auth.authorize(&auth, Need::CreateMap).await?;
            MapServiceImpl::create_map(self, request.into_inner()).await
        };
        match created.await {
            Ok(m) => Ok(Response::new(m.into())),
            Err(e) => self.fail(e),
        }
    }

    async fn get_map(
        &self,
        request: Request<v1::GetMapRequest>,
    ) -> std::result::Result<Response<v1::Map>, Status> {
        let auth = credentials(&request);
        let info = async {
            let name = &request.get_ref().name;
            self.auth.authorize(&auth, Need::Read(name)).await?;
            let map = self.map(name).await?;
            self.info(&map).await
        };
        match info.await {
            Ok(m) => Ok(Response::new(m.into())),
            Err(e) => self.fail(e),
        }
    }

    async fn list_maps(
        &self,
        request: Request<v1::ListMapsRequest>,
    ) -> std::result::Result<Response<v1::ListMapsResponse>, Status> {
        let principal = match self
            .auth
            .authorize(&credentials(&request), Need::List)
            .await
        {
            Ok(p) => p,
            Err(e) => return self.fail(e),
        };
        let visible = |name: &str| {
            principal
                .as_ref()
                .is_none_or(|p: &Principal| p.may_use(name))
        };
        match catalog::list(&self.store, &self.registry, self.cluster, visible).await {
            Ok(maps) => Ok(Response::new(maps.into_iter().collect())),
            Err(e) => self.fail(e),
        }
    }

    async fn upload(
        &self,
        request: Request<v1::UploadRequest>,
    ) -> std::result::Result<Response<v1::UploadResponse>, Status> {
        let auth = credentials(&request);
        match MapServiceImpl::upload(self, request.into_inner(), auth).await {
            Ok(r) => Ok(Response::new(r.into())),
            Err(e) => {
                // The committer counted the refusals it answered itself.
                if !matches!(
                    e,
                    ServerError::CommitFailed(_)
                        | ServerError::CommitUnknown(_)
                        | ServerError::DiskReserve(_)
                        | ServerError::UploadConflict { .. }
                        | ServerError::NotYetApplied { .. }
                ) {
                    self.metrics.upload(UploadResult::Rejected);
                }
                self.fail(e)
            }
        }
    }

    async fn get_tiles(
        &self,
        request: Request<v1::GetTilesRequest>,
    ) -> std::result::Result<Response<v1::GetTilesResponse>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let req = TilesRequest::try_from(request.into_inner())?;
            self.auth.authorize(&auth, Need::Read(&req.map)).await?;
            let map = self.map(&req.map).await?;
            let keys = requested_keys(&req)?;
            let read = if self.cluster {
                crate::cluster::reads::read_planes(&self.store, &map, &keys).await?
            } else {
                residency::read_planes(&self.store, &map, &keys).await?
            };
            blocking(move || Ok(get_tiles(keys, req.have, read))).await
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r.into())),
            Err(e) => self.fail(e),
        }
    }

    async fn get_region(
        &self,
        request: Request<v1::GetRegionRequest>,
    ) -> std::result::Result<Response<v1::GetRegionResponse>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let req: RegionRequest = request.into_inner().into();
            self.auth.authorize(&auth, Need::Read(&req.map)).await?;
            let map = self.map(&req.map).await?;
            let keys = region_tiles(req.i0, req.j0, req.width, req.height)?;
            let cells = catalog::read_cells(&self.store, &map, &keys, self.cluster).await?;
            blocking(move || get_region(&map, req, cells)).await
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r.into())),
            Err(e) => self.fail(e),
        }
    }

    async fn get_map_anchor(
        &self,
        request: Request<v1::MapAnchorRequest>,
    ) -> std::result::Result<Response<v1::MapAnchor>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let name = request.into_inner().map;
            self.auth.authorize(&auth, Need::Read(&name)).await?;
            let map = self.map(&name).await?;
            let anchor = self.store.map_anchor(map.id).await?.unwrap_or_default();
            Ok::<_, ServerError>(v1::MapAnchor { map: name, anchor })
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r)),
            Err(e) => self.fail(e),
        }
    }

    async fn set_map_anchor(
        &self,
        request: Request<v1::SetMapAnchorRequest>,
    ) -> std::result::Result<Response<v1::MapAnchor>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let req = request.into_inner();
            self.auth.authorize(&auth, Need::CreateMap).await?;
            let anchor: hrmap_gis::Anchor = req
                .anchor
                .parse()
                .map_err(|e: hrmap_gis::GisError| ServerError::InvalidArgument(e.to_string()))?;
            let map = self.map(&req.map).await?;
            let spec = anchor.to_string();
            let old = self
                .store
                .set_map_anchor(&map.name, map.id, &spec, req.force)
                .await?;
            tracing::info!(map = %map.name, anchor = %spec, replaced = ?old, "map anchor set");
            Ok::<_, ServerError>(v1::MapAnchor {
                map: req.map,
                anchor: spec,
            })
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r)),
            Err(e) => self.fail(e),
        }
    }

    async fn get_vectors(
        &self,
        request: Request<v1::GetVectorsRequest>,
    ) -> std::result::Result<Response<v1::GetVectorsResponse>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let req = request.into_inner();
            self.auth.authorize(&auth, Need::Read(&req.map)).await?;
            let region = crate::vectors_http::requested_region(&req)?;
            let map = self.map(&req.map).await?;
            let (i0, j0, width, height) = region;
            let keys = region_tiles(i0, j0, width, height)?;
            let cells = catalog::read_cells(&self.store, &map, &keys, self.cluster).await?;
            blocking(move || {
                crate::vectors_http::region_vectors(&map, region, req.known_version, &cells)
            })
            .await
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r)),
            Err(e) => self.fail(e),
        }
    }

    async fn list_tiles(
        &self,
        request: Request<v1::ListTilesRequest>,
    ) -> std::result::Result<Response<v1::ListTilesResponse>, Status> {
        let auth = credentials(&request);
        let reply = async {
            let name = request.into_inner().map;
            self.auth.authorize(&auth, Need::Read(&name)).await?;
            let map = self.map(&name).await?;
            let versions =
                catalog::tile_versions(&self.store, &map, self.cluster, catalog::TileBounds::ALL)
                    .await?;
            Ok::<_, ServerError>(hrmap_proto::TileVersions(versions.into_iter().collect()))
        }
        .await;
        match reply {
            Ok(r) => Ok(Response::new(r.into())),
            Err(e) => self.fail(e),
        }
    }

    async fn import_map(
        &self,
        request: Request<tonic::Streaming<v1::ImportMapChunk>>,
    ) -> std::result::Result<Response<v1::Map>, Status> {
        let auth = credentials(&request);
        let reply = async {
            self.auth.authorize(&auth, Need::CreateMap).await?;
            let target = crate::import::ImportTarget {
                store: &self.store,
                registry: &self.registry,
                cluster: self.cluster,
                create_lock: &self.create_lock,
                max_maps: self.max_maps,
            };
            let map = crate::import::import(target, request.into_inner()).await?;
            self.info(&map).await
        }
        .await;
        match reply {
            Ok(m) => Ok(Response::new(m.into())),
            Err(e) => self.fail(e),
        }
    }
}
