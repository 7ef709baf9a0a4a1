//! Merge policies (normative): the paper's S+/S- counter and the official HRMapNet rule.
//!
//! Every parameter is stored with a map; a policy compiles to a [`MergeLut`] so the merge kernel
//! applies the same few saturating byte operations (floor, add, subtract, clamp) whatever the
//! rule; the compiled form also holds the rule as a 256-entry table per local bit, the
//! reference those operations are checked against.

use crate::CoreError;

/// Which update rule a map uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PolicyKind {
    /// `v = min(v_max, v + S+)` where seen, `v = max(v_min, v - S-)` where not.
    Paper,
    /// `n = initial + S+ * m`; `v = max(n, v) - (m ? 0 : S-)`, clamped to `[v_min, v_max]`.
    Hrmapnet,
    /// Levels of net votes, one vote per vehicle and hour on each pixel ([`crate::fresh`]).
    Fresh,
}

impl PolicyKind {
    /// The name used on the CLI, in the database and in the API (`paper`, `hrmapnet`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Hrmapnet => "hrmapnet",
            Self::Fresh => "fresh",
        }
    }

    /// Parses [`PolicyKind::as_str`] names.
    pub fn parse(name: &str) -> Result<Self, CoreError> {
        match name {
            "paper" => Ok(Self::Paper),
            "hrmapnet" => Ok(Self::Hrmapnet),
            "fresh" => Ok(Self::Fresh),
            other => Err(CoreError::InvalidPolicy(format!(
                "unknown policy '{other}' (expected 'paper', 'hrmapnet' or 'fresh')"
            ))),
        }
    }
}

/// The parameters of a policy, all u8 like the pixels they act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PolicyParams {
    /// Value of a pixel never updated (and of absent tiles).
    pub initial: u8,
    /// Increment where the local raster has the element.
    pub s_plus: u8,
    /// Decrement where it does not.
    pub s_minus: u8,
    /// A pixel is a prior when `v > s_th`.
    pub s_th: u8,
    /// Lower clamp.
    pub v_min: u8,
    /// Upper clamp.
    pub v_max: u8,
}

/// A merge policy: its rule and parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Policy {
    /// The rule.
    pub kind: PolicyKind,
    /// Its parameters.
    pub params: PolicyParams,
}

impl Policy {
    /// The paper's defaults: initial 0, S+ 30, S- 1, S_th 24, values in `[0, 255]`.
    pub const fn paper() -> Self {
        Self {
            kind: PolicyKind::Paper,
            params: PolicyParams {
                initial: 0,
                s_plus: 30,
                s_minus: 1,
                s_th: 24,
                v_min: 0,
                v_max: 255,
            },
        }
    }

    /// `evidence`: the paper rule with near-symmetric, bounded steps, a counter of evidence
    /// centred on "unknown": initial 128, `S+ = 17`, `S- = 16`, a prior when `v > 128` (as
    /// many hits as misses leave a prior, by 1 per pair). With one vote per pixel per vehicle
    /// and stretch (compact uploads with vote fusion) a pixel holds the net votes of about 8
    /// stretches either way, so one vote cannot overturn what several others observed.
    pub const fn evidence() -> Self {
        Self {
            kind: PolicyKind::Paper,
            params: PolicyParams {
                initial: 128,
                s_plus: 17,
                s_minus: 16,
                s_th: 128,
                v_min: 0,
                v_max: 255,
            },
        }
    }

    /// The official implementation's evaluation mode: initial 100, `n = 100 + 30 m`, S- 1,
    /// clamp to `[2, 240]`, a prior when `v > 124`.
    pub const fn hrmapnet() -> Self {
        Self {
            kind: PolicyKind::Hrmapnet,
            params: PolicyParams {
                initial: 100,
                s_plus: 30,
                s_minus: 1,
                s_th: 124,
                v_min: 2,
                v_max: 240,
            },
        }
    }

    /// `fresh`: levels of net votes with one vote per vehicle and hour on each pixel
    /// ([`crate::fresh`]): initial 42 (level 1, no voter), `S+ = S- = 1` (one level a vote),
    /// a prior when `v > 125` (level 3 or more), values in `[0, 251]`. Its parameters are the
    /// rule's encoding, not free: a fresh map has exactly these.
    pub const fn fresh() -> Self {
        Self {
            kind: PolicyKind::Fresh,
            params: PolicyParams {
                initial: crate::fresh::FRESH_INITIAL_LEVEL * crate::fresh::FRESH_SLOTS,
                s_plus: 1,
                s_minus: 1,
                s_th: crate::fresh::FRESH_PRIOR_LEVEL * crate::fresh::FRESH_SLOTS - 1,
                v_min: 0,
                v_max: (crate::fresh::FRESH_TOP_LEVEL + 1) * crate::fresh::FRESH_SLOTS - 1,
            },
        }
    }

    /// The policy a new map gets when none is named: [`Policy::evidence`], the best measured
    /// configuration with the vehicles' default uploads (vote-fused compact uploads): on the
    /// committed AV2 sensor log, 8 noisy passes map at mIoU 0.965 with it against 0.728 under
    /// the `paper` defaults (docs/results.md).
    pub const fn recommended() -> Self {
        Self::evidence()
    }

    /// The named presets, by the name the CLI takes (`--policy NAME`).
    pub const PRESETS: [(&'static str, Policy); 4] = [
        ("evidence", Self::evidence()),
        ("paper", Self::paper()),
        ("hrmapnet", Self::hrmapnet()),
        ("fresh", Self::fresh()),
    ];

    /// The preset this policy is, by name (`evidence`, `paper`, `hrmapnet`), or None when its
    /// parameters are not exactly a preset's. (An `evidence` map is stored as a `paper` map
    /// with the evidence parameters: the name comes from the parameters.)
    pub fn preset_name(&self) -> Option<&'static str> {
        Self::PRESETS
            .iter()
            .find(|(_, p)| p == self)
            .map(|(name, _)| *name)
    }

    /// The defaults of a rule.
    pub const fn default_for(kind: PolicyKind) -> Self {
        match kind {
            PolicyKind::Paper => Self::paper(),
            PolicyKind::Hrmapnet => Self::hrmapnet(),
            PolicyKind::Fresh => Self::fresh(),
        }
    }

    /// Checks that the parameters are consistent: `v_min <= initial <= v_max`, and for
    /// `fresh` exactly its own.
    pub fn validate(&self) -> Result<(), CoreError> {
        let p = &self.params;
        if self.kind == PolicyKind::Fresh && *p != Self::fresh().params {
            let f = Self::fresh().params;
            return Err(CoreError::InvalidPolicy(format!(
                "the fresh rule's parameters are its encoding (initial {}, s_plus {}, s_minus \
                 {}, s_th {}, v_min {}, v_max {}); other values are not a fresh map",
                f.initial, f.s_plus, f.s_minus, f.s_th, f.v_min, f.v_max
            )));
        }
        if p.v_min > p.v_max {
            return Err(CoreError::InvalidPolicy(format!(
                "v_min ({}) > v_max ({})",
                p.v_min, p.v_max
            )));
        }
        if p.initial < p.v_min || p.initial > p.v_max {
            return Err(CoreError::InvalidPolicy(format!(
                "initial ({}) outside [v_min, v_max] = [{}, {}]",
                p.initial, p.v_min, p.v_max
            )));
        }
        Ok(())
    }

    /// [`Policy::validate`], and the checks a new map must pass: parameters with which the map
    /// would never change (`s_plus = s_minus = 0`), sightings would never raise a pixel
    /// (`s_plus = 0`) or no pixel could ever be a prior (`s_th >= v_max`) are refused, naming the
    /// field. (Stored maps are only held to [`Policy::validate`].)
    pub fn validate_for_new_map(&self) -> Result<(), CoreError> {
        self.validate()?;
        let p = &self.params;
        if p.s_plus == 0 && p.s_minus == 0 {
            return Err(CoreError::InvalidPolicy(
                "policy.params.s_plus and policy.params.s_minus are both 0: the map would never \
                 change"
                    .into(),
            ));
        }
        if p.s_plus == 0 {
            return Err(CoreError::InvalidPolicy(
                "policy.params.s_plus is 0: a sighting would never raise a pixel".into(),
            ));
        }
        if p.s_th >= p.v_max {
            return Err(CoreError::InvalidPolicy(format!(
                "policy.params.s_th ({}) >= policy.params.v_max ({}): no pixel could ever be a \
                 prior (v > s_th)",
                p.s_th, p.v_max
            )));
        }
        Ok(())
    }

    /// One update of a pixel holding `v`, with local value `seen` (for `fresh`, one class's
    /// level moved by a vote without a voter, its slot kept: the rule itself votes on a
    /// pixel's three classes at once with its voters, [`crate::fresh::fresh_vote`]).
    pub fn update(&self, v: u8, seen: bool) -> u8 {
        if self.kind == PolicyKind::Fresh {
            use crate::fresh::{fresh_level, fresh_step, FRESH_SLOTS};
            return fresh_step(fresh_level(v), Some(seen)) * FRESH_SLOTS + v % FRESH_SLOTS;
        }
        let p = &self.params;
        let (v, lo, hi) = (i32::from(v), i32::from(p.v_min), i32::from(p.v_max));
        let out = match self.kind {
            // Clamped on both sides; for values a map can hold ([v_min, v_max]) one side binds.
            PolicyKind::Paper => if seen {
                v + i32::from(p.s_plus)
            } else {
                v - i32::from(p.s_minus)
            }
            .clamp(lo, hi),
            PolicyKind::Hrmapnet => {
                let n = i32::from(p.initial) + if seen { i32::from(p.s_plus) } else { 0 };
                let dec = if seen { 0 } else { i32::from(p.s_minus) };
                (v.max(n) - dec).clamp(lo, hi)
            }
            PolicyKind::Fresh => unreachable!("returned above"),
        };
        out as u8
    }

    /// Whether a stored value is a prior: `v > S_th`.
    #[inline]
    pub fn is_prior(&self, v: u8) -> bool {
        v > self.params.s_th
    }

    /// The update compiled into byte operations (what the kernel applies) and, as their
    /// reference, a lookup table.
    pub fn lut(&self) -> MergeLut {
        let mut table = [[0u8; 256]; 2];
        for v in 0..=255u8 {
            table[0][usize::from(v)] = self.update(v, false);
            table[1][usize::from(v)] = self.update(v, true);
        }
        let p = &self.params;
        let op = |floor: u8, add: u8, sub: u8| ByteOp {
            floor,
            add,
            sub,
            v_min: p.v_min,
            v_max: p.v_max,
        };
        let ops = match self.kind {
            PolicyKind::Paper => [op(0, 0, p.s_minus), op(0, p.s_plus, 0)],
            PolicyKind::Hrmapnet => [
                op(p.initial, 0, p.s_minus),
                op(p.initial.saturating_add(p.s_plus), 0, 0),
            ],
            // Not byte operations: `Update` applies the per-voter tables instead.
            PolicyKind::Fresh => [op(0, 0, 0), op(0, 0, 0)],
        };
        let lut = MergeLut {
            table,
            ops,
            shuffles: ShuffleTables::new(ops),
            voted: self.kind == PolicyKind::Fresh,
        };
        debug_assert!(
            lut.voted
                || (0..=255u8)
                    .all(|v| (0..2).all(|m| lut.ops[m].apply(v) == lut.table[m][usize::from(v)]))
        );
        lut
    }
}

/// One side of a rule as saturating byte operations (so the kernel vectorizes):
/// `clamp(max(v, floor) + add - sub, v_min, v_max)`, each step saturating at 0 and 255.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ByteOp {
    /// Lower bound applied first (hrmapnet's `n`).
    pub floor: u8,
    /// Saturating increment.
    pub add: u8,
    /// Saturating decrement.
    pub sub: u8,
    /// Lower clamp.
    pub v_min: u8,
    /// Upper clamp.
    pub v_max: u8,
}

impl ByteOp {
    /// The new value of a pixel holding `v`.
    #[inline(always)]
    pub fn apply(&self, v: u8) -> u8 {
        v.max(self.floor)
            .saturating_add(self.add)
            .saturating_sub(self.sub)
            .max(self.v_min)
            .min(self.v_max)
    }
}

/// A policy compiled for the merge kernel: `table[m][v]` and `ops[m]` both give the new value
/// of a pixel holding `v` with local value `m` (they agree for every `v`; tests check it).
/// For `fresh` (`voted`), whose update depends on the upload's voter, neither is used:
/// [`crate::Update`] applies the voter's tables ([`crate::fresh`]).
#[derive(Clone)]
pub struct MergeLut {
    /// Whether the rule is `fresh`'s, applied per voter.
    pub voted: bool,
    /// Indexed by the local bit, then the old value.
    pub table: [[u8; 256]; 2],
    /// The same rule as byte operations, indexed by the local bit.
    pub ops: [ByteOp; 2],
    /// The byte operations as per-pixel lookups for the SIMD kernel.
    pub(crate) shuffles: ShuffleTables,
}

/// [`ByteOp`]'s five parameters as 16-entry tables indexed by a pixel's mask (bit `k` =
/// channel `k` seen, bit 3 = inside the window; see `PixelMasks`), one set per channel: the
/// SIMD kernel looks a pixel's operation up with one byte shuffle per parameter. Outside the
/// window every table gives the identity (floor 0, add 0, sub 0, clamp to `[0, 255]`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ShuffleTables {
    /// `[channel][parameter][mask]`, parameters in the order floor, add, sub, v_min, v_max.
    pub tables: [[[u8; 16]; 5]; 3],
    /// Whether floor and the clamps are the identity for every mask (so only add and sub
    /// need applying).
    pub add_sub_only: bool,
}

impl ShuffleTables {
    fn new(ops: [ByteOp; 2]) -> Self {
        let mut tables = [[[0u8; 16]; 5]; 3];
        for (k, channel) in tables.iter_mut().enumerate() {
            for m in 0..16u8 {
                let op = if m & crate::PixelMasks::INSIDE == 0 {
                    ByteOp {
                        floor: 0,
                        add: 0,
                        sub: 0,
                        v_min: 0,
                        v_max: 255,
                    }
                } else {
                    ops[usize::from((m >> k) & 1)]
                };
                let params = [op.floor, op.add, op.sub, op.v_min, op.v_max];
                for (table, value) in channel.iter_mut().zip(params) {
                    table[usize::from(m)] = value;
                }
            }
        }
        let add_sub_only = ops
            .iter()
            .all(|op| op.floor == 0 && op.v_min == 0 && op.v_max == 255);
        Self {
            tables,
            add_sub_only,
        }
    }
}

impl Default for Policy {
    /// [`Policy::recommended`].
    fn default() -> Self {
        Self::recommended()
    }
}

impl Policy {
    /// What a listing calls this policy: its preset's name when it is one, else its rule's.
    pub fn label(&self) -> &'static str {
        self.preset_name().unwrap_or(self.kind.as_str())
    }
}

impl std::fmt::Display for Policy {
    /// [`Policy::label`] and every parameter: `evidence (initial 128, S+ 17, S- 16, S_th 128,
    /// [0, 255])`, or `paper (initial 0, S+ 40, ...)` for the paper rule with other parameters.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = &self.params;
        write!(
            f,
            "{} (initial {}, S+ {}, S- {}, S_th {}, [{}, {}])",
            self.label(),
            p.initial,
            p.s_plus,
            p.s_minus,
            p.s_th,
            p.v_min,
            p.v_max
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn presets_are_named_by_their_parameters() {
        assert_eq!(Policy::default(), Policy::evidence());
        assert_eq!(
            Policy::evidence().to_string(),
            "evidence (initial 128, S+ 17, S- 16, S_th 128, [0, 255])"
        );
        assert_eq!(Policy::paper().label(), "paper");
        assert_eq!(Policy::hrmapnet().label(), "hrmapnet");
        let mut p = Policy::evidence();
        p.params.s_plus = 20;
        assert_eq!(p.preset_name(), None);
        assert_eq!(
            p.to_string(),
            "paper (initial 128, S+ 20, S- 16, S_th 128, [0, 255])"
        );
    }

    use super::*;

    #[test]
    fn evidence_is_the_paper_rule_with_bounded_votes() {
        let p = Policy::evidence();
        p.validate_for_new_map().unwrap();
        assert_eq!(p.kind, PolicyKind::Paper);
        // One hit from unknown is a prior, one miss is not; a hit and a miss lean to a prior.
        assert_eq!(p.update(128, true), 145);
        assert_eq!(p.update(128, false), 112);
        assert!(p.update(p.update(128, true), false) > p.params.s_th);
        // One bad upload against six agreeing votes: the paper rule turns a free pixel into a
        // prior with one sighting, evidence does not.
        let six_misses = (0..6).fold(128, |v, _| p.update(v, false));
        assert!(p.update(six_misses, true) <= p.params.s_th);
        let paper = Policy::paper();
        assert!(paper.update(0, true) > paper.params.s_th);
        // Eight misses from the top are needed to stop being a prior.
        let mut v = 255;
        for n in 1..=8 {
            v = p.update(v, false);
            assert_eq!(v > p.params.s_th, n < 8, "after {n} misses: {v}");
        }
    }

    #[test]
    fn paper_rule() {
        let p = Policy::paper();
        assert_eq!(p.update(0, true), 30);
        assert_eq!(p.update(240, true), 255);
        assert_eq!(p.update(0, false), 0);
        assert_eq!(p.update(30, false), 29);
        // One sighting stays a prior for the next 5 misses, not 6.
        let mut v = p.update(0, true);
        for _ in 0..5 {
            v = p.update(v, false);
            assert!(p.is_prior(v));
        }
        assert!(!p.is_prior(p.update(v, false)));
    }

    #[test]
    fn hrmapnet_rule() {
        let p = Policy::hrmapnet();
        assert_eq!(p.update(100, true), 130);
        assert_eq!(p.update(100, false), 99);
        assert_eq!(p.update(99, false), 99);
        assert_eq!(p.update(200, true), 200);
        assert_eq!(p.update(240, true), 240);
        assert_eq!(p.update(250, true), 240);
        assert_eq!(p.update(130, false), 129);
        assert!(p.is_prior(125) && !p.is_prior(124));
    }

    #[test]
    fn byte_ops_equal_the_table_for_every_value() {
        for base in [Policy::paper(), Policy::hrmapnet()] {
            for (s_plus, s_minus, initial) in [
                (30, 1, 0),
                (255, 255, 0),
                (200, 50, 3),
                (7, 0, 100),
                (0, 9, 240),
            ] {
                let mut p = base;
                p.params.s_plus = s_plus;
                p.params.s_minus = s_minus;
                p.params.initial = initial.clamp(p.params.v_min, p.params.v_max);
                let lut = p.lut();
                for v in 0..=255u8 {
                    for m in 0..2 {
                        assert_eq!(
                            lut.ops[m].apply(v),
                            lut.table[m][usize::from(v)],
                            "{p:?} v={v} m={m}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn validation() {
        let mut p = Policy::paper();
        p.params.initial = 3;
        p.params.v_min = 5;
        assert!(p.validate().is_err());
        assert!(Policy::hrmapnet().validate().is_ok());
    }

    #[test]
    fn degenerate_parameters_are_refused_for_new_maps() {
        assert!(Policy::paper().validate_for_new_map().is_ok());
        assert!(Policy::hrmapnet().validate_for_new_map().is_ok());
        let with = |f: fn(&mut PolicyParams)| {
            let mut p = Policy::paper();
            f(&mut p.params);
            p.validate_for_new_map().unwrap_err().to_string()
        };
        let never_changes = with(|p| {
            p.s_plus = 0;
            p.s_minus = 0;
        });
        assert!(never_changes.contains("never change"), "{never_changes}");
        assert!(with(|p| p.s_plus = 0).contains("policy.params.s_plus"));
        let no_prior = with(|p| p.s_th = 255);
        assert!(no_prior.contains("policy.params.s_th"), "{no_prior}");
        // A stored map is only held to consistency.
        let mut p = Policy::paper();
        p.params.s_th = 255;
        assert!(p.validate().is_ok());
        assert!(PolicyKind::parse("nope").is_err());
    }
}
