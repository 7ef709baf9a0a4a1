//! The viewer's static files, embedded in the binary and served under `/assets/` (nothing is
//! fetched at run time): Leaflet 1.9.4 from the npm registry (vendored with its licence in
//! `assets/leaflet/`), the viewer's script and style, and the sign-in script.

use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

/// `(name, content type, bytes)` of every asset.
const ASSETS: &[(&str, &str, &[u8])] = &[
    (
        "leaflet.js",
        "text/javascript; charset=utf-8",
        include_bytes!("assets/leaflet/leaflet.js"),
    ),
    (
        "leaflet.css",
        "text/css; charset=utf-8",
        include_bytes!("assets/leaflet/leaflet.css"),
    ),
    (
        "leaflet-LICENSE.txt",
        "text/plain; charset=utf-8",
        include_bytes!("assets/leaflet/LICENSE"),
    ),
    (
        "viewer.js",
        "text/javascript; charset=utf-8",
        include_bytes!("assets/viewer.js"),
    ),
    (
        "signin.js",
        "text/javascript; charset=utf-8",
        include_bytes!("assets/signin.js"),
    ),
    (
        "viewer.css",
        "text/css; charset=utf-8",
        include_bytes!("assets/viewer.css"),
    ),
];

/// `GET /assets/{file}`.
pub async fn asset(Path(file): Path<String>) -> Response {
    match ASSETS.iter().find(|(name, _, _)| *name == file) {
        Some((_, content_type, bytes)) => (
            [
                (header::CONTENT_TYPE, *content_type),
                (header::CACHE_CONTROL, "public, max-age=3600"),
            ],
            *bytes,
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, format!("no asset '{file}'\n")).into_response(),
    }
}
