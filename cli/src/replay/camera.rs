//! The replay vehicles' camera (`--camera render:PRESET`): each frame is rendered at the
//! vehicle's true pose from the replay's own world (the changed one after a stale-map
//! change) with `hrmap-render`, through the rig that matches the model's contract.

use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_client::onnx::CameraFrame;
use hrmap_core::{MapFrameElement, Pose2};
use hrmap_render::noise::hash2;
use hrmap_render::{Look, PaintBook, Renderer, Rig, Scene, SceneInput};

use crate::error::{CliError, Result};

/// `--camera render:PRESET [--rig NAME]`: how the replay's cameras render.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraOptions {
    /// The look (a preset).
    pub look: Look,
    /// The rig's name (None: the one matching the model's contract).
    pub rig: Option<String>,
    /// The seed of the world's look and of every frame's conditions.
    pub seed: u64,
}

impl CameraOptions {
    /// Parses `render:PRESET` (`render` alone: the default preset, `urban`).
    pub fn parse(spec: &str, rig: Option<String>, seed: u64) -> Result<Self> {
        let preset = match spec.split_once(':') {
            Some(("render", preset)) => preset,
            None if spec == "render" => "urban",
            _ => {
                return Err(CliError::Config(format!(
                    "--camera {spec}: render:PRESET (presets {})",
                    hrmap_render::PRESET_NAMES.join(", ")
                )))
            }
        };
        Ok(Self {
            look: Look::preset(preset)?,
            rig,
            seed,
        })
    }

    /// The rig for a model taking `n` cameras of `h x w`: the named one, checked against
    /// the model (the error names both), or the one matching it.
    pub fn rig_for(&self, n: usize, h: usize, w: usize) -> Result<Rig> {
        match &self.rig {
            Some(name) => {
                let rig = Rig::by_name(name)?;
                rig.check_model(n, h, w)?;
                Ok(rig)
            }
            None => Ok(Rig::for_model(n, h, w)),
        }
    }
}

/// The world a camera draws: elements, drivable areas and paint.
#[derive(Debug, Clone)]
pub struct CameraWorld {
    /// Drivable areas, map frame.
    pub drivable: Arc<Vec<Vec<[f64; 2]>>>,
    /// The dividers' paint.
    pub paint: Arc<PaintBook>,
}

/// A scene of `elements` with the world's drivable areas and paint.
pub fn scene_of(
    elements: &[MapFrameElement],
    world: &CameraWorld,
    look: &Look,
    seed: u64,
) -> Result<Scene> {
    Ok(Scene::build(
        SceneInput {
            elements,
            drivable: &world.drivable,
            paint: &world.paint,
        },
        look,
        seed,
    )?)
}

/// One vehicle's camera: its renderer and the time it spent.
#[derive(Debug, Clone)]
pub struct VehicleCamera {
    renderer: Renderer,
    world: CameraWorld,
    /// Distinguishes this vehicle's frames from another's.
    vehicle_seed: u64,
    frames: u64,
    /// Time spent rendering.
    pub render_time: Duration,
}

impl VehicleCamera {
    /// A camera drawing `elements` through `rig`.
    pub fn new(
        elements: &[MapFrameElement],
        world: CameraWorld,
        options: &CameraOptions,
        rig: Rig,
        vehicle_seed: u64,
    ) -> Result<Self> {
        let scene = scene_of(elements, &world, &options.look, options.seed)?;
        Ok(Self {
            renderer: Renderer {
                scene,
                rig,
                look: options.look.clone(),
                seed: options.seed,
                threads: 1,
            },
            world,
            vehicle_seed,
            frames: 0,
            render_time: Duration::ZERO,
        })
    }

    /// From now on the camera sees `elements` (a stale-map replay's changed world).
    pub fn set_world(&mut self, elements: &[MapFrameElement]) -> Result<()> {
        let r = &self.renderer;
        self.renderer.scene = scene_of(elements, &self.world, &r.look, r.seed)?;
        Ok(())
    }

    /// The next frame, at the vehicle's true pose.
    pub fn frame(&mut self, true_pose: &Pose2) -> Result<CameraFrame> {
        let start = Instant::now();
        let key = hash2(self.vehicle_seed, self.frames);
        self.frames += 1;
        let f = self.renderer.frame(true_pose, key);
        let frame = CameraFrame::new(f.num_cams, f.height, f.width, f.images, f.ego2img)?;
        self.render_time += start.elapsed();
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::ElementClass;

    #[test]
    fn a_changed_world_is_what_the_camera_sees_next() {
        let source = crate::datasets::world::world_source(5).unwrap();
        let world = CameraWorld {
            drivable: source.drivable.clone(),
            paint: source.paint.clone(),
        };
        let options = CameraOptions::parse("render:clean", None, 1).unwrap();
        let pose = source.trajectories[0].poses[40].pose;
        let mut camera =
            VehicleCamera::new(&source.elements, world, &options, Rig::tiny(), 9).unwrap();
        let before = camera.frame(&pose).unwrap();
        let without: Vec<MapFrameElement> = source
            .elements
            .iter()
            .filter(|e| e.class != ElementClass::Divider)
            .cloned()
            .collect();
        camera.set_world(&without).unwrap();
        // Clean: no frame-to-frame variation, so only the world's change differs.
        let mut again = VehicleCamera::new(
            &source.elements,
            camera.world.clone(),
            &options,
            Rig::tiny(),
            9,
        )
        .unwrap();
        again.frames = 1;
        let unchanged = again.frame(&pose).unwrap();
        let after = camera.frame(&pose).unwrap();
        assert_eq!(before.images, unchanged.images, "clean frames repeat");
        assert_ne!(before.images, after.images, "the removed dividers are gone");
        assert!(camera.render_time > Duration::ZERO);
    }

    #[test]
    fn camera_specs_parse() {
        assert_eq!(
            CameraOptions::parse("render", None, 1).unwrap().look.name,
            "urban"
        );
        assert_eq!(
            CameraOptions::parse("render:hard", None, 1)
                .unwrap()
                .look
                .name,
            "hard"
        );
        for bad in ["lidar", "render:rainy", "render:"] {
            assert!(CameraOptions::parse(bad, None, 1).is_err(), "{bad}");
        }
        let o = CameraOptions::parse("render:urban", Some("nuscenes".into()), 1).unwrap();
        let e = o.rig_for(2, 64, 128).unwrap_err().to_string();
        assert!(
            e.contains("rig 'nuscenes'") && e.contains("the model takes 2 cameras"),
            "{e}"
        );
        assert_eq!(
            CameraOptions::parse("render", None, 1)
                .unwrap()
                .rig_for(2, 64, 128)
                .unwrap()
                .name,
            "tiny"
        );
    }
}
