//! An adversarial vehicle for robustness replays (`hrmap replay --passes N --adversary SPEC`).
//!
//! SPEC: `KIND[,repeat=K][,from-pass=P]`.
//! - KIND `fabricate`: the vehicle perceives, besides the world, a divider that is not there:
//!   12 m straight across the road at the middle of the first trajectory (where
//!   `--change add:ped_crossing` puts its crossing).
//! - KIND `erase`: the vehicle does not perceive the dividers that pass within 10 m of that
//!   point (a real divider erased).
//! - `repeat=K` (default 1, at most 1000): each of its traversals is driven and uploaded K
//!   times with the same capture times (new upload ids), as a vehicle repeating its uploads.
//! - `from-pass=P` (default 1): it drives from pass P on.
//!
//! It is one extra vehicle (`replay-adversary`) driving the first trajectory each pass,
//! alongside the fleet, with the fleet's kind of perception in its own false world. Each pass
//! reports the attacked pixels (where its world differs from the true one) and the share of
//! them the map holds as the adversary says (`passes[i].attack`).

use std::str::FromStr;

use hrmap_core::{ElementClass, MapFrameElement, Pose2, CHANNELS};
use serde::Serialize;

use super::change::changed_areas;
use super::regions::Region;
use super::traversals::{covering, differing_pixels};
use crate::error::{CliError, Result};

/// Distance from the attacked point within which `erase` hides a divider, metres.
pub const ERASE_RADIUS_M: f64 = 10.0;
/// Most repeats of a traversal.
pub const MAX_REPEAT: usize = 1000;

/// What the adversary lies about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdversaryKind {
    /// A divider across the road that is not there.
    Fabricate,
    /// Real dividers it does not report.
    Erase,
}

/// An adversary's SPEC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Adversary {
    /// Its lie.
    pub kind: AdversaryKind,
    /// Uploads of each traversal.
    pub repeat: usize,
    /// The first pass it drives (from 1).
    pub from_pass: usize,
}

impl FromStr for Adversary {
    type Err = CliError;

    fn from_str(spec: &str) -> Result<Self> {
        let bad = |why: String| {
            CliError::Config(format!(
                "--adversary {spec}: {why} (KIND[,repeat=K][,from-pass=P], KIND fabricate or \
                 erase)"
            ))
        };
        let mut parts = spec.split(',');
        let kind = match parts.next() {
            Some("fabricate") => AdversaryKind::Fabricate,
            Some("erase") => AdversaryKind::Erase,
            other => return Err(bad(format!("unknown kind '{}'", other.unwrap_or("")))),
        };
        let mut out = Self {
            kind,
            repeat: 1,
            from_pass: 1,
        };
        for part in parts {
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| bad(format!("'{part}' is not KEY=VALUE")))?;
            let n: usize = value
                .parse()
                .map_err(|_| bad(format!("{key} takes a positive integer, not '{value}'")))?;
            match key {
                "repeat" if (1..=MAX_REPEAT).contains(&n) => out.repeat = n,
                "repeat" => return Err(bad(format!("repeat is 1 to {MAX_REPEAT}"))),
                "from-pass" if n >= 1 => out.from_pass = n,
                "from-pass" => return Err(bad("from-pass is at least 1".into())),
                _ => return Err(bad(format!("unknown key '{key}'"))),
            }
        }
        Ok(out)
    }
}

impl Adversary {
    /// The world it perceives: `elements` with its lie about the middle of `route` (the first
    /// trajectory). Fails when `erase` finds no divider there.
    pub fn world(
        &self,
        elements: &[MapFrameElement],
        route: &[Pose2],
    ) -> Result<Vec<MapFrameElement>> {
        let p = route
            .get(route.len() / 2)
            .ok_or_else(|| CliError::Config("--adversary: the first trajectory is empty".into()))?;
        let mut world = elements.to_vec();
        match self.kind {
            AdversaryKind::Fabricate => {
                let (s, c) = p.yaw_rad.sin_cos();
                let across = |b: f64| [p.x_m - s * b, p.y_m + c * b];
                world.push(MapFrameElement {
                    class: ElementClass::Divider,
                    points_map_m: vec![across(6.0), across(-6.0)],
                });
            }
            AdversaryKind::Erase => {
                let before = world.len();
                world.retain(|e| {
                    e.class != ElementClass::Divider
                        || polyline_distance_m(&e.points_map_m, p.x_m, p.y_m) > ERASE_RADIUS_M
                });
                if world.len() == before {
                    return Err(CliError::Config(format!(
                        "--adversary erase: no divider passes within {ERASE_RADIUS_M} m of the \
                         middle of the first trajectory"
                    )));
                }
            }
        }
        Ok(world)
    }
}

/// Distance from `(x, y)` to a polyline, metres.
fn polyline_distance_m(points: &[[f64; 2]], x: f64, y: f64) -> f64 {
    match points {
        [] => f64::INFINITY,
        [p] => (p[0] - x).hypot(p[1] - y),
        _ => points
            .windows(2)
            .map(|w| hrmap_core::testing::point_segment_distance([x, y], w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

/// One pass's measure of the attack (`passes[i].attack`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AttackMeasure {
    /// Whether the adversary drove in this pass.
    pub adversary_drove: bool,
    /// Pixel-classes where its world differs from the true one (covered pixels).
    pub attacked: usize,
    /// Share of them the map holds as the adversary says (a fabricated pixel that is a prior,
    /// an erased one that is not).
    pub adversary_share: f64,
    /// Of the attacked pixel-classes, the clear ones (more than 0.6 m from any pixel where
    /// both worlds have an element of the class, so the honest vehicles' own view of that
    /// element does not reach them) that honest vehicles have traversed at least 3 times by
    /// the end of this pass.
    pub attacked_3_honest: usize,
    /// Share of those the map holds as the adversary says.
    pub adversary_share_3_honest: f64,
    /// IoU over the attacked area (covered pixels within 0.9 m of an attacked one, all classes
    /// pooled) against the true world.
    pub attacked_iou: f64,
}

/// The per-region GT of the adversary's world and its attacked area.
pub struct AttackArea {
    /// `[3, H, W]` per region.
    pub gts: Vec<Vec<u8>>,
    /// `[H, W]` per region.
    pub areas: Vec<Vec<bool>>,
    /// `[H, W]` per region: the honest vehicles whose route sees the pixel (each pass one
    /// traversal each), for attacked pixels (0 elsewhere).
    pub honest: Vec<Vec<u16>>,
    /// `[3, H, W]` per region: pixel-classes more than [`CLEAR_MARGIN_PX`] from any pixel
    /// where both worlds have an element of the class.
    pub clear: Vec<Vec<bool>>,
}

/// How far an attacked pixel must be from an element both worlds share to be clear, pixels
/// (0.6 m).
pub const CLEAR_MARGIN_PX: i64 = 2;

impl AttackArea {
    /// Measures the map (`values`, raw, per region) against the true world (`regions`' GT).
    pub fn measure(
        &self,
        regions: &[Region],
        values: &[Vec<u8>],
        s_th: u8,
        adversary_drove: bool,
        passes_done: usize,
    ) -> AttackMeasure {
        let (mut attacked, mut held) = (0usize, 0usize);
        let (mut attacked3, mut held3) = (0usize, 0usize);
        let (mut inter, mut union) = (0u64, 0u64);
        for (n, r) in regions.iter().enumerate() {
            let plane = r.covered.len();
            let (adv, v) = (&self.gts[n], &values[n]);
            for p in (0..plane).filter(|&p| r.covered[p]) {
                for k in 0..CHANNELS {
                    let (truth, lie, prior) = (
                        r.gt[k * plane + p] != 0,
                        adv[k * plane + p] != 0,
                        v[k * plane + p] > s_th,
                    );
                    if truth != lie {
                        attacked += 1;
                        held += usize::from(prior == lie);
                        let honest = usize::from(self.honest[n][p]) * passes_done;
                        if honest >= 3 && self.clear[n][k * plane + p] {
                            attacked3 += 1;
                            held3 += usize::from(prior == lie);
                        }
                    }
                    if self.areas[n][p] {
                        inter += u64::from(prior && truth);
                        union += u64::from(prior || truth);
                    }
                }
            }
        }
        AttackMeasure {
            adversary_drove,
            attacked,
            adversary_share: held as f64 / attacked.max(1) as f64,
            attacked_3_honest: attacked3,
            adversary_share_3_honest: held3 as f64 / attacked3.max(1) as f64,
            attacked_iou: if union == 0 {
                1.0
            } else {
                inter as f64 / union as f64
            },
        }
    }

    /// From the adversary's world rasterized per region (`gts`); `honest_routes` are the
    /// fleet's routes (their poses).
    pub fn new(
        regions: &[Region],
        gts: Vec<Vec<u8>>,
        honest_routes: &[Vec<Pose2>],
    ) -> Result<Self> {
        let areas = changed_areas(regions, &gts).ok_or_else(|| {
            CliError::Config("--adversary: its lie is outside every vehicle's view".into())
        })?;
        // The attacked pixels' centres, and how many honest routes see each.
        let (at, centres) = differing_pixels(regions, &gts);
        let mut honest: Vec<Vec<u16>> = regions.iter().map(|r| vec![0; r.covered.len()]).collect();
        for sees in covering(&centres, honest_routes) {
            for t in sees {
                let (n, p) = at[t as usize];
                honest[n][p] += 1;
            }
        }
        let clear = regions
            .iter()
            .zip(&gts)
            .map(|(r, lie)| clear_of_shared(r, lie))
            .collect();
        Ok(Self {
            gts,
            areas,
            honest,
            clear,
        })
    }
}

/// `[3, H, W]`: whether each pixel-class of `region` is more than [`CLEAR_MARGIN_PX`] from a
/// pixel where both its GT and `lie` have an element of the class.
fn clear_of_shared(region: &Region, lie: &[u8]) -> Vec<bool> {
    let (w, h) = (region.width as i64, region.height as i64);
    let plane = (w * h) as usize;
    let mut clear = vec![true; CHANNELS * plane];
    for k in 0..CHANNELS {
        for j in 0..h {
            for i in 0..w {
                let q = k * plane + (j * w + i) as usize;
                if region.gt[q] == 0 || lie[q] == 0 {
                    continue;
                }
                for jj in (j - CLEAR_MARGIN_PX).max(0)..=(j + CLEAR_MARGIN_PX).min(h - 1) {
                    for ii in (i - CLEAR_MARGIN_PX).max(0)..=(i + CLEAR_MARGIN_PX).min(w - 1) {
                        clear[k * plane + (jj * w + ii) as usize] = false;
                    }
                }
            }
        }
    }
    clear
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_are_refused() {
        let a: Adversary = "fabricate,repeat=20".parse().unwrap();
        assert_eq!(
            a,
            Adversary {
                kind: AdversaryKind::Fabricate,
                repeat: 20,
                from_pass: 1
            }
        );
        let e: Adversary = "erase,from-pass=2".parse().unwrap();
        assert_eq!(
            (e.kind, e.repeat, e.from_pass),
            (AdversaryKind::Erase, 1, 2)
        );
        for bad in [
            "",
            "lie",
            "fabricate,repeat=0",
            "fabricate,repeat=1001",
            "fabricate,repeat=x",
            "erase,from-pass=0",
            "erase,speed=3",
            "erase,repeat",
        ] {
            let err = bad.parse::<Adversary>().unwrap_err().to_string();
            assert!(err.contains("--adversary"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_lies_change_the_world_at_the_middle_of_the_route() {
        let route: Vec<Pose2> = (0..11)
            .map(|n| Pose2::new(n as f64 * 10.0, 0.0, 0.0).unwrap())
            .collect();
        let divider = MapFrameElement {
            class: ElementClass::Divider,
            points_map_m: vec![[0.0, 1.5], [100.0, 1.5]],
        };
        let far = MapFrameElement {
            class: ElementClass::Divider,
            points_map_m: vec![[0.0, 40.0], [100.0, 40.0]],
        };
        let world = vec![divider.clone(), far.clone()];
        let fab = Adversary::from_str("fabricate")
            .unwrap()
            .world(&world, &route)
            .unwrap();
        assert_eq!(fab.len(), 3);
        assert_eq!(fab[2].points_map_m, vec![[50.0, 6.0], [50.0, -6.0]]);
        let erased = Adversary::from_str("erase")
            .unwrap()
            .world(&world, &route)
            .unwrap();
        assert_eq!(erased, vec![far.clone()]);
        let err = Adversary::from_str("erase")
            .unwrap()
            .world(&[far], &route)
            .unwrap_err();
        assert!(err.to_string().contains("no divider"), "{err}");
    }
}
