//! The renderer's geometry against the rig's `ego2img`: a marking drawn at a known ego
//! position lands where `ego2img` projects it (to a fraction of a pixel, every camera of
//! every rig), a marking behind a camera or behind a vehicle is not drawn, and a seed gives
//! the same bytes every time.

use hrmap_core::{ElementClass, MapFrameElement, Pose2};
use hrmap_render::{
    render, Conditions, Look, Occluder, PaintBook, Renderer, Rig, Scene, SceneInput,
};

/// A clean look with 0.3 m wide lines (a marking 0.3 m long is a small blob).
fn blob_look() -> Look {
    Look {
        line_width_m: (0.3, 0.3),
        ..Look::clean()
    }
}

fn scene_with(points_map: &[[f64; 2]]) -> Scene {
    // A far-off line keeps the scene non-empty when there is no blob.
    let mut elements = vec![MapFrameElement::new(
        ElementClass::Divider,
        vec![[5000.0, 5000.0], [5001.0, 5000.0]],
    )];
    for p in points_map {
        elements.push(MapFrameElement::new(
            ElementClass::Divider,
            vec![[p[0] - 0.15, p[1]], [p[0] + 0.15, p[1]]],
        ));
    }
    let mut book = PaintBook::default();
    for e in &elements {
        book.insert(
            &e.points_map_m,
            hrmap_render::Paint::from_av2("SOLID_WHITE").unwrap(),
        );
    }
    Scene::build(
        SceneInput {
            elements: &elements,
            drivable: &[],
            paint: &book,
        },
        &blob_look(),
        7,
    )
    .unwrap()
}

/// Luminance difference of camera `k` between two frames, per pixel.
fn diff(a: &hrmap_render::Frame, b: &hrmap_render::Frame, k: usize) -> Vec<f64> {
    let plane = a.height * a.width;
    let (ia, ib) = (a.camera(k), b.camera(k));
    (0..plane)
        .map(|px| {
            (0..3)
                .map(|c| f64::from(ia[c * plane + px] - ib[c * plane + px]))
                .sum::<f64>()
        })
        .collect()
}

/// Per pixel of camera `k`, the fraction of it the marking covers: `(f - b) / (P - b)`,
/// `f` and `b` the luminance with and without it, `P` that of a fully covered pixel (the
/// brightest), so the texture under the marking does not weight the centroid.
fn coverage(f: &hrmap_render::Frame, b: &hrmap_render::Frame, k: usize) -> Vec<f64> {
    let plane = f.height * f.width;
    let lum = |img: &[f32], px: usize| (0..3).map(|c| f64::from(img[c * plane + px])).sum::<f64>();
    let (fi, bi) = (f.camera(k), b.camera(k));
    let d = diff(f, b, k);
    let full = (0..plane)
        .filter(|&px| d[px] > 1e-6)
        .map(|px| lum(fi, px))
        .fold(f64::NEG_INFINITY, f64::max);
    (0..plane)
        .map(|px| {
            if d[px] <= 1e-6 {
                0.0
            } else {
                let b = lum(bi, px);
                ((lum(fi, px) - b) / (full - b)).clamp(0.0, 1.0)
            }
        })
        .collect()
}

fn centroid(d: &[f64], width: usize) -> Option<[f64; 2]> {
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for (px, &w) in d.iter().enumerate() {
        if w > 1e-6 {
            // Pixel i covers [i, i+1): its centre is i + 0.5.
            sw += w;
            su += w * ((px % width) as f64 + 0.5);
            sv += w * ((px / width) as f64 + 0.5);
        }
    }
    (sw > 0.0).then(|| [su / sw, sv / sw])
}

#[test]
fn a_marking_lands_where_ego2img_projects_it_in_every_camera_of_every_rig() {
    // The ego at an arbitrary map pose: the renderer must apply it exactly.
    let pose = Pose2::new(-31.0, 12.5, 0.7).unwrap();
    for mut rig in [
        Rig::tiny(),
        Rig::by_name("ring:6:64x128").unwrap(),
        Rig::nuscenes(),
    ] {
        // Fine sampling, so the measured centroid is the image's, not the samples'.
        rig.supersample = 4;
        let empty = scene_with(&[]);
        let background = render(&empty, &rig, &pose, &Conditions::clear());
        let mut checked = 0;
        let mut worst: f64 = 0.0;
        for (k, cam) in rig.cameras.iter().enumerate() {
            // A ground point ahead of this camera, a little to its side.
            let (s, c) = cam.yaw_rad.sin_cos();
            let ego = [
                cam.position_ego_m[0] + 5.0 * c - 1.0 * s,
                cam.position_ego_m[1] + 5.0 * s + 1.0 * c,
            ];
            let (mx, my) = pose.ego_to_map(ego[0], ego[1]);
            let scene = scene_with(&[[mx, my]]);
            let frame = render(&scene, &rig, &pose, &Conditions::clear());
            // ego2img as the frame carries it (f32, what the model receives).
            let m = &frame.ego2img[k * 16..(k + 1) * 16];
            let h = |r: usize| {
                f64::from(m[r * 4]) * ego[0]
                    + f64::from(m[r * 4 + 1]) * ego[1]
                    + f64::from(m[r * 4 + 3])
            };
            let (u, v) = (h(0) / h(2), h(1) / h(2));
            assert!(cam.contains(u, v), "{}: ({u}, {v}) is outside", cam.name);
            // Where the blob's image has its centroid: the blob's ground points projected
            // with ego2img, weighted by the image area each covers (perspective draws the
            // near half larger, so this differs from the centre's projection).
            let proj = |x: f64, y: f64| {
                let g = |r: usize| {
                    f64::from(m[r * 4]) * x + f64::from(m[r * 4 + 1]) * y + f64::from(m[r * 4 + 3])
                };
                [g(0) / g(2), g(1) / g(2)]
            };
            let (sin, cos) = pose.yaw_rad.sin_cos();
            let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
            let step = 0.005;
            for i in -60..=60 {
                for j in -30..=30 {
                    // Map-frame offsets from the blob's centre (a capsule along map x).
                    let (dx, dy) = (i as f64 * step, j as f64 * step);
                    let along = (dx.abs() - 0.15).max(0.0);
                    if along.hypot(dy) > 0.15 {
                        continue;
                    }
                    // Map offset to ego offset.
                    let (ex, ey) = (dx * cos + dy * sin, -dx * sin + dy * cos);
                    let (x, y) = (ego[0] + ex, ego[1] + ey);
                    let p0 = proj(x, y);
                    let (px, py) = (proj(x + 1e-4, y), proj(x, y + 1e-4));
                    let jac = ((px[0] - p0[0]) * (py[1] - p0[1])
                        - (px[1] - p0[1]) * (py[0] - p0[0]))
                        .abs();
                    sw += jac;
                    su += jac * p0[0];
                    sv += jac * p0[1];
                }
            }
            let (u, v) = (su / sw, sv / sw);
            let got = centroid(&coverage(&frame, &background, k), frame.width)
                .unwrap_or_else(|| panic!("{} {}: the marking was not drawn", rig.name, cam.name));
            let err = (got[0] - u).hypot(got[1] - v);
            assert!(
                err < 0.1,
                "{} {}: drawn at {got:?}, ego2img puts its centroid at ({u:.3}, {v:.3}): {err:.3} px off",
                rig.name,
                cam.name
            );
            // Every camera that cannot see the point (behind it, or outside its image)
            // draws nothing of it.
            for (j, other) in rig.cameras.iter().enumerate() {
                let visible = other
                    .project([ego[0], ego[1], 0.0])
                    .is_some_and(|[u, v, _]| {
                        u > -3.0
                            && v > -3.0
                            && u < other.width as f64 + 3.0
                            && v < other.height as f64 + 3.0
                    });
                if !visible {
                    let d = diff(&frame, &background, j);
                    assert!(
                        d.iter().all(|&x| x == 0.0),
                        "{} {} drew a point it cannot see",
                        rig.name,
                        other.name
                    );
                }
            }
            worst = worst.max(err);
            checked += 1;
        }
        assert_eq!(checked, rig.cameras.len());
        eprintln!("{}: worst centroid error {worst:.4} px", rig.name);
    }
}

#[test]
fn a_marking_behind_the_camera_or_a_vehicle_is_not_drawn() {
    let rig = Rig::tiny();
    let pose = Pose2::new(0.0, 0.0, 0.0).unwrap();
    let empty = scene_with(&[]);
    let background = render(&empty, &rig, &pose, &Conditions::clear());
    // Behind the forward camera: only the backward one sees it.
    let behind = scene_with(&[[-9.0, 0.5]]);
    let f = render(&behind, &rig, &pose, &Conditions::clear());
    assert!(diff(&f, &background, 0).iter().all(|&x| x == 0.0));
    assert!(diff(&f, &background, 1).iter().any(|&x| x > 0.05));
    // A van between the forward camera and a marking 12 m ahead hides it.
    let ahead = scene_with(&[[12.0, 0.0]]);
    let van = Conditions {
        occluders: vec![Occluder {
            centre_map_m: [7.0, 0.0],
            yaw_rad: 0.0,
            length_m: 4.5,
            width_m: 1.8,
            height_m: 1.5,
            rgb: [0.5, 0.1, 0.1],
        }],
        ..Conditions::clear()
    };
    let seen = render(&ahead, &rig, &pose, &Conditions::clear());
    assert!(
        diff(&seen, &background, 0).iter().any(|&x| x > 0.05),
        "without the van it is drawn"
    );
    let hidden = render(&ahead, &rig, &pose, &van);
    let van_only = render(&empty, &rig, &pose, &van);
    assert!(
        diff(&hidden, &van_only, 0).iter().all(|&x| x == 0.0),
        "the van hides it"
    );
    assert!(
        diff(&van_only, &background, 0)
            .iter()
            .any(|&x| x.abs() > 0.05),
        "the van is drawn"
    );
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let elements = vec![
        MapFrameElement::new(ElementClass::Divider, vec![[-50.0, 0.0], [50.0, 0.0]]),
        MapFrameElement::new(ElementClass::Boundary, vec![[-50.0, 7.0], [50.0, 7.0]]),
        MapFrameElement::new(ElementClass::Boundary, vec![[-50.0, -7.0], [50.0, -7.0]]),
        MapFrameElement::new(
            ElementClass::PedCrossing,
            vec![[10.0, -7.0], [10.0, 7.0], [14.0, 7.0], [14.0, -7.0]],
        ),
    ];
    let drivable = vec![vec![[-50.0, -7.0], [50.0, -7.0], [50.0, 7.0], [-50.0, 7.0]]];
    let book = PaintBook::default();
    let make = |seed: u64| {
        let look = Look::hard();
        Renderer {
            scene: Scene::build(
                SceneInput {
                    elements: &elements,
                    drivable: &drivable,
                    paint: &book,
                },
                &look,
                seed,
            )
            .unwrap(),
            rig: Rig::tiny(),
            look,
            seed,
            threads: 1,
        }
    };
    let pose = Pose2::new(0.0, -1.75, 0.0).unwrap();
    let a = make(11).frame(&pose, 5).images_u8();
    assert_eq!(a, make(11).frame(&pose, 5).images_u8());
    let threaded = Renderer {
        threads: 2,
        ..make(11)
    };
    assert_eq!(
        a,
        threaded.frame(&pose, 5).images_u8(),
        "threads change nothing"
    );
    assert_ne!(a, make(12).frame(&pose, 5).images_u8());
    assert_ne!(a, make(11).frame(&pose, 6).images_u8());
}
