//! The map viewer on the HTTP listener:
//!
//! - `GET /`: every map the caller may read, with its policy, uploads, tiles and tile area;
//! - `GET /view/{map}`: the map over its pictures (Leaflet, `assets/viewer.js`); 404 for a map
//!   that does not exist;
//! - `GET /maps/{map}/levels/{level}/{x}/{y}.png[?classes=B]`: the level-`level` picture
//!   `(x, y)`, covering tiles `[x*2^level, (x+1)*2^level) x [y*2^level, ...)`, each pixel the
//!   maximum of those under it ([`crate::picture::LevelPicture`]); `classes` is a bit mask of the
//!   channels shown (default 7). A `v` parameter is ignored by the server: the page puts the
//!   tiles' version there so a changed picture has a new URL;
//! - `GET /maps/{map}/live.json[?since=S]`: the tiles whose version is above `S` with their
//!   versions, the map's head (poll again with `since=head`), and the latest uploads' poses;
//! - `GET /assets/{file}`: the embedded scripts and styles.
//!
//! With auth on, every one of them but `/assets/` needs credentials that may read the map (or,
//! for `/`, list maps): an `authorization` header, a client certificate, or the `hrmap_token`
//! cookie the sign-in page sets. A browser refused for want of them gets the sign-in page.

mod assets;
mod pages;

use std::collections::BTreeMap;

use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Extension, Router};
use hrmap_core::TileKey;
use serde::{Deserialize, Serialize};

use crate::auth::{AuthMode, Need};
use crate::catalog::TileBounds;
use crate::error::ServerError;
use crate::http::{find_map, principal, HttpState};
use crate::picture::{LevelPicture, ALL_CLASSES, MAX_LEVEL};
use crate::tls::PeerCertificate;

/// How often the page polls `live.json`, ms.
const POLL_MS: u64 = 1000;

/// Upload poses `live.json` returns by default, and at most.
const RECENT_UPLOADS: u32 = 200;
const MAX_RECENT_UPLOADS: u32 = 2000;

/// Tiles read from the store per query while a level picture is built.
const LEVEL_READ_CHUNK: usize = 256;

/// The viewer's routes.
pub fn routes() -> Router<HttpState> {
    Router::new()
        .route("/", get(index))
        .route("/view/{map}", get(view))
        .route("/assets/{file}", get(assets::asset))
        .route("/maps/{name}/levels/{level}/{x}/{file}", get(level_picture))
        .route("/maps/{name}/live.json", get(live))
}

/// A refusal as a page: the sign-in page for missing or bad credentials, else the error.
fn refused_page(s: &HttpState, e: ServerError) -> Response {
    let status = e.http_status();
    match e {
        ServerError::Unauthenticated(reason) => (
            StatusCode::UNAUTHORIZED,
            Html(pages::sign_in(&reason, s.auth.mode() == AuthMode::Mtls)),
        )
            .into_response(),
        ServerError::MapNotFound(name) => (
            StatusCode::NOT_FOUND,
            Html(pages::error(
                "No such map",
                &format!("there is no map named {name} on this server"),
            )),
        )
            .into_response(),
        e => (status, Html(pages::error("Refused", &e.to_string()))).into_response(),
    }
}

async fn index(
    State(s): State<HttpState>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    let who = match principal(&s, &headers, peer, Need::List).await {
        Ok(who) => who,
        Err(e) => return refused_page(&s, e),
    };
    let visible = |name: &str| who.as_ref().is_none_or(|p| p.may_use(name));
    match crate::catalog::list(&s.store, &s.registry, s.cluster.is_some(), visible).await {
        Ok(mut maps) => {
            maps.sort_by(|a, b| a.name.cmp(&b.name));
            Html(pages::index(&maps)).into_response()
        }
        Err(e) => refused_page(&s, e),
    }
}

async fn view(
    State(s): State<HttpState>,
    Path(name): Path<String>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    let info = async {
        principal(&s, &headers, peer, Need::Read(&name)).await?;
        let map = find_map(&s, &name).await?;
        crate::catalog::info(&s.store, &map, s.cluster.is_some()).await
    };
    match info.await {
        Ok(info) => Html(pages::view(&info, POLL_MS)).into_response(),
        Err(e) => refused_page(&s, e),
    }
}

/// `live.json`'s query.
#[derive(Debug, Deserialize)]
struct LiveQuery {
    /// Only tiles with a version above this.
    #[serde(default)]
    since: u64,
    /// How many of the latest uploads' poses.
    uploads: Option<u32>,
}

/// One upload's pose in `live.json`.
#[derive(Debug, Serialize)]
struct LivePose {
    seq: u64,
    vehicle_id: String,
    timestamp_ns: i64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
}

/// `live.json`.
#[derive(Debug, Serialize)]
struct Live {
    map: String,
    /// Every tile version at or below it has been reported: poll next with `since=head`.
    head: u64,
    /// `[tx, ty, version]` of the tiles with a version above `since`.
    tiles: Vec<(i32, i32, u64)>,
    /// The latest uploads, newest first.
    uploads: Vec<LivePose>,
}

async fn live(
    State(s): State<HttpState>,
    Path(name): Path<String>,
    Query(q): Query<LiveQuery>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    let reply = async {
        principal(&s, &headers, peer, Need::Read(&name)).await?;
        let map = find_map(&s, &name).await?;
        let cluster = s.cluster.is_some();
        // The head first: a tile changed after it is read has a version above it.
        let head = if cluster {
            s.store.map_counts(map.id).await?.last_seq
        } else {
            map.last_seq()
        };
        let versions =
            crate::catalog::tile_versions(&s.store, &map, cluster, TileBounds::ALL).await?;
        let limit = q.uploads.unwrap_or(RECENT_UPLOADS).min(MAX_RECENT_UPLOADS);
        let uploads = s.store.recent_uploads(map.id, limit).await?;
        Ok::<_, ServerError>(Live {
            map: map.name.clone(),
            head,
            tiles: versions
                .into_iter()
                .filter(|(_, v)| *v > q.since)
                .map(|(k, v)| (k.tx, k.ty, v))
                .collect(),
            uploads: uploads
                .into_iter()
                .map(|u| LivePose {
                    seq: u.seq,
                    vehicle_id: u.vehicle_id,
                    timestamp_ns: u.timestamp_ns,
                    x_m: u.pose.x_m,
                    y_m: u.pose.y_m,
                    yaw_rad: u.pose.yaw_rad,
                })
                .collect(),
        })
    };
    match reply.await {
        Ok(live) => (
            [
                (header::CONTENT_TYPE, "application/json"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            serde_json::to_string(&live).unwrap_or_default(),
        )
            .into_response(),
        Err(e) => e.into_response(),
    }
}

/// A level picture's query.
#[derive(Debug, Deserialize)]
struct LevelQuery {
    /// Bit mask of the channels shown.
    classes: Option<u8>,
    /// The page's cache key (the largest tile version under the picture).
    v: Option<u64>,
}

/// Parses `{level}/{x}/{y}.png`.
fn parse_level_path(level: &str, x: &str, file: &str) -> Result<(u32, i32, i32), ServerError> {
    let bad = || {
        ServerError::InvalidArgument(format!(
            "expected /maps/{{name}}/levels/{{level}}/{{x}}/{{y}}.png with level 0..={MAX_LEVEL} \
             and integer x, y; got {level}/{x}/{file}"
        ))
    };
    let level: u32 = level.parse().map_err(|_| bad())?;
    if level > MAX_LEVEL {
        return Err(bad());
    }
    let x: i32 = x.parse().map_err(|_| bad())?;
    let y: i32 = file
        .strip_suffix(".png")
        .and_then(|y| y.parse().ok())
        .ok_or_else(bad)?;
    // The picture's tiles must be tile coordinates: x * 2^level fits an i32.
    let fits = |c: i32| {
        (i64::from(c) << level) >= i64::from(i32::MIN)
            && ((i64::from(c) + 1) << level) - 1 <= i64::from(i32::MAX)
    };
    if !fits(x) || !fits(y) {
        return Err(bad());
    }
    Ok((level, x, y))
}

/// The tiles level picture `(x, y)` at `level` covers (`parse_level_path` checked they are
/// tile coordinates).
fn level_bounds(level: u32, x: i32, y: i32) -> TileBounds {
    let corner = |c: i32| (c << level, (((i64::from(c) + 1) << level) - 1) as i32);
    let ((x0, x1), (y0, y1)) = (corner(x), corner(y));
    TileBounds {
        min: TileKey::new(x0, y0),
        max: TileKey::new(x1, y1),
    }
}

/// The tiles among `versions` under level picture `(x, y)` at `level`, with their offsets in it.
fn tiles_under(
    versions: &BTreeMap<TileKey, u64>,
    level: u32,
    x: i32,
    y: i32,
) -> Vec<(TileKey, u32, u32)> {
    versions
        .keys()
        .filter(|k| k.tx >> level == x && k.ty >> level == y)
        .map(|k| {
            let bx = (k.tx - (x << level)) as u32;
            let by = (k.ty - (y << level)) as u32;
            (*k, bx, by)
        })
        .collect()
}

async fn level_picture(
    State(s): State<HttpState>,
    Path((name, level, x, file)): Path<(String, String, String, String)>,
    Query(q): Query<LevelQuery>,
    headers: HeaderMap,
    peer: Option<Extension<PeerCertificate>>,
) -> Response {
    let reply = async {
        principal(&s, &headers, peer, Need::Read(&name)).await?;
        let (level, x, y) = parse_level_path(&level, &x, &file)?;
        let map = find_map(&s, &name).await?;
        let cluster = s.cluster.is_some();
        // Only the picture's own tiles are read (a page asks for dozens of pictures at once).
        let versions =
            crate::catalog::tile_versions(&s.store, &map, cluster, level_bounds(level, x, y))
                .await?;
        let under = tiles_under(&versions, level, x, y);
        let params = map.policy.params;
        let mut picture = LevelPicture::new(level, params.initial);
        for chunk in under.chunks(LEVEL_READ_CHUNK) {
            let keys: Vec<TileKey> = chunk.iter().map(|(k, _, _)| *k).collect();
            let cells = crate::catalog::read_cells(&s.store, &map, &keys, cluster).await?;
            let offsets: BTreeMap<TileKey, (u32, u32)> =
                chunk.iter().map(|(k, bx, by)| (*k, (*bx, *by))).collect();
            picture = tokio::task::spawn_blocking(move || {
                for (key, cell) in &cells {
                    if let Some(&(bx, by)) = offsets.get(key) {
                        picture.add(&cell.read().tile, bx, by);
                    }
                }
                picture
            })
            .await
            .map_err(|e| ServerError::Serve(format!("a level picture failed: {e}")))?;
        }
        let classes = q.classes.unwrap_or(ALL_CLASSES) & ALL_CLASSES;
        tokio::task::spawn_blocking(move || picture.png(params.initial, params.v_max, classes))
            .await
            .map_err(|e| ServerError::Serve(format!("a level picture failed: {e}")))
    };
    match reply.await {
        Ok(png) => {
            // A URL with the page's version names one content: cache it for good.
            let cache = if q.v.is_some() {
                "private, max-age=31536000, immutable"
            } else {
                "no-cache"
            };
            (
                [
                    (header::CONTENT_TYPE, "image/png"),
                    (header::CACHE_CONTROL, cache),
                ],
                png,
            )
                .into_response()
        }
        Err(e) => e.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_paths_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_level_path("0", "-3", "7.png").unwrap(), (0, -3, 7));
        assert_eq!(parse_level_path("8", "1", "-1.png").unwrap(), (8, 1, -1));
        for (l, x, f) in [
            ("9", "0", "0.png"),
            ("-1", "0", "0.png"),
            ("a", "0", "0.png"),
            ("0", "0", "0.jpg"),
            ("0", "x", "0.png"),
            ("8", "8388608", "0.png"),
            ("8", "-8388609", "0.png"),
        ] {
            assert!(parse_level_path(l, x, f).is_err(), "{l}/{x}/{f}");
        }
        assert!(parse_level_path("8", "8388607", "-8388608.png").is_ok());
    }

    #[test]
    fn the_tiles_under_a_level_picture_are_those_its_floor_division_selects() {
        let versions: BTreeMap<TileKey, u64> = [(-1, -1), (0, 0), (3, 3), (4, 0), (-4, 2)]
            .into_iter()
            .map(|(x, y)| (TileKey::new(x, y), 1))
            .collect();
        let under = tiles_under(&versions, 2, 0, 0);
        assert_eq!(
            under,
            vec![(TileKey::new(0, 0), 0, 0), (TileKey::new(3, 3), 3, 3)]
        );
        let under = tiles_under(&versions, 2, -1, -1);
        assert_eq!(under, vec![(TileKey::new(-1, -1), 3, 3)]);
        let under = tiles_under(&versions, 2, -1, 0);
        assert_eq!(under, vec![(TileKey::new(-4, 2), 0, 2)]);
        assert!(tiles_under(&versions, 0, 9, 9).is_empty());
        // The bounds a picture reads are exactly the tiles it covers.
        let b = level_bounds(2, -1, 0);
        assert_eq!((b.min, b.max), (TileKey::new(-4, 0), TileKey::new(-1, 3)));
        let b = level_bounds(8, 8_388_607, -8_388_608);
        assert_eq!((b.min.tx, b.max.tx), (2_147_483_392, i32::MAX));
        assert_eq!((b.min.ty, b.max.ty), (i32::MIN, -2_147_483_393));
        for (key, _, _) in tiles_under(&versions, 2, 0, 0) {
            assert!(level_bounds(2, 0, 0).contains(key));
        }
    }
}
