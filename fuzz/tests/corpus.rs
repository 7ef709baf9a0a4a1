//! The fuzz targets' checks on the stable toolchain (CI's smoke): each target over valid seeds
//! (a real raster, its zstd, every message, a tile) and thousands of deterministic mutations of
//! them (bit flips, truncations, splices), and over every input in `regressions/<target>/`
//! (inputs that once failed). `write_seed_corpus` (ignored) writes the seeds to
//! `corpus/<target>/` for `scripts/fuzz`.

use hrmap_core::{compress, LocalRaster, Policy, Pose2, Tile, TileKey};
use hrmap_proto::{v1, CreateMap, RegionReply, RegionRequest, TilesReply, TilesRequest};
use hrmap_proto::{MapInfo, UploadAck, UploadRequest};
use prost::Message;

use hrmap_core::testing::mutations;

type Target = fn(&[u8]);

const TARGETS: [(&str, Target); 5] = [
    ("upload_raster", hrmap_fuzz::upload_raster),
    ("compact_update", hrmap_fuzz::compact_update),
    ("proto_requests", hrmap_fuzz::proto_requests),
    ("proto_replies", hrmap_fuzz::proto_replies),
    ("tile_codec", hrmap_fuzz::tile_codec),
];

fn raster() -> LocalRaster {
    let mut r = LocalRaster::zeros();
    for k in 0..hrmap_core::CHANNELS {
        for row in (0..hrmap_core::LOCAL_ROWS).step_by(3) {
            for col in (k..hrmap_core::LOCAL_COLS).step_by(7) {
                r.set(k, row, col, 1);
            }
        }
    }
    r
}

fn tagged(tag: u8, bytes: Vec<u8>) -> Vec<u8> {
    let mut v = vec![tag];
    v.extend(bytes);
    v
}

/// Valid inputs of each target.
fn seeds(target: &str) -> Vec<Vec<u8>> {
    let packed = raster().to_packed();
    let zstd = compress(&packed, 1);
    let pose = Pose2::new(12.5, -3.0, 0.4).unwrap();
    let tile = {
        let mut t = Tile::filled(0);
        t.as_mut_bytes()[100] = 200;
        t
    };
    match target {
        "upload_raster" => vec![tagged(0, packed), tagged(1, zstd)],
        "proto_requests" => vec![
            tagged(
                0,
                v1::UploadRequest::from(UploadRequest {
                    map: "boston".into(),
                    upload_id: "u-1".into(),
                    vehicle_id: "car".into(),
                    timestamp_ns: 5,
                    pose,
                    raster: zstd.clone().into(),
                    zstd: true,
                    compact: false,
                })
                .encode_to_vec(),
            ),
            tagged(
                1,
                v1::GetTilesRequest::from(TilesRequest {
                    map: "boston".into(),
                    selector: hrmap_proto::TileSelector::Keys(vec![TileKey::new(-1, 2)]),
                    have: vec![(TileKey::new(-1, 2), 7)],
                })
                .encode_to_vec(),
            ),
            tagged(
                2,
                v1::CreateMapRequest::from(CreateMap {
                    name: "boston".into(),
                    policy: Policy::paper(),
                })
                .encode_to_vec(),
            ),
            tagged(
                3,
                v1::GetRegionRequest::from(RegionRequest {
                    map: "boston".into(),
                    i0: -300,
                    j0: 250,
                    width: 600,
                    height: 420,
                })
                .encode_to_vec(),
            ),
            tagged(4, v1::GetMapRequest::from("boston").encode_to_vec()),
        ],
        "proto_replies" => vec![
            tagged(
                0,
                v1::GetTilesResponse::from(TilesReply {
                    tiles: vec![(TileKey::new(0, 0), 3, tile.encode_zstd(1).into())],
                    versions: vec![(TileKey::new(0, 0), 3)],
                })
                .encode_to_vec(),
            ),
            tagged(
                1,
                v1::GetRegionResponse::from(RegionReply {
                    width: 4,
                    height: 2,
                    data_zstd: compress(&[7u8; 24], 1).into(),
                })
                .encode_to_vec(),
            ),
            tagged(
                2,
                v1::Map::from(MapInfo {
                    name: "boston".into(),
                    policy: Policy::paper(),
                    uploads: 3,
                    tiles: 2,
                    last_seq: 9,
                    quarantined: None,
                })
                .encode_to_vec(),
            ),
            tagged(
                4,
                v1::UploadResponse::from(UploadAck {
                    seq: 4,
                    duplicate: true,
                })
                .encode_to_vec(),
            ),
        ],
        "tile_codec" => vec![tile.encode_zstd(1), Tile::filled(3).encode_zstd(3)],
        "compact_update" => {
            let policy = Policy::paper();
            let mut fused = hrmap_core::FusedTile::new(&policy);
            let key = TileKey::new(0, 0);
            fused.fuse_window(key, &pose, &raster().pixel_masks(), &policy);
            let update = hrmap_core::CompactUpdate {
                tiles: hrmap_core::CompactTile::from_fused(
                    key,
                    &fused,
                    hrmap_core::identity_op(&policy),
                ),
                footprint: vec![hrmap_core::FootprintPose::quantize(&pose).unwrap()],
            };
            vec![
                tagged(0, update.to_body()),
                tagged(0, update.to_coded_body()),
                tagged(0, update.to_listed_body()),
                tagged(1, update.encode(3)),
                tagged(1, update.encode_coded(3)),
            ]
        }
        other => panic!("no target {other}"),
    }
}

#[test]
fn every_target_survives_its_seeds_and_their_mutations() {
    for (name, target) in TARGETS {
        let seeds = seeds(name);
        assert!(!seeds.is_empty());
        let mut runs = 0;
        for seed in &seeds {
            target(seed);
            for m in mutations(seed, 2000) {
                target(&m);
                runs += 1;
            }
        }
        target(&[]);
        assert!(runs >= 2000, "{name}: {runs}");
    }
}

#[test]
fn regression_inputs_decode_without_panics() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    for (name, target) in TARGETS {
        let Ok(entries) = std::fs::read_dir(dir.join(name)) else {
            continue;
        };
        for e in entries {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "md") {
                continue;
            }
            target(&std::fs::read(&path).unwrap());
        }
    }
}

#[test]
#[ignore = "writes corpus/<target>/ for scripts/fuzz"]
fn write_seed_corpus() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    for (name, _) in TARGETS {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for (n, seed) in seeds(name).iter().enumerate() {
            std::fs::write(d.join(format!("seed-{n}")), seed).unwrap();
        }
    }
}
