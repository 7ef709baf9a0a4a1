//! What each fuzz target checks, on arbitrary bytes: decoding never panics, never allocates
//! beyond its bound, and whatever decodes re-encodes to something that decodes to the same
//! value. The libFuzzer binaries in `fuzz_targets/` call these; `tests/corpus.rs` runs them
//! over the committed corpus (regression inputs included) on the stable toolchain.

use hrmap_core::{decode_raster_payload, LocalRaster, PixelMasks, Tile};
use hrmap_proto::{v1, CreateMap, MapInfo, RegionReply, RegionRequest, TilesReply, TilesRequest};
use hrmap_proto::{UploadAck, UploadRequest};
use prost::Message;

/// An upload's raster payload as the server receives it: the first byte says whether it is
/// zstd, the rest is the payload.
pub fn upload_raster(data: &[u8]) {
    let Some((&flag, payload)) = data.split_first() else {
        return;
    };
    if let Ok(bits) = decode_raster_payload(payload, flag & 1 == 1) {
        let masks = PixelMasks::from_packed(&bits).expect("a decoded payload has the packed size");
        let raster =
            LocalRaster::from_packed(&bits).expect("a decoded payload has the packed size");
        assert_eq!(raster.to_packed(), bits, "packed -> raster -> packed");
        let _ = masks;
    }
}

/// A compact upload's content as the server receives it: the first byte says whether the
/// rest is the zstd payload (odd) or the body itself (even). Whatever decodes re-encodes to the
/// same body (format 3: to a body of the same update), and applies to a tile.
pub fn compact_update(data: &[u8]) {
    let Some((&flag, bytes)) = data.split_first() else {
        return;
    };
    let decoded = if flag & 1 == 1 {
        hrmap_core::CompactUpdate::decode(bytes)
    } else {
        hrmap_core::CompactUpdate::from_body(bytes)
    };
    if let Ok(update) = decoded {
        let body = update.to_body();
        if flag & 1 == 0 {
            // A format 3 stream's last bytes have slack (several values decode the same runs),
            // so its body is compared as the update it decodes to.
            if bytes[0] == hrmap_core::COMPACT_FORMAT_LISTED {
                let written = update.to_listed_body();
                let again = hrmap_core::CompactUpdate::from_body(&written).expect("it parses");
                assert_eq!(again, update, "body -> update -> body -> update");
            } else {
                let written = if bytes[0] == hrmap_core::COMPACT_FORMAT {
                    body.clone()
                } else {
                    update.to_coded_body()
                };
                assert_eq!(written, bytes, "body -> update -> body");
            }
        }
        let again = hrmap_core::CompactUpdate::from_body(&body).expect("a body it wrote parses");
        assert_eq!(again.tiles, update.tiles);
        let coded = update.to_coded_body();
        let again = hrmap_core::CompactUpdate::from_body(&coded).expect("a coded body parses");
        assert_eq!(again, update);
        let listed = update.to_listed_body();
        let again = hrmap_core::CompactUpdate::from_body(&listed).expect("a listed body parses");
        assert_eq!(again.tiles, update.tiles);
        let keys = update.keys();
        assert!(!keys.is_empty(), "a compact update lists a tile");
        let mut tile = Tile::filled(100);
        assert!(update.apply_to_tile(&mut tile, keys[0]));
    }
}

/// Every request message, decoded from protobuf bytes and converted into the server's domain
/// types; the first byte picks the message.
pub fn proto_requests(data: &[u8]) {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    match which % 5 {
        0 => {
            if let Ok(m) = v1::UploadRequest::decode(bytes) {
                if let Ok(req) = UploadRequest::try_from(m) {
                    let again = UploadRequest::try_from(v1::UploadRequest::from(req.clone()))
                        .expect("a converted upload converts back");
                    assert_eq!(again.upload_id, req.upload_id);
                    let _ = decode_raster_payload(&req.raster, req.zstd);
                }
            }
        }
        1 => {
            if let Ok(m) = v1::GetTilesRequest::decode(bytes) {
                if let Ok(req) = TilesRequest::try_from(m) {
                    let _ = TilesRequest::try_from(v1::GetTilesRequest::from(req))
                        .expect("a converted tile request converts back");
                }
            }
        }
        2 => {
            if let Ok(m) = v1::CreateMapRequest::decode(bytes) {
                if let Ok(req) = CreateMap::try_from(m) {
                    let _ = req.policy.validate_for_new_map();
                }
            }
        }
        3 => {
            if let Ok(m) = v1::GetRegionRequest::decode(bytes) {
                let req = RegionRequest::from(m);
                let _ = hrmap_core::region_tiles(req.i0, req.j0, req.width, req.height);
            }
        }
        _ => {
            let _ = v1::GetMapRequest::decode(bytes);
            let _ = v1::ListMapsRequest::decode(bytes);
        }
    }
}

/// Every reply message, as the vehicle client decodes what a server (or an impostor) sends.
pub fn proto_replies(data: &[u8]) {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    match which % 5 {
        0 => {
            if let Ok(m) = v1::GetTilesResponse::decode(bytes) {
                if let Ok(reply) = TilesReply::try_from(m) {
                    for (_, _, zstd) in &reply.tiles {
                        let _ = Tile::decode_zstd(zstd);
                    }
                }
            }
        }
        1 => {
            if let Ok(m) = v1::GetRegionResponse::decode(bytes) {
                let reply = RegionReply::from(m);
                // As the client: a reply is only decoded at the size it asked for, at most
                // 4096 x 4096 (the product in u128: the sizes are the sender's).
                let n = 3 * u128::from(reply.width) * u128::from(reply.height);
                if n <= 3 * 4096 * 4096 {
                    let _ = hrmap_core::decompress_exact(&reply.data_zstd, n as usize, "region");
                }
            }
        }
        2 => {
            if let Ok(m) = v1::Map::decode(bytes) {
                let _ = MapInfo::try_from(m);
            }
        }
        3 => {
            if let Ok(m) = v1::ListMapsResponse::decode(bytes) {
                let _ = Vec::<MapInfo>::try_from(m);
            }
        }
        _ => {
            if let Ok(m) = v1::UploadResponse::decode(bytes) {
                let _ = UploadAck::from(m);
            }
        }
    }
}

/// A stored or served tile's zstd planes.
pub fn tile_codec(data: &[u8]) {
    if let Ok(tile) = Tile::decode_zstd(data) {
        let again = Tile::decode_zstd(&tile.encode_zstd(1)).expect("an encoded tile decodes");
        assert!(again == tile, "tile -> zstd -> tile");
    }
}
