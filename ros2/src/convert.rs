//! Between ROS 2 messages and the vehicle library's values, pure: a pose message to the ego's
//! [`Pose2`], a perception image to a [`LocalRaster`], and the priors' local map to one
//! `nav_msgs/OccupancyGrid` per class placed where the window lies in the map frame.
//!
//! The grids: 200 cells along the ego's x (width, rear to front) by 100 along its y (height,
//! right to left), 0.3 m each, their origin the window's rear right corner at
//! `(-30 m, -15 m)` in the ego frame, turned by the ego's yaw. So cell `(i, j)` of a grid
//! (`data[j * 200 + i]`) is the local map's row `199 - i`, column `99 - j`; it holds 100 where
//! the prior is set and 0 elsewhere.

use hrmap_core::{
    LocalRaster, Pose2, CHANNELS, LOCAL_COLS, LOCAL_HALF_LENGTH_M, LOCAL_HALF_WIDTH_M, LOCAL_ROWS,
    RES_M,
};

use crate::msgs::{Header, Image, MapMetaData, OccupancyGrid, Point, Pose, Quaternion};
use crate::Error;

/// The ego's pose in the map frame from a `geometry_msgs/Pose`: position x, y and the yaw of
/// the orientation (its rotation about z; a tilted orientation's yaw is that of its heading).
pub fn pose2_from(pose: &Pose) -> Result<Pose2, Error> {
    let q = pose.orientation;
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if !norm.is_finite() || norm < 0.5 {
        return Err(Error::Message(format!(
            "orientation ({}, {}, {}, {}) is not a rotation (norm {norm})",
            q.x, q.y, q.z, q.w
        )));
    }
    let (x, y, z, w) = (q.x / norm, q.y / norm, q.z / norm, q.w / norm);
    let yaw_rad = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    Pose2::new(pose.position.x, pose.position.y, yaw_rad)
        .map_err(|e| Error::Message(format!("pose: {e}")))
}

/// The encodings [`raster_from`] reads.
pub const ENCODINGS: [&str; 2] = ["8UC3", "mono8"];

/// A perception raster from a `sensor_msgs/Image` of 0/1 bytes in the local layout (row 0 the
/// front, column 0 the left), either
/// - `8UC3`: 200 rows by 100 columns, three channels per pixel (divider, ped_crossing,
///   boundary), or
/// - `mono8`: 600 rows by 100 columns, the three classes' planes one after another (the C
///   API's `[3, 200, 100]` layout).
///
/// Any other shape or encoding, or a value other than 0 or 1, is refused.
pub fn raster_from(image: &Image) -> Result<LocalRaster, Error> {
    let (rows, channels) = match image.encoding.as_str() {
        "8UC3" => (LOCAL_ROWS, CHANNELS),
        "mono8" => (CHANNELS * LOCAL_ROWS, 1),
        other => {
            return Err(Error::Message(format!(
                "image encoding '{other}': one of {ENCODINGS:?} is read"
            )))
        }
    };
    let row_bytes = LOCAL_COLS * channels;
    if image.height as usize != rows || image.width as usize != LOCAL_COLS {
        return Err(Error::Message(format!(
            "a {} image is {rows} x {LOCAL_COLS} (height x width), not {} x {}",
            image.encoding, image.height, image.width
        )));
    }
    let step = image.step as usize;
    if step < row_bytes || image.data.len() < step * rows {
        return Err(Error::Message(format!(
            "image step {step} and {} bytes of data: {rows} rows of at least {row_bytes} bytes \
             needed",
            image.data.len()
        )));
    }
    let mut values = vec![0u8; CHANNELS * LOCAL_ROWS * LOCAL_COLS];
    for (k, plane) in values.chunks_exact_mut(LOCAL_ROWS * LOCAL_COLS).enumerate() {
        for (r, out) in plane.chunks_exact_mut(LOCAL_COLS).enumerate() {
            let (row, first) = if channels == 1 {
                (k * LOCAL_ROWS + r, 0)
            } else {
                (r, k)
            };
            let line = &image.data[row * step..row * step + row_bytes];
            for (c, v) in out.iter_mut().enumerate() {
                *v = line[c * channels + first];
            }
        }
    }
    LocalRaster::from_values(values).map_err(|e| Error::Message(format!("image: {e}")))
}

/// One grid per class (divider, ped_crossing, boundary) of the local map `local` at `pose`,
/// stamped and framed by `header` (the map frame).
pub fn grids_from(local: &LocalRaster, pose: &Pose2, header: &Header) -> Vec<OccupancyGrid> {
    let (ox, oy) = pose.ego_to_map(-LOCAL_HALF_LENGTH_M, -LOCAL_HALF_WIDTH_M);
    let info = MapMetaData {
        map_load_time: header.stamp,
        resolution: RES_M as f32,
        width: LOCAL_ROWS as u32,
        height: LOCAL_COLS as u32,
        origin: Pose {
            position: Point {
                x: ox,
                y: oy,
                z: 0.0,
            },
            orientation: Quaternion::from_yaw(pose.yaw_rad),
        },
    };
    (0..CHANNELS)
        .map(|k| {
            let mut data = vec![0i8; LOCAL_ROWS * LOCAL_COLS];
            for (j, line) in data.chunks_exact_mut(LOCAL_ROWS).enumerate() {
                for (i, cell) in line.iter_mut().enumerate() {
                    let set = local.get(k, LOCAL_ROWS - 1 - i, LOCAL_COLS - 1 - j) != 0;
                    *cell = if set { 100 } else { 0 };
                }
            }
            OccupancyGrid {
                header: header.clone(),
                info: info.clone(),
                data,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, q: Quaternion) -> Pose {
        Pose {
            position: Point { x, y, z: 0.0 },
            orientation: q,
        }
    }

    #[test]
    fn yaw_from_quaternions() {
        for yaw in [0.0, 0.3, -1.2, 3.1] {
            let p = pose2_from(&pose(1.0, 2.0, Quaternion::from_yaw(yaw))).unwrap();
            assert!((p.yaw_rad - yaw).abs() < 1e-12, "{yaw} -> {}", p.yaw_rad);
            assert_eq!((p.x_m, p.y_m), (1.0, 2.0));
        }
        // Not normalized: the same heading.
        let q = Quaternion::from_yaw(0.7);
        let scaled = Quaternion {
            z: q.z * 2.0,
            w: q.w * 2.0,
            ..q
        };
        assert!((pose2_from(&pose(0.0, 0.0, scaled)).unwrap().yaw_rad - 0.7).abs() < 1e-12);
        let zero = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(pose2_from(&pose(0.0, 0.0, zero)).is_err());
        let nan = Quaternion { w: f64::NAN, ..q };
        assert!(pose2_from(&pose(0.0, 0.0, nan)).is_err());
        assert!(pose2_from(&pose(f64::INFINITY, 0.0, q)).is_err());
    }

    fn sample() -> Vec<u8> {
        (0..CHANNELS * LOCAL_ROWS * LOCAL_COLS)
            .map(|i| u8::from(i % 7 == 0 || i % 11 == 3))
            .collect()
    }

    fn image(encoding: &str, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            header: Header::default(),
            height,
            width: LOCAL_COLS as u32,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn both_encodings_read_the_local_layout() {
        let planar = sample();
        let mono = raster_from(&image("mono8", 600, 100, planar.clone())).unwrap();
        assert_eq!(mono.as_slice(), &planar[..]);
        // The same raster interleaved, rows padded to 304 bytes.
        let mut packed = vec![0u8; 304 * LOCAL_ROWS];
        for k in 0..CHANNELS {
            for r in 0..LOCAL_ROWS {
                for c in 0..LOCAL_COLS {
                    packed[r * 304 + c * 3 + k] = planar[(k * LOCAL_ROWS + r) * LOCAL_COLS + c];
                }
            }
        }
        let rgb = raster_from(&image("8UC3", 200, 304, packed)).unwrap();
        assert_eq!(rgb.as_slice(), &planar[..]);
    }

    #[test]
    fn bad_images_are_refused() {
        let ok = sample();
        let mut two = ok.clone();
        two[12_345] = 2;
        for (img, says) in [
            (image("rgb8", 200, 300, vec![0; 60_000]), "encoding"),
            (image("mono8", 200, 100, vec![0; 20_000]), "600 x 100"),
            (image("mono8", 600, 99, ok.clone()), "step"),
            (
                image("mono8", 600, 100, ok[..59_999].to_vec()),
                "bytes of data",
            ),
            (image("mono8", 600, 100, two), "image"),
        ] {
            let e = raster_from(&img).unwrap_err().to_string();
            assert!(e.contains(says), "{e}");
        }
    }

    #[test]
    fn grids_place_the_window_in_the_map_frame() {
        let raster = LocalRaster::from_values(sample()).unwrap();
        let pose = Pose2::new(100.0, 50.0, 0.5).unwrap();
        let header = Header {
            stamp: crate::msgs::Time { sec: 1, nanosec: 2 },
            frame_id: "map".into(),
        };
        let grids = grids_from(&raster, &pose, &header);
        assert_eq!(grids.len(), CHANNELS);
        for (k, g) in grids.iter().enumerate() {
            assert_eq!(g.header, header);
            assert_eq!((g.info.width, g.info.height), (200, 100));
            assert_eq!(g.data.len(), 20_000);
            let res = f64::from(g.info.resolution);
            let o = g.info.origin;
            let yaw = 2.0 * o.orientation.z.atan2(o.orientation.w);
            assert!((yaw - 0.5).abs() < 1e-12);
            for &(i, j) in &[(0usize, 0usize), (199, 99), (17, 80), (150, 3)] {
                // The cell's centre in the map frame, as RViz places it...
                let (gx, gy) = ((i as f64 + 0.5) * res, (j as f64 + 0.5) * res);
                let mx = o.position.x + gx * yaw.cos() - gy * yaw.sin();
                let my = o.position.y + gx * yaw.sin() + gy * yaw.cos();
                // ...is the centre of the local cell it holds (DESIGN.md's window).
                let (r, c) = (199 - i, 99 - j);
                let ex = LOCAL_HALF_LENGTH_M - (r as f64 + 0.5) * RES_M;
                let ey = LOCAL_HALF_WIDTH_M - (c as f64 + 0.5) * RES_M;
                let (wx, wy) = pose.ego_to_map(ex, ey);
                assert!((mx - wx).abs() < 1e-5 && (my - wy).abs() < 1e-5, "{i} {j}");
                let want = if raster.get(k, r, c) != 0 { 100 } else { 0 };
                assert_eq!(g.data[j * 200 + i], want);
            }
        }
    }
}
