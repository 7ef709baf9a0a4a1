//! A trajectory: the timestamped 2-D poses one agent drove, in its dataset's map frame.

use crate::datasets::av2_poses::TimedPose;

/// One agent's drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Where it comes from (log id, track id, scene name).
    pub name: String,
    /// Poses in timestamp order.
    pub poses: Vec<TimedPose>,
}

impl Trajectory {
    /// Path length, metres.
    pub fn length_m(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].pose.x_m - w[0].pose.x_m).hypot(w[1].pose.y_m - w[0].pose.y_m))
            .sum()
    }

    /// The poses at least `interval_ns` apart (the first always kept).
    pub fn subsampled(&self, interval_ns: i64) -> Trajectory {
        let mut poses: Vec<TimedPose> = Vec::new();
        for p in &self.poses {
            if poses
                .last()
                .is_none_or(|l| p.timestamp_ns - l.timestamp_ns >= interval_ns)
            {
                poses.push(*p);
            }
        }
        Trajectory {
            name: self.name.clone(),
            poses,
        }
    }
}
