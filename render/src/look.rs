//! The renderer's parameters (docs/DESIGN.md "Camera renderer"): what the world looks like
//! (paint widths, dashes, wear, surfaces) and what changes from frame to frame (traffic,
//! shadows, exposure, colour, fog, night, sensor noise), each a range a seed draws from.
//! Three named presets: `clean`, `urban` (the default), `hard`.

use crate::error::{RenderError, Result};

/// A closed range `[lo, hi]` drawn uniformly.
pub type Range = (f64, f64);

/// Every setting of the renderer.
#[derive(Debug, Clone, PartialEq)]
pub struct Look {
    /// The preset's name.
    pub name: String,
    /// Painted line width, metres (one draw per line).
    pub line_width_m: Range,
    /// Dash length, metres.
    pub dash_m: Range,
    /// Gap between dashes, metres.
    pub gap_m: Range,
    /// Fraction of each marking's length whose paint is worn away (pieces of 0.5-1.5 m).
    pub wear: Range,
    /// Brightness the remaining paint loses, 0 (fresh) to 1.
    pub fade: Range,
    /// Moving vehicles placed on the lanes within 45 m of the ego.
    pub vehicles: (usize, usize),
    /// Cars parked along the road boundaries within 45 m of the ego.
    pub parked: (usize, usize),
    /// Probability that a frame has direct sun (vehicles cast shadows).
    pub sun: f64,
    /// Fraction of the ground under the shade of trees and buildings (soft patches).
    pub shade: Range,
    /// Exposure gain.
    pub exposure: Range,
    /// Per-channel white balance gain deviation (each of R, G, B in `1 +- this`).
    pub white_balance: f64,
    /// Sensor noise standard deviation, in [0, 1] units.
    pub noise_sigma: Range,
    /// Probability of fog in a frame.
    pub fog: f64,
    /// Fog visibility (distance where contrast falls to 1/e), metres.
    pub fog_visibility_m: Range,
    /// Probability of night (headlights and sparse light; contrast falls with distance).
    pub night: f64,
}

/// The names [`Look::preset`] knows.
pub const PRESET_NAMES: [&str; 3] = ["clean", "urban", "hard"];

impl Look {
    /// `clean`: fresh paint, no traffic, even daylight, no noise.
    pub fn clean() -> Self {
        Self {
            name: "clean".into(),
            line_width_m: (0.12, 0.12),
            dash_m: (3.0, 3.0),
            gap_m: (6.0, 6.0),
            wear: (0.0, 0.0),
            fade: (0.0, 0.0),
            vehicles: (0, 0),
            parked: (0, 0),
            sun: 0.0,
            shade: (0.0, 0.0),
            exposure: (1.0, 1.0),
            white_balance: 0.0,
            noise_sigma: (0.0, 0.0),
            fog: 0.0,
            fog_visibility_m: (1000.0, 1000.0),
            night: 0.0,
        }
    }

    /// `urban` (the default): a city street by day: some traffic and parked cars, paint
    /// somewhat worn, sun and shade, exposure and colour that vary, mild noise.
    pub fn urban() -> Self {
        Self {
            name: "urban".into(),
            line_width_m: (0.10, 0.15),
            dash_m: (2.0, 4.0),
            gap_m: (4.0, 9.0),
            wear: (0.0, 0.25),
            fade: (0.0, 0.4),
            vehicles: (1, 6),
            parked: (0, 6),
            sun: 0.6,
            shade: (0.0, 0.3),
            exposure: (0.75, 1.25),
            white_balance: 0.08,
            noise_sigma: (0.005, 0.02),
            fog: 0.0,
            fog_visibility_m: (1000.0, 1000.0),
            night: 0.0,
        }
    }

    /// `hard`: dense traffic, badly worn paint, deep shade, wide exposure swings, strong
    /// noise; a third of the frames in fog, a quarter at night.
    pub fn hard() -> Self {
        Self {
            name: "hard".into(),
            line_width_m: (0.10, 0.15),
            dash_m: (1.5, 4.0),
            gap_m: (4.0, 10.0),
            wear: (0.2, 0.5),
            fade: (0.3, 0.7),
            vehicles: (4, 12),
            parked: (3, 10),
            sun: 0.7,
            shade: (0.2, 0.5),
            exposure: (0.5, 1.5),
            white_balance: 0.15,
            noise_sigma: (0.02, 0.05),
            fog: 0.33,
            fog_visibility_m: (15.0, 40.0),
            night: 0.25,
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "clean" => Ok(Self::clean()),
            "urban" => Ok(Self::urban()),
            "hard" => Ok(Self::hard()),
            other => Err(RenderError::Config(format!(
                "unknown preset '{other}' (expected {})",
                PRESET_NAMES.join(", ")
            ))),
        }
    }

    /// Checks the ranges (ordered, finite, within bounds).
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(RenderError::Config(format!("look '{}': {m}", self.name)));
        let ranges = [
            ("line_width_m", self.line_width_m, 0.02, 1.0),
            ("dash_m", self.dash_m, 0.2, 50.0),
            ("gap_m", self.gap_m, 0.2, 50.0),
            ("wear", self.wear, 0.0, 1.0),
            ("fade", self.fade, 0.0, 1.0),
            ("shade", self.shade, 0.0, 1.0),
            ("exposure", self.exposure, 0.05, 10.0),
            ("noise_sigma", self.noise_sigma, 0.0, 1.0),
            ("fog_visibility_m", self.fog_visibility_m, 1.0, 1e6),
        ];
        for (name, (lo, hi), min, max) in ranges {
            if !(lo.is_finite() && hi.is_finite() && min <= lo && lo <= hi && hi <= max) {
                return bad(format!(
                    "{name} ({lo}, {hi}) must satisfy {min} <= lo <= hi <= {max}"
                ));
            }
        }
        for (name, p) in [("sun", self.sun), ("fog", self.fog), ("night", self.night)] {
            if !(0.0..=1.0).contains(&p) {
                return bad(format!("{name} = {p} is not a probability"));
            }
        }
        if self.vehicles.0 > self.vehicles.1 || self.parked.0 > self.parked.1 {
            return bad("vehicle counts must be ordered ranges".into());
        }
        if !(0.0..=0.5).contains(&self.white_balance) {
            return bad(format!(
                "white_balance {} is not in [0, 0.5]",
                self.white_balance
            ));
        }
        Ok(())
    }
}

impl Default for Look {
    fn default() -> Self {
        Self::urban()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_unknown_names_refused() {
        for name in PRESET_NAMES {
            let look = Look::preset(name).unwrap();
            assert_eq!(look.name, name);
            look.validate().unwrap();
        }
        let e = Look::preset("rainy").unwrap_err().to_string();
        assert!(e.contains("unknown preset 'rainy'") && e.contains("clean, urban, hard"));
        let mut look = Look::urban();
        look.wear = (0.5, 0.2);
        assert!(look.validate().unwrap_err().to_string().contains("wear"));
    }
}
