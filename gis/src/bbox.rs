//! A box in a map's frame, as exports and the vector endpoint take it:
//! `MIN_X,MIN_Y,MAX_X,MAX_Y` in metres.

use crate::{GisError, Result};

/// Largest coordinate of a box, metres (the map frame's extent, `hrmap_core::MAX_ABS_COORD_M`).
const MAX_ABS_M: f64 = hrmap_core::MAX_ABS_COORD_M;

/// A box in the map frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BboxM {
    /// West edge.
    pub min_x: f64,
    /// South edge.
    pub min_y: f64,
    /// East edge.
    pub max_x: f64,
    /// North edge.
    pub max_y: f64,
}

impl std::str::FromStr for BboxM {
    type Err = GisError;

    /// `MIN_X,MIN_Y,MAX_X,MAX_Y` in metres: finite, inside the map frame, not inverted or empty.
    fn from_str(s: &str) -> Result<Self> {
        let bad = |reason: String| GisError::InvalidBbox {
            bbox: s.to_owned(),
            reason,
        };
        let shape = || bad("expected MIN_X,MIN_Y,MAX_X,MAX_Y in metres".into());
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| shape())?;
        let [min_x, min_y, max_x, max_y] = v[..] else {
            return Err(shape());
        };
        if v.iter().any(|x| !(x.is_finite() && x.abs() <= MAX_ABS_M)) {
            return Err(bad(format!(
                "every value must be finite and within +-{MAX_ABS_M} m"
            )));
        }
        if !(min_x < max_x && min_y < max_y) {
            return Err(bad(
                "inverted or empty (need MIN_X < MAX_X and MIN_Y < MAX_Y)".into(),
            ));
        }
        Ok(Self {
            min_x,
            min_y,
            max_x,
            max_y,
        })
    }
}

impl BboxM {
    /// The global pixels it reaches at 0.3 m, `(i0, j0, width, height)`: the columns and rows
    /// whose cells it meets (at least one each; callers bound the count).
    pub fn pixels(&self) -> (i64, i64, i64, i64) {
        let res = hrmap_core::RES_M;
        let (i0, j0) = (
            (self.min_x / res).floor() as i64,
            (self.min_y / res).floor() as i64,
        );
        let (i1, j1) = (
            (self.max_x / res).ceil() as i64,
            (self.max_y / res).ceil() as i64,
        );
        (i0, j0, i1 - i0, j1 - j0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_boxes_are_refused_with_what_is_wrong() {
        for (s, want) in [
            ("1,2,3", "expected"),
            ("a,b,c,d", "expected"),
            ("0,0,nan,1", "finite"),
            ("0,0,inf,1", "finite"),
            ("0,0,1e12,1", "finite"),
            ("5,0,1,1", "inverted"),
            ("0,0,0,1", "inverted"),
        ] {
            let e = s.parse::<BboxM>().unwrap_err().to_string();
            assert!(e.contains(want), "{s}: {e}");
        }
    }

    #[test]
    fn a_box_covers_the_pixels_it_reaches() {
        let b: BboxM = "-0.1,0.0,0.6,0.3".parse().unwrap();
        assert_eq!(b.pixels(), (-1, 0, 3, 1));
        let huge: BboxM = "0,0,10000,10000".parse().unwrap();
        assert_eq!(huge.pixels(), (0, 0, 33334, 33334));
    }
}
