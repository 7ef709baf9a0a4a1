//! What a replay found: `report.json`'s contents and the pictures written beside it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::metrics::MapIou;
use super::plot::{write_iou_chart, write_map_vs_gt, Checkpoint, MapPicture};
use super::regions::Region;
use crate::error::{CliError, Result};

/// Chamfer AP of the scored frames.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplayAp {
    /// `ap[class]["0.5" | "1.0" | "1.5"]`.
    pub ap: BTreeMap<String, BTreeMap<String, f64>>,
    /// Mean over classes and thresholds.
    #[serde(rename = "mAP")]
    pub map: f64,
    /// Frames scored.
    pub frames: usize,
}

/// One vehicle's upload volume.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VehicleBytes {
    /// Vehicle index.
    pub vehicle: usize,
    /// Request bytes of its acknowledged uploads (protobuf encoding: raster, pose, ids, time).
    pub upload_bytes: u64,
    /// Kilometres it drove (along its legs; jumps between them are not driven).
    pub km_driven: f64,
    /// `upload_bytes / 1000 / km_driven` (None when it did not move).
    pub kb_per_km: Option<f64>,
}

impl VehicleBytes {
    /// `kb_per_km` of `bytes` over `km` (None for no distance).
    pub fn kb_per_km(bytes: u64, km: f64) -> Option<f64> {
        (km > 0.0).then(|| bytes as f64 / 1000.0 / km)
    }
}

/// The replay's result (`report.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplayReport {
    /// What was replayed.
    pub source: String,
    /// `oracle`, `noisy` or `model:FILE`.
    pub perception: String,
    /// Mean IoU over the three classes.
    pub miou: f64,
    /// IoU per class.
    pub iou: BTreeMap<String, f64>,
    /// Precision per class (predicted map pixels that are GT).
    pub precision: BTreeMap<String, f64>,
    /// Recall per class (GT pixels the map predicts).
    pub recall: BTreeMap<String, f64>,
    /// Frames driven (all vehicles).
    pub frames: u64,
    /// Uploads the server acknowledged.
    pub uploads: u64,
    /// Vehicles.
    pub vehicles: usize,
    /// Trajectories they drove.
    pub trajectories: usize,
    /// Pixels some window covered (the IoU's domain).
    pub covered_pixels: u64,
    /// Wall time of the drive, seconds.
    pub wall_s: f64,
    /// Uploads per second of wall time.
    pub uploads_per_s: f64,
    /// `every-frame` or `compact`.
    pub upload_strategy: String,
    /// Request bytes of every acknowledged upload, all vehicles.
    pub upload_bytes: u64,
    /// Kilometres driven, all vehicles.
    pub km_driven: f64,
    /// `upload_bytes / 1000 / km_driven` (None when no vehicle moved).
    pub kb_per_km: Option<f64>,
    /// The same per vehicle.
    pub per_vehicle: Vec<VehicleBytes>,
    /// Chamfer AP of the per-frame predictions against the per-frame GT.
    pub chamfer_ap: Option<ReplayAp>,
    /// Chamfer AP of the final map's vectors (`hrmap_core::vectorize_region`) in the scored
    /// frames' windows against their GT (None without scored frames, or after a change: each
    /// pass reports its own).
    pub vector_ap: Option<ReplayAp>,
    /// With a model: the vehicle loop's speed (None for ground-truth perception).
    pub vehicle_loop: Option<VehicleLoop>,
    /// A pass-by-pass replay's measurement after each pass (empty otherwise).
    pub passes: Vec<PassMeasure>,
    /// With a change: the passes after it until the changed area's IoU was back within 0.02
    /// of its level just before it (null: never, or no change).
    pub recovery_passes: Option<usize>,
    /// With a change: the traversals of the changed road, all vehicles together, from the
    /// change until that recovery (null: never, or no change). A vehicle traverses it once in
    /// each pass in which a frame's window holds a pixel of the changed area.
    pub recovery_traversals: Option<usize>,
    /// With a change: recovery per pixel whose ground truth changed, in the traversals that saw
    /// that pixel (after the change the fleet drives one vehicle at a time; see
    /// `replay::PixelRecovery`).
    pub pixel_recovery: Option<super::traversals::PixelRecovery>,
    /// The map measured while the fleet drove, the final state last.
    pub timeline: Vec<Checkpoint>,
}

/// The map after one pass of a pass-by-pass replay.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PassMeasure {
    /// Pass number, from 1.
    pub pass: usize,
    /// `original` or `changed`: the world the vehicles saw and the map is measured against.
    pub world: String,
    /// Mean IoU of the map against that world's GT.
    pub miou: f64,
    /// With a change: the IoU over the changed area, all classes pooled.
    pub changed_iou: Option<f64>,
    /// After a change: the traversals of the changed road since it, this pass's included
    /// (null before the change, or without one).
    pub changed_traversals: Option<usize>,
    /// Chamfer AP of the frames scored during this pass (None: none scored).
    pub chamfer_ap: Option<ReplayAp>,
    /// Chamfer AP of the map's vectors after this pass in the windows of the frames scored
    /// during it (None: none scored).
    pub vector_ap: Option<ReplayAp>,
    /// With `--adversary`: the attacked pixels after this pass.
    pub attack: Option<super::adversary::AttackMeasure>,
}

/// A model's vehicle loop: frames per second and where the time went.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VehicleLoop {
    /// `render:PRESET`, or None for black frames.
    pub camera: Option<String>,
    /// Frames per second of one vehicle's whole loop (retrieval, render, inference,
    /// rasterizing, uploads), over all vehicles.
    pub frames_per_s: f64,
    /// Mean time rendering a frame, milliseconds.
    pub render_ms_per_frame: f64,
    /// Mean time in inference, milliseconds.
    pub inference_ms_per_frame: f64,
    /// The rest of the loop, milliseconds.
    pub other_ms_per_frame: f64,
}

/// A report and what the pictures need.
pub struct ReplayOutcome {
    /// The report.
    pub report: ReplayReport,
    /// The largest region's final map values, GT and coverage.
    pub picture: Option<(Region, Vec<u8>)>,
    /// The map's threshold.
    pub s_th: u8,
    /// The ground truth the vector picture draws (None after a change: the world changed).
    pub gt: Option<std::sync::Arc<Vec<hrmap_core::MapFrameElement>>>,
    /// The final map's vectors, every measured region (the picture draws those of its region).
    pub vectors: Vec<hrmap_core::VectorElement>,
}

impl ReplayOutcome {
    /// Writes `report.json`, `iou.png` (IoU over uploads), `map.png` (map beside GT) and
    /// `vectors.png` (the largest region's vectors over its raster and the GT) into
    /// `dir` (created).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| CliError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let report = dir.join("report.json");
        let text = serde_json::to_string_pretty(&self.report)?;
        std::fs::write(&report, text + "\n").map_err(io(&report))?;
        write_iou_chart(&dir.join("iou.png"), &self.report.timeline)?;
        if let Some((region, values)) = &self.picture {
            let picture = MapPicture {
                values,
                s_th: self.s_th,
                gt: &region.gt,
                covered: &region.covered,
                width: region.width as usize,
                height: region.height as usize,
                origin_px: (region.i0, region.j0),
            };
            write_map_vs_gt(&dir.join("map.png"), &picture)?;
            let picture = super::vector_plot::VectorPicture {
                region,
                values,
                s_th: self.s_th,
                vectors: &self.vectors,
                gt: self.gt.as_deref().map(Vec::as_slice),
            };
            super::vector_plot::write_vector_picture(&dir.join("vectors.png"), &picture)?;
        }
        Ok(())
    }
}

pub(super) fn checkpoint(m: &MapIou, uploads: u64, elapsed_s: f64) -> Checkpoint {
    Checkpoint {
        uploads,
        elapsed_s,
        miou: m.miou,
        iou: m.iou,
    }
}
