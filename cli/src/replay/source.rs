//! What a replay drives: the trajectories of one map frame and the GT elements of that map,
//! read from an Argoverse 2 sensor log, a folder of logs, a forecasting scenario (its moving
//! vehicles are the fleet), a folder of scenarios, or a nuScenes dataroot (one location).

use std::path::Path;
use std::sync::Arc;

use crate::datasets::av2_map::Av2Map;
use crate::datasets::av2_poses::read_poses_feather;
use crate::datasets::av2_scenario::{find_scenario_file, Scenario};
use crate::datasets::files::{find_named, subfolders};
use crate::datasets::nuscenes::{NuScenes, NuScenesMap};
use crate::datasets::trajectory::Trajectory;
use crate::error::{CliError, Result};
use hrmap_core::MapFrameElement;
use hrmap_render::PaintBook;

/// Trajectories and the GT of their map, in one map frame.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    /// What was read (for reports).
    pub description: String,
    /// GT elements, map frame, as replays score them (line pieces that continue one another
    /// merged, overlapping crossings united: [`super::ground_truth`]).
    pub elements: Arc<Vec<MapFrameElement>>,
    /// The drives; vehicles are assigned to them in order.
    pub trajectories: Vec<Trajectory>,
    /// Drivable-area polygons, map frame (empty where the source has none): the camera
    /// renderer's road surface.
    pub drivable: Arc<Vec<Vec<[f64; 2]>>>,
    /// The dividers' paint where the source gives it (the renderer guesses the rest).
    pub paint: Arc<PaintBook>,
}

const POSES_FILE: &str = "city_SE3_egovehicle.feather";

/// The city code of a sensor log's map archive name (`log_map_archive_<id>____PIT_city_1.json`).
fn log_city(map_dir: &Path) -> Option<String> {
    let file = find_named(map_dir, "log_map_archive_", ".json").ok()??;
    let name = file.file_name()?.to_str()?;
    let (_, tail) = name.split_once("____")?;
    Some(tail.split('_').next()?.to_owned())
}

enum Av2Item {
    Log,
    Scenario,
}

fn classify(dir: &Path) -> Result<Option<Av2Item>> {
    if dir.join(POSES_FILE).is_file() {
        return Ok(Some(Av2Item::Log));
    }
    Ok(find_scenario_file(dir)?.map(|_| Av2Item::Scenario))
}

/// Reads an Argoverse 2 root: a sensor log folder (`city_SE3_egovehicle.feather` and `map/`),
/// a forecasting scenario folder (`scenario_*.parquet` and its `log_map_archive_*.json`), or
/// a folder of either. Logs of a folder must share one city (one map frame).
pub fn av2_source(root: &Path) -> Result<ReplaySource> {
    let mut items = Vec::new();
    match classify(root)? {
        Some(item) => items.push((root.to_path_buf(), item)),
        None => {
            for d in subfolders(root)? {
                if let Some(item) = classify(&d)? {
                    items.push((d, item));
                }
            }
        }
    }
    if items.is_empty() {
        return Err(CliError::BadFile {
            path: root.display().to_string(),
            reason: format!(
                "neither an Argoverse 2 sensor log ({POSES_FILE} and map/), a forecasting scenario (scenario_*.parquet) nor a folder of them"
            ),
        });
    }
    let mut elements = Vec::new();
    let mut drivable = Vec::new();
    let mut paint = PaintBook::default();
    let mut trajectories = Vec::new();
    let mut cities: Vec<String> = Vec::new();
    let (mut logs, mut scenarios) = (0, 0);
    for (dir, item) in &items {
        let map = Av2Map::read(dir)?;
        elements.extend(map.elements);
        paint.extend(&map.paint);
        drivable.extend(map.drivable);
        match item {
            Av2Item::Log => {
                logs += 1;
                if let Some(city) = log_city(&dir.join("map")) {
                    if !cities.contains(&city) {
                        cities.push(city);
                    }
                }
                let poses = read_poses_feather(&dir.join(POSES_FILE))?;
                if poses.is_empty() {
                    return Err(CliError::BadFile {
                        path: dir.join(POSES_FILE).display().to_string(),
                        reason: "no poses".into(),
                    });
                }
                let name = dir
                    .file_name()
                    .and_then(|n| n.to_str())
                    .unwrap_or("log")
                    .to_owned();
                trajectories.push(Trajectory { name, poses });
            }
            Av2Item::Scenario => {
                scenarios += 1;
                let scenario = Scenario::read(dir)?;
                let fleet = scenario.fleet();
                if fleet.is_empty() {
                    return Err(CliError::BadFile {
                        path: scenario.path.display().to_string(),
                        reason: "no moving vehicle track to drive".into(),
                    });
                }
                trajectories.extend(fleet);
            }
        }
    }
    if cities.len() > 1 {
        return Err(CliError::Config(format!(
            "{}: logs from several cities ({}); replay one city per map",
            root.display(),
            cities.join(", ")
        )));
    }
    Ok(ReplaySource {
        description: format!(
            "Argoverse 2: {logs} sensor log(s), {scenarios} scenario(s), {} trajectories",
            trajectories.len()
        ),
        elements: Arc::new(super::ground_truth::scored_ground_truth(&elements)),
        trajectories,
        drivable: Arc::new(drivable),
        paint: Arc::new(paint),
    })
}

/// Reads the scenes of a nuScenes dataroot selected by split, names and location; they must
/// lie in one location (one map frame).
pub fn nuscenes_source(
    dataroot: &Path,
    version: Option<&str>,
    split: Option<&str>,
    scenes: Option<&[String]>,
    location: Option<&str>,
) -> Result<ReplaySource> {
    let data = NuScenes::read(dataroot, version)?;
    let mut chosen = data.select(split, scenes)?;
    if let Some(location) = location {
        chosen.retain(|s| s.location == location);
        if chosen.is_empty() {
            return Err(CliError::Config(format!(
                "no selected scene is in location '{location}'"
            )));
        }
    }
    let mut locations: Vec<&str> = chosen.iter().map(|s| s.location.as_str()).collect();
    locations.sort_unstable();
    locations.dedup();
    if locations.len() > 1 {
        return Err(CliError::Config(format!(
            "the selected scenes lie in {} locations ({}); choose one with --location",
            locations.len(),
            locations.join(", ")
        )));
    }
    let map = NuScenesMap::read(dataroot, locations[0])?;
    let trajectories: Vec<Trajectory> = chosen
        .iter()
        .filter(|s| !s.trajectory.poses.is_empty())
        .map(|s| s.trajectory.clone())
        .collect();
    if trajectories.is_empty() {
        return Err(CliError::BadFile {
            path: dataroot.display().to_string(),
            reason: "the selected scenes have no LIDAR_TOP ego poses".into(),
        });
    }
    Ok(ReplaySource {
        description: format!(
            "nuScenes {} {}: {} scenes",
            data.version,
            locations[0],
            trajectories.len()
        ),
        elements: Arc::new(super::ground_truth::scored_ground_truth(&map.elements)),
        trajectories,
        drivable: Arc::new(map.drivable),
        paint: Arc::new(map.paint),
    })
}
