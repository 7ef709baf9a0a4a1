//! The bridge node: one ROS 2 node (ros2-client over RustDDS) around one vehicle-library
//! client (the C ABI's, so a ROS 2 vehicle gets exactly what a C or C++ one gets).
//!
//! - Each pose message (`geometry_msgs/PoseStamped`, or `nav_msgs/Odometry` with
//!   [`PoseType::Odometry`]) is kept (the last [`POSE_HISTORY`], for matching rasters to
//!   poses) and, at most once per [`BridgeConfig::min_publish_interval`], the priors at that
//!   pose are read (the tile cache and its refresh rules) and published: one
//!   `nav_msgs/OccupancyGrid` per class on `{prior_prefix}/{divider,ped_crossing,boundary}` and
//!   the map version they were read at (`std_msgs/UInt64`) on `version_topic`, all stamped
//!   with the pose's stamp, in `map_frame`.
//! - Each perception raster (`sensor_msgs/Image`, [`crate::convert::raster_from`]) is
//!   uploaded at the kept pose nearest its stamp, if one is within
//!   [`BridgeConfig::max_pose_gap`] (else dropped with a warning), under the client's
//!   strategy, named `{vehicle_id}-{stamp_ns}` (a raster published twice is applied once).
//!
//! Subscriptions are best effort, depth 5 (they match reliable and best-effort publishers
//! alike); publications reliable and transient local, depth 1 (what RViz's map display asks
//! for, and a late subscriber gets the last grid).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use futures::{FutureExt, StreamExt};
use hrmap_c::client::hrmap_client;
use hrmap_c::options::Options;
use hrmap_core::{Pose2, CHANNEL_NAMES};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile,
};

use crate::convert::{grids_from, pose2_from, raster_from};
use crate::msgs::{Header, Image, OccupancyGrid, Odometry, PoseStamped, UInt64};
use crate::Error;

/// Poses kept for matching rasters to them.
pub const POSE_HISTORY: usize = 256;

/// Which message the pose topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseType {
    /// `geometry_msgs/PoseStamped`.
    PoseStamped,
    /// `nav_msgs/Odometry` (its pose; the twist is not used).
    Odometry,
}

/// What the bridge connects to, listens to and publishes.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    /// The HRMap server (`http://` or `https://`).
    pub server: String,
    /// Token, TLS, upload strategy, refresh deadline.
    pub options: Options,
    /// The map read and written.
    pub map: String,
    /// The vehicle's id in its uploads.
    pub vehicle_id: String,
    /// The DDS domain (ROS_DOMAIN_ID).
    pub domain_id: u16,
    /// The node's name (in namespace `/`).
    pub node_name: String,
    /// The pose topic.
    pub pose_topic: String,
    /// Its message type.
    pub pose_type: PoseType,
    /// The perception raster topic.
    pub raster_topic: String,
    /// The grids go to `{prior_prefix}/{class}`.
    pub prior_prefix: String,
    /// The map version topic.
    pub version_topic: String,
    /// The frame of the grids (the map frame the poses are in).
    pub map_frame: String,
    /// A raster is uploaded at a kept pose at most this far from its stamp.
    pub max_pose_gap: Duration,
    /// Priors are published at most this often.
    pub min_publish_interval: Duration,
    /// On stop, how long to wait for queued uploads.
    pub flush_timeout: Duration,
}

impl BridgeConfig {
    /// The defaults around a server, map and vehicle: topics under `/hrmap`, frame `map`.
    pub fn new(server: &str, map: &str, vehicle_id: &str) -> Self {
        Self {
            server: server.into(),
            options: Options::basic(None, None),
            map: map.into(),
            vehicle_id: vehicle_id.into(),
            domain_id: 0,
            node_name: "hrmap_bridge".into(),
            pose_topic: "/hrmap/pose".into(),
            pose_type: PoseType::PoseStamped,
            raster_topic: "/hrmap/perception".into(),
            prior_prefix: "/hrmap/prior".into(),
            version_topic: "/hrmap/map_version".into(),
            map_frame: "map".into(),
            max_pose_gap: Duration::from_millis(100),
            min_publish_interval: Duration::from_millis(100),
            flush_timeout: Duration::from_secs(10),
        }
    }
}

/// What a bridge did, counted (logged when it stops).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Pose messages taken.
    pub poses: u64,
    /// Times the priors were published.
    pub published: u64,
    /// Rasters queued for upload.
    pub uploaded: u64,
    /// Messages dropped (bad content, no pose near a raster's stamp, a refused upload).
    pub dropped: u64,
}

fn name(topic: &str) -> Result<Name, Error> {
    Name::parse(topic).map_err(|e| Error::Message(format!("topic name '{topic}': {e:?}")))
}

fn ros(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Ros(format!("{what}: {e:?}"))
}

/// Runs the bridge until `stop` resolves, then flushes the uploads (at most
/// `flush_timeout`). Errors: the server cannot be reached (unless the options say lazy), a
/// topic name is malformed, DDS cannot start.
pub fn run(
    config: &BridgeConfig,
    stop: impl std::future::Future<Output = ()>,
) -> Result<BridgeStats, Error> {
    let client = hrmap_client::connect(&config.server, config.options.clone())
        .map_err(|f| Error::Message(format!("connecting to {}: {f}", config.server)))?;
    let context = Context::with_options(ContextOptions::new().domain_id(config.domain_id))
        .map_err(|e| ros("starting DDS", e))?;
    let mut node = context
        .new_node(
            NodeName::new("/", &config.node_name).map_err(|e| ros("node name", e))?,
            NodeOptions::new(),
        )
        .map_err(|e| ros("creating the node", e))?;
    let spinner = node.spinner().map_err(|e| ros("node spinner", e))?;
    std::thread::Builder::new()
        .name("hrmap-ros2-spin".into())
        .spawn(move || futures::executor::block_on(spinner.spin()))
        .map_err(|e| Error::Message(format!("starting the spinner thread: {e}")))?;

    let sub_qos = QosProfile::subscription_default().history(History::KeepLast { depth: 5 });
    let pub_qos = QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::DEFAULT,
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 });
    let topic = |node: &Node, t: &str, package: &str, ty: &str, qos: &QosProfile| {
        node.create_topic(&name(t)?, MessageTypeName::new(package, ty), qos)
            .map_err(|e| ros(&format!("topic {t}"), e))
    };
    let mut grids = Vec::new();
    for class in CHANNEL_NAMES {
        let t = topic(
            &node,
            &format!("{}/{class}", config.prior_prefix),
            "nav_msgs",
            "OccupancyGrid",
            &pub_qos,
        )?;
        grids.push(
            node.create_publisher::<OccupancyGrid>(&t, None)
                .map_err(|e| ros("grid publisher", e))?,
        );
    }
    let t = topic(&node, &config.version_topic, "std_msgs", "UInt64", &pub_qos)?;
    let version = node
        .create_publisher::<UInt64>(&t, None)
        .map_err(|e| ros("version publisher", e))?;
    let t = topic(
        &node,
        &config.raster_topic,
        "sensor_msgs",
        "Image",
        &sub_qos,
    )?;
    let images = node
        .create_subscription::<Image>(&t, None)
        .map_err(|e| ros("raster subscription", e))?;
    let (pose_sub, odom_sub) = match config.pose_type {
        PoseType::PoseStamped => {
            let t = topic(
                &node,
                &config.pose_topic,
                "geometry_msgs",
                "PoseStamped",
                &sub_qos,
            )?;
            let s = node
                .create_subscription::<PoseStamped>(&t, None)
                .map_err(|e| ros("pose subscription", e))?;
            (Some(s), None)
        }
        PoseType::Odometry => {
            let t = topic(&node, &config.pose_topic, "nav_msgs", "Odometry", &sub_qos)?;
            let s = node
                .create_subscription::<Odometry>(&t, None)
                .map_err(|e| ros("odometry subscription", e))?;
            (None, Some(s))
        }
    };
    tracing::info!(
        server = %config.server,
        map = %config.map,
        pose = %config.pose_topic,
        raster = %config.raster_topic,
        priors = %config.prior_prefix,
        "hrmap-ros2 bridge running"
    );

    let mut state = Bridge {
        config,
        client: &client,
        grids: &grids,
        version: &version,
        poses: VecDeque::with_capacity(POSE_HISTORY),
        last_publish: None,
        stats: BridgeStats::default(),
    };
    futures::executor::block_on(async {
        let poses = futures::stream::select(
            futures::stream::iter(pose_sub.as_ref())
                .flat_map(|s| s.async_stream().map(|m| m.map(|(p, _)| (p.header, p.pose)))),
            futures::stream::iter(odom_sub.as_ref()).flat_map(|s| {
                s.async_stream()
                    .map(|m| m.map(|(o, _)| (o.header, o.pose.pose)))
            }),
        )
        .fuse();
        let rasters = images.async_stream().fuse();
        futures::pin_mut!(poses, rasters);
        let stop = stop.fuse();
        futures::pin_mut!(stop);
        loop {
            futures::select! {
                p = poses.next() => match p {
                    Some(Ok((header, pose))) => state.pose(&header, &pose),
                    Some(Err(e)) => state.drop_with(&format!("a pose did not decode: {e:?}")),
                    None => break,
                },
                r = rasters.next() => match r {
                    Some(Ok((image, _))) => state.raster(&image),
                    Some(Err(e)) => state.drop_with(&format!("a raster did not decode: {e:?}")),
                    None => break,
                },
                () = stop => break,
            }
        }
    });
    let stats = state.stats;
    match client.flush(config.flush_timeout) {
        Ok(_) => tracing::info!(?stats, "hrmap-ros2 stopped; every upload acknowledged"),
        Err(f) => tracing::warn!(?stats, "hrmap-ros2 stopped: {f}"),
    }
    Ok(stats)
}

/// The bridge's state between messages.
struct Bridge<'a> {
    config: &'a BridgeConfig,
    client: &'a hrmap_client,
    grids: &'a [ros2_client::Publisher<OccupancyGrid>],
    version: &'a ros2_client::Publisher<UInt64>,
    poses: VecDeque<(i64, Pose2)>,
    last_publish: Option<Instant>,
    stats: BridgeStats,
}

impl Bridge<'_> {
    fn drop_with(&mut self, why: &str) {
        self.stats.dropped += 1;
        tracing::warn!("{why}");
    }

    fn pose(&mut self, header: &Header, pose: &crate::msgs::Pose) {
        let pose = match pose2_from(pose) {
            Ok(p) => p,
            Err(e) => return self.drop_with(&format!("pose dropped: {e}")),
        };
        self.stats.poses += 1;
        if self.poses.len() == POSE_HISTORY {
            self.poses.pop_front();
        }
        self.poses.push_back((header.stamp.to_ns(), pose));
        if self
            .last_publish
            .is_some_and(|t| t.elapsed() < self.config.min_publish_interval)
        {
            return;
        }
        self.last_publish = Some(Instant::now());
        let out = Header {
            stamp: header.stamp,
            frame_id: self.config.map_frame.clone(),
        };
        let read = self.client.read_priors(&self.config.map, &pose, |p| {
            grids_from(&p.local, &pose, &out)
        });
        let grids = match read {
            Ok((code, grids)) => {
                if code == hrmap_c::HRMAP_STALE {
                    tracing::warn!(
                        "priors from the cached tiles: the refresh did not answer in time"
                    );
                }
                grids
            }
            Err(f) => return self.drop_with(&format!("no priors at this pose: {f}")),
        };
        for (publisher, grid) in self.grids.iter().zip(grids) {
            if let Err(e) = publisher.publish(grid) {
                tracing::warn!("publishing a grid: {e:?}");
            }
        }
        let v = self.client.map_version(&self.config.map, &pose);
        if let Err(e) = self.version.publish(UInt64 { data: v }) {
            tracing::warn!("publishing the map version: {e:?}");
        }
        self.stats.published += 1;
    }

    fn raster(&mut self, image: &Image) {
        let raster = match raster_from(image) {
            Ok(r) => r,
            Err(e) => return self.drop_with(&format!("raster dropped: {e}")),
        };
        let stamp_ns = image.header.stamp.to_ns();
        let gap = |t: i64| t.abs_diff(stamp_ns);
        let Some(&(t, pose)) = self.poses.iter().min_by_key(|(t, _)| gap(*t)) else {
            return self.drop_with("raster dropped: no pose received yet");
        };
        if Duration::from_nanos(gap(t)) > self.config.max_pose_gap {
            return self.drop_with(&format!(
                "raster dropped: the nearest pose is {} ms from its stamp",
                gap(t) / 1_000_000
            ));
        }
        let c = self.config;
        let id = format!("{}-{stamp_ns}", c.vehicle_id);
        match self
            .client
            .upload_frame(&c.map, &c.vehicle_id, &id, stamp_ns, pose, &raster)
        {
            Ok(_) => self.stats.uploaded += 1,
            Err(f) => self.drop_with(&format!("raster not queued: {f}")),
        }
    }
}
