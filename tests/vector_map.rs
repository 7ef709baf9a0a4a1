//! The vector map end to end against a real server process: `hrmap replay`'s per-pass
//! `vector_ap` (the oracle round trip on the committed AV2 data, a noisy fleet over passes),
//! and `hrmap map export-vectors` read by Debian's GDAL (`ogrinfo`), with a nuScenes
//! ground-truth vertex placed on the Earth by the nuScenes origin and an independent PROJ
//! (`gdaltransform`), and its bad inputs.

use std::path::Path;
use std::process::Command;

use hrmap_e2e::{hrmap, hrmap_ok, replay_ok, test_data as data, ServerProcess, CORRELATED_NOISE};
use serde_json::Value;

const SCENARIO: &str = "av2/forecasting/0a1e6f0a-1817-4a98-b02e-db8c9327d151";
/// The nuScenes devkit's map origin of boston-seaport (`export_poses.py`), written out here
/// rather than taken from the presets under test.
const BOSTON_ORIGIN: (f64, f64) = (42.336849169438615, -71.05785369873047);

fn vector_map_ap(pass: &Value) -> f64 {
    pass["vector_ap"]["mAP"]
        .as_f64()
        .unwrap_or_else(|| panic!("no vector_ap: {pass}"))
}

#[test]
fn the_oracle_round_trip_vectorizes_back_to_the_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("v.db"), &[]);
    for (map, dataset, root, vehicles) in [
        ("austin", "av2", data(SCENARIO), "6"),
        ("pittsburgh", "av2", data("av2/sensor"), "2"),
        ("boston", "nuscenes", data("nuscenes"), "8"),
    ] {
        let out = dir.path().join(map);
        let r = replay_ok(
            &server.url(),
            map,
            &out,
            dataset,
            &root,
            &[
                "--vehicles",
                vehicles,
                "--perception",
                "oracle",
                "--passes",
                "1",
            ],
        );
        let pass = &r["passes"][0];
        let ap = vector_map_ap(pass);
        assert!(ap >= 0.85, "{map}: vector mAP {ap}: {pass}");
        assert!(pass["vector_ap"]["frames"].as_u64().unwrap() > 20, "{pass}");
        // Without a change, the report's own vector_ap is the final map's: the same here.
        assert_eq!(r["vector_ap"]["mAP"], pass["vector_ap"]["mAP"], "{r}");
        for class in ["divider", "ped_crossing", "boundary"] {
            let a = pass["vector_ap"]["ap"][class]["1.0"].as_f64().unwrap();
            assert!(a > 0.7, "{map} {class}: {a}");
        }
    }
}

#[test]
fn a_noisy_fleets_vector_map_gets_better_over_passes_and_beats_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("v.db"), &[]);
    let out = dir.path().join("noisy");
    let r = replay_ok(
        &server.url(),
        "noisy",
        &out,
        "av2",
        &data(SCENARIO),
        &[
            &CORRELATED_NOISE[..],
            &[
                "--vehicles",
                "6",
                "--point-sigma",
                "0.3",
                "--miss-rate",
                "0.2",
                "--false-positives",
                "1",
                "--policy",
                "evidence",
                "--upload-strategy",
                "compact",
                "--compact-fusion",
                "vote",
                "--passes",
                "4",
            ],
        ]
        .concat(),
    );
    let passes = r["passes"].as_array().unwrap();
    assert_eq!(passes.len(), 4, "{r}");
    let (first, last) = (vector_map_ap(&passes[0]), vector_map_ap(&passes[3]));
    let frames = r["chamfer_ap"]["mAP"].as_f64().unwrap();
    assert!(last > first, "pass 1 {first}, pass 4 {last}");
    // docs/results.md: +0.25 after 8 passes at this noise (scripts/vector-map).
    assert!(
        last > frames + 0.1,
        "the map {last} against its frames {frames}"
    );
}

/// Runs a GDAL tool (Debian's gdal-bin, installed by scripts/gis-env); fails when missing.
fn gdal(tool: &str, args: &[&str], stdin: Option<&str>) -> String {
    use std::io::Write;
    let mut child = Command::new(tool)
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("{tool} does not run ({e}): install GDAL with scripts/gis-env (gdal-bin)")
        });
    if let Some(text) = stdin {
        child
            .stdin
            .take()
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{tool} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Metres between two WGS84 positions a few metres apart (local equirectangular).
fn metres(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let r = 6_371_008.8_f64.to_radians();
    [
        (b[0] - a[0]) * r * a[1].to_radians().cos(),
        (b[1] - a[1]) * r,
    ]
}

/// Metres from `p` to the nearest segment of `line` (WGS84 positions).
fn distance_to_line_m(p: [f64; 2], line: &[[f64; 2]]) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (metres(p, w[0]), metres(p, w[1]));
            let d = [b[0] - a[0], b[1] - a[1]];
            let t = (-(a[0] * d[0] + a[1] * d[1]) / (d[0] * d[0] + d[1] * d[1]).max(1e-12))
                .clamp(0.0, 1.0);
            (a[0] + t * d[0]).hypot(a[1] + t * d[1])
        })
        .fold(f64::INFINITY, f64::min)
}

/// Where PROJ (through gdaltransform) puts nuScenes boston-seaport map points, under the
/// devkit's convention (azimuthal equidistant on a sphere of radius 6,378,137 m) or, to show
/// the check tells them apart, on the WGS84 ellipsoid.
fn proj_lon_lat(points: &[[f64; 2]], sphere: bool) -> Vec<[f64; 2]> {
    let figure = if sphere { "+R=6378137" } else { "+datum=WGS84" };
    let s_srs = format!(
        "+proj=aeqd +lat_0={} +lon_0={} {figure} +units=m +no_defs",
        BOSTON_ORIGIN.0, BOSTON_ORIGIN.1
    );
    let input: String = points
        .iter()
        .map(|p| format!("{} {}\n", p[0], p[1]))
        .collect();
    let out = gdal(
        "gdaltransform",
        &["-s_srs", &s_srs, "-t_srs", "EPSG:4326", "-output_xy"],
        Some(&input),
    );
    out.lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[0], v[1]]
        })
        .collect()
}

/// The nuScenes fixture's map expansion.
fn nuscenes_map() -> Value {
    let path = Path::new(&data("nuscenes")).join("maps/expansion/boston-seaport.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The record `token` of table `table` of a nuScenes map expansion.
fn by_token<'a>(map: &'a Value, table: &str, token: &Value) -> &'a Value {
    map[table]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["token"] == *token)
        .unwrap_or_else(|| panic!("no {table} {token}"))
}

/// The position of node `token` of a nuScenes map expansion.
fn node_position(map: &Value, token: &Value) -> [f64; 2] {
    let n = by_token(map, "node", token);
    [n["x"].as_f64().unwrap(), n["y"].as_f64().unwrap()]
}

/// The area centroid of a polygon (any units; the first point not repeated).
fn centroid(ring: &[[f64; 2]]) -> [f64; 2] {
    let o = ring[0];
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..ring.len() {
        let (p, q) = (ring[i], ring[(i + 1) % ring.len()]);
        let (px, py, qx, qy) = (p[0] - o[0], p[1] - o[1], q[0] - o[0], q[1] - o[1]);
        let cross = px * qy - qx * py;
        a += cross;
        cx += (px + qx) * cross;
        cy += (py + qy) * cross;
    }
    [o[0] + cx / (3.0 * a), o[1] + cy / (3.0 * a)]
}

/// The centroid of every ped crossing of the nuScenes fixture's map (map metres).
fn nuscenes_crossing_centroids() -> Vec<[f64; 2]> {
    let map = nuscenes_map();
    let node = |token: &Value| node_position(&map, token);
    let out: Vec<[f64; 2]> = map["ped_crossing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let polygon = by_token(&map, "polygon", &c["polygon_token"]);
            let ring: Vec<[f64; 2]> = polygon["exterior_node_tokens"]
                .as_array()
                .unwrap()
                .iter()
                .map(node)
                .collect();
            centroid(&ring)
        })
        .collect();
    assert!(!out.is_empty());
    out
}

/// The points inside `[min_x, min_y, max_x, max_y]`.
fn gt_in_box(points: &[[f64; 2]], b: [f64; 4]) -> Vec<[f64; 2]> {
    points
        .iter()
        .copied()
        .filter(|p| p[0] > b[0] && p[0] < b[2] && p[1] > b[1] && p[1] < b[3])
        .collect()
}

/// The middle node of every lane divider of the nuScenes fixture's map (map metres).
fn nuscenes_divider_vertices() -> Vec<[f64; 2]> {
    let map = nuscenes_map();
    let node = |token: &Value| node_position(&map, token);
    let out: Vec<[f64; 2]> = map["lane_divider"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            let line = by_token(&map, "line", &d["line_token"]);
            let nodes = line["node_tokens"].as_array().unwrap();
            node(&nodes[nodes.len() / 2])
        })
        .collect();
    assert!(!out.is_empty());
    out
}

#[test]
fn exported_vectors_open_in_gdal_and_lie_where_the_nuscenes_origin_puts_them() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("v.db"), &[]);
    let url = server.url();
    // The nuScenes fixture's 8 scenes, oracle perception, into map "boston" (twice below).
    let replay_boston = |out: &str| {
        replay_ok(
            &url,
            "boston",
            &dir.path().join(out),
            "nuscenes",
            &data("nuscenes"),
            &[
                "--vehicles",
                "8",
                "--perception",
                "oracle",
                "--ap-every",
                "0",
            ],
        )
    };
    replay_boston("replay");
    // On the Earth: WGS84 through the nuScenes preset.
    let wgs84 = dir.path().join("boston.geojson");
    let printed = hrmap_ok(&[
        "map",
        "export-vectors",
        "--server",
        &url,
        "--map",
        "boston",
        "--anchor",
        "preset:nuscenes/boston-seaport",
        "--out",
        wgs84.to_str().unwrap(),
    ]);
    let geojson: Value = serde_json::from_str(&std::fs::read_to_string(&wgs84).unwrap()).unwrap();
    let features = geojson["features"].as_array().unwrap();
    assert!(!features.is_empty(), "{printed}");
    assert!(
        printed.contains(&format!("exported {} vector elements", features.len())),
        "{printed}"
    );
    for f in features {
        let p = &f["properties"];
        assert!(["divider", "ped_crossing", "boundary"].contains(&p["class"].as_str().unwrap()));
        let c = p["confidence"].as_f64().unwrap();
        assert!(c > 0.0 && c <= 1.0, "{p}");
        assert_eq!(p["map"], "boston");
        assert!(p["map_version"].as_u64().unwrap() > 0, "{p}");
    }
    let info = gdal(
        "ogrinfo",
        &["-ro", "-so", "-al", wgs84.to_str().unwrap()],
        None,
    );
    assert!(info.contains("using driver `GeoJSON' successful"), "{info}");
    assert!(
        info.contains(&format!("Feature Count: {}", features.len())),
        "{info}"
    );
    assert!(info.contains("WGS 84"), "{info}");
    for field in [
        "class: String",
        "confidence: Real",
        "map: String",
        "map_version: Integer",
    ] {
        assert!(info.contains(field), "{field}: {info}");
    }
    // Extent: Boston Seaport, 1-3 km from the origin.
    let lines: Vec<Vec<[f64; 2]>> = features
        .iter()
        .filter(|f| f["properties"]["class"] == "divider")
        .map(|f| {
            f["geometry"]["coordinates"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
                .collect()
        })
        .collect();
    assert!(!lines.is_empty());
    let nearest = |p: [f64; 2]| {
        lines
            .iter()
            .map(|l| distance_to_line_m(p, l))
            .fold(f64::INFINITY, f64::min)
    };
    let vertices = nuscenes_divider_vertices();
    let on_sphere = proj_lon_lat(&vertices, true);
    let best = on_sphere
        .iter()
        .map(|&p| nearest(p))
        .fold(f64::INFINITY, f64::min);
    assert!(
        best < 0.5,
        "a GT divider vertex is {best} m from the exported dividers"
    );
    // Crossings pin the place in both directions: each GT crossing's centroid, placed by PROJ
    // from the devkit's origin and sphere, within 0.5 m of an exported crossing's centroid.
    let exported: Vec<[f64; 2]> = features
        .iter()
        .filter(|f| f["properties"]["class"] == "ped_crossing")
        .map(|f| {
            let ring: Vec<[f64; 2]> = f["geometry"]["coordinates"][0]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
                .collect();
            centroid(&ring[..ring.len() - 1])
        })
        .collect();
    let nearest_crossing = |p: [f64; 2]| {
        exported
            .iter()
            .map(|&q| {
                let d = metres(p, q);
                d[0].hypot(d[1])
            })
            .fold(f64::INFINITY, f64::min)
    };
    let gt_crossings = nuscenes_crossing_centroids();
    let gt = gt_crossings.clone();
    let matched: Vec<f64> = proj_lon_lat(&gt, true)
        .into_iter()
        .map(nearest_crossing)
        .filter(|&d| d < 5.0)
        .collect();
    assert!(
        matched.len() >= 6,
        "{} of {} crossings found: {matched:?}",
        matched.len(),
        gt.len()
    );
    let worst = matched.iter().copied().fold(0.0, f64::max);
    assert!(
        worst < 0.5,
        "a GT crossing is {worst} m from its exported one: {matched:?}"
    );
    // The ellipsoid would put every one of them metres away: the check tells them apart.
    let wrong = proj_lon_lat(&gt, false)
        .into_iter()
        .map(nearest_crossing)
        .fold(f64::INFINITY, f64::min);
    assert!(wrong > 1.0, "{wrong}");
    eprintln!(
        "{} crossings, the farthest {worst:.3} m from where PROJ puts it; on the ellipsoid the \
         nearest {wrong:.3} m; a divider vertex {best:.3} m",
        matched.len()
    );

    // In the map frame, with its local CRS noted for GDAL.
    let local = dir.path().join("local.geojson");
    hrmap_ok(&[
        "map",
        "export-vectors",
        "--server",
        &url,
        "--map",
        "boston",
        "--bbox",
        "1000,800,1600,1300",
        "--out",
        local.to_str().unwrap(),
    ]);
    let info = gdal(
        "ogrinfo",
        &["-ro", "-so", "-al", local.to_str().unwrap()],
        None,
    );
    assert!(info.contains("HRMap map frame"), "{info}");
    let text: Value = serde_json::from_str(&std::fs::read_to_string(&local).unwrap()).unwrap();
    assert_eq!(text["hrmap"]["crs"], "map-frame-m");
    let exported = text["features"].as_array().unwrap().len();
    assert!(exported > 0);

    // The raster as a Cloud Optimized GeoTIFF on the nuScenes anchor, read by gdalinfo.
    let tif = dir.path().join("boston.tif");
    hrmap_ok(&[
        "map",
        "export-raster",
        "--server",
        &url,
        "--map",
        "boston",
        "--bbox",
        "1000,800,1600,1300",
        "--anchor",
        "preset:nuscenes/boston-seaport",
        "--out",
        tif.to_str().unwrap(),
    ]);
    let info: Value =
        serde_json::from_str(&gdal("gdalinfo", &["-json", tif.to_str().unwrap()], None)).unwrap();
    assert_eq!(info["driverShortName"], "GTiff", "{info}");
    // floor(1000 / 0.3) = 3333 .. ceil(1600 / 0.3) = 5334 columns; 2666 .. 4334 rows.
    assert_eq!(info["size"], serde_json::json!([2001, 1668]), "{info}");
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap();
    assert!(wkt.contains("Azimuthal"), "{wkt}");
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
    assert!(
        close(gt[0], 3333.0 * 0.3) && close(gt[3], 4334.0 * 0.3),
        "{gt:?}"
    );
    assert!(
        close(gt[1], 0.3) && close(gt[5], -0.3) && gt[2] == 0.0 && gt[4] == 0.0,
        "{gt:?}"
    );
    let bands = info["bands"].as_array().unwrap();
    let names: Vec<&str> = bands
        .iter()
        .map(|b| b["description"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["divider", "ped_crossing", "boundary"], "{info}");
    for b in bands {
        assert_eq!(b["type"], "Byte");
        assert_eq!(b["block"], serde_json::json!([256, 256]), "{b}");
        assert!(b["overviews"].as_array().unwrap().len() >= 3, "{b}");
    }
    let structure = &info["metadata"]["IMAGE_STRUCTURE"];
    assert_eq!(structure["COMPRESSION"], "DEFLATE", "{info}");
    assert_eq!(structure["LAYOUT"], "COG", "{info}");
    // GDAL's own PROJ reads a crossing's pixels at the GT crossing's WGS84 position.
    let crossings_ll = proj_lon_lat(
        &gt_in_box(&gt_crossings, [1000.0, 800.0, 1600.0, 1300.0]),
        true,
    );
    assert!(!crossings_ll.is_empty());
    for ll in &crossings_ll {
        let (lon, lat) = (ll[0].to_string(), ll[1].to_string());
        let v = gdal(
            "gdallocationinfo",
            &[
                "-valonly",
                "-b",
                "2",
                "-wgs84",
                tif.to_str().unwrap(),
                &lon,
                &lat,
            ],
            None,
        );
        let v: u32 = v.trim().parse().unwrap();
        assert!(v > 128, "ped_crossing value {v} at {ll:?}");
    }
    // An EPSG anchor, rotated: GDAL reads the CRS and the rotated geotransform.
    let utm = dir.path().join("utm.tif");
    hrmap_ok(&[
        "map",
        "export-raster",
        "--server",
        &url,
        "--map",
        "boston",
        "--bbox",
        "1000,800,1200,1000",
        "--anchor",
        "epsg:32619:330000:4689000:0.5",
        "--out",
        utm.to_str().unwrap(),
    ]);
    let info: Value =
        serde_json::from_str(&gdal("gdalinfo", &["-json", utm.to_str().unwrap()], None)).unwrap();
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap();
    assert!(wkt.contains("UTM zone 19N"), "{wkt}");
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (c, s) = (0.5f64.cos(), 0.5f64.sin());
    assert!(
        close(gt[1], 0.3 * c) && close(gt[2], 0.3 * s) && close(gt[4], 0.3 * s),
        "{gt:?}"
    );
    assert!(close(gt[5], -0.3 * c), "{gt:?}");

    // Served over HTTP: the same box, the same elements.
    let (status, body) = server.http_get("/maps/boston/vectors.geojson?bbox=1000,800,1600,1300");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let served: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(served["features"], text["features"]);
    assert_eq!(served["crs"], text["crs"]);
    // Over gRPC, versioned: the same elements, then nothing while the region is unchanged,
    // then the elements again once an upload changed it.
    let region = (3333, 2666, 2001, 1668);
    let rt = hrmap_e2e::runtime();
    let mut conn = rt
        .block_on(hrmap_client::MapConnection::builder(&url).connect())
        .unwrap();
    let first = rt.block_on(conn.get_vectors("boston", region, 0)).unwrap();
    let version = first.region_version;
    let elements = first.elements.expect("a first call gets the elements");
    assert!(version > 0);
    assert_eq!(first.region, region);
    assert_eq!(elements.len(), exported);
    let again = rt
        .block_on(conn.get_vectors("boston", region, version))
        .unwrap();
    assert_eq!((again.region_version, again.elements), (version, None));
    let e = rt
        .block_on(conn.get_vectors("boston", (0, 0, 4096, 4096), 0))
        .unwrap_err();
    assert!(e.to_string().contains("more than"), "{e}");
    // Around a pose: the whole tiles the square reaches, the same elements as that region
    // asked for directly, versioned the same way.
    let around = rt
        .block_on(conn.get_vectors_around("boston", (1300.0, 1050.0), 60.0, 0))
        .unwrap();
    let (ai0, aj0, aw, ah) = around.region;
    assert!(ai0 % 256 == 0 && aj0 % 256 == 0 && aw % 256 == 0 && ah % 256 == 0);
    assert!(ai0 as f64 * 0.3 <= 1240.0 && (ai0 + i64::from(aw)) as f64 * 0.3 >= 1360.0);
    assert!(aj0 as f64 * 0.3 <= 990.0 && (aj0 + i64::from(ah)) as f64 * 0.3 >= 1110.0);
    let around_elements = around.elements.clone().expect("elements");
    assert!(!around_elements.is_empty());
    let direct = rt
        .block_on(conn.get_vectors("boston", around.region, 0))
        .unwrap();
    assert_eq!(direct.elements, Some(around_elements));
    let unchanged = rt
        .block_on(conn.get_vectors_around("boston", (1300.0, 1050.0), 60.0, around.region_version))
        .unwrap();
    assert_eq!(unchanged.elements, None);
    for (x, y, r, want) in [
        (f64::NAN, 0.0, 10.0, "finite"),
        (0.0, 0.0, 0.0, "positive"),
        (0.0, 0.0, 400.0, "more than"),
    ] {
        let e = rt
            .block_on(conn.get_vectors_around("boston", (x, y), r, 0))
            .unwrap_err();
        assert!(e.to_string().contains(want), "({x}, {y}, {r}): {e}");
    }
    replay_boston("again");
    let newer = rt
        .block_on(conn.get_vectors("boston", region, version))
        .unwrap();
    assert!(
        newer.region_version > version && newer.elements.is_some(),
        "{} {version}",
        newer.region_version
    );

    for (path, status) in [
        ("/maps/boston/vectors.geojson", 400),
        ("/maps/boston/vectors.geojson?bbox=10,0,0,10", 400),
        ("/maps/boston/vectors.geojson?bbox=0,0,NaN,10", 400),
        ("/maps/boston/vectors.geojson?bbox=0,0,1000,1000", 400),
        ("/maps/nowhere/vectors.geojson?bbox=0,0,10,10", 404),
    ] {
        let (got, body) = server.http_get(path);
        assert_eq!(got, status, "{path}: {}", String::from_utf8_lossy(&body));
    }
}

#[test]
fn export_vectors_refuses_bad_input_with_a_clear_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("v.db"), &[]);
    let url = server.url();
    hrmap_ok(&["map", "create", "--server", &url, "--name", "empty"]);
    let out = dir.path().join("x.geojson");
    let export = |command: &str, map: &str, extra: &[&str]| {
        let mut args = vec![
            "map",
            command,
            "--server",
            &url,
            "--map",
            map,
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        hrmap(&args)
    };
    let cases: [(&str, &[&str], &str); 10] = [
        ("export-vectors", &["--bbox", "10,0,0,10"], "inverted"),
        ("export-vectors", &["--bbox", "0,0,NaN,10"], "finite"),
        ("export-vectors", &["--bbox", "0,0,1e300,10"], "finite"),
        (
            "export-vectors",
            &["--bbox", "0,0,10"],
            "MIN_X,MIN_Y,MAX_X,MAX_Y",
        ),
        (
            "export-vectors",
            &["--bbox", "0,0,20000,20000"],
            "more than",
        ),
        (
            "export-vectors",
            &["--anchor", "epsg:9999:0:0"],
            "unknown EPSG code 9999",
        ),
        (
            "export-vectors",
            &["--anchor", "epsg:4326:0:0"],
            "not a projected CRS",
        ),
        ("export-vectors", &[], "no tiles yet"),
        ("export-raster", &[], "no tiles yet"),
        ("export-raster", &["--anchor", "ltp:95:0"], "latitude"),
    ];
    for (command, extra, want) in cases {
        let r = export(command, "empty", extra);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(
            !r.status.success() && err.contains(want),
            "{command} {extra:?}: {err}"
        );
        assert!(!out.exists(), "{command} {extra:?} wrote {}", out.display());
    }
    let r = export("export-vectors", "nowhere", &[]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("nowhere"));
}

#[test]
fn a_maps_anchor_is_kept_refused_twice_unless_forced_and_used_by_its_exports() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("a.db");
    let server = ServerProcess::start(&db, &[]);
    let url = server.url();
    let created = hrmap_ok(&[
        "map",
        "create",
        "--server",
        &url,
        "--name",
        "pit",
        "--anchor",
        "preset:av2/PIT",
    ]);
    assert!(created.contains("anchor epsg:32617:583710.00"), "{created}");
    let get = || hrmap_ok(&["map", "get", "--server", &url, "--name", "pit"]);
    assert!(get().contains("anchor=epsg:32617:"), "{}", get());
    // A second anchor is refused and changes nothing; an admin's --force replaces it.
    let set = |anchor: &str, force: bool| {
        let mut args = vec![
            "map",
            "set-anchor",
            "--server",
            &url,
            "--name",
            "pit",
            "--anchor",
            anchor,
        ];
        if force {
            args.push("--force");
        }
        hrmap(&args)
    };
    let refused = set("preset:av2/ATX", false);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && err.contains("already has the anchor"),
        "{err}"
    );
    assert!(get().contains("anchor=epsg:32617:"), "{}", get());
    assert!(set("preset:av2/ATX", true).status.success());
    assert!(get().contains("anchor=epsg:32614:"), "{}", get());
    assert!(set("preset:av2/PIT", true).status.success());
    // The server checks a spec itself, and a map must exist.
    let rt = hrmap_e2e::runtime();
    let mut conn = rt
        .block_on(hrmap_client::MapConnection::builder(&url).connect())
        .unwrap();
    for (map, spec, want) in [
        ("pit", "epsg:9999:0:0", "unknown EPSG code 9999"),
        ("pit", "ltp:91:0", "latitude"),
        ("nowhere", "preset:av2/PIT", "nowhere"),
    ] {
        let e = rt
            .block_on(conn.set_map_anchor(map, spec, true))
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{spec}: {e}");
    }
    assert!(get().contains("anchor=epsg:32617:"), "{}", get());

    // The map's own anchor places its exports when none is given.
    replay_ok(
        &url,
        "pit",
        &dir.path().join("replay"),
        "av2",
        &data("av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede"),
        &["--perception", "oracle", "--ap-every", "0"],
    );
    let out = dir.path().join("pit.geojson");
    hrmap_ok(&[
        "map",
        "export-vectors",
        "--server",
        &url,
        "--map",
        "pit",
        "--out",
        out.to_str().unwrap(),
    ]);
    let g: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(g["hrmap"]["crs"], "EPSG:4326");
    let p = &g["features"][0]["geometry"]["coordinates"][0];
    let (lon, lat) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
    // Pittsburgh.
    assert!(
        (lon + 80.0).abs() < 0.1 && (lat - 40.45).abs() < 0.1,
        "{lon} {lat}"
    );

    // Kept across a restart.
    server.terminate();
    let server = ServerProcess::start(&db, &[]);
    let after = hrmap_ok(&["map", "get", "--server", &server.url(), "--name", "pit"]);
    assert!(after.contains("anchor=epsg:32617:"), "{after}");
}

#[test]
fn anchors_are_stored_on_postgresql_too() {
    let db = hrmap_e2e::TestDb::postgres("map_anchors");
    let server = ServerProcess::start_url(db.url(), "127.0.0.1:0", &[]);
    let url = server.url();
    hrmap_ok(&["map", "create", "--server", &url, "--name", "boston"]);
    let set = |anchor: &str, force: bool| {
        let mut args = vec![
            "map",
            "set-anchor",
            "--server",
            &url,
            "--name",
            "boston",
            "--anchor",
            anchor,
        ];
        if force {
            args.push("--force");
        }
        hrmap(&args)
    };
    assert!(set("preset:nuscenes/boston-seaport", false)
        .status
        .success());
    let refused = set("ltp:42.3:-71.0", false);
    assert!(!refused.status.success());
    assert!(set("ltp:42.3:-71.0", true).status.success());
    let get = hrmap_ok(&["map", "get", "--server", &url, "--name", "boston"]);
    assert!(get.contains("anchor=ltp:42.3:-71:0"), "{get}");
}
