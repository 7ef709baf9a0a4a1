//! nuScenes v1.0 tables: the `scene`, `sample`, `sample_data`, `ego_pose`, `log` (and
//! `calibrated_sensor`, `sensor`) tables of `<dataroot>/<version>/`, reduced to one ego
//! trajectory per scene (the `LIDAR_TOP` sample data, key frames and sweeps, in timestamp
//! order; timestamps in microseconds become nanoseconds). Poses are in the location's map
//! frame; the yaw is that of the rotation quaternion `w, x, y, z`. Scenes are selected by the
//! official split lists (`nuscenes_splits`) or by name. The map expansion is read by
//! `nuscenes_map` (re-exported here).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use hrmap_core::Pose2;
use serde::Deserialize;

use super::av2_poses::{yaw_of_quaternion, TimedPose};
pub use super::nuscenes_map::{NuScenesMap, MIN_EXPANSION_VERSION};
use super::nuscenes_splits::{is_val, scene_name, MINI_TRAIN, MINI_VAL};
use super::trajectory::Trajectory;
use crate::error::{read_text, CliError, Result};

/// The sensor whose sample data give the ego trajectory.
pub const TRAJECTORY_CHANNEL: &str = "LIDAR_TOP";

#[derive(Deserialize)]
struct SceneRow {
    token: String,
    name: String,
    log_token: String,
}

#[derive(Deserialize)]
struct SampleRow {
    token: String,
    scene_token: String,
}

#[derive(Deserialize)]
struct SampleDataRow {
    sample_token: String,
    ego_pose_token: String,
    #[serde(default)]
    calibrated_sensor_token: Option<String>,
    filename: String,
}

#[derive(Deserialize)]
struct EgoPoseRow {
    token: String,
    timestamp: i64,
    rotation: [f64; 4],
    translation: [f64; 3],
}

#[derive(Deserialize)]
struct LogRow {
    token: String,
    location: String,
}

#[derive(Deserialize)]
struct CalibratedSensorRow {
    token: String,
    sensor_token: String,
}

#[derive(Deserialize)]
struct SensorRow {
    token: String,
    channel: String,
}

/// One scene's drive.
#[derive(Debug, Clone, PartialEq)]
pub struct NuScene {
    /// `scene-NNNN`.
    pub name: String,
    /// Map location (`boston-seaport`, ...).
    pub location: String,
    /// The ego trajectory (named after the scene).
    pub trajectory: Trajectory,
}

/// The scenes of a dataroot.
#[derive(Debug, Clone, PartialEq)]
pub struct NuScenes {
    /// The dataroot.
    pub dataroot: PathBuf,
    /// The table folder's name (`v1.0-trainval`, `v1.0-mini`, ...).
    pub version: String,
    /// Every scene, by name.
    pub scenes: Vec<NuScene>,
}

/// The texts of the JSON tables a [`NuScenes`] is made of (`calibrated_sensor` and `sensor`
/// are optional: absent, channels come from the file names).
#[derive(Debug, Clone, Default)]
pub struct NuScenesTables {
    /// `scene.json`.
    pub scene: String,
    /// `sample.json`.
    pub sample: String,
    /// `sample_data.json`.
    pub sample_data: String,
    /// `ego_pose.json`.
    pub ego_pose: String,
    /// `log.json`.
    pub log: String,
    /// `calibrated_sensor.json`, if present.
    pub calibrated_sensor: Option<String>,
    /// `sensor.json`, if present.
    pub sensor: Option<String>,
}

impl NuScenesTables {
    /// The tables named in [`NuScenesTables`], in its field order.
    pub const NAMES: [&'static str; 7] = [
        "scene",
        "sample",
        "sample_data",
        "ego_pose",
        "log",
        "calibrated_sensor",
        "sensor",
    ];

    /// Reads the tables of the folder `dir`.
    pub fn read(dir: &Path) -> Result<Self> {
        let required = |name: &str| read_text(&dir.join(format!("{name}.json")));
        let optional = |name: &str| -> Result<Option<String>> {
            let path = dir.join(format!("{name}.json"));
            path.exists().then(|| read_text(&path)).transpose()
        };
        Ok(Self {
            scene: required("scene")?,
            sample: required("sample")?,
            sample_data: required("sample_data")?,
            ego_pose: required("ego_pose")?,
            log: required("log")?,
            calibrated_sensor: optional("calibrated_sensor")?,
            sensor: optional("sensor")?,
        })
    }
}

fn table<T: for<'de> Deserialize<'de>>(dir: &Path, name: &str, text: &str) -> Result<Vec<T>> {
    serde_json::from_str(text).map_err(|e| CliError::BadFile {
        path: dir.join(format!("{name}.json")).display().to_string(),
        reason: e.to_string(),
    })
}

fn optional_table<T: for<'de> Deserialize<'de>>(
    dir: &Path,
    name: &str,
    text: Option<&str>,
) -> Result<Vec<T>> {
    text.map_or(Ok(Vec::new()), |t| table(dir, name, t))
}

impl NuScenes {
    /// Reads the tables of `dataroot/version`; without a version, the dataroot's one `v1.0-*`
    /// folder.
    pub fn read(dataroot: &Path, version: Option<&str>) -> Result<Self> {
        let version = match version {
            Some(v) => v.to_owned(),
            None => {
                let mut found: Vec<String> = super::files::subfolders(dataroot)?
                    .iter()
                    .filter_map(|p| p.file_name()?.to_str().map(str::to_owned))
                    .filter(|n| n.starts_with("v1.0-"))
                    .collect();
                match found.len() {
                    1 => found.remove(0),
                    0 => {
                        return Err(CliError::BadFile {
                            path: dataroot.display().to_string(),
                            reason: "no v1.0-* table folder: is this a nuScenes dataroot?".into(),
                        })
                    }
                    _ => {
                        return Err(CliError::Config(format!(
                            "{}: several table folders ({}); choose one",
                            dataroot.display(),
                            found.join(", ")
                        )))
                    }
                }
            }
        };
        let tables = NuScenesTables::read(&dataroot.join(&version))?;
        Self::parse(dataroot, &version, &tables)
    }

    /// The scenes of the tables of `dataroot/version` (the paths name them in errors).
    pub fn parse(dataroot: &Path, version: &str, tables: &NuScenesTables) -> Result<Self> {
        let dir = dataroot.join(version);
        let scenes: Vec<SceneRow> = table(&dir, "scene", &tables.scene)?;
        let samples: Vec<SampleRow> = table(&dir, "sample", &tables.sample)?;
        let sample_data: Vec<SampleDataRow> = table(&dir, "sample_data", &tables.sample_data)?;
        let ego_poses: Vec<EgoPoseRow> = table(&dir, "ego_pose", &tables.ego_pose)?;
        let logs: Vec<LogRow> = table(&dir, "log", &tables.log)?;
        let calibrated: Vec<CalibratedSensorRow> = optional_table(
            &dir,
            "calibrated_sensor",
            tables.calibrated_sensor.as_deref(),
        )?;
        let sensors: Vec<SensorRow> = optional_table(&dir, "sensor", tables.sensor.as_deref())?;

        let bad = |name: &str, reason: String| CliError::BadFile {
            path: dir.join(format!("{name}.json")).display().to_string(),
            reason,
        };
        let sensor_channel: HashMap<&str, &str> = sensors
            .iter()
            .map(|s| (s.token.as_str(), s.channel.as_str()))
            .collect();
        let calib_channel: HashMap<&str, &str> = calibrated
            .iter()
            .filter_map(|c| {
                sensor_channel
                    .get(c.sensor_token.as_str())
                    .map(|&ch| (c.token.as_str(), ch))
            })
            .collect();
        let scene_of_sample: HashMap<&str, &str> = samples
            .iter()
            .map(|s| (s.token.as_str(), s.scene_token.as_str()))
            .collect();
        let pose_by_token: HashMap<&str, &EgoPoseRow> =
            ego_poses.iter().map(|p| (p.token.as_str(), p)).collect();
        let location_of_log: HashMap<&str, &str> = logs
            .iter()
            .map(|l| (l.token.as_str(), l.location.as_str()))
            .collect();

        let mut poses_of_scene: HashMap<&str, Vec<TimedPose>> = HashMap::new();
        for (i, sd) in sample_data.iter().enumerate() {
            // The channel from calibrated_sensor/sensor; the file name where they are absent.
            let channel = sd
                .calibrated_sensor_token
                .as_deref()
                .and_then(|t| calib_channel.get(t).copied());
            let is_lidar = match channel {
                Some(ch) => ch == TRAJECTORY_CHANNEL,
                None => sd.filename.contains(&format!("/{TRAJECTORY_CHANNEL}/")),
            };
            if !is_lidar {
                continue;
            }
            let scene = *scene_of_sample
                .get(sd.sample_token.as_str())
                .ok_or_else(|| {
                    bad(
                        "sample_data",
                        format!("row {i}: sample {} is not in sample.json", sd.sample_token),
                    )
                })?;
            let p = pose_by_token
                .get(sd.ego_pose_token.as_str())
                .ok_or_else(|| {
                    bad(
                        "sample_data",
                        format!(
                            "row {i}: ego pose {} is not in ego_pose.json",
                            sd.ego_pose_token
                        ),
                    )
                })?;
            let [w, x, y, z] = p.rotation;
            let pose = Pose2::new(
                p.translation[0],
                p.translation[1],
                yaw_of_quaternion(w, x, y, z),
            )
            .map_err(|e| bad("ego_pose", format!("{}: {e}", p.token)))?;
            poses_of_scene.entry(scene).or_default().push(TimedPose {
                timestamp_ns: p.timestamp.saturating_mul(1000),
                pose,
            });
        }

        let mut out = Vec::with_capacity(scenes.len());
        for s in &scenes {
            let location = location_of_log.get(s.log_token.as_str()).ok_or_else(|| {
                bad(
                    "scene",
                    format!("{}: log {} is not in log.json", s.name, s.log_token),
                )
            })?;
            let mut poses = poses_of_scene.remove(s.token.as_str()).unwrap_or_default();
            poses.sort_by_key(|p| p.timestamp_ns);
            poses.dedup_by_key(|p| p.timestamp_ns);
            out.push(NuScene {
                name: s.name.clone(),
                location: (*location).to_owned(),
                trajectory: Trajectory {
                    name: s.name.clone(),
                    poses,
                },
            });
        }
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Self {
            dataroot: dataroot.to_path_buf(),
            version: version.to_owned(),
            scenes: out,
        })
    }

    /// The scenes of a split (`val`, `train`, `mini_val`, `mini_train`; none: all) and, if
    /// given, of these names. An unknown split or a name that is not a scene is an error;
    /// so is a selection without scenes.
    pub fn select(&self, split: Option<&str>, names: Option<&[String]>) -> Result<Vec<&NuScene>> {
        let in_split: Box<dyn Fn(&str) -> bool> = match split {
            None => Box::new(|_| true),
            Some("val") => Box::new(is_val),
            Some("train") => Box::new(|n| !is_val(n)),
            Some("mini_val") => Box::new(|n| MINI_VAL.iter().any(|&m| scene_name(m) == n)),
            Some("mini_train") => Box::new(|n| MINI_TRAIN.iter().any(|&m| scene_name(m) == n)),
            Some(other) => {
                return Err(CliError::Config(format!(
                    "unknown split '{other}' (val, train, mini_val, mini_train)"
                )))
            }
        };
        if let Some(names) = names {
            if let Some(missing) = names
                .iter()
                .find(|n| !self.scenes.iter().any(|s| &s.name == *n))
            {
                return Err(CliError::Config(format!(
                    "scene '{missing}' is not in {}",
                    self.dataroot.join(&self.version).display()
                )));
            }
        }
        let chosen: Vec<&NuScene> = self
            .scenes
            .iter()
            .filter(|s| in_split(&s.name))
            .filter(|s| names.is_none_or(|n| n.contains(&s.name)))
            .collect();
        if chosen.is_empty() {
            return Err(CliError::Config(format!(
                "no scene of {} is selected (split {})",
                self.dataroot.join(&self.version).display(),
                split.unwrap_or("all")
            )));
        }
        Ok(chosen)
    }
}
