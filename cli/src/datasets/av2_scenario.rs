//! Argoverse 2 motion-forecasting scenarios (`scenario_<id>.parquet`: one row per track and
//! 10 Hz timestep with `track_id`, `object_type`, `timestep`, `position_x`, `position_y`,
//! `heading`, `start_timestamp`; city frame) reduced to a fleet: the AV and every other
//! vehicle track that moves, each a [`Trajectory`].
//!
//! A track joins the fleet when its `object_type` is `vehicle`, it has at least
//! [`FLEET_MIN_STEPS`] timesteps and it travels at least [`FLEET_MIN_TRAVEL_M`]: parked cars
//! and short glimpses would only repeat one window.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array, Int64Array, StringArray};
use hrmap_core::Pose2;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::av2_poses::TimedPose;
use super::columns::column;
use super::trajectory::Trajectory;
use crate::error::{CliError, Result};

/// Timesteps a fleet track needs (2 s at 10 Hz).
pub const FLEET_MIN_STEPS: usize = 20;
/// Distance a fleet track must travel, metres.
pub const FLEET_MIN_TRAVEL_M: f64 = 10.0;
/// The scenarios' step, nanoseconds (10 Hz).
pub const SCENARIO_STEP_NS: i64 = 100_000_000;

/// One track of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// `object_type` (`vehicle`, `pedestrian`, ...).
    pub object_type: String,
    /// Its poses, by timestep.
    pub trajectory: Trajectory,
}

/// A scenario's tracks.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The scenario file.
    pub path: PathBuf,
    /// Every track, by track id.
    pub tracks: Vec<Track>,
}

impl Scenario {
    /// Reads `scenario_*.parquet` from a scenario folder, or the file itself.
    pub fn read(path: &Path) -> Result<Self> {
        let file = if path.is_dir() {
            find_scenario_file(path)?.ok_or_else(|| CliError::BadFile {
                path: path.display().to_string(),
                reason: "no scenario_*.parquet here".into(),
            })?
        } else {
            path.to_path_buf()
        };
        let bytes = std::fs::read(&file).map_err(|source| CliError::Io {
            path: file.display().to_string(),
            source,
        })?;
        Self::parse(file, bytes)
    }

    /// The tracks of a scenario file's bytes (`file` names it in errors and in the result).
    pub fn parse(file: PathBuf, bytes: Vec<u8>) -> Result<Self> {
        let bad = |reason: String| CliError::BadFile {
            path: file.display().to_string(),
            reason,
        };
        let batches = super::guard::guarded(|| {
            ParquetRecordBatchReaderBuilder::try_new(hrmap_client::connection::Bytes::from(bytes))?
                .build()?
                .collect::<std::result::Result<Vec<_>, _>>()
                .map_err(parquet::errors::ParquetError::from)
        })
        .map_err(bad)?
        .map_err(|e| bad(e.to_string()))?;
        let mut rows: BTreeMap<String, (String, Vec<TimedPose>)> = BTreeMap::new();
        for batch in batches {
            let ids = column::<StringArray>(&batch, "track_id", &file)?;
            let types = column::<StringArray>(&batch, "object_type", &file)?;
            let steps = column::<Int64Array>(&batch, "timestep", &file)?;
            let f = |name| column::<Float64Array>(&batch, name, &file);
            let (x, y, heading, start) = (
                f("position_x")?,
                f("position_y")?,
                f("heading")?,
                f("start_timestamp")?,
            );
            for i in 0..batch.num_rows() {
                if ids.is_null(i)
                    || types.is_null(i)
                    || steps.is_null(i)
                    || [x, y, heading, start].iter().any(|c| c.is_null(i))
                {
                    return Err(bad(format!("row {i} has a null value")));
                }
                let step = steps.value(i);
                if !(0..100_000).contains(&step) {
                    return Err(bad(format!("row {i}: timestep {step} out of range")));
                }
                let pose = Pose2::new(x.value(i), y.value(i), heading.value(i))
                    .map_err(|e| bad(format!("row {i}: {e}")))?;
                let timestamp_ns = start.value(i) as i64 + step * SCENARIO_STEP_NS;
                rows.entry(ids.value(i).to_owned())
                    .or_insert_with(|| (types.value(i).to_owned(), Vec::new()))
                    .1
                    .push(TimedPose { timestamp_ns, pose });
            }
        }
        if rows.is_empty() {
            return Err(bad("no tracks".into()));
        }
        let tracks = rows
            .into_iter()
            .map(|(id, (object_type, mut poses))| {
                poses.sort_by_key(|p| p.timestamp_ns);
                Track {
                    object_type,
                    trajectory: Trajectory { name: id, poses },
                }
            })
            .collect();
        Ok(Self { path: file, tracks })
    }

    /// The fleet: the moving vehicle tracks (the AV first), see the module docs.
    pub fn fleet(&self) -> Vec<Trajectory> {
        let mut fleet: Vec<Trajectory> = self
            .tracks
            .iter()
            .filter(|t| {
                t.object_type == "vehicle"
                    && t.trajectory.poses.len() >= FLEET_MIN_STEPS
                    && t.trajectory.length_m() >= FLEET_MIN_TRAVEL_M
            })
            .map(|t| t.trajectory.clone())
            .collect();
        fleet.sort_by_key(|t| t.name != "AV");
        fleet
    }
}

/// The `scenario_*.parquet` file of a folder, if it has one.
pub fn find_scenario_file(dir: &Path) -> Result<Option<PathBuf>> {
    super::files::find_named(dir, "scenario_", ".parquet")
}
