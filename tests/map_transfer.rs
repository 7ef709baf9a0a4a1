//! `hrmap map export` / `hrmap map import` end to end: real servers on both backends, real
//! files. The round trip is bit-exact against an independent reference (the core's `TileMap`
//! applying the same uploads), after `kill -9` of the exporting server, into a server on the
//! other backend, and on a cluster; uploads after an import apply on top of it exactly; bad
//! files and bad imports are refused and change nothing.

use hrmap_core::{Policy, Pose2, Tile, TileKey, TileMap};
use hrmap_e2e::auth::{assert_refused, hrmap_as};
use hrmap_e2e::{hrmap_ok, random_raster, write_inputs, ServerProcess, TestDb};

fn poses(offset: f64) -> Vec<Pose2> {
    // Four tiles around the origin and one far away, overlapping windows.
    [
        (0.05, -0.1, 0.6),
        (3.0, 1.5, 0.7),
        (-12.3, -40.2, -2.9),
        (250.0, -310.7, 1.2),
        (4.5, 2.0, 0.65),
    ]
    .iter()
    .map(|&(x, y, yaw)| Pose2::new(x + offset, y, yaw).unwrap())
    .collect()
}

/// Uploads frames `seed0..seed0 + poses.len()` at `poses` to `map` and applies them to
/// `reference` with sequence numbers from `first_seq`.
fn upload(
    url: &str,
    map: &str,
    dir: &std::path::Path,
    poses: &[Pose2],
    seed0: u64,
    reference: &mut TileMap,
    first_seq: u64,
) {
    let rasters: Vec<_> = (0..poses.len() as u64)
        .map(|s| random_raster(seed0 + s, 150))
        .collect();
    let sub = dir.join(format!("up-{seed0}"));
    std::fs::create_dir_all(&sub).unwrap();
    let (p, r) = write_inputs(&sub, poses, &rasters);
    hrmap_ok(&[
        "upload",
        "--upload-strategy",
        "every-frame",
        "--server",
        url,
        "--map",
        map,
        "--poses",
        p.to_str().unwrap(),
        "--rasters",
        r.to_str().unwrap(),
    ]);
    for (n, (pose, raster)) in poses.iter().zip(&rasters).enumerate() {
        reference.apply_upload(pose, &raster.pixel_masks(), first_seq + n as u64);
    }
}

/// The tiles of a map file, decoded, by key.
fn file_tiles(path: &std::path::Path) -> Vec<(TileKey, Tile)> {
    let file = hrmap_cli::formats::map_file::read(path).unwrap();
    file.tiles
        .iter()
        .map(|(k, _, z)| (*k, Tile::decode_zstd(z).unwrap()))
        .collect()
}

/// Asserts the exported tiles are exactly the reference's (every tile it wrote, no other).
fn assert_exact(path: &std::path::Path, reference: &TileMap, what: &str) {
    let tiles = file_tiles(path);
    let mut want: Vec<(TileKey, &Tile)> = reference
        .iter()
        .filter(|(_, _, v)| *v > 0)
        .map(|(k, t, _)| (k, t))
        .collect();
    want.sort_by_key(|(k, _)| *k);
    assert!(!want.is_empty());
    assert_eq!(
        tiles.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
        want.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
        "{what}: tile keys"
    );
    for ((k, got), (_, want)) in tiles.iter().zip(&want) {
        assert!(
            got.as_bytes() == want.as_bytes(),
            "{what}: tile {k} differs"
        );
    }
}

/// The map's last sequence number, as `hrmap map get` prints it.
fn last_seq(url: &str, map: &str) -> u64 {
    let info = hrmap_ok(&["map", "get", "--server", url, "--name", map]);
    info.split_whitespace()
        .find_map(|f| f.strip_prefix("last_seq="))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{info}"))
}

fn export(url: &str, map: &str, out: &std::path::Path) {
    let said = hrmap_ok(&[
        "map",
        "export",
        "--server",
        url,
        "--map",
        map,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(said.contains(&format!("exported map '{map}'")), "{said}");
}

fn round_trip(policy: Policy, target: &TestDb) {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("source.db");
    let source = ServerProcess::start(&db, &[]);
    let url = source.url();
    let kind = policy.kind.as_str();
    hrmap_ok(&[
        "map", "create", "--server", &url, "--name", "src", "--policy", kind,
    ]);
    let mut reference = TileMap::new(policy);
    upload(&url, "src", dir.path(), &poses(0.0), 1, &mut reference, 1);
    upload(&url, "src", dir.path(), &poses(7.5), 100, &mut reference, 6);
    // kill -9 right after the acknowledgements; the restarted server replays its log.
    let grpc = source.grpc.to_string();
    source.kill9();
    let source = ServerProcess::start_on(&db, &grpc, &[]);
    let file = dir.path().join("src.hrmap");
    export(&url, "src", &file);
    assert_exact(&file, &reference, "export after kill -9");
    let header = hrmap_cli::formats::map_file::read(&file).unwrap().header;
    assert_eq!(
        header.policy,
        hrmap_cli::formats::map_file::PolicyHeader::of(&policy)
    );
    assert_eq!(header.source["uploads"], 10);

    // Into a server on the other backend, under another name.
    let other = ServerProcess::start_url(target.url(), "127.0.0.1:0", &[]);
    let other_url = other.url();
    let said = hrmap_ok(&[
        "map",
        "import",
        "--server",
        &other_url,
        "--file",
        file.to_str().unwrap(),
        "--name",
        "copy",
    ]);
    assert!(said.contains("imported map 'copy'"), "{said}");
    let again = dir.path().join("copy.hrmap");
    export(&other_url, "copy", &again);
    assert_exact(&again, &reference, "re-export of the import");
    assert_eq!(file_tiles(&file), file_tiles(&again));

    // Uploads after the import apply on top of it, on every server, after a kill -9 too.
    let last_seq = last_seq(&other_url, "copy");
    upload(
        &other_url,
        "copy",
        dir.path(),
        &poses(-3.0),
        500,
        &mut reference,
        last_seq + 1,
    );
    let grpc = other.grpc.to_string();
    other.kill9();
    let other = ServerProcess::start_url(target.url(), &grpc, &[]);
    let after = dir.path().join("after.hrmap");
    export(&other.url(), "copy", &after);
    assert_exact(
        &after,
        &reference,
        "uploads after the import, after kill -9",
    );

    // Refused, changing nothing: the same name again, a damaged file, a file that is not one.
    let out = hrmap_as(
        None,
        &[
            "map",
            "import",
            "--server",
            &other.url(),
            "--file",
            file.to_str().unwrap(),
            "--name",
            "copy",
        ],
    );
    assert_refused(&out, "ALREADY_EXISTS", "import over an existing map");
    let mut bytes = std::fs::read(&file).unwrap();
    let n = bytes.len() / 2;
    bytes[n] ^= 0x40;
    let damaged = dir.path().join("damaged.hrmap");
    std::fs::write(&damaged, &bytes).unwrap();
    let out = hrmap_as(
        None,
        &[
            "map",
            "import",
            "--server",
            &other.url(),
            "--file",
            damaged.to_str().unwrap(),
            "--name",
            "damaged",
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("damaged.hrmap"), "{err}");
    let listed = hrmap_ok(&["map", "list", "--server", &other.url()]);
    assert!(!listed.contains("damaged"), "{listed}");
    let out = hrmap_as(
        None,
        &[
            "map",
            "export",
            "--server",
            &other.url(),
            "--map",
            "nowhere",
            "--out",
            dir.path().join("x").to_str().unwrap(),
        ],
    );
    assert_refused(&out, "NOT_FOUND", "export of a missing map");
    assert!(!dir.path().join("x").exists());
    drop(source);
}

#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn sqlite_to_postgres_round_trip_is_bit_exact_for_both_policies() {
    round_trip(Policy::paper(), &TestDb::postgres("transfer_paper"));
    round_trip(Policy::hrmapnet(), &TestDb::postgres("transfer_hrmapnet"));
}

#[test]
fn sqlite_to_sqlite_round_trip_is_bit_exact() {
    round_trip(Policy::paper(), &TestDb::sqlite("transfer"));
}

#[test]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
fn an_import_on_a_cluster_is_served_and_merged_by_every_node() {
    let dir = tempfile::tempdir().unwrap();
    // The map, built on a single SQLite server and exported.
    let source = ServerProcess::start(&dir.path().join("source.db"), &[]);
    hrmap_ok(&[
        "map",
        "create",
        "--server",
        &source.url(),
        "--name",
        "src",
        "--policy",
        "paper",
    ]);
    let mut reference = TileMap::new(Policy::paper());
    upload(
        &source.url(),
        "src",
        dir.path(),
        &poses(0.0),
        1,
        &mut reference,
        1,
    );
    let file = dir.path().join("src.hrmap");
    export(&source.url(), "src", &file);
    assert_exact(&file, &reference, "export");

    // Imported through node b of a two-node cluster (b joined last: node a holds the buckets
    // it has not taken yet, and learns of the map from the database), read through node a.
    let db = TestDb::postgres("transfer_cluster");
    let a = ServerProcess::start_node(db.url(), "a", &[]);
    let b = ServerProcess::start_node(db.url(), "b", &[]);
    hrmap_ok(&[
        "map",
        "import",
        "--server",
        &b.url(),
        "--file",
        file.to_str().unwrap(),
        "--name",
        "city",
    ]);
    let via_a = dir.path().join("via-a.hrmap");
    export(&a.url(), "city", &via_a);
    assert_exact(&via_a, &reference, "the import read through the other node");

    // Uploads through a, merged by whichever node holds each bucket, on top of the import.
    let last_seq = last_seq(&a.url(), "city");
    upload(
        &a.url(),
        "city",
        dir.path(),
        &poses(2.0),
        900,
        &mut reference,
        last_seq + 1,
    );
    // Once every bucket has checkpointed them, the stored tiles alone hold the map: a node
    // that merged onto tiles it did not know were imported would have overwritten them.
    let head = last_seq + poses(2.0).len() as u64;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let (status, body) = a.http_get("/cluster");
        assert_eq!(status, 200);
        let cluster: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let buckets = cluster["buckets"].as_array().unwrap();
        assert!(!buckets.is_empty());
        if buckets
            .iter()
            .all(|b| b["checkpoint_seq"].as_u64().unwrap() >= head)
        {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "buckets never checkpointed: {cluster}"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let via_b = dir.path().join("via-b.hrmap");
    export(&b.url(), "city", &via_b);
    assert_exact(
        &via_b,
        &reference,
        "uploads after the import, read through the importing node",
    );
    // After both nodes restart, from the database alone.
    drop((a, b));
    let a = ServerProcess::start_node(db.url(), "a", &[]);
    let again = dir.path().join("again.hrmap");
    export(&a.url(), "city", &again);
    assert_exact(&again, &reference, "after the cluster restarted");
}
