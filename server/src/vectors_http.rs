//! The map's vector elements over gRPC (`GetVectors`: a region of global pixels or the tiles
//! around a pose, versioned by its tiles' largest version, [`region_vectors`]) and over HTTP:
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
    let (w, h) = within_bound("the box", w, h)?;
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

/// The region a `GetVectors` request asks for: its own, or the whole tiles around its pose
/// (`hrmap_core::tiles_around`); at most [`MAX_VECTOR_PIXELS`].
pub(crate) fn requested_region(
    req: &hrmap_proto::v1::GetVectorsRequest,
) -> crate::error::Result<(i64, i64, u32, u32)> {
    let bad = ServerError::InvalidArgument;
    let region = match &req.around {
        Some(_) if (req.i0, req.j0, req.width, req.height) != (0, 0, 0, 0) => {
            return Err(bad(
                "a region and a pose: ask for one (i0, j0, width, height or around)".into(),
            ))
        }
        Some(p) => {
            hrmap_core::tiles_around(p.x_m, p.y_m, p.radius_m).map_err(|e| bad(e.to_string()))?
        }
        None => (req.i0, req.j0, req.width, req.height),
    };
    let (_, _, w, h) = region;
    within_bound("the region", i64::from(w), i64::from(h))?;
    Ok(region)
}

/// `width` x `height` pixels (of `what`) as a region's size, when at most
/// [`MAX_VECTOR_PIXELS`]; refused with what to do otherwise.
fn within_bound(what: &str, width: i64, height: i64) -> crate::error::Result<(u32, u32)> {
    let pixels = i128::from(width) * i128::from(height);
    match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) if pixels <= i128::from(MAX_VECTOR_PIXELS) => Ok((w, h)),
        _ => Err(ServerError::InvalidArgument(format!(
            "{what} is {width} x {height} pixels, more than the {MAX_VECTOR_PIXELS} one \
             request vectorizes: ask for smaller ones"
        ))),
    }
}

/// `GetVectors`'s reply for `region`: the region's version (its tiles' largest), and its
/// elements unless the caller's `known_version` is still it.
pub(crate) fn region_vectors(
    map: &crate::state::MapState,
    region: (i64, i64, u32, u32),
    known_version: u64,
    cells: &[(hrmap_core::TileKey, std::sync::Arc<crate::state::TileCell>)],
) -> crate::error::Result<hrmap_proto::v1::GetVectorsResponse> {
    let region_version = cells.iter().map(|(_, c)| c.version()).max().unwrap_or(0);
    let (i0, j0, width, height) = region;
    let unchanged = known_version != 0 && known_version == region_version;
    let elements = if unchanged {
        Vec::new()
    } else {
        vectorize_cells(map, cells, region)?
            .into_iter()
            .map(|e| hrmap_proto::v1::VectorElement {
                class_id: e.class.channel() as u32,
                points_map_m: e.points_map_m.iter().flatten().copied().collect(),
                confidence: e.confidence,
            })
            .collect()
    };
    Ok(hrmap_proto::v1::GetVectorsResponse {
        region_version,
        unchanged,
        elements,
        i0,
        j0,
        width,
        height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_proto::v1::{AroundPose, GetVectorsRequest};

    #[test]
    fn a_request_names_a_region_or_a_pose_within_the_bound() {
        let region = GetVectorsRequest {
            i0: -5,
            j0: 7,
            width: 100,
            height: 2048,
            ..Default::default()
        };
        assert_eq!(requested_region(&region).unwrap(), (-5, 7, 100, 2048));
        let around = GetVectorsRequest {
            around: Some(AroundPose {
                x_m: 38.4,
                y_m: -38.4,
                radius_m: 100.0,
            }),
            ..Default::default()
        };
        assert_eq!(requested_region(&around).unwrap(), (-256, -512, 768, 768));
        let both = GetVectorsRequest {
            width: 10,
            height: 10,
            ..around.clone()
        };
        let e = requested_region(&both).unwrap_err().to_string();
        assert!(e.contains("ask for one"), "{e}");
        let large = GetVectorsRequest {
            width: 2049,
            height: 2048,
            ..Default::default()
        };
        assert!(requested_region(&large)
            .unwrap_err()
            .to_string()
            .contains("more than"));
        // 300 m around the origin fits in 8 x 8 tiles; moved half a tile, it reaches 9.
        let far = GetVectorsRequest {
            around: Some(AroundPose {
                x_m: 38.4,
                y_m: 0.0,
                radius_m: 300.0,
            }),
            ..Default::default()
        };
        assert!(requested_region(&far)
            .unwrap_err()
            .to_string()
            .contains("more than"));
    }
}
