//! PNG pictures of tiles for people: one colour per channel (divider red, ped_crossing blue,
//! boundary green), brightness = value, north (+y) up.

use hrmap_core::{Tile, TILE_PX};

/// Encodes a tile as a 256 x 256 RGB PNG; image row 0 is the tile's top row (`j` = 255).
pub fn tile_png(tile: &Tile) -> Vec<u8> {
    let side = TILE_PX as usize;
    let mut rgb = vec![0u8; side * side * 3];
    for y in 0..side {
        let jl = side - 1 - y;
        for il in 0..side {
            let o = (y * side + il) * 3;
            rgb[o] = tile.get(0, il, jl);
            rgb[o + 1] = tile.get(2, il, jl);
            rgb[o + 2] = tile.get(1, il, jl);
        }
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, side as u32, side as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Writing to a Vec cannot fail.
        let mut writer = enc.write_header().expect("png header to memory");
        writer.write_image_data(&rgb).expect("png data to memory");
    }
    out
}
