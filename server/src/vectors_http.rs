//! The map's vector elements over gRPC (`GetVectors`: a region of global pixels, versioned by
//! its tiles' largest version, [`region_vectors`]) and over HTTP:
//! `GET /maps/{map}/vectors.geojson?bbox=MIN_X,MIN_Y,MAX_X,MAX_Y`: the map's vector elements
//! in a box of its frame (metres), vectorized in one piece (`hrmap_core::vectorize_region` at
//! the map's `S_th`) and written as GeoJSON in the map frame with its local CRS noted
//! (`hrmap_gis::vectors_geojson`; docs/DESIGN.md "Vectors from the raster"). The box is
//! required and at most [`MAX_VECTOR_PIXELS`] pixels, so one small request costs a bounded
//! amount of work; the vectorizing runs on the blocking pool. With auth on, the caller must be
//! able to read the map.

use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use axum::Extension;
use hrmap_core::{read_region, region_tiles, vectorize_region, VectorizeParams};
use hrmap_gis::{vectors_geojson, BboxM, VectorsMeta};
use serde::Deserialize;

use crate::auth::Need;
use crate::error::ServerError;
use crate::http::{authorize, find_map, HttpState};
use crate::state::Snapshot;
use crate::tls::PeerCertificate;

/// The largest box one request vectorizes, pixels: 2048 x 2048 (614 m square, 12 MB of map
/// values, about a second of one core).
pub const MAX_VECTOR_PIXELS: u64 = 2048 * 2048;

/// The endpoint's query.
#[derive(Debug, Deserialize)]
pub(crate) struct VectorsQuery {
    bbox: Option<String>,
}

pub(crate) async fn vectors_geojson_handler(
    State(s): State<HttpState>,
    Path(name): Path<String>,
    Query(q): Query<VectorsQuery>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    if let Err(denied) = authorize(&s, &headers, peer, Need::Read(&name)).await {
        return denied;
    }
    match vectors(&s, &name, q).await {
        Ok(body) => ([(header::CONTENT_TYPE, "application/geo+json")], body).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn vectors(s: &HttpState, name: &str, q: VectorsQuery) -> crate::error::Result<String> {
    let bad = ServerError::InvalidArgument;
    let bbox: BboxM = q
        .bbox
        .ok_or_else(|| bad("bbox=MIN_X,MIN_Y,MAX_X,MAX_Y (map metres) is required".into()))?
        .parse()
        .map_err(|e: hrmap_gis::GisError| bad(e.to_string()))?;
    let (i0, j0, w, h) = bbox.pixels();
    if (w as u128) * (h as u128) > u128::from(MAX_VECTOR_PIXELS) {
        return Err(bad(format!(
            "the box is {w} x {h} pixels, more than the {MAX_VECTOR_PIXELS} one request \
             vectorizes: ask for smaller boxes"
        )));
    }
    let (w, h) = (w as u32, h as u32);
    let map = find_map(s, name).await?;
    let info = crate::catalog::info(&s.store, &map, s.cluster.is_some()).await?;
    let keys = region_tiles(i0, j0, w, h)?;
    let cells = crate::catalog::read_cells(&s.store, &map, &keys, s.cluster.is_some()).await?;
    tokio::task::spawn_blocking(move || {
        let elements = vectorize_cells(&map, &cells, (i0, j0, w, h))?;
        let res = hrmap_core::RES_M;
        let meta = VectorsMeta {
            map: map.name.clone(),
            map_version: info.uploads,
            bbox_map_m: [
                i0 as f64 * res,
                j0 as f64 * res,
                (i0 + i64::from(w)) as f64 * res,
                (j0 + i64::from(h)) as f64 * res,
            ],
        };
        let json = vectors_geojson(&elements, &meta, None)
            .map_err(|e| ServerError::Serve(format!("vectors: {e}")))?;
        Ok(json.to_string() + "\n")
    })
    .await
    .map_err(|e| ServerError::Serve(format!("vectorizing failed: {e}")))?
}

/// The vector elements of region `(i0, j0, width, height)` of `map`, whose tiles `cells` hold
/// (read in one snapshot), at the map's threshold.
fn vectorize_cells(
    map: &crate::state::MapState,
    cells: &[(hrmap_core::TileKey, std::sync::Arc<crate::state::TileCell>)],
    (i0, j0, w, h): (i64, i64, u32, u32),
) -> crate::error::Result<Vec<hrmap_core::VectorElement>> {
    let values = read_region(
        &Snapshot::new(cells),
        i0,
        j0,
        w,
        h,
        map.policy.params.initial,
    )?;
    let params = VectorizeParams::with_threshold(map.policy.params.s_th);
    Ok(vectorize_region(&values, i0, j0, w, h, &params)?)
}

/// `GetVectors`'s reply: the region's version (its tiles' largest), and its elements unless the
/// caller's `known_version` is still it.
pub(crate) fn region_vectors(
    map: &crate::state::MapState,
    req: &hrmap_proto::v1::GetVectorsRequest,
    cells: &[(hrmap_core::TileKey, std::sync::Arc<crate::state::TileCell>)],
) -> crate::error::Result<hrmap_proto::v1::GetVectorsResponse> {
    let region_version = cells.iter().map(|(_, c)| c.version()).max().unwrap_or(0);
    if req.known_version != 0 && req.known_version == region_version {
        return Ok(hrmap_proto::v1::GetVectorsResponse {
            region_version,
            unchanged: true,
            elements: Vec::new(),
        });
    }
    let elements = vectorize_cells(map, cells, (req.i0, req.j0, req.width, req.height))?
        .into_iter()
        .map(|e| hrmap_proto::v1::VectorElement {
            class_id: e.class.channel() as u32,
            points_map_m: e.points_map_m.iter().flatten().copied().collect(),
            confidence: e.confidence,
        })
        .collect();
    Ok(hrmap_proto::v1::GetVectorsResponse {
        region_version,
        unchanged: false,
        elements,
    })
}
