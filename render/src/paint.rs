//! What a divider's paint looks like: colour and line pattern, from the source's mark type
//! where it has one (Argoverse 2's `*_lane_mark_type`), else chosen from the element.

use std::collections::HashMap;

use crate::noise::{hash2, unit};

/// Paint colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PaintColor {
    /// White.
    White,
    /// Yellow.
    Yellow,
}

/// One painted line's pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Pattern {
    /// Continuous.
    Solid,
    /// Dashes and gaps.
    Dashed,
}

/// A divider's paint: one line, or two side by side (left, right along the polyline).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Paint {
    /// Colour of its lines.
    pub color: PaintColor,
    /// The pattern of each line: one entry for a single line, two for a double line (the
    /// first on the left of the polyline's direction).
    pub lines: LinePair,
}

/// One line or two.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LinePair {
    /// A single line.
    Single(Pattern),
    /// Two lines 0.22 m apart (centre to centre): left, right.
    Double(Pattern, Pattern),
}

impl Paint {
    /// A single line.
    pub const fn single(color: PaintColor, pattern: Pattern) -> Self {
        Self {
            color,
            lines: LinePair::Single(pattern),
        }
    }

    /// Argoverse 2's mark type (`DASHED_WHITE`, `DOUBLE_SOLID_YELLOW`, `SOLID_DASH_WHITE`,
    /// ...); None for `NONE` and for a type it does not know (`UNKNOWN`).
    pub fn from_av2(mark: &str) -> Option<Self> {
        let (lines, color) = mark.rsplit_once('_')?;
        let color = match color {
            "WHITE" | "BLUE" => PaintColor::White,
            "YELLOW" => PaintColor::Yellow,
            _ => return None,
        };
        let (s, d) = (Pattern::Solid, Pattern::Dashed);
        let lines = match lines {
            "SOLID" => LinePair::Single(s),
            "DASHED" => LinePair::Single(d),
            "DOUBLE_SOLID" => LinePair::Double(s, s),
            "DOUBLE_DASH" => LinePair::Double(d, d),
            "SOLID_DASH" => LinePair::Double(s, d),
            "DASH_SOLID" => LinePair::Double(d, s),
            _ => return None,
        };
        Some(Self { color, lines })
    }

    /// The paint of a divider no source describes, chosen from its points (the same element
    /// always gets the same paint): 70 % dashed white, 15 % solid white, 15 % double solid
    /// yellow.
    pub fn guess(points_map_m: &[[f64; 2]]) -> Self {
        let u = unit(hash2(
            key(points_map_m).iter().fold(0, |h, &k| hash2(h, k as u64)),
            1,
        ));
        if u < 0.70 {
            Self::single(PaintColor::White, Pattern::Dashed)
        } else if u < 0.85 {
            Self::single(PaintColor::White, Pattern::Solid)
        } else {
            Self {
                color: PaintColor::Yellow,
                lines: LinePair::Double(Pattern::Solid, Pattern::Solid),
            }
        }
    }
}

/// A polyline's key: its end points to the centimetre, in a fixed order (either direction of
/// the same line gives the same key).
fn key(points_map_m: &[[f64; 2]]) -> [i64; 4] {
    let q = |p: &[f64; 2]| [(p[0] * 100.0).round() as i64, (p[1] * 100.0).round() as i64];
    let (a, b) = match (points_map_m.first(), points_map_m.last()) {
        (Some(a), Some(b)) => (q(a), q(b)),
        _ => ([0, 0], [0, 0]),
    };
    let (a, b) = if a <= b { (a, b) } else { (b, a) };
    [a[0], a[1], b[0], b[1]]
}

/// The paint of the dividers a source describes, looked up by their points (so a changed
/// world's unchanged dividers keep theirs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PaintBook {
    by_key: HashMap<[i64; 4], Paint>,
}

impl PaintBook {
    /// Records a divider's paint.
    pub fn insert(&mut self, points_map_m: &[[f64; 2]], paint: Paint) {
        self.by_key.insert(key(points_map_m), paint);
    }

    /// A divider's paint, or [`Paint::guess`] where the source gave none.
    pub fn paint_of(&self, points_map_m: &[[f64; 2]]) -> Paint {
        self.by_key
            .get(&key(points_map_m))
            .copied()
            .unwrap_or_else(|| Paint::guess(points_map_m))
    }

    /// Adds every divider another book records.
    pub fn extend(&mut self, other: &PaintBook) {
        self.by_key
            .extend(other.by_key.iter().map(|(k, v)| (*k, *v)));
    }

    /// Dividers recorded.
    pub fn len(&self) -> usize {
        self.by_key.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.by_key.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn av2_mark_types_parse() {
        assert_eq!(
            Paint::from_av2("DASHED_WHITE"),
            Some(Paint::single(PaintColor::White, Pattern::Dashed))
        );
        assert_eq!(
            Paint::from_av2("DOUBLE_SOLID_YELLOW").unwrap().lines,
            LinePair::Double(Pattern::Solid, Pattern::Solid)
        );
        assert_eq!(
            Paint::from_av2("SOLID_DASH_WHITE").unwrap().lines,
            LinePair::Double(Pattern::Solid, Pattern::Dashed)
        );
        assert_eq!(Paint::from_av2("NONE"), None);
        assert_eq!(Paint::from_av2("UNKNOWN"), None);
    }

    #[test]
    fn the_book_finds_a_line_in_either_direction() {
        let mut book = PaintBook::default();
        let line = [[0.0, 0.0], [5.0, 1.0], [10.0, 0.0]];
        let yellow = Paint::from_av2("SOLID_YELLOW").unwrap();
        book.insert(&line, yellow);
        let mut back = line;
        back.reverse();
        assert_eq!(book.paint_of(&back), yellow);
        let other = [[0.0, 3.0], [10.0, 3.0]];
        assert_eq!(book.paint_of(&other), Paint::guess(&other));
    }
}
