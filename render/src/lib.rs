//! HRMap's camera renderer: what a vehicle's cameras would see of a location's road geometry
//! (painted dividers, zebra crossings, curbs, road and sidewalk surfaces), with the nuisances
//! that make real perception fail (vehicles that hide the ground, worn paint, shadows,
//! exposure and colour, fog, night, sensor noise). Pure and deterministic: the same scene,
//! rig, look, pose and seed give the same bytes. The replays' camera and the data-set writer
//! (`hrmap render`) both call it; the vehicle library does not depend on it.
//!
//! A [`Scene`] is built once per location from map-frame elements; [`render`] draws a
//! [`Frame`] (`[N_cam, 3, H, W]` RGB in [0, 1] and the rig's `ego2img`, the model contract's
//! inputs) at an ego pose. docs/DESIGN.md "Camera renderer" is the normative description.

mod error;
pub mod grid;
pub mod look;
pub mod noise;
mod occluders;
pub mod paint;
mod render;
pub mod rig;
pub mod scene;
mod shade;

pub use error::{RenderError, Result};
pub use look::{Look, PRESET_NAMES};
pub use occluders::{place_occluders, Occluder};
pub use paint::{Paint, PaintBook};
pub use render::{render, render_threads, Conditions, Frame, Renderer};
pub use rig::{Camera, Rig, RIG_NAMES};
pub use scene::{Scene, SceneInput};
