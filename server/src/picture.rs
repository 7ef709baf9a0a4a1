//! PNG pictures of tiles for people: one colour per channel (divider red, ped_crossing blue,
//! boundary green), brightness = value, north (+y) up.

use hrmap_core::{Tile, CHANNELS, TILE_BYTES, TILE_PLANE, TILE_PX};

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
    encode_rgb(&rgb)
}

/// The deepest zoomed-out level the viewer serves: a level-8 picture covers 256 x 256 tiles
/// (19.7 km a side), one pixel per tile.
pub const MAX_LEVEL: u32 = 8;

/// Class bits of [`LevelPicture::png`]: bit `k` shows channel `k` (0 divider, 1 ped_crossing,
/// 2 boundary).
pub const ALL_CLASSES: u8 = 0b111;

/// One zoomed-out picture being built: level `L` covers `2^L x 2^L` tiles, and each of its
/// 256 x 256 pixels holds the maximum of the `2^L x 2^L` pixels under it (so thin lines stay
/// visible), per channel. Level 0 is the tile itself.
pub struct LevelPicture {
    level: u32,
    /// 3 planes of 256 x 256, channel-major, row = j, column = i (as a tile).
    planes: Vec<u8>,
}

impl LevelPicture {
    /// An empty picture at `level` (every pixel `initial`).
    pub fn new(level: u32, initial: u8) -> Self {
        assert!(level <= MAX_LEVEL, "level {level} is above {MAX_LEVEL}");
        Self {
            level,
            planes: vec![initial; TILE_BYTES],
        }
    }

    /// Adds `tile`, which sits `(bx, by)` tiles from the picture's lower-left tile
    /// (`0 <= bx, by < 2^level`).
    pub fn add(&mut self, tile: &Tile, bx: u32, by: u32) {
        let l = self.level;
        let side = TILE_PX as usize;
        let span = 1usize << l;
        assert!((bx as usize) < span && (by as usize) < span);
        let src = tile.as_bytes();
        for k in 0..CHANNELS {
            for jl in 0..side {
                let oj = ((by as usize) * side + jl) >> l;
                let row = &src[Tile::index(k, 0, jl)..Tile::index(k, 0, jl) + side];
                let out = &mut self.planes[k * TILE_PLANE + oj * side..][..side];
                for (il, &v) in row.iter().enumerate() {
                    let oi = ((bx as usize) * side + il) >> l;
                    if v > out[oi] {
                        out[oi] = v;
                    }
                }
            }
        }
    }

    /// The picture as a 256 x 256 RGB PNG, north up, in the colours of [`tile_png`], with each
    /// value shown relative to the policy's range: `initial` and below black, `v_max` full
    /// brightness. Classes whose bit is clear in `classes` are left black.
    pub fn png(&self, initial: u8, v_max: u8, classes: u8) -> Vec<u8> {
        let span = u32::from(v_max.saturating_sub(initial)).max(1);
        let mut lut = [0u8; 256];
        for (v, out) in lut.iter_mut().enumerate() {
            let above = (v as u32).saturating_sub(u32::from(initial)).min(span);
            *out = (above * 255 / span) as u8;
        }
        let side = TILE_PX as usize;
        let mut rgb = vec![0u8; side * side * 3];
        // Image channel order red, green, blue = divider, boundary, ped_crossing.
        for (out_c, k) in [0usize, 2, 1].into_iter().enumerate() {
            if classes & (1 << k) == 0 {
                continue;
            }
            let plane = &self.planes[k * TILE_PLANE..(k + 1) * TILE_PLANE];
            for y in 0..side {
                let jl = side - 1 - y;
                for il in 0..side {
                    rgb[(y * side + il) * 3 + out_c] = lut[plane[jl * side + il] as usize];
                }
            }
        }
        encode_rgb(&rgb)
    }
}

/// A 256 x 256 RGB image (rows top first) as a PNG (fast deflate: png's default).
fn encode_rgb(rgb: &[u8]) -> Vec<u8> {
    let side = TILE_PX as u32;
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, side, side);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        // Writing to a Vec cannot fail.
        let mut writer = enc.write_header().expect("png header to memory");
        writer.write_image_data(rgb).expect("png data to memory");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png_bytes: &[u8]) -> Vec<u8> {
        let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (256, 256));
        buf.truncate(info.buffer_size());
        buf
    }

    #[test]
    fn level_zero_is_the_tile_in_tile_png_colours() {
        let mut tile = Tile::filled(0);
        tile.as_mut_bytes()[Tile::index(0, 3, 250)] = 200;
        tile.as_mut_bytes()[Tile::index(1, 7, 1)] = 90;
        tile.as_mut_bytes()[Tile::index(2, 255, 0)] = 255;
        let mut level = LevelPicture::new(0, 0);
        level.add(&tile, 0, 0);
        assert_eq!(
            decode(&level.png(0, 255, ALL_CLASSES)),
            decode(&tile_png(&tile))
        );
    }

    #[test]
    fn a_level_pixel_is_the_maximum_of_the_pixels_under_it() {
        // Level 2: 4 x 4 tiles, each pixel 4 x 4 base pixels. One hit in tile (3, 1) at
        // (il, jl) = (9, 250) lands at level pixel (3*64 + 2, 1*64 + 62).
        let mut tile = Tile::filled(0);
        tile.as_mut_bytes()[Tile::index(2, 9, 250)] = 120;
        tile.as_mut_bytes()[Tile::index(2, 8, 251)] = 60;
        let mut level = LevelPicture::new(2, 0);
        level.add(&tile, 3, 1);
        let rgb = decode(&level.png(0, 255, ALL_CLASSES));
        let (i, j) = (3 * 64 + 2, 64 + 62);
        let y = 255 - j;
        let lit: Vec<usize> = (0..256 * 256)
            .filter(|p| rgb[p * 3..p * 3 + 3] != [0, 0, 0])
            .collect();
        assert_eq!(lit, vec![y * 256 + i]);
        assert_eq!(&rgb[lit[0] * 3..lit[0] * 3 + 3], &[0, 120, 0]);
    }

    #[test]
    fn values_are_shown_relative_to_the_policy_range_and_classes_can_be_hidden() {
        // hrmapnet: initial 100, v_max 240; 100 and below black, 240 full, 170 half.
        let mut tile = Tile::filled(100);
        tile.as_mut_bytes()[Tile::index(0, 0, 255)] = 240;
        tile.as_mut_bytes()[Tile::index(0, 1, 255)] = 170;
        tile.as_mut_bytes()[Tile::index(1, 2, 255)] = 2;
        tile.as_mut_bytes()[Tile::index(2, 3, 255)] = 240;
        let mut level = LevelPicture::new(0, 100);
        level.add(&tile, 0, 0);
        let rgb = decode(&level.png(100, 240, ALL_CLASSES));
        assert_eq!(&rgb[0..12], &[255, 0, 0, 127, 0, 0, 0, 0, 0, 0, 255, 0]);
        assert!(rgb[12..].iter().all(|&v| v == 0));
        let divider_only = decode(&level.png(100, 240, 0b001));
        assert_eq!(
            &divider_only[0..12],
            &[255, 0, 0, 127, 0, 0, 0, 0, 0, 0, 0, 0]
        );
    }
}
