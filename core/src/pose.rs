//! 2-D poses of the ego in a map frame (`map_from_ego`), with nalgebra.

use crate::CoreError;
use nalgebra::{Isometry2, Point2, Vector2};

/// Largest supported absolute map coordinate, metres (keeps every index far inside `i32` tiles).
pub const MAX_ABS_COORD_M: f64 = 1.0e8;

/// Largest supported absolute yaw, radians: two full turns either way, which holds every usual
/// convention ((-pi, pi], [0, 2 pi)) with room for one unwrapped turn. Anything larger is a
/// client bug (an unwrapped integrator, a wrong unit), not a heading.
pub const MAX_ABS_YAW_RAD: f64 = 4.0 * std::f64::consts::PI;

/// The ego pose in a map: position in metres, yaw in radians CCW from the map's x axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Map x of the ego origin, metres.
    pub x_m: f64,
    /// Map y of the ego origin, metres.
    pub y_m: f64,
    /// Heading, radians CCW from the map's x axis.
    pub yaw_rad: f64,
}

impl Pose2 {
    /// A validated pose: every component finite, coordinates within [`MAX_ABS_COORD_M`], yaw
    /// within [`MAX_ABS_YAW_RAD`].
    pub fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Result<Self, CoreError> {
        for (field, value) in [("x_m", x_m), ("y_m", y_m), ("yaw_rad", yaw_rad)] {
            if !value.is_finite() {
                return Err(CoreError::PoseNotFinite { field, value });
            }
        }
        for (field, value) in [("x_m", x_m), ("y_m", y_m)] {
            if value.abs() > MAX_ABS_COORD_M {
                return Err(CoreError::PoseOutOfRange {
                    field,
                    value,
                    limit: MAX_ABS_COORD_M,
                });
            }
        }
        if yaw_rad.abs() > MAX_ABS_YAW_RAD {
            return Err(CoreError::YawOutOfRange {
                value: yaw_rad,
                limit: MAX_ABS_YAW_RAD,
            });
        }
        Ok(Self { x_m, y_m, yaw_rad })
    }

    /// A pose read back from storage: every component finite and the coordinates in range, like
    /// [`Pose2::new`], but a yaw of any size, so uploads stored before the yaw bound still
    /// replay exactly as they merged.
    pub fn stored(x_m: f64, y_m: f64, yaw_rad: f64) -> Result<Self, CoreError> {
        Self::new(x_m, y_m, 0.0)?;
        if !yaw_rad.is_finite() {
            return Err(CoreError::PoseNotFinite {
                field: "yaw_rad",
                value: yaw_rad,
            });
        }
        Ok(Self { x_m, y_m, yaw_rad })
    }

    /// `(cos yaw, sin yaw)`, computed one way everywhere so merge and retrieval agree.
    #[inline]
    pub fn cos_sin(&self) -> (f64, f64) {
        (self.yaw_rad.cos(), self.yaw_rad.sin())
    }

    /// The rigid transform taking ego coordinates to map coordinates.
    pub fn map_from_ego(&self) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(self.x_m, self.y_m), self.yaw_rad)
    }

    /// A point in ego metres expressed in the map frame: `R(yaw) * p + t`.
    #[inline]
    pub fn ego_to_map(&self, x_ego_m: f64, y_ego_m: f64) -> (f64, f64) {
        let (c, s) = self.cos_sin();
        (
            (c * x_ego_m - s * y_ego_m) + self.x_m,
            (s * x_ego_m + c * y_ego_m) + self.y_m,
        )
    }

    /// A map point in ego metres: `R(yaw)^T (g - t)`.
    #[inline]
    pub fn map_to_ego(&self, x_map_m: f64, y_map_m: f64) -> (f64, f64) {
        let (c, s) = self.cos_sin();
        let dx = x_map_m - self.x_m;
        let dy = y_map_m - self.y_m;
        (c * dx + s * dy, -s * dx + c * dy)
    }

    /// Map points in ego metres (each as [`Pose2::map_to_ego`]).
    pub fn points_map_to_ego(&self, points_map_m: &[[f64; 2]]) -> Vec<[f64; 2]> {
        points_map_m
            .iter()
            .map(|p| {
                let (x, y) = self.map_to_ego(p[0], p[1]);
                [x, y]
            })
            .collect()
    }

    /// Map coordinates of the four corners of the 60 m x 30 m local window.
    pub fn window_corners_m(&self) -> [(f64, f64); 4] {
        let iso = self.map_from_ego();
        let (hx, hy) = (crate::LOCAL_HALF_LENGTH_M, crate::LOCAL_HALF_WIDTH_M);
        [(hx, hy), (hx, -hy), (-hx, -hy), (-hx, hy)].map(|(x, y)| {
            let p = iso * Point2::new(x, y);
            (p.x, p.y)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_finite_and_far() {
        assert!(matches!(
            Pose2::new(f64::NAN, 0.0, 0.0),
            Err(CoreError::PoseNotFinite { field: "x_m", .. })
        ));
        assert!(matches!(
            Pose2::new(0.0, 0.0, f64::INFINITY),
            Err(CoreError::PoseNotFinite {
                field: "yaw_rad",
                ..
            })
        ));
        assert!(Pose2::new(0.0, 2e8, 0.0).is_err());
        let yaw = Pose2::new(0.0, 0.0, 1e300).unwrap_err();
        assert!(matches!(yaw, CoreError::YawOutOfRange { .. }));
        assert!(yaw.to_string().contains("yaw_rad"), "{yaw}");
        assert!(Pose2::new(0.0, 0.0, -MAX_ABS_YAW_RAD).is_ok());
        assert!(Pose2::new(0.0, 0.0, MAX_ABS_YAW_RAD + 1e-9).is_err());
        // Stored poses keep any finite yaw; the rest is checked as usual.
        assert!(Pose2::stored(0.0, 0.0, 150.0).is_ok());
        assert!(Pose2::stored(0.0, 0.0, f64::NAN).is_err());
        assert!(Pose2::stored(2e8, 0.0, 0.0).is_err());
    }

    #[test]
    fn nalgebra_transform_agrees() {
        let pose = Pose2::new(100.5, -20.25, 0.7).unwrap();
        let iso = pose.map_from_ego();
        let p = iso * Point2::new(3.0, -4.0);
        let (x, y) = pose.ego_to_map(3.0, -4.0);
        assert!((p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9);
        let (ex, ey) = pose.map_to_ego(x, y);
        assert!((ex - 3.0).abs() < 1e-9 && (ey + 4.0).abs() < 1e-9);
    }
}
