//! HTTP (axum): `/healthz`, `/readyz`, `/metrics`, `/maps/{name}/tiles/{tx}/{ty}.png`, on a
//! cluster node `/cluster`, and the viewer's pages and data ([`crate::viewer`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Extension;
use axum::Router;
use hrmap_core::{Tile, TileKey};

use crate::auth::Need;
use crate::metrics::{MapGauges, Metrics, StoreGauges};
use crate::picture::tile_png;
use crate::state::Registry;
use crate::store::Store;
use crate::tls::PeerCertificate;

/// Shared state of the HTTP handlers.
#[derive(Clone)]
pub struct HttpState {
    /// Maps.
    pub registry: Arc<Registry>,
    /// Database (for readiness).
    pub store: Store,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// False once shutdown begins.
    pub ready: Arc<AtomicBool>,
    /// A cluster node's settings (None on a single server).
    pub cluster: Option<crate::cluster::ClusterConfig>,
    /// Who may read `/metrics`, `/cluster` and tile pictures.
    pub auth: Arc<crate::auth::Authenticator>,
}

/// The cookie the viewer's sign-in form sets: a browser sends it with every page, picture and
/// poll, where it cannot add an `authorization` header to an `<img>`.
pub const TOKEN_COOKIE: &str = "hrmap_token";

/// A request's credentials: its `authorization` header or, without one, the
/// [`TOKEN_COOKIE`] cookie as a bearer token, and its connection's client certificate.
pub(crate) fn credentials(
    headers: &HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> crate::auth::Credentials {
    let header = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    let cookie = || {
        headers
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(';'))
            .filter_map(|pair| pair.trim().split_once('='))
            .find(|(name, _)| *name == TOKEN_COOKIE)
            .map(|(_, value)| format!("Bearer {}", value.trim()))
    };
    crate::auth::Credentials {
        authorization: header.or_else(cookie),
        peer: peer.and_then(|Extension(p)| p.0),
    }
}

/// With auth on: the principal when the request's credentials ([`credentials`]) pass `need`
/// (None with auth off).
pub(crate) async fn principal(
    s: &HttpState,
    headers: &HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
    need: Need<'_>,
) -> crate::error::Result<Option<crate::auth::Principal>> {
    s.auth.authorize(&credentials(headers, peer), need).await
}

/// With auth on: Ok when the request's credentials pass `need`; the refusal as a response.
pub(crate) async fn authorize(
    s: &HttpState,
    headers: &HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
    need: Need<'_>,
) -> Result<(), Response> {
    principal(s, headers, peer, need)
        .await
        .map(|_| ())
        .map_err(IntoResponse::into_response)
}

/// The router.
pub fn router(state: HttpState) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/maps/{name}/tiles/{tx}/{file}", get(tile_picture))
        .route(
            "/maps/{name}/vectors.geojson",
            get(crate::vectors_http::vectors_geojson_handler),
        )
        .route("/cluster", get(cluster))
        .merge(crate::viewer::routes())
        .with_state(state)
}

/// 200 when the server takes uploads: not shutting down, the store's last write committed,
/// the disk above the reserve and the database answering; 503 with the reason otherwise.
async fn readyz(State(s): State<HttpState>) -> Response {
    let unavailable = |why: String| (StatusCode::SERVICE_UNAVAILABLE, why + "\n").into_response();
    if !s.ready.load(Ordering::Acquire) {
        return unavailable("shutting down".into());
    }
    if let Some(failure) = s.store.health().failure() {
        return unavailable(format!("the store cannot commit: {failure}"));
    }
    if let Err(reason) = s.store.disk().check_reserve() {
        return unavailable(format!("uploads refused: {reason}"));
    }
    match s.store.ping().await {
        Ok(()) => (StatusCode::OK, "ready\n").into_response(),
        Err(e) => unavailable(format!("database: {e}")),
    }
}

async fn metrics(
    State(s): State<HttpState>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    if let Err(denied) = authorize(&s, &headers, peer, Need::Operations).await {
        return denied;
    }
    let maps: Vec<_> = s
        .registry
        .all()
        .iter()
        .map(|m| MapGauges {
            name: m.name.clone(),
            tiles: m.tile_count(),
            tiles_in_memory: m.resident_count(),
            uploads: m.uploads(),
        })
        .collect();
    let store = StoreGauges {
        disk_free_bytes: s.store.disk().free_bytes(),
        disk_reserve_bytes: s.store.disk().reserve_bytes(),
        failing: s.store.health().failure().is_some(),
        write_failures: s.store.health().failures(),
        quarantined_maps: s.registry.quarantined().len(),
    };
    (
        [(header::CONTENT_TYPE, crate::metrics::CONTENT_TYPE)],
        s.metrics.render(maps, store),
    )
        .into_response()
}

/// The cluster's nodes and buckets as JSON; 404 on a single server.
async fn cluster(
    State(s): State<HttpState>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    if let Err(denied) = authorize(&s, &headers, peer, Need::Operations).await {
        return denied;
    }
    let Some(config) = &s.cluster else {
        return (
            StatusCode::NOT_FOUND,
            "this server is a single node (started without --node-id)\n",
        )
            .into_response();
    };
    match crate::cluster::status::read(&s.store, &config.node_id, config.lease.as_secs_f64()).await
    {
        Ok(status) => (
            [(header::CONTENT_TYPE, "application/json")],
            serde_json::to_string_pretty(&status).unwrap_or_default() + "\n",
        )
            .into_response(),
        Err(e) => e.into_response(),
    }
}

/// The map `name`: from the registry, or on a cluster node also from the database.
pub(crate) async fn find_map(
    s: &HttpState,
    name: &str,
) -> crate::error::Result<Arc<crate::state::MapState>> {
    crate::catalog::find(&s.store, &s.registry, s.cluster.is_some(), name).await
}

async fn tile_picture(
    State(s): State<HttpState>,
    Path((name, tx, file)): Path<(String, String, String)>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    if let Err(denied) = authorize(&s, &headers, peer, Need::Read(&name)).await {
        return denied;
    }
    let parsed = file
        .strip_suffix(".png")
        .and_then(|ty| Some((tx.parse::<i32>().ok()?, ty.parse::<i32>().ok()?)));
    let Some((tx, ty)) = parsed else {
        return crate::ServerError::InvalidArgument(
            "expected /maps/{name}/tiles/{tx}/{ty}.png with integer tx, ty".into(),
        )
        .into_response();
    };
    let map = match find_map(&s, &name).await {
        Ok(m) => m,
        Err(e) => return e.into_response(),
    };
    let key = TileKey::new(tx, ty);
    let cells = crate::catalog::read_cells(&s.store, &map, &[key], s.cluster.is_some()).await;
    let cells = match cells {
        Ok(cells) => cells,
        Err(e) => return e.into_response(),
    };
    let png = match cells.first() {
        Some((_, cell)) => tile_png(&cell.read().tile),
        None => tile_png(&Tile::filled(map.policy.params.initial)),
    };
    ([(header::CONTENT_TYPE, "image/png")], png).into_response()
}
