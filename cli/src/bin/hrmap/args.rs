//! The `hrmap` command line's arguments (clap): every subcommand and flag.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use crate::{loadtest_args, replay_args};

/// The server a command talks to without `--server` (or `HRMAP_SERVER`): `hrmap-server serve`'s
/// default gRPC address.
pub const DEFAULT_SERVER: &str = "http://127.0.0.1:50051";

#[derive(Parser)]
#[command(
    name = "hrmap",
    version,
    about = "HRMap client: maps, uploads, priors, rasterizing, regions"
)]
pub struct Cli {
    /// Access token for servers with `--auth tokens` (from `hrmap-server token create`).
    #[arg(long, global = true, env = "HRMAP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// CA certificate (PEM) that signed the server's, for https:// server URLs.
    #[arg(long, global = true, env = "HRMAP_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// Client certificate (PEM) for servers with `--auth mtls`; needs --client-key.
    #[arg(
        long,
        global = true,
        env = "HRMAP_CLIENT_CERT",
        requires = "client_key"
    )]
    pub client_cert: Option<PathBuf>,
    /// The private key (PEM) of --client-cert.
    #[arg(
        long,
        global = true,
        env = "HRMAP_CLIENT_KEY",
        requires = "client_cert"
    )]
    pub client_key: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PolicyArg {
    /// The recommended preset: the paper rule with bounded evidence votes (initial 128, S+ 17,
    /// S- 16, a prior above 128; DESIGN.md "Policies").
    Evidence,
    /// The paper's parameters (initial 0, S+ 30, S- 1, a prior above 24).
    Paper,
    /// The official HRMapNet code's evaluation rule (initial 100, clamp [2, 240]).
    Hrmapnet,
    /// Levels of net votes, one vote per vehicle and hour on each pixel: a change shows
    /// within 3 traversals, one vehicle moves a pixel by one vote at most (its parameters
    /// are its encoding; the flags below are refused with it).
    Fresh,
}

/// A merge policy and its parameters (they default to DESIGN.md's).
#[derive(clap::Args)]
pub struct PolicyArgs {
    /// The merge policy (a named preset; the flags below override its parameters).
    #[arg(long, value_enum, default_value = "evidence")]
    pub policy: PolicyArg,
    /// Override S+.
    #[arg(long)]
    pub s_plus: Option<u8>,
    /// Override S-.
    #[arg(long)]
    pub s_minus: Option<u8>,
    /// Override S_th (a prior when v > S_th).
    #[arg(long)]
    pub s_th: Option<u8>,
    /// Override the initial value.
    #[arg(long)]
    pub initial: Option<u8>,
}

impl PolicyArgs {
    /// The policy, checked as a new map's.
    pub fn policy(&self) -> anyhow::Result<hrmap_core::Policy> {
        let mut p = match self.policy {
            PolicyArg::Paper => hrmap_core::Policy::paper(),
            PolicyArg::Hrmapnet => hrmap_core::Policy::hrmapnet(),
            PolicyArg::Evidence => hrmap_core::Policy::evidence(),
            PolicyArg::Fresh => hrmap_core::Policy::fresh(),
        };
        p.params.s_plus = self.s_plus.unwrap_or(p.params.s_plus);
        p.params.s_minus = self.s_minus.unwrap_or(p.params.s_minus);
        p.params.s_th = self.s_th.unwrap_or(p.params.s_th);
        p.params.initial = self.initial.unwrap_or(p.params.initial);
        p.validate_for_new_map()?;
        Ok(p)
    }
}

/// What `hrmap map export-vectors` and `export-raster` export, and where to.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// The server's gRPC URL.
    #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
    pub server: String,
    #[arg(long)]
    pub map: String,
    /// `MIN_X,MIN_Y,MAX_X,MAX_Y`, map metres (default: every tile of the map).
    #[arg(long, allow_hyphen_values = true)]
    pub bbox: Option<hrmap_cli::commands::BboxM>,
    /// Where the map lies on the Earth: `preset:NAME` (nuscenes/boston-seaport, av2/PIT,
    /// ...), `epsg:CODE:E:N[:ROT_RAD]`, `ltp:LAT:LON[:ROT_RAD]` or `ltp-sphere:...`
    /// (default: the map's own anchor, if it has one).
    #[arg(long)]
    pub anchor: Option<hrmap_gis::Anchor>,
    #[arg(long)]
    pub out: PathBuf,
}

/// Formats of `hrmap map export-vectors`.
#[derive(Clone, Copy, ValueEnum)]
pub enum VectorFormat {
    /// GeoJSON (RFC 7946).
    Geojson,
}

/// Formats of `hrmap map export-raster`.
#[derive(Clone, Copy, ValueEnum)]
pub enum RasterFormat {
    /// A Cloud Optimized GeoTIFF.
    Geotiff,
}

#[derive(Subcommand)]
pub enum MapCommand {
    /// Create a map with a merge policy (parameters default to DESIGN.md's).
    Create {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        name: String,
        #[command(flatten)]
        policy: PolicyArgs,
        /// Where the map's frame lies on the Earth (set after the map is created; see
        /// `map set-anchor`).
        #[arg(long)]
        anchor: Option<hrmap_gis::Anchor>,
    },
    /// Set a map's anchor (admin): where its frame lies on the Earth (docs/DESIGN.md
    /// "Georeference"). A map that has one keeps it unless --force.
    SetAnchor {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        name: String,
        /// `preset:NAME`, `epsg:CODE:E:N[:ROT_RAD]`, `ltp:LAT:LON[:ROT_RAD]` or `ltp-sphere:...`.
        #[arg(long)]
        anchor: hrmap_gis::Anchor,
        /// Replace the anchor the map has.
        #[arg(long)]
        force: bool,
    },
    /// List maps.
    List {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
    },
    /// Describe a map.
    Get {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        name: String,
    },
    /// Write a map to one self-describing file (format version, name, policy, tiles with
    /// versions, zstd; docs/DESIGN.md "Map files").
    Export {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Vectorize a map (a box, or every tile it has) and write the elements as GeoJSON
    /// (RFC 7946: WGS84 with an anchor, the map frame's metres otherwise; docs/DESIGN.md
    /// "Vectors from the raster" and "Georeference").
    ExportVectors {
        #[command(flatten)]
        export: ExportArgs,
        /// Output format.
        #[arg(long, value_enum, default_value = "geojson")]
        format: VectorFormat,
    },
    /// Write a map's values (a box, or every tile it has) as a Cloud Optimized GeoTIFF: one
    /// 8-bit band per class, 256 x 256 Deflate tiles, overviews, in the anchor's CRS (the map
    /// frame's metres without one; docs/DESIGN.md "Georeference").
    ExportRaster {
        #[command(flatten)]
        export: ExportArgs,
        /// Output format.
        #[arg(long, value_enum, default_value = "geotiff")]
        format: RasterFormat,
    },
    /// Create a map on a server from a map file (`map export`, or the model's
    /// `hrmapnet.convert_official`), all or nothing.
    Import {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        file: PathBuf,
        /// The new map's name (default: the name in the file).
        #[arg(long)]
        name: Option<String>,
    },
}

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Print the model's inputs and outputs and whether they satisfy the contract v1; exits
    /// non-zero with every mismatch listed when they do not.
    Inspect {
        #[arg(long)]
        model: PathBuf,
    },
}

#[derive(Subcommand)]
pub enum Command {
    /// Manage maps.
    Map {
        #[command(subcommand)]
        command: MapCommand,
    },
    /// Upload rasters `[N,3,200,100]` (0/1) at poses (CSV `x,y,yaw`), in file order, as compact
    /// updates (the default) or one per row.
    Upload {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        #[arg(long)]
        rasters: PathBuf,
        /// Vehicle id sent with the uploads.
        #[arg(long, default_value = "hrmap-cli")]
        vehicle_id: String,
        /// Upload ids are PREFIX-ROW; reuse a prefix to make a rerun idempotent
        /// (default: unique per run).
        #[arg(long)]
        id_prefix: Option<String>,
        /// Send rasters bit-packed without zstd (every-frame).
        #[arg(long)]
        no_zstd: bool,
        /// compact (the vehicles' default: the rows fused by vote into one update every 200 m
        /// of the poses' path) or every-frame (one upload per row).
        #[arg(long, default_value = "compact", value_parser = ["compact", "every-frame"])]
        upload_strategy: String,
    },
    /// Write the local prior at each pose: uint8 `[Q,3,200,100]`, 0/1 (`v > S_th`) or raw.
    LocalMap {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Write the raw u8 values instead of 0/1.
        #[arg(long)]
        raw: bool,
    },
    /// Rasterize vectorized elements (JSON, ego metres) into a local raster uint8
    /// `[3,200,100]` of 0/1.
    Rasterize {
        /// `{"elements": [{"class": "divider"|"ped_crossing"|"boundary", "points": [[x, y], ...]}]}`.
        #[arg(long)]
        vectors: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Half width of the strokes, metres.
        #[arg(long, default_value_t = hrmap_core::DEFAULT_HALF_WIDTH_M, allow_negative_numbers = true)]
        half_width: f64,
    },
    /// Write both HRMapNet priors at each pose into DIR: local.npy uint8 `[Q,3,200,100]`,
    /// query_map.npy uint8 `[Q,3,100,50]`, query_cells.npy int64 `[Q,5000]` (-1 = padding).
    Prior {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Chamfer AP of predictions against ground truth (MapTR's protocol): frames.json in,
    /// report.json out.
    Eval {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Replay a dataset's trajectories with simulated vehicles against a server and measure
    /// the map it builds (DIR/report.json, DIR/iou.png, DIR/map.png).
    Replay(Box<replay_args::ReplayArgs>),
    /// Apply a dataset's frames (oracle perception, 10 Hz) to HRMap's `hrmapnet` policy and to
    /// the official HRMapNet update, and compare the two maps (FILE: report JSON).
    CompareOfficial {
        /// av2 (a sensor log folder, a folder of logs, a forecasting scenario) or nuscenes (a
        /// dataroot, every scene).
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        root: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Render a camera data set (docs/DESIGN.md "Rendered data sets"): DIR/images.npy,
    /// ego2img.npy, poses.csv, gt.json, meta.json and preview.png.
    Render {
        /// av2, nuscenes (as for replay) or world (a street network generated from --seed).
        #[arg(long)]
        dataset: String,
        /// The dataset's root (not for world).
        #[arg(long)]
        root: Option<PathBuf>,
        /// Seed of the world's look, of every frame's conditions (and of a generated world).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// tiny, nuscenes or ring:N:HxW.
        #[arg(long, default_value = "tiny")]
        rig: String,
        /// clean, urban or hard.
        #[arg(long, default_value = "urban")]
        preset: String,
        /// Metres driven between two frames.
        #[arg(long, default_value_t = 5.0)]
        every_m: f64,
        /// Most frames written.
        #[arg(long)]
        max_frames: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the poses of a dataset's trajectories as the CSV rows (`x,y,yaw`, map frame) that
    /// `local-map`, `prior` and `infer` take with `--poses`, header first.
    Trajectory {
        /// av2 (a sensor log folder, a folder of logs, a forecasting scenario) or nuscenes (a
        /// dataroot, every scene).
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        root: PathBuf,
        /// Every n-th pose of each trajectory (1: all).
        #[arg(long, default_value_t = 1)]
        every: usize,
    },
    /// Load a running server with simulated vehicles (open loop by default) and check that
    /// nothing acknowledged is lost (DIR/report.json, DIR/latency.png).
    Loadtest(Box<loadtest_args::LoadtestArgs>),
    /// Inspect ONNX model files.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
    /// Run HRMapNet (ONNX) at each pose with the server's priors; write predictions.json.
    Infer {
        /// The ONNX model (default: the committed trained weights, from the working
        /// directory).
        #[arg(long, default_value = hrmap_cli::commands::TRAINED_MODEL)]
        model: PathBuf,
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        #[arg(long)]
        poses: PathBuf,
        /// DIR with images.npy [Q,N_cam,3,H,W] (and optionally ego2img.npy); black images
        /// with the default rig when absent.
        #[arg(long)]
        images: Option<PathBuf>,
        /// Keep (instance, class) pairs scoring above this.
        #[arg(long, default_value_t = hrmap_client::onnx::DEFAULT_SCORE_THRESHOLD, allow_negative_numbers = true)]
        score_threshold: f32,
        /// cpu or cuda (CUDA falls back to CPU with the reason printed when it cannot run).
        #[arg(long, default_value = "cpu")]
        device: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write raw values of global pixels: uint8 `[3,H,W]`, element `[k, j-J0, i-I0]`.
    Region {
        /// The server's gRPC URL.
        #[arg(long, env = "HRMAP_SERVER", default_value = crate::args::DEFAULT_SERVER)]
        server: String,
        #[arg(long)]
        map: String,
        /// First pixel, `I0,J0` (may be negative).
        #[arg(long, allow_hyphen_values = true)]
        origin: String,
        /// Size in pixels, `W,H`.
        #[arg(long)]
        size: String,
        #[arg(long)]
        out: PathBuf,
    },
}
