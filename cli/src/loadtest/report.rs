//! A load test's report: `report.json` and `latency.png` (the latency percentile spectrum).

use std::path::Path;

use hdrhistogram::Histogram;
use plotters::prelude::*;
use serde::Serialize;

use crate::error::{CliError, Result};
use crate::replay::register_font;

/// What became of the uploads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct UploadCounts {
    /// Uploads sent during the run (first attempts).
    pub sent: u64,
    /// Acknowledged as new during the run.
    pub acked: u64,
    /// Acknowledged as duplicates during the run.
    pub duplicates: u64,
    /// Failed during the run (transport errors, timeouts, statuses other than the two below).
    pub failed: u64,
    /// Refused during the run for load or availability (RESOURCE_EXHAUSTED, UNAVAILABLE).
    pub rejected: u64,
    /// Failed or refused ones acknowledged when sent again after the run.
    pub resent_acked: u64,
    /// Failed or refused ones still not acknowledged after six more attempts.
    pub unresolved: u64,
    /// Acknowledged uploads the server's count is missing.
    pub lost: u64,
    /// Uploads the server counts beyond every one acknowledged or unresolved (another
    /// writer on the map, or a count that is wrong).
    pub unexplained: u64,
}

/// Percentiles of a latency histogram, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Observations.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl LatencySummary {
    /// The summary of a histogram of microseconds.
    pub fn of(h: &Histogram<u64>) -> Self {
        let ms = |us: u64| us as f64 / 1e3;
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: ms(h.value_at_quantile(0.5)),
            p90: ms(h.value_at_quantile(0.9)),
            p99: ms(h.value_at_quantile(0.99)),
            p999: ms(h.value_at_quantile(0.999)),
            max: ms(h.max()),
            mean: h.mean() / 1e3,
        }
    }
}

/// The `--verify` check.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct VerifyCounts {
    /// Acknowledged ids sent again.
    pub checked: u64,
    /// Those that did not come back as a duplicate with their original sequence number.
    pub failed: u64,
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadReport {
    /// `open` or `closed`.
    pub mode: String,
    /// `every-frame` or `compact`.
    pub upload_strategy: String,
    /// Compact uploads' fusion (`exact` or `vote`).
    pub compact_fusion: Option<String>,
    /// The vehicles' speed, m/s (a frame each metre).
    pub speed_mps: f64,
    /// Kilometres the vehicles drove in the measured interval, after the warm-up (a metre a
    /// frame).
    pub vehicle_km: f64,
    /// The servers' CPU time from the end of the warm-up (before the first upload when there
    /// is none) to the last answer of the run, seconds (with `--metrics`).
    pub server_cpu_s: Option<f64>,
    /// `server_cpu_s` per vehicle-km, milliseconds.
    pub server_cpu_ms_per_vehicle_km: Option<f64>,
    /// Vehicles at `speed_mps` whose uploads one server core absorbs at that cost.
    pub vehicles_per_server_core: Option<f64>,
    /// The latest a compact vehicle handled a frame after its time, milliseconds: a load
    /// generator that could not keep up (its latencies then include its own delay).
    pub max_schedule_lag_ms: f64,
    /// What the `--adversaries` sent and what became of it.
    pub adversary: Option<super::adversary::AdversaryCounts>,
    /// The servers loaded.
    pub servers: Vec<String>,
    /// The map.
    pub map: String,
    /// Simulated vehicles.
    pub vehicles: usize,
    /// The scheduled rate (open loop), per second.
    pub offered_rate_per_s: f64,
    /// Length of the run, seconds.
    pub duration_s: f64,
    /// Warm-up left out of the figures, seconds.
    pub warmup_s: f64,
    /// From the first send to the last answer, seconds.
    pub wall_s: f64,
    /// What became of the uploads.
    pub uploads: UploadCounts,
    /// Acknowledgements per second that arrived after the warm-up and before the end.
    pub throughput_per_s: f64,
    /// Latency of acknowledged uploads after the warm-up, from the scheduled send (open loop)
    /// or the send (closed loop).
    pub latency_ms: LatencySummary,
    /// Latency of the tile fetches (with `--reads-per-upload`).
    pub reads: Option<LatencySummary>,
    /// Mean encoded raster size, bytes.
    pub payload_bytes_mean: f64,
    /// Mean request size (protobuf encoding of the whole upload: raster, pose, ids, time),
    /// bytes.
    pub bytes_per_upload: f64,
    /// Uploads the server applied to the map during the test (its count after minus before).
    pub server_uploads_applied: u64,
    /// The `--verify` check, when asked for.
    pub verify: Option<VerifyCounts>,
    /// The last failure's message, if any.
    pub last_error: Option<String>,
    /// The loss check: nothing lost, nothing unexplained, every verified id intact.
    pub passed: bool,
}

impl LoadReport {
    /// Writes `report.json` and `latency.png` into `dir` (created).
    pub fn write(&self, dir: &Path, latency: &Histogram<u64>) -> Result<()> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| CliError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let report = dir.join("report.json");
        let text = serde_json::to_string_pretty(self)?;
        std::fs::write(&report, text + "\n").map_err(io(&report))?;
        let title = format!(
            "{} loop, {} vehicles, {:.0} uploads/s offered, {:.0} acked/s",
            self.mode, self.vehicles, self.offered_rate_per_s, self.throughput_per_s
        );
        let y_desc = if self.mode == "open" {
            "latency (ms, from the scheduled send)"
        } else {
            "latency (ms, from the send)"
        };
        write_latency_plot(&dir.join("latency.png"), latency, &title, y_desc)
    }
}

/// The plot's size, pixels.
pub const LATENCY_PLOT_PX: (u32, u32) = (900, 520);

/// Writes the latency percentile spectrum: latency (ms, log scale) against the percentile
/// (x = log10(1 / (1 - q)): 0 is the median's left end, 1 is 90 %, 2 is 99 %, 3 is 99.9 %).
pub fn write_latency_plot(
    path: &Path,
    latency: &Histogram<u64>,
    title: &str,
    y_desc: &str,
) -> Result<()> {
    register_font();
    let points: Vec<(f64, f64)> = latency
        .iter_quantiles(2)
        .map(|v| (v.quantile_iterated_to(), v.value_iterated_to() as f64 / 1e3))
        .filter(|(q, _)| *q < 1.0)
        .map(|(q, ms)| ((1.0 / (1.0 - q)).log10(), ms.max(0.001)))
        .collect();
    let x_max = points
        .iter()
        .map(|p| p.0)
        .fold(1.0f64, f64::max)
        .ceil()
        .min(6.0);
    let y_max = points.iter().map(|p| p.1).fold(1.0f64, f64::max) * 1.5;
    let y_min = points
        .iter()
        .map(|p| p.1)
        .fold(f64::INFINITY, f64::min)
        .min(y_max / 10.0)
        * 0.7;
    let (w, h) = LATENCY_PLOT_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let draw_err = |e: &dyn std::fmt::Display| CliError::BadFile {
        path: path.display().to_string(),
        reason: format!("cannot draw the picture: {e}"),
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let drawn = (|| -> std::result::Result<(), Box<dyn std::error::Error>> {
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 20))
                .margin(16)
                .margin_right(48)
                .x_label_area_size(48)
                .y_label_area_size(64)
                .build_cartesian_2d(0.0..x_max, (y_min..y_max).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("percentile")
                .y_desc(y_desc)
                .x_labels(x_max as usize + 1)
                .x_label_formatter(&|x| {
                    let q = 1.0 - 10f64.powf(-x);
                    let pct = q * 100.0;
                    if pct < 99.0 {
                        format!("{pct:.0}%")
                    } else {
                        format!("{}%", trim(pct))
                    }
                })
                .y_label_formatter(&|y| trim(*y))
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 17))
                .draw()?;
            let style = RGBColor(40, 70, 220).stroke_width(3);
            chart
                .draw_series(LineSeries::new(points.iter().copied(), style))?
                .label("acknowledged uploads")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font(("sans-serif", 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
            root.present()?;
            Ok(())
        })();
        drawn.map_err(|e| draw_err(&e))?;
    }
    crate::replay::write_png(path, w, h, &buf)
}

/// A number with at most three significant digits after the point, trailing zeros cut.
fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_owned()
}
