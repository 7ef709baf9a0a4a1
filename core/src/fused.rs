//! Fused pixel updates. Under both policies one update of a pixel is a clamp of a shift,
//! `v -> min(max(v + add, lo), hi)` (paper: `add = +S+` seen, `-S-` not, `[lo, hi] =
//! [v_min, v_max]`; hrmapnet: seen `(0, clamp(initial + S+), v_max)`, not seen
//! `(-S-, clamp(initial - S-), v_max)`), and such functions are closed under composition: a
//! run of updates of one pixel, in order, is one [`FusedOp`] whose result is exactly that of
//! applying them one by one, for every value a map can hold (`[v_min, v_max]`). `add` is kept within `[-256, 256]`: beyond it `v + add` is outside
//! `[0, 255]` for every `v`, so the clamp alone decides and the result is unchanged.

use crate::policy::{Policy, PolicyKind};

/// Bound of [`FusedOp::add`].
pub const MAX_FUSED_ADD: i32 = 256;

/// `v -> min(max(v + add, lo), hi)` with `lo <= hi`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FusedOp {
    /// Shift, in `[-256, 256]`.
    pub add: i16,
    /// Lower clamp.
    pub lo: u8,
    /// Upper clamp.
    pub hi: u8,
}

impl FusedOp {
    /// The identity (no update).
    pub const IDENTITY: Self = Self {
        add: 0,
        lo: 0,
        hi: 255,
    };

    /// A clamp of a shift; None unless `lo <= hi` and `|add| <= 256`.
    pub fn new(add: i16, lo: u8, hi: u8) -> Option<Self> {
        (lo <= hi && i32::from(add).abs() <= MAX_FUSED_ADD).then_some(Self { add, lo, hi })
    }

    /// One update of `policy` with local value `seen` ([`Policy::update`]).
    pub fn of_update(policy: &Policy, seen: bool) -> Self {
        let p = &policy.params;
        let (lo, hi) = (i32::from(p.v_min), i32::from(p.v_max));
        let (add, floor) = match (policy.kind, seen) {
            (PolicyKind::Paper, true) => (i32::from(p.s_plus), lo),
            (PolicyKind::Paper, false) => (-i32::from(p.s_minus), lo),
            // clamp(max(v, n), lo, hi) = min(max(v, max(n, lo)), hi).
            (PolicyKind::Hrmapnet, true) => (0, i32::from(p.initial) + i32::from(p.s_plus)),
            // clamp(max(v, n) - d, lo, hi) = min(max(v - d, max(n - d, lo)), hi).
            (PolicyKind::Hrmapnet, false) => (
                -i32::from(p.s_minus),
                i32::from(p.initial) - i32::from(p.s_minus),
            ),
            // A vote, read by its sign (`fresh::fresh_vote_of`): the server applies the rule.
            (PolicyKind::Fresh, true) => (1, lo),
            (PolicyKind::Fresh, false) => (-1, lo),
        };
        Self {
            add: add as i16,
            lo: floor.max(lo).min(hi) as u8,
            hi: hi as u8,
        }
    }

    /// The new value of a pixel holding `v`.
    #[inline]
    pub fn apply(&self, v: u8) -> u8 {
        (i32::from(v) + i32::from(self.add)).clamp(i32::from(self.lo), i32::from(self.hi)) as u8
    }

    /// The one representation of this operation's function on `[v_min, v_max]`: `lo` and `hi`
    /// become its values at `v_min` and `v_max`, and `add` is 0 when it is constant there. Two
    /// operations that agree on every value of the range have the same canonical form.
    pub fn canonical(self, v_min: u8, v_max: u8) -> Self {
        let (lo, hi) = (self.apply(v_min), self.apply(v_max));
        let add = if lo == hi {
            0
        } else {
            // Not constant, so v_min + add < hi and v_max + add > lo: the shift is exact in
            // between (lo = max(v_min + add, self.lo) etc.).
            self.add.clamp(-255, 255)
        };
        Self { add, lo, hi }
    }

    /// `self`, then `next`: one operation with the result of applying both in that order.
    pub fn then(self, next: Self) -> Self {
        // clamp(clamp(v + a1, l1, h1) + a2, l2, h2) = clamp(v + a1 + a2, clamp(l1 + a2, l2, h2),
        // clamp(h1 + a2, l2, h2)), since clamping a clamp is the clamp to the intersection of
        // the ranges (or the nearer end of the second when they are disjoint).
        let a2 = i32::from(next.add);
        let (l2, h2) = (i32::from(next.lo), i32::from(next.hi));
        let lo = (i32::from(self.lo) + a2).clamp(l2, h2);
        let hi = (i32::from(self.hi) + a2).clamp(l2, h2);
        let add = (i32::from(self.add) + a2).clamp(-MAX_FUSED_ADD, MAX_FUSED_ADD);
        Self {
            add: add as i16,
            lo: lo as u8,
            hi: hi as u8,
        }
    }

    /// The updates `seen` (in order) of `policy`, fused.
    pub fn of_updates(policy: &Policy, seen: impl IntoIterator<Item = bool>) -> Self {
        seen.into_iter()
            .fold(Self::IDENTITY, |op, s| op.then(Self::of_update(policy, s)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyParams;

    #[test]
    fn single_updates_are_the_policies_rules() {
        for policy in [Policy::paper(), Policy::hrmapnet()] {
            for seen in [false, true] {
                let op = FusedOp::of_update(&policy, seen);
                for v in 0..=255u8 {
                    assert_eq!(op.apply(v), policy.update(v, seen), "{policy:?} {seen} {v}");
                }
            }
        }
        // DESIGN.md's triples: hrmapnet hit (0, 130, 240), miss (-1, 99, 240).
        let h = Policy::hrmapnet();
        assert_eq!(
            FusedOp::of_update(&h, true),
            FusedOp::new(0, 130, 240).unwrap()
        );
        assert_eq!(
            FusedOp::of_update(&h, false),
            FusedOp::new(-1, 99, 240).unwrap()
        );
    }

    #[test]
    fn long_runs_saturate_the_shift_exactly() {
        let p = Policy::paper();
        let ones = FusedOp::of_updates(&p, std::iter::repeat_n(true, 1000));
        assert_eq!(ones.add, 256);
        let zeros = FusedOp::of_updates(&p, std::iter::repeat_n(false, 100_000));
        assert_eq!(zeros.add, -256);
        for v in 0..=255u8 {
            assert_eq!(ones.apply(v), 255);
            assert_eq!(zeros.apply(v), 0);
        }
        assert!(FusedOp::new(257, 0, 1).is_none() && FusedOp::new(0, 2, 1).is_none());
        let custom = Policy {
            kind: PolicyKind::Hrmapnet,
            params: PolicyParams {
                initial: 250,
                s_plus: 30,
                s_minus: 1,
                s_th: 200,
                v_min: 2,
                v_max: 255,
            },
        };
        // initial + S+ above 255: the floor is v_max.
        assert_eq!(FusedOp::of_update(&custom, true).lo, 255);
    }
}
