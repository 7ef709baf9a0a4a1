//! Generated worlds (`--dataset world`): a street network drawn from a seed, so training
//! data never needs the held-out real logs. A main road of straight and curved pieces
//! (1-4 lanes each way, 3.0-3.7 m lanes; a double solid yellow centre line, or a dashed
//! yellow one on a two-lane road; dashed white lines between lanes; curbs) crossed by 2-4
//! side streets at junctions, each approach with a zebra crossing; dividers and curbs stop
//! at the junctions. Two drives: the main road's right lane in each direction, a pose every
//! metre at 10 m/s.

use std::f64::consts::PI;
use std::sync::Arc;

use hrmap_core::{ElementClass, MapFrameElement, Pose2};
use hrmap_render::noise::Rng;
use hrmap_render::paint::{LinePair, Paint, PaintColor, Pattern};
use hrmap_render::PaintBook;

use crate::datasets::av2_poses::TimedPose;
use crate::datasets::trajectory::Trajectory;
use crate::error::Result;
use crate::replay::ReplaySource;

/// Station spacing of the centre line, metres.
const STEP_M: f64 = 1.0;

/// A centre line sampled every metre: points and headings.
struct Line {
    points: Vec<[f64; 2]>,
    yaw: Vec<f64>,
}

impl Line {
    fn at(&self, i: usize, offset_m: f64) -> [f64; 2] {
        let (s, c) = self.yaw[i].sin_cos();
        [
            self.points[i][0] - s * offset_m,
            self.points[i][1] + c * offset_m,
        ]
    }

    /// The polyline at `offset_m` to the left over stations `range`, in pieces that avoid
    /// every cut interval.
    fn pieces(&self, offset_m: f64, cuts: &[(f64, f64)]) -> Vec<Vec<[f64; 2]>> {
        let mut out = Vec::new();
        let mut cur = Vec::new();
        for i in 0..self.points.len() {
            let s = i as f64 * STEP_M;
            if cuts.iter().any(|&(a, b)| s > a && s < b) {
                if cur.len() >= 2 {
                    out.push(std::mem::take(&mut cur));
                }
                cur.clear();
            } else {
                cur.push(self.at(i, offset_m));
            }
        }
        if cur.len() >= 2 {
            out.push(cur);
        }
        out
    }
}

fn centre_line(rng: &mut Rng) -> (Line, Vec<usize>) {
    let (mut x, mut y, mut yaw) = (0.0, 0.0, rng.range(-PI, PI));
    let (mut points, mut yaws) = (vec![[x, y]], vec![yaw]);
    let mut straights = Vec::new();
    for piece in 0..6 {
        let straight = piece % 2 == 0 || rng.chance(0.3);
        let len = if straight {
            rng.range(70.0, 130.0)
        } else {
            rng.range(40.0, 110.0)
        };
        let curvature = if straight {
            0.0
        } else {
            let r = rng.range(80.0, 250.0);
            if rng.chance(0.5) {
                1.0 / r
            } else {
                -1.0 / r
            }
        };
        let start = points.len();
        for _ in 0..(len / STEP_M) as usize {
            yaw += curvature * STEP_M;
            x += yaw.cos() * STEP_M;
            y += yaw.sin() * STEP_M;
            points.push([x, y]);
            yaws.push(yaw);
        }
        if straight {
            straights.push((start + points.len()) / 2);
        }
    }
    (Line { points, yaw: yaws }, straights)
}

fn divider(
    elements: &mut Vec<MapFrameElement>,
    book: &mut PaintBook,
    pts: Vec<[f64; 2]>,
    paint: Paint,
) {
    book.insert(&pts, paint);
    elements.push(MapFrameElement::new(ElementClass::Divider, pts));
}

/// The dividers and curbs of a road of `lanes` each way along `line`, cut at `cuts`.
fn road(
    line: &Line,
    lanes: usize,
    lane_m: f64,
    cuts: &[(f64, f64)],
    elements: &mut Vec<MapFrameElement>,
    book: &mut PaintBook,
) {
    let centre = if lanes >= 2 {
        Paint {
            color: PaintColor::Yellow,
            lines: LinePair::Double(Pattern::Solid, Pattern::Solid),
        }
    } else {
        Paint::single(PaintColor::Yellow, Pattern::Dashed)
    };
    for p in line.pieces(0.0, cuts) {
        divider(elements, book, p, centre);
    }
    for k in 1..lanes {
        for side in [-1.0, 1.0] {
            for p in line.pieces(side * k as f64 * lane_m, cuts) {
                divider(
                    elements,
                    book,
                    p,
                    Paint::single(PaintColor::White, Pattern::Dashed),
                );
            }
        }
    }
    let half = lanes as f64 * lane_m;
    for side in [-1.0, 1.0] {
        for p in line.pieces(side * half, cuts) {
            elements.push(MapFrameElement::new(ElementClass::Boundary, p));
        }
    }
}

fn band(line: &Line, from: usize, to: usize, half_m: f64) -> Vec<[f64; 2]> {
    let mut poly: Vec<[f64; 2]> = (from..=to).map(|i| line.at(i, -half_m)).collect();
    poly.extend((from..=to).rev().map(|i| line.at(i, half_m)));
    poly
}

/// Where `line` crosses a road `box_half_m` wide each side of its station `centre_m`: the
/// stations its own dividers and curbs stop for (the junction box and a crossing
/// `crossing_m` wide on each approach, with 1 m and 0.5 m of space), and those two crossings,
/// spanning the `road_half_m` each side of `line`.
fn approaches(
    line: &Line,
    centre_m: f64,
    box_half_m: f64,
    crossing_m: f64,
    road_half_m: f64,
) -> ((f64, f64), [MapFrameElement; 2]) {
    let reach = box_half_m + crossing_m + 1.5;
    let crossing = |dir: f64| {
        let (a, b) = (
            centre_m + dir * (box_half_m + 1.0),
            centre_m + dir * (box_half_m + 1.0 + crossing_m),
        );
        let (ia, ib) = ((a / STEP_M) as usize, (b / STEP_M) as usize);
        let (lo, hi) = (ia.min(ib), ia.max(ib));
        MapFrameElement::new(
            ElementClass::PedCrossing,
            vec![
                line.at(lo, -road_half_m),
                line.at(lo, road_half_m),
                line.at(hi, road_half_m),
                line.at(hi, -road_half_m),
            ],
        )
    };
    (
        (centre_m - reach, centre_m + reach),
        [crossing(-1.0), crossing(1.0)],
    )
}

/// A generated world: its GT elements, drivable areas, paint and two drives.
pub fn world_source(seed: u64) -> Result<ReplaySource> {
    let mut rng = Rng::new(seed ^ 0x0077_6f72_6c64);
    let (main, straights) = centre_line(&mut rng);
    let lanes = rng.int(1, 4);
    let lane_m = rng.range(3.0, 3.7);
    let half = lanes as f64 * lane_m;
    let mut elements = Vec::new();
    let mut book = PaintBook::default();
    let mut drivable = vec![band(&main, 0, main.points.len() - 1, half)];
    let mut cuts = Vec::new();
    for &j in straights.iter().take(4) {
        let side_lanes = rng.int(1, 3);
        let side_lane_m = rng.range(3.0, 3.5);
        let side_half = side_lanes as f64 * side_lane_m;
        let s_j = j as f64 * STEP_M;
        let crossing_m = rng.range(3.0, 4.5);
        // The junction box plus the crossings on the main road's approaches.
        let (cut, crossings) = approaches(&main, s_j, side_half, crossing_m, half);
        cuts.push(cut);
        elements.extend(crossings);
        // The side street: straight across, 60 m each way of the main road.
        let c = main.points[j];
        let yaw = main.yaw[j] + PI / 2.0 + rng.range(-0.2, 0.2);
        let reach = 60.0;
        let n = (2.0 * reach / STEP_M) as usize;
        let side = Line {
            points: (0..=n)
                .map(|i| {
                    let t = i as f64 * STEP_M - reach;
                    [c[0] + yaw.cos() * t, c[1] + yaw.sin() * t]
                })
                .collect(),
            yaw: vec![yaw; n + 1],
        };
        let (side_cut, side_crossings) = approaches(&side, reach, half, crossing_m, side_half);
        road(
            &side,
            side_lanes,
            side_lane_m,
            &[side_cut],
            &mut elements,
            &mut book,
        );
        elements.extend(side_crossings);
        drivable.push(band(&side, 0, n, side_half));
    }
    road(&main, lanes, lane_m, &cuts, &mut elements, &mut book);
    // The two drives: the right lane each way.
    let lane_centre = (lanes as f64 - 0.5) * lane_m;
    let drive = |name: &str, forward: bool| {
        let m = main.points.len();
        let poses = (0..m)
            .map(|k| {
                let i = if forward { k } else { m - 1 - k };
                let (off, yaw) = if forward {
                    (-lane_centre, main.yaw[i])
                } else {
                    (lane_centre, main.yaw[i] + PI)
                };
                let p = main.at(i, off);
                let yaw = (yaw + PI).rem_euclid(2.0 * PI) - PI;
                TimedPose {
                    timestamp_ns: k as i64 * 100_000_000,
                    pose: Pose2::new(p[0], p[1], yaw).expect("a generated pose is in range"),
                }
            })
            .collect();
        Trajectory {
            name: name.to_owned(),
            poses,
        }
    };
    Ok(ReplaySource {
        description: format!(
            "generated world (seed {seed}): {:.0} m main road, {lanes} lane(s) each way, {} junctions",
            main.points.len() as f64 * STEP_M,
            cuts.len()
        ),
        elements: Arc::new(elements),
        trajectories: vec![drive("world-forward", true), drive("world-backward", false)],
        drivable: Arc::new(drivable),
        paint: Arc::new(book),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_is_the_same_for_a_seed_and_has_every_class() {
        let a = world_source(3).unwrap();
        let b = world_source(3).unwrap();
        assert_eq!(a.elements, b.elements);
        assert_ne!(a.elements, world_source(4).unwrap().elements);
        for class in ElementClass::ALL {
            assert!(a.elements.iter().any(|e| e.class == class), "{class}");
        }
        assert_eq!(a.trajectories.len(), 2);
        assert!(a.trajectories.iter().all(|t| t.length_m() > 300.0));
        assert!(!a.paint.is_empty() && !a.drivable.is_empty());
    }
}
