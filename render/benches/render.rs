//! Frames per second of the renderer (`cargo bench -p hrmap-render`, one core): the `tiny`
//! rig (2 x 64 x 128) and the nuScenes-size rig (6 x 480 x 800) under each preset, on a
//! city block: a four-lane road with dashed and double yellow dividers, curbs, drivable
//! area, a cross street and crossings on every approach (the preset's traffic on it).

use hrmap_core::{ElementClass, MapFrameElement, Pose2};
use hrmap_render::{Look, Paint, PaintBook, Renderer, Rig, Scene, SceneInput};

fn main() {
    divan::main();
}

fn block(look: &Look, rig: Rig) -> Renderer {
    let mut elements = Vec::new();
    let mut book = PaintBook::default();
    let mut line = |pts: Vec<[f64; 2]>, mark: &str, book: &mut PaintBook| {
        book.insert(&pts, Paint::from_av2(mark).unwrap());
        elements.push(MapFrameElement::new(ElementClass::Divider, pts));
    };
    for (a, b) in [(-200.0, -8.0), (8.0, 200.0)] {
        line(vec![[a, 0.0], [b, 0.0]], "DOUBLE_SOLID_YELLOW", &mut book);
        line(vec![[a, 3.5], [b, 3.5]], "DASHED_WHITE", &mut book);
        line(vec![[a, -3.5], [b, -3.5]], "DASHED_WHITE", &mut book);
        line(vec![[0.0, a], [0.0, b]], "DASHED_YELLOW", &mut book);
    }
    for (a, b) in [(-200.0, -7.0), (7.0, 200.0)] {
        for y in [-7.0, 7.0] {
            elements.push(MapFrameElement::new(
                ElementClass::Boundary,
                vec![[a, y], [b, y]],
            ));
            elements.push(MapFrameElement::new(
                ElementClass::Boundary,
                vec![[y, a], [y, b]],
            ));
        }
    }
    for x in [-12.0, 8.0] {
        elements.push(MapFrameElement::new(
            ElementClass::PedCrossing,
            vec![[x, -7.0], [x, 7.0], [x + 4.0, 7.0], [x + 4.0, -7.0]],
        ));
    }
    let drivable = vec![
        vec![[-200.0, -7.0], [200.0, -7.0], [200.0, 7.0], [-200.0, 7.0]],
        vec![[-7.0, -200.0], [7.0, -200.0], [7.0, 200.0], [-7.0, 200.0]],
    ];
    let scene = Scene::build(
        SceneInput {
            elements: &elements,
            drivable: &drivable,
            paint: &book,
        },
        look,
        1,
    )
    .unwrap();
    Renderer {
        scene,
        rig,
        look: look.clone(),
        seed: 1,
        threads: 1,
    }
}

#[divan::bench(args = ["clean", "urban", "hard"])]
fn tiny_rig_frame(bencher: divan::Bencher, preset: &str) {
    let r = block(&Look::preset(preset).unwrap(), Rig::tiny());
    let pose = Pose2::new(-30.0, -1.75, 0.05).unwrap();
    let mut key = 0u64;
    bencher.bench_local(|| {
        key += 1;
        r.frame(&pose, key)
    });
}

#[divan::bench(args = ["clean", "urban", "hard"], sample_count = 10, sample_size = 1)]
fn nuscenes_rig_frame(bencher: divan::Bencher, preset: &str) {
    let r = block(&Look::preset(preset).unwrap(), Rig::nuscenes());
    let pose = Pose2::new(-30.0, -1.75, 0.05).unwrap();
    let mut key = 0u64;
    bencher.bench_local(|| {
        key += 1;
        r.frame(&pose, key)
    });
}

/// The nuScenes-size rig with its six cameras on this machine's two cores.
#[divan::bench(args = ["urban"], sample_count = 10, sample_size = 1)]
fn nuscenes_rig_frame_2_threads(bencher: divan::Bencher, preset: &str) {
    let mut r = block(&Look::preset(preset).unwrap(), Rig::nuscenes());
    r.threads = 2;
    let pose = Pose2::new(-30.0, -1.75, 0.05).unwrap();
    let mut key = 0u64;
    bencher.bench_local(|| {
        key += 1;
        r.frame(&pose, key)
    });
}
