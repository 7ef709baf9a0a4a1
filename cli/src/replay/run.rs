//! Running a replay: N vehicles (tokio tasks, one real client each) drive the source's
//! trajectories against a server, the map is measured while they drive (checkpoints) and at
//! the end, and per-frame predictions are scored with Chamfer AP.
//!
//! Vehicle `v` drives trajectory `v mod T` (T trajectories); the vehicles that share a
//! trajectory start staggered evenly along it and wrap around, `traversals` times. On a tour
//! (`ReplayOptions::tour`) every vehicle drives all T trajectories one after another, starting
//! with trajectory `v mod T`: N vehicles then make N passes over the same roads.
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::{chamfer_ap, EvalFrame, Pose2, CHANNEL_NAMES};

use super::camera::CameraWorld;
use super::oracle::OraclePerception;
use super::regions::{measure, read_regions, regions};
use super::source::ReplaySource;
use crate::datasets::av2_poses::TimedPose as Pose2Timed;
use crate::error::{CliError, Result};
use crate::progress::Progress;
use hrmap_client::ClientError;

use super::adversary::{Adversary, AttackArea};
use super::change::{changed_areas, changed_centres, changed_world, recovery_passes, sees_change};
use super::metrics::IouCounts;
use super::options::PassPlan;
use super::options::{ReplayOptions, AP_THRESHOLDS_M};
use super::perception::ReplayPerception;
use super::regions::Region;
use super::report::{
    checkpoint, PassMeasure, ReplayAp, ReplayOutcome, ReplayReport, VehicleBytes, VehicleLoop,
};
use super::traversals::{PixelRecovery, PixelTraversals};
use super::vector_ap::{vector_ap, vectorize_regions};
use super::vehicle::{drive_vehicle, perception_for, Route, VehicleJob, VehicleRun};

/// A changed area has recovered once its IoU is within this of its level before the change.
pub const RECOVERY_TOLERANCE: f64 = 0.02;

/// Replays `source` (see the module docs).
pub async fn replay(source: ReplaySource, options: &ReplayOptions) -> Result<ReplayOutcome> {
    if options.vehicles == 0 || options.traversals == 0 || options.frame_interval_ns <= 0 {
        return Err(CliError::Config(
            "vehicles, traversals and the frame interval must be positive".into(),
        ));
    }
    options.noise.validate()?;
    // Every vehicle's perception first: a missing runtime or a broken model fails here,
    // before the map is created or anything uploaded.
    options.check_camera()?;
    let oracle = OraclePerception::new(source.elements.clone());
    let world = CameraWorld {
        drivable: source.drivable.clone(),
        paint: source.paint.clone(),
    };
    let perceptions = (0..options.vehicles)
        .map(|v| perception_for(v, options, &oracle, &world))
        .collect::<Result<Vec<_>>>()?;
    let trajectories: Vec<Arc<Vec<Pose2Timed>>> = source
        .trajectories
        .iter()
        .map(|t| Arc::new(t.subsampled(options.frame_interval_ns).poses))
        .filter(|p| !p.is_empty())
        .collect();
    if trajectories.is_empty() {
        return Err(CliError::Config("no trajectory has a pose".into()));
    }
    let n_traj = trajectories.len();
    let routes: Vec<Route> = (0..options.vehicles)
        .map(|v| {
            let t = v % n_traj;
            let sharing = (options.vehicles - t).div_ceil(n_traj);
            let legs = if options.tour { n_traj } else { 1 };
            (0..legs)
                .map(|k| {
                    let leg = &trajectories[(t + k) % n_traj];
                    (leg.clone(), (v / n_traj) * leg.len() / sharing)
                })
                .collect()
        })
        .collect();
    let all_poses = driven_poses(&trajectories, options);
    let regions = Arc::new(regions(&all_poses, &source.elements)?);

    let mut admin = crate::connect(&options.server).await?;
    let info = match admin.get_map(&options.map).await {
        Ok(info) => info,
        Err(ClientError::Status {
            code: tonic::Code::NotFound,
            ..
        }) => {
            admin
                .admin()
                .create_map(&options.map, &options.policy)
                .await?
        }
        Err(e) => return Err(e.into()),
    };
    let s_th = info.policy.params.s_th;
    let uploads_before = info.uploads;
    let run_id = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let traversals = options
        .passes
        .as_ref()
        .map_or(options.traversals, |p| p.passes);
    let total_frames: u64 = routes
        .iter()
        .flatten()
        .map(|(t, _)| (t.len() * traversals) as u64)
        .sum();
    let progress = Arc::new(Progress::new(
        "replay",
        "frames",
        total_frames,
        options.progress,
    ));

    // Checkpoints: measured by a monitor while the fleet drives.
    let done = Arc::new(AtomicBool::new(false));
    let start = Instant::now();
    let monitor = {
        let (done, server, map) = (done.clone(), options.server.clone(), options.map.clone());
        let shared = regions.clone();
        let step = (total_frames / options.checkpoints.max(1) as u64).max(1);
        let wanted = options.checkpoints;
        tokio::spawn(async move {
            let mut conn = crate::connect(&server).await?;
            let mut points = Vec::new();
            let mut next = step;
            while !done.load(Ordering::SeqCst) && points.len() < wanted {
                let uploads = conn
                    .get_map(&map)
                    .await?
                    .uploads
                    .saturating_sub(uploads_before);
                if uploads >= next {
                    let (m, _) = measure(&mut conn, &map, &shared, s_th, false).await?;
                    points.push(checkpoint(&m, uploads, start.elapsed().as_secs_f64()));
                    next = uploads + step;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Ok::<_, CliError>(points)
        })
    };

    let fleet = Fleet {
        routes: &routes,
        options,
        policy: info.policy,
        run_id,
        progress: progress.clone(),
    };
    let mut totals = FleetTotals::default();
    let mut passes = Vec::new();
    let mut changed_regions = None;
    let mut pixel_recovery = None;
    let mut failure = None;
    match &options.passes {
        None => {
            match fleet
                .drive(perceptions, &oracle, 0..options.traversals, None)
                .await
            {
                Ok((_, t)) => totals.add(t),
                Err(e) => failure = Some(e),
            }
        }
        Some(plan) => {
            let outcome = drive_passes(
                &fleet,
                plan,
                perceptions,
                &source,
                &trajectories,
                &regions,
                &mut admin,
                s_th,
            )
            .await;
            match outcome {
                Ok(o) => {
                    totals.add(o.totals);
                    passes = o.passes;
                    changed_regions = o.changed_regions;
                    pixel_recovery = o.pixel_recovery;
                }
                Err(e) => failure = Some(e),
            }
        }
    }
    let FleetTotals {
        frames,
        uploads,
        eval,
        eval_poses,
        per_vehicle,
        loop_s,
        render_s,
        inference_s,
    } = totals;
    let wall_s = start.elapsed().as_secs_f64();
    done.store(true, Ordering::SeqCst);
    progress.finish();
    let mut timeline = monitor.await.map_err(|source| CliError::Task {
        task: "the map monitor",
        source,
    })??;
    if let Some(e) = failure {
        return Err(e);
    }

    // After a change, the map is measured against the world the vehicles saw last.
    let gt = changed_regions.is_none().then(|| source.elements.clone());
    let regions: &[Region] = changed_regions.as_deref().unwrap_or(&regions);
    let (m, values) = measure(&mut admin, &options.map, regions, s_th, true).await?;
    timeline.push(checkpoint(&m, uploads, wall_s));
    let chamfer_ap = replay_ap(&eval)?;
    // The final map's vectors, once: drawn in vectors.png, and scored against every scored
    // frame (a changed world's frames differ by pass: each pass reports its own).
    let vectors = vectorize_regions(regions, &values, s_th)?;
    let vector_ap = match (&changed_regions, eval.is_empty()) {
        (None, false) => vector_ap(vectors.clone(), &eval, &eval_poses)?,
        _ => None,
    };
    let vehicle_loop = options.model.as_ref().map(|_| {
        let per_frame_ms = |s: f64| s * 1000.0 / frames.max(1) as f64;
        VehicleLoop {
            camera: options
                .camera
                .as_ref()
                .map(|c| format!("render:{}", c.look.name)),
            frames_per_s: frames as f64 / loop_s.max(1e-9),
            render_ms_per_frame: per_frame_ms(render_s),
            inference_ms_per_frame: per_frame_ms(inference_s),
            other_ms_per_frame: per_frame_ms((loop_s - render_s - inference_s).max(0.0)),
        }
    });
    let named = |a: [f64; 3]| -> BTreeMap<String, f64> {
        CHANNEL_NAMES
            .iter()
            .zip(a)
            .map(|(n, v)| ((*n).to_owned(), v))
            .collect()
    };
    let perception = match &options.model {
        Some(p) => format!("model:{}", p.display()),
        None if options.noise.is_oracle() => "oracle".to_owned(),
        None => "noisy".to_owned(),
    };
    let recovery_passes = options.passes.as_ref().and_then(|plan| {
        let k = plan.change_after?;
        let before = passes.get(k.checked_sub(1)?)?.changed_iou?;
        let after: Vec<f64> = passes[k..].iter().filter_map(|p| p.changed_iou).collect();
        recovery_passes(before, &after, RECOVERY_TOLERANCE)
    });
    let recovery_traversals = recovery_passes.and_then(|n| {
        let k = options.passes.as_ref()?.change_after?;
        passes.get(k + n - 1)?.changed_traversals
    });
    let upload_bytes: u64 = per_vehicle.iter().map(|b| b.upload_bytes).sum();
    let km_driven: f64 = per_vehicle.iter().map(|b| b.km_driven).sum();
    let report = ReplayReport {
        source: source.description.clone(),
        perception,
        miou: m.miou,
        iou: named(m.iou),
        precision: named(m.precision),
        recall: named(m.recall),
        frames,
        uploads,
        vehicles: options.vehicles,
        trajectories: n_traj,
        covered_pixels: m.covered_pixels,
        wall_s,
        uploads_per_s: uploads as f64 / wall_s.max(1e-9),
        upload_strategy: match options.strategy {
            hrmap_client::upload::UploadStrategy::EveryFrame => "every-frame",
            hrmap_client::upload::UploadStrategy::ReadOnly => "none",
            hrmap_client::upload::UploadStrategy::Compact(_) => "compact",
        }
        .to_owned(),
        upload_bytes,
        km_driven,
        kb_per_km: VehicleBytes::kb_per_km(upload_bytes, km_driven),
        per_vehicle,
        chamfer_ap,
        vector_ap,
        vehicle_loop,
        passes,
        recovery_passes,
        recovery_traversals,
        pixel_recovery,
        timeline,
    };
    // The picture: the largest region.
    let largest = (0..regions.len()).max_by_key(|&i| regions[i].covered_count());
    let picture = largest.and_then(|i| Some((regions[i].clone(), values.into_iter().nth(i)?)));
    Ok(ReplayOutcome {
        report,
        picture,
        s_th,
        gt,
        vectors,
    })
}

/// What every vehicle of a replay shares.
struct Fleet<'a> {
    routes: &'a [Route],
    options: &'a ReplayOptions,
    policy: hrmap_core::Policy,
    run_id: u128,
    progress: Arc<Progress>,
}

/// What the vehicles did, summed.
#[derive(Default)]
struct FleetTotals {
    frames: u64,
    uploads: u64,
    eval: Vec<EvalFrame>,
    /// The true pose of each scored frame (`eval`'s order).
    eval_poses: Vec<Pose2>,
    per_vehicle: Vec<VehicleBytes>,
    /// Drive-loop, render and inference time, summed over vehicles.
    loop_s: f64,
    render_s: f64,
    inference_s: f64,
}

impl FleetTotals {
    fn add(&mut self, other: FleetTotals) {
        self.frames += other.frames;
        self.uploads += other.uploads;
        self.eval.extend(other.eval);
        self.eval_poses.extend(other.eval_poses);
        self.loop_s += other.loop_s;
        self.render_s += other.render_s;
        self.inference_s += other.inference_s;
        for b in other.per_vehicle {
            match self.per_vehicle.iter_mut().find(|a| a.vehicle == b.vehicle) {
                Some(a) => {
                    a.upload_bytes += b.upload_bytes;
                    a.km_driven += b.km_driven;
                    a.kb_per_km = VehicleBytes::kb_per_km(a.upload_bytes, a.km_driven);
                }
                None => self.per_vehicle.push(b),
            }
        }
        self.per_vehicle.sort_by_key(|b| b.vehicle);
    }

    fn of_runs(runs: &[VehicleRun]) -> Self {
        let mut t = Self::default();
        for r in runs {
            t.frames += r.frames;
            t.uploads += r.uploads;
            t.loop_s += r.loop_time.as_secs_f64();
            t.render_s += r.render_time.as_secs_f64();
            t.inference_s += r.inference_time.as_secs_f64();
            t.per_vehicle.push(VehicleBytes {
                vehicle: r.v,
                upload_bytes: r.upload_bytes,
                km_driven: r.driven_m / 1000.0,
                kb_per_km: VehicleBytes::kb_per_km(r.upload_bytes, r.driven_m / 1000.0),
            });
        }
        t
    }
}

impl Fleet<'_> {
    /// Every vehicle (or only vehicle `only`) drives `traversals` of its route at once with
    /// its perception; returns the perceptions (to drive on with, in vehicle order) and the
    /// totals.
    async fn drive(
        &self,
        perceptions: Vec<ReplayPerception>,
        oracle: &OraclePerception,
        traversals: std::ops::Range<usize>,
        only: Option<usize>,
    ) -> Result<(Vec<ReplayPerception>, FleetTotals)> {
        let mut tasks = Vec::new();
        let mut parked: Vec<Option<ReplayPerception>> = Vec::new();
        for (v, (route, perception)) in self.routes.iter().zip(perceptions).enumerate() {
            if only.is_some_and(|o| o != v) {
                parked.push(Some(perception));
                continue;
            }
            parked.push(None);
            let job = self.job(v, perception, route, oracle, traversals.clone(), 1);
            tasks.push(tokio::spawn(drive_vehicle(job)));
        }
        let mut runs = Vec::new();
        let mut failure = None;
        for t in tasks {
            match t.await {
                Ok(Ok(r)) => runs.push(r),
                Ok(Err(e)) => failure = failure.or(Some(e)),
                Err(e) => {
                    failure = failure.or(Some(CliError::Task {
                        task: "a simulated vehicle",
                        source: e,
                    }))
                }
            }
        }
        if let Some(e) = failure {
            return Err(e);
        }
        let mut totals = FleetTotals::of_runs(&runs);
        let mut driven = runs.into_iter();
        let mut perceptions = Vec::with_capacity(parked.len());
        for slot in parked {
            match slot {
                Some(p) => perceptions.push(p),
                None => {
                    let r = driven.next().expect("one run per driven vehicle");
                    totals.eval.extend(r.eval);
                    totals.eval_poses.extend(r.eval_poses);
                    perceptions.push(r.perception);
                }
            }
        }
        Ok((perceptions, totals))
    }

    /// The adversary's pass: its route (the first vehicle's) driven `repeat` times as vehicle
    /// `vehicles` (one past the fleet's), in its own world.
    fn adversary_job(
        &self,
        adversary: &Adversary,
        perception: ReplayPerception,
        oracle: &OraclePerception,
        pass: usize,
    ) -> VehicleJob {
        let v = self.options.vehicles;
        self.job(
            v,
            perception,
            &self.routes[0],
            oracle,
            pass..pass + 1,
            adversary.repeat,
        )
    }

    /// Vehicle `v`'s job: `route`'s `traversals`, each driven `repeat` times.
    fn job(
        &self,
        v: usize,
        perception: ReplayPerception,
        route: &Route,
        oracle: &OraclePerception,
        traversals: std::ops::Range<usize>,
        repeat: usize,
    ) -> VehicleJob {
        VehicleJob {
            v,
            perception,
            route: route.clone(),
            traversals,
            oracle: oracle.clone(),
            options: self.options.clone(),
            policy: self.policy,
            run_id: self.run_id,
            progress: self.progress.clone(),
            repeat,
        }
    }
}

/// A pass plan's changed world: what the vehicles see after the change, its GT per region,
/// the changed area per region, and the vehicles whose drive sees that area.
struct Changed {
    oracle: OraclePerception,
    gts: Vec<Vec<u8>>,
    areas: Vec<Vec<bool>>,
    traversals_per_pass: usize,
}

/// A pass-by-pass replay: the fleet drives one traversal at a time, the map is measured after
/// each, and with a change the world changes after pass `change_after` (see
/// [`super::change`]).
#[allow(clippy::too_many_arguments)]
async fn drive_passes(
    fleet: &Fleet<'_>,
    plan: &PassPlan,
    mut perceptions: Vec<ReplayPerception>,
    source: &ReplaySource,
    trajectories: &[Arc<Vec<Pose2Timed>>],
    regions: &[Region],
    conn: &mut hrmap_client::MapConnection,
    s_th: u8,
) -> Result<PassesOutcome> {
    let before = OraclePerception::new(source.elements.clone());
    let changed = match plan.change_after {
        Some(_) => {
            let first: Vec<Pose2> = trajectories[0].iter().map(|p| p.pose).collect();
            let world = changed_world(&source.elements, &plan.changes, &first)?;
            let after =
                super::regions::regions(&driven_poses(trajectories, fleet.options), &world)?;
            if after.len() != regions.len() {
                return Err(CliError::Config(
                    "the changed world's regions differ from the world's".into(),
                ));
            }
            let gts: Vec<Vec<u8>> = after.into_iter().map(|r| r.gt).collect();
            let areas = changed_areas(regions, &gts).ok_or_else(|| {
                CliError::Config("--change changes nothing the vehicles see".into())
            })?;
            // The vehicles whose drive sees the change: each is a traversal of the changed
            // road in every pass after it.
            let centres = changed_centres(regions, &areas);
            let per_pass = fleet
                .routes
                .iter()
                .filter(|route| {
                    sees_change(
                        route
                            .iter()
                            .flat_map(|(leg, _)| leg.iter().map(|p| &p.pose)),
                        &centres,
                    )
                })
                .count();
            Some(Changed {
                oracle: OraclePerception::new(Arc::new(world)),
                gts,
                areas,
                traversals_per_pass: per_pass,
            })
        }
        None => None,
    };
    let routes: Vec<Vec<Pose2>> = fleet
        .routes
        .iter()
        .map(|route| {
            route
                .iter()
                .flat_map(|(leg, _)| leg.iter().map(|p| p.pose))
                .collect()
        })
        .collect();
    let mut tracker = changed
        .as_ref()
        .map(|c| PixelTraversals::new(regions, &c.gts, &routes));
    let mut adversary = match &plan.adversary {
        Some(a) => Some(AdversaryState::new(
            a,
            fleet,
            source,
            trajectories,
            regions,
            &routes,
        )?),
        None => None,
    };
    let mut traversals = 0;
    let mut totals = FleetTotals::default();
    let mut out = Vec::with_capacity(plan.passes);
    for pass in 0..plan.passes {
        let stale = plan.change_after.is_some_and(|k| pass >= k);
        let oracle = match (&changed, stale) {
            (Some(c), true) => &c.oracle,
            _ => &before,
        };
        if stale && plan.change_after == Some(pass) {
            for p in &mut perceptions {
                p.set_world(oracle)?;
            }
        }
        let adversary_drives = adversary
            .as_ref()
            .is_some_and(|a| pass + 1 >= a.spec.from_pass);
        let t = match (&mut tracker, &changed, stale) {
            // After a change, one vehicle at a time, the changed pixels read after each
            // traversal that sees them.
            (Some(tracker), Some(c), true) => {
                let mut t = FleetTotals::default();
                for v in 0..fleet.routes.len() {
                    let (back, one) = fleet
                        .drive(perceptions, oracle, pass..pass + 1, Some(v))
                        .await?;
                    perceptions = back;
                    t.add(one);
                    if tracker.sees(v) {
                        let values = read_regions(conn, &fleet.options.map, regions).await?;
                        tracker.after_traversal(v, &values, &c.gts, s_th);
                    }
                }
                t
            }
            _ if adversary_drives => {
                let a = adversary.as_mut().expect("adversary_drives");
                let perception = a.take_perception()?;
                let job = fleet.adversary_job(&a.spec, perception, &a.oracle, pass);
                let task = tokio::spawn(drive_vehicle(job));
                let fleet_pass = fleet.drive(perceptions, oracle, pass..pass + 1, None).await;
                let run = task.await.map_err(|source| CliError::Task {
                    task: "the adversarial vehicle",
                    source,
                })??;
                let (back, mut t) = fleet_pass?;
                perceptions = back;
                t.add(FleetTotals::of_runs(std::slice::from_ref(&run)));
                a.perception = Some(run.perception);
                t
            }
            _ => {
                let (back, t) = fleet
                    .drive(perceptions, oracle, pass..pass + 1, None)
                    .await?;
                perceptions = back;
                t
            }
        };
        let pass_ap = replay_ap(&t.eval)?;
        // The map against the world the vehicles now see, and over the changed area.
        let (mut all, mut area) = (IouCounts::default(), IouCounts::default());
        let values = read_regions(conn, &fleet.options.map, regions).await?;
        for (n, (r, values)) in regions.iter().zip(&values).enumerate() {
            let gt = match (&changed, stale) {
                (Some(c), true) => &c.gts[n],
                _ => &r.gt,
            };
            all.add(values, s_th, gt, &r.covered);
            if let Some(c) = &changed {
                area.add(values, s_th, gt, &c.areas[n]);
            }
        }
        if let (Some(tracker), true) = (&mut tracker, plan.change_after == Some(pass + 1)) {
            tracker.mark_before(regions, &values, s_th);
        }
        let m = all.finish();
        let pass_vector_ap = if t.eval.is_empty() {
            None
        } else {
            vector_ap(
                vectorize_regions(regions, &values, s_th)?,
                &t.eval,
                &t.eval_poses,
            )?
        };
        totals.add(t);
        let changed_traversals = match (&changed, stale) {
            (Some(c), true) => {
                traversals += c.traversals_per_pass;
                Some(traversals)
            }
            _ => None,
        };
        out.push(PassMeasure {
            pass: pass + 1,
            world: if stale { "changed" } else { "original" }.to_owned(),
            miou: m.miou,
            changed_iou: changed.as_ref().map(|_| pooled_iou(&area)),
            changed_traversals,
            chamfer_ap: pass_ap,
            vector_ap: pass_vector_ap,
            attack: adversary.as_ref().map(|a| {
                a.area
                    .measure(regions, &values, s_th, adversary_drives, pass + 1)
            }),
        });
    }
    let pixel_recovery = tracker.map(|t| t.summary());
    // The regions with the changed world's GT (what the final measurement compares with).
    let changed_regions = changed.map(|Changed { gts, .. }| {
        regions
            .iter()
            .zip(gts)
            .map(|(r, gt)| Region { gt, ..r.clone() })
            .collect()
    });
    Ok(PassesOutcome {
        totals,
        passes: out,
        changed_regions,
        pixel_recovery,
    })
}

/// What a pass-by-pass replay returns.
struct PassesOutcome {
    totals: FleetTotals,
    passes: Vec<PassMeasure>,
    /// With a change: the regions with the changed world's GT.
    changed_regions: Option<Vec<Region>>,
    pixel_recovery: Option<PixelRecovery>,
}

/// The adversarial vehicle of a replay: its SPEC, its world and perception, the area it
/// attacks.
struct AdversaryState {
    spec: Adversary,
    oracle: OraclePerception,
    /// Between passes (taken while it drives).
    perception: Option<ReplayPerception>,
    area: AttackArea,
}

impl AdversaryState {
    fn new(
        spec: &Adversary,
        fleet: &Fleet<'_>,
        source: &ReplaySource,
        trajectories: &[Arc<Vec<Pose2Timed>>],
        regions: &[Region],
        honest_routes: &[Vec<Pose2>],
    ) -> Result<Self> {
        let first: Vec<Pose2> = trajectories[0].iter().map(|p| p.pose).collect();
        let world = spec.world(&source.elements, &first)?;
        let lied = super::regions::regions(&driven_poses(trajectories, fleet.options), &world)?;
        if lied.len() != regions.len() {
            return Err(CliError::Config(
                "--adversary: its world's regions differ from the world's".into(),
            ));
        }
        let area = AttackArea::new(
            regions,
            lied.into_iter().map(|r| r.gt).collect(),
            honest_routes,
        )?;
        let oracle = OraclePerception::new(Arc::new(world));
        let camera_world = CameraWorld {
            drivable: source.drivable.clone(),
            paint: source.paint.clone(),
        };
        let perception = perception_for(
            fleet.options.vehicles,
            fleet.options,
            &oracle,
            &camera_world,
        )?;
        Ok(Self {
            spec: *spec,
            oracle,
            perception: Some(perception),
            area,
        })
    }

    fn take_perception(&mut self) -> Result<ReplayPerception> {
        self.perception
            .take()
            .ok_or_else(|| CliError::Config("the adversary's perception was lost".into()))
    }
}

/// The poses of every trajectory some vehicle drives (the regions' input: only those count
/// for the coverage).
fn driven_poses(trajectories: &[Arc<Vec<Pose2Timed>>], options: &ReplayOptions) -> Vec<Vec<Pose2>> {
    let driven = if options.tour {
        trajectories.len()
    } else {
        options.vehicles.min(trajectories.len())
    };
    trajectories
        .iter()
        .take(driven)
        .map(|t| t.iter().map(|p| p.pose).collect())
        .collect()
}

/// IoU over all three channels together (1 when neither map nor GT has a pixel).
fn pooled_iou(c: &IouCounts) -> f64 {
    let (inter, union): (u64, u64) = (c.inter.iter().sum(), c.union.iter().sum());
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Chamfer AP of scored frames (None without any).
pub(super) fn replay_ap(eval: &[EvalFrame]) -> Result<Option<ReplayAp>> {
    if eval.is_empty() {
        return Ok(None);
    }
    let r = chamfer_ap(eval, CHANNEL_NAMES.len(), &AP_THRESHOLDS_M)?;
    Ok(Some(ReplayAp {
        ap: CHANNEL_NAMES
            .iter()
            .zip(&r.ap)
            .map(|(name, row)| {
                (
                    (*name).to_owned(),
                    AP_THRESHOLDS_M
                        .iter()
                        .zip(row)
                        .map(|(t, ap)| (format!("{t:.1}"), *ap))
                        .collect(),
                )
            })
            .collect(),
        map: r.mean_ap,
        frames: eval.len(),
    }))
}
