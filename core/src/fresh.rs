//! The `fresh` rule (normative; docs/DESIGN.md "Policies"): a short counter of net votes per
//! pixel and class, and per pixel a memory of its last two voters, so a change shows within 3
//! traversals while one vehicle's repeated uploads count as one vote.
//!
//! Each of a pixel's three values `v_k` (one per class) holds a **level** `v_k / 42` (0 to 5:
//! net votes -2 to +3) and a **slot** `s_k = v_k % 42`. The three slots together,
//! `S = s_0 + 42 s_1 + 1764 s_2`, hold the pixel's two last voters: `a = S % 272` (the last)
//! and `b = S / 272` (the one before), tags 1 to 271 and 0 for none. An upload votes on a
//! pixel it reaches with its tag `t` ([`Voter::of`] its vehicle and the hour of its capture
//! time): when `t` is `a` or `b` nothing changes; otherwise each class it has a vote for moves
//! one level up (seen) or down (not seen), clamped to `[0, 5]`, and the voters become
//! `(t, a)`. A value is a prior at level 3 or more (`v > 125`); a pixel never voted on holds
//! level 1 and no voters (`v = 42` in every class), so two votes make a prior on a new road,
//! three on a road seen free (level 0), and three misses undo one at the top (level 5).
//!
//! So one vehicle votes once an hour on a pixel unless two others voted there since: a vehicle
//! repeating its uploads, or alternating them with the honest ones, gets at most one vote for
//! every two of theirs.

use crate::{merge_into_tile, CompactTile, FusedOp, PixelMasks, Pose2, Tile, TileIndex, TileKey};
use crate::{CHANNELS, TILE_PLANE, TILE_PX};

/// Values per level (the slots).
pub const FRESH_SLOTS: u8 = 42;
/// The highest level (net votes `+3`).
pub const FRESH_TOP_LEVEL: u8 = 5;
/// The level of a pixel never voted on (net votes `-1`).
pub const FRESH_INITIAL_LEVEL: u8 = 1;
/// The lowest level that is a prior (net votes `+1`).
pub const FRESH_PRIOR_LEVEL: u8 = 3;
/// The window of capture time in which a vehicle votes with one tag: one hour.
pub const FRESH_WINDOW_NS: i64 = 3_600_000_000_000;
/// Voter tags and none: `a` and `b` are in `[0, 272)`; `272^2 <= 42^3`.
const TAG_SPACE: u32 = 272;

/// The tag an upload votes with: 0 (no voter: every such vote counts and leaves the voters as
/// they are) or 1 to [`Voter::TAGS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Voter(u16);

impl Voter {
    /// Vehicle tags (1 to 271).
    pub const TAGS: u16 = (TAG_SPACE - 1) as u16;
    /// No voter (what a map without vehicle ids, such as a test or a local reference, applies).
    pub const NONE: Self = Self(0);

    /// The tag of an upload from `vehicle_id` captured at `timestamp_ns`: `1 + fmix64(h) % 271`,
    /// `h` the 64-bit FNV-1a hash of the vehicle id's bytes followed by the 8 little-endian
    /// bytes of the hour `floor(timestamp_ns / 3.6e12)` (as i64), and `fmix64` MurmurHash3's
    /// finalizer (without it, ids that differ in one character share tags far more often).
    pub fn of(vehicle_id: &str, timestamp_ns: i64) -> Self {
        let hour = timestamp_ns.div_euclid(FRESH_WINDOW_NS);
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in vehicle_id.bytes().chain(hour.to_le_bytes()) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        Self(1 + (fmix64(h) % u64::from(Self::TAGS)) as u16)
    }

    /// The tag, 0 to 271.
    pub fn tag(self) -> u16 {
        self.0
    }
}

/// MurmurHash3's 64-bit finalizer.
fn fmix64(mut h: u64) -> u64 {
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    h ^ (h >> 33)
}

/// Level of a value (0 to 5; values above 251, which the rule never writes, read as 5).
pub fn fresh_level(v: u8) -> u8 {
    (v / FRESH_SLOTS).min(FRESH_TOP_LEVEL)
}

/// One level moved by a class's vote: up for seen, down for not seen, within `[0, 5]`.
pub fn fresh_step(level: u8, vote: Option<bool>) -> u8 {
    match vote {
        Some(true) => (level + 1).min(FRESH_TOP_LEVEL),
        Some(false) => level.saturating_sub(1),
        None => level,
    }
}

/// The voters `(a, b)` the three slots hold.
fn voters_of_slots(s: [u8; 3]) -> (u32, u32) {
    let packed = u32::from(s[0]) + 42 * u32::from(s[1]) + 1764 * u32::from(s[2]);
    (packed % TAG_SPACE, (packed / TAG_SPACE).min(TAG_SPACE - 1))
}

/// The three slots that hold the voters `(a, b)`.
fn slots_of_voters(a: u32, b: u32) -> [u8; 3] {
    let packed = a + TAG_SPACE * b;
    [
        (packed % 42) as u8,
        (packed / 42 % 42) as u8,
        (packed / 1764) as u8,
    ]
}

/// The last two voters of a pixel from its three values: `(a, b)`.
pub fn fresh_voters(pixel: [u8; 3]) -> (u16, u16) {
    let (a, b) = voters_of_slots(pixel.map(|v| v % FRESH_SLOTS));
    (a as u16, b as u16)
}

/// One upload's votes on a pixel holding `pixel` (one value per class): `votes[k]` is
/// `Some(seen)` for a class it votes on, None for one it does not (see the module docs).
pub fn fresh_vote(pixel: [u8; 3], votes: [Option<bool>; 3], voter: Voter) -> [u8; 3] {
    if votes.iter().all(Option::is_none) {
        return pixel;
    }
    let (a, b) = fresh_voters(pixel);
    let t = voter.0;
    if t != 0 && (t == a || t == b) {
        return pixel;
    }
    let (a, b) = if t == 0 { (a, b) } else { (t, a) };
    let slots = slots_of_voters(u32::from(a), u32::from(b));
    [0, 1, 2].map(|k| fresh_step(fresh_level(pixel[k]), votes[k]) * FRESH_SLOTS + slots[k])
}

/// A voter's votes precomputed: the slots a pixel gets when `voter` becomes its last voter
/// after `a` (by `a`), and each value's level and slot, so a vote costs no division.
struct VoteTables {
    tag: u16,
    new_slots: [[u8; 3]; TAG_SPACE as usize],
}

/// Level and slot of every value (`fresh_level`, `v % 42`).
const LEVEL_SLOT: [(u8, u8); 256] = {
    let mut t = [(0u8, 0u8); 256];
    let mut v = 0;
    while v < 256 {
        let level = (v / FRESH_SLOTS as usize) as u8;
        t[v] = (
            if level > FRESH_TOP_LEVEL {
                FRESH_TOP_LEVEL
            } else {
                level
            },
            (v % FRESH_SLOTS as usize) as u8,
        );
        v += 1;
    }
    t
};

impl VoteTables {
    fn new(voter: Voter) -> Self {
        let mut new_slots = [[0u8; 3]; TAG_SPACE as usize];
        for (a, slots) in new_slots.iter_mut().enumerate() {
            *slots = slots_of_voters(u32::from(voter.0), a as u32);
        }
        Self {
            tag: voter.0,
            new_slots,
        }
    }

    /// [`fresh_vote`] for a vehicle's tag (not [`Voter::NONE`]).
    #[inline]
    fn vote(&self, pixel: [u8; 3], votes: [Option<bool>; 3]) -> [u8; 3] {
        let ls = pixel.map(|v| LEVEL_SLOT[usize::from(v)]);
        let (a, b) = voters_of_slots(ls.map(|(_, slot)| slot));
        let t = u32::from(self.tag);
        if t == a || t == b || votes.iter().all(Option::is_none) {
            return pixel;
        }
        let slots = self.new_slots[a as usize];
        [0, 1, 2].map(|k| fresh_step(ls[k].0, votes[k]) * FRESH_SLOTS + slots[k])
    }
}

/// [`fresh_vote`] for `voter`, through its precomputed tables when it is a vehicle's.
fn caster(voter: Voter) -> impl Fn([u8; 3], [Option<bool>; 3]) -> [u8; 3] {
    let tables = (voter != Voter::NONE).then(|| VoteTables::new(voter));
    move |pixel, votes| match &tables {
        Some(t) => t.vote(pixel, votes),
        None => fresh_vote(pixel, votes, voter),
    }
}

/// The vote a compact update's operation casts on a `fresh` map: `Some(true)` for an
/// operation that raises (`add > 0`), `Some(false)` for one that lowers (`add < 0`), None for
/// one that does not shift (`add = 0`). (The vehicle library sends `+1` and `-1`,
/// [`FusedOp::of_update`] of the rule; `CompactUpdate::check_policy` refuses larger shifts.)
pub fn fresh_vote_of(op: FusedOp) -> Option<bool> {
    (op.add != 0).then_some(op.add > 0)
}

/// The three values of in-plane pixel `n` of `data` (a tile's planes).
fn pixel_at(data: &[u8], n: usize) -> [u8; 3] {
    [data[n], data[TILE_PLANE + n], data[2 * TILE_PLANE + n]]
}

fn set_pixel(data: &mut [u8], n: usize, v: [u8; 3]) {
    data[n] = v[0];
    data[TILE_PLANE + n] = v[1];
    data[2 * TILE_PLANE + n] = v[2];
}

/// A window upload's votes on tile `key` (every class of each pixel DESIGN.md's inverse
/// mapping reaches, as the other rules update them); whether it reached a pixel.
///
/// The pixels and their local values come from the other rules' vectorized kernel
/// ([`merge_into_tile`]) run on a probe tile with a rule that writes 2 where a class is seen
/// and 1 where it is not; the votes are then cast pixel by pixel.
pub fn fresh_merge_window(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    voter: Voter,
) -> bool {
    PROBE.with(|probe| {
        let mut probe = probe.borrow_mut();
        let (probe_tile, lut) = &mut *probe;
        if merge_into_tile(probe_tile, key, pose, masks, lut) == 0 {
            return false;
        }
        // Only the footprint's rows and columns can hold a mark.
        let Some(win) = crate::merge::TileWindow::new(key, pose) else {
            return false;
        };
        let marks = probe_tile.as_mut_bytes();
        let data = tile.as_mut_bytes();
        let vote = caster(voter);
        let (il, ih) = (
            (win.i_lo - key.i0()) as usize,
            (win.i_hi - key.i0()) as usize,
        );
        for jl in (win.j_lo - key.j0()) as usize..=(win.j_hi - key.j0()) as usize {
            for n in jl * TILE_PX as usize + il..=jl * TILE_PX as usize + ih {
                if marks[n] == 0 {
                    continue;
                }
                let votes = [0, 1, 2].map(|k| Some(marks[k * TILE_PLANE + n] == 2));
                set_pixel(data, n, vote(pixel_at(data, n), votes));
                for k in 0..CHANNELS {
                    marks[k * TILE_PLANE + n] = 0;
                }
            }
        }
        true
    })
}

thread_local! {
    /// A tile of zeros (between calls) and the probe rule: `hrmapnet` with initial 1, `S+` 1,
    /// `S-` 0 writes `max(2, v)` where seen and `max(1, v)` where not.
    static PROBE: std::cell::RefCell<(Tile, crate::MergeLut)> = std::cell::RefCell::new((
        Tile::filled(0),
        crate::Policy {
            kind: crate::PolicyKind::Hrmapnet,
            params: crate::PolicyParams {
                initial: 1,
                s_plus: 1,
                s_minus: 0,
                s_th: 0,
                v_min: 0,
                v_max: 255,
            },
        }
        .lut(),
    ));
}

/// A compact update's votes on tile `key` (each of its tiles listed there, in order); whether
/// it lists the tile.
pub fn fresh_apply_update(
    tile: &mut Tile,
    key: TileKey,
    update: &crate::CompactUpdate,
    voter: Voter,
) -> bool {
    let mut listed = false;
    for t in update.tiles.iter().filter(|t| t.key == key) {
        fresh_apply_compact(tile, t, voter);
        listed = true;
    }
    listed
}

/// A compact tile's votes: each pixel votes, per class, as its operation says
/// ([`fresh_vote_of`]); a pixel whose three operations cast no vote is left as it is.
pub fn fresh_apply_compact(tile: &mut Tile, compact: &CompactTile, voter: Voter) {
    // Per palette index its vote as a code: 0 none, 1 seen, 2 not seen.
    let codes: Vec<u8> = compact
        .palette
        .iter()
        .map(|&op| match fresh_vote_of(op) {
            None => 0,
            Some(true) => 1,
            Some(false) => 2,
        })
        .collect();
    const CHUNK: usize = 64;
    SCRATCH.with(|scratch| {
        let mut scratch = scratch.borrow_mut();
        // Each listed pixel-class's code, the rest 0 (between calls every byte is 0), and
        // which chunks of 64 pixels hold a code in some class.
        let mut dirty = [false; TILE_PLANE / CHUNK];
        match &compact.index {
            // Index 0 (every pixel outside the runs) casts no vote in an update that
            // `check_policy` accepts for a fresh map, so only the runs are written.
            TileIndex::Runs(runs) if codes[0] == 0 => {
                for r in runs {
                    let code = codes[usize::from(r.index)];
                    if code == 0 {
                        continue;
                    }
                    let (start, end) = (r.start as usize, (r.start + r.len) as usize);
                    scratch[start..end].fill(code);
                    for c in start / CHUNK..=(end - 1) / CHUNK {
                        dirty[c % dirty.len()] = true;
                    }
                }
            }
            index => {
                let index = index.to_dense();
                for (c, (out, index)) in scratch
                    .chunks_mut(CHUNK)
                    .zip(index.chunks(CHUNK))
                    .enumerate()
                {
                    if index.iter().fold(0u8, |a, &b| a | b) == 0 && codes[0] == 0 {
                        continue;
                    }
                    for (o, &i) in out.iter_mut().zip(index) {
                        *o = codes[usize::from(i)];
                    }
                    dirty[c % dirty.len()] = true;
                }
            }
        }
        let data = tile.as_mut_bytes();
        let vote = caster(voter);
        for (c, _) in dirty.iter().enumerate().filter(|(_, &d)| d) {
            for n in c * CHUNK..(c + 1) * CHUNK {
                let codes = [
                    scratch[n],
                    scratch[TILE_PLANE + n],
                    scratch[2 * TILE_PLANE + n],
                ];
                if codes == [0; 3] {
                    continue;
                }
                let votes = codes.map(|c| match c {
                    1 => Some(true),
                    2 => Some(false),
                    _ => None,
                });
                let pixel = pixel_at(data, n);
                set_pixel(data, n, vote(pixel, votes));
                for k in 0..CHANNELS {
                    scratch[k * TILE_PLANE + n] = 0;
                }
            }
        }
    });
}

thread_local! {
    /// Per pixel-class vote codes of the compact tile being applied, all 0 between calls.
    static SCRATCH: std::cell::RefCell<Box<[u8]>> =
        std::cell::RefCell::new(vec![0u8; crate::TILE_BYTES].into_boxed_slice());
}

const _: () = assert!(
    (FRESH_TOP_LEVEL as usize + 1) * FRESH_SLOTS as usize <= 256
        && (TAG_SPACE * TAG_SPACE) as usize <= 42 * 42 * 42,
    "levels x slots must fit a byte, two voters three slots"
);

#[cfg(test)]
mod tests {
    use super::*;

    const NEW: [u8; 3] = [42, 42, 42];
    const SEEN: [Option<bool>; 3] = [Some(true), Some(false), Some(false)];
    const FREE: [Option<bool>; 3] = [Some(false); 3];

    fn levels(p: [u8; 3]) -> [u8; 3] {
        p.map(fresh_level)
    }

    #[test]
    fn votes_step_levels_and_remember_two_voters() {
        let (a, b, c) = (Voter(7), Voter(200), Voter(271));
        let once = fresh_vote(NEW, SEEN, a);
        assert_eq!(levels(once), [2, 0, 0]);
        assert_eq!(fresh_voters(once), (7, 0));
        assert_eq!(fresh_vote(once, SEEN, a), once, "a repeat");
        assert_eq!(
            fresh_vote(once, FREE, a),
            once,
            "the same voter changing its mind"
        );
        let twice = fresh_vote(once, SEEN, b);
        assert_eq!(levels(twice), [3, 0, 0]);
        assert!(twice[0] > 125 && twice[1] <= 125);
        assert_eq!(fresh_voters(twice), (200, 7));
        // a again: still remembered.
        assert_eq!(fresh_vote(twice, FREE, a), twice);
        // After a third voter, a counts again.
        let third = fresh_vote(twice, FREE, c);
        assert_eq!(fresh_voters(third), (271, 200));
        assert_eq!(levels(fresh_vote(third, FREE, a)), [1, 0, 0]);
        // A class without a vote keeps its level; the voters still move.
        let partial = fresh_vote(NEW, [None, Some(true), None], a);
        assert_eq!(levels(partial), [1, 2, 1]);
        assert_eq!(fresh_voters(partial), (7, 0));
        assert_eq!(fresh_vote(NEW, [None; 3], a), NEW);
        // No voter: every vote counts, the voters stay.
        let anon = fresh_vote(fresh_vote(NEW, SEEN, Voter::NONE), SEEN, Voter::NONE);
        assert_eq!((levels(anon), fresh_voters(anon)), ([3, 0, 0], (0, 0)));
    }

    #[test]
    fn every_value_round_trips_its_levels_and_voters() {
        for a in [0u16, 1, 100, 271] {
            for b in [0u16, 5, 271] {
                let start = fresh_vote(
                    fresh_vote(NEW, SEEN, Voter(b.max(1))),
                    SEEN,
                    Voter(a.max(2)),
                );
                let (x, y) = fresh_voters(start);
                assert!(x <= 271 && y <= 271);
                assert!(start.iter().all(|&v| v <= 251));
            }
        }
    }

    #[test]
    fn the_precomputed_vote_equals_the_rule() {
        let mut x: u64 = 1;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) as u32
        };
        for _ in 0..20_000 {
            let voter = Voter(1 + (next() % 271) as u16);
            let pixel = [0, 1, 2].map(|_| (next() % 256) as u8);
            let votes = [0, 1, 2].map(|_| match next() % 3 {
                0 => None,
                1 => Some(true),
                _ => Some(false),
            });
            assert_eq!(
                VoteTables::new(voter).vote(pixel, votes),
                fresh_vote(pixel, votes, voter),
                "{pixel:?} {votes:?} {voter:?}"
            );
        }
    }

    #[test]
    fn runs_across_planes_vote_as_the_dense_index_does() {
        use crate::{IndexRun, TileKey};
        let key = TileKey::new(0, 0);
        let palette = vec![
            FusedOp::new(0, 0, 251).unwrap(),
            FusedOp::new(1, 1, 251).unwrap(),
            FusedOp::new(-1, 0, 250).unwrap(),
            FusedOp::new(0, 0, 251).unwrap(),
        ];
        let runs = vec![
            IndexRun {
                start: 7,
                len: 3,
                index: 3,
            },
            IndexRun {
                start: 300,
                len: 2,
                index: 1,
            },
            IndexRun {
                start: TILE_PLANE as u32 - 5,
                len: 10,
                index: 1,
            },
            IndexRun {
                start: 2 * TILE_PLANE as u32 + 301,
                len: 4,
                index: 2,
            },
            IndexRun {
                start: 3 * TILE_PLANE as u32 - 1,
                len: 1,
                index: 2,
            },
        ];
        let as_runs = CompactTile {
            key,
            palette: palette.clone(),
            index: TileIndex::Runs(runs),
        };
        let dense = TileIndex::Dense(as_runs.index.to_dense().into_owned().into_boxed_slice());
        let as_dense = CompactTile {
            key,
            palette,
            index: dense,
        };
        let start: Vec<u8> = (0..crate::TILE_BYTES)
            .map(|i| ((i * 31) % 252) as u8)
            .collect();
        let (mut a, mut b) = (
            Tile::from_bytes(start.clone()).unwrap(),
            Tile::from_bytes(start).unwrap(),
        );
        let voter = Voter(9);
        fresh_apply_compact(&mut a, &as_runs, voter);
        fresh_apply_compact(&mut b, &as_dense, voter);
        assert!(a == b);
        // Pixel 2 of plane 1 got a seen vote (its level up by one), pixel 7 none at all.
        let before = [0, 1, 2].map(|k| (((k * TILE_PLANE + 2) * 31) % 252) as u8);
        let after = pixel_at(a.as_bytes(), 2);
        assert_eq!(fresh_level(after[1]), (fresh_level(before[1]) + 1).min(5));
        let seven = [0, 1, 2].map(|k| (((k * TILE_PLANE + 7) * 31) % 252) as u8);
        assert_eq!(pixel_at(a.as_bytes(), 7), seven);
        // A second tile from the same thread sees clean scratch.
        let mut c = Tile::filled(42);
        fresh_apply_compact(&mut c, &as_dense, voter);
        let mut d = Tile::filled(42);
        fresh_apply_compact(&mut d, &as_runs, voter);
        assert!(c == d);
    }

    #[test]
    fn three_votes_recover_either_way() {
        let voters = [Voter(1), Voter(2), Voter(3)];
        let run = |p0: [u8; 3], votes| voters.iter().fold(p0, |p, &w| fresh_vote(p, votes, w));
        let free = [0, 0, 0];
        assert_eq!(levels(run(free, SEEN))[0], 3, "added: from level 0");
        let top = [5 * 42, 0, 0];
        assert_eq!(levels(run(top, FREE))[0], 2, "removed: from the top");
    }

    #[test]
    fn one_vehicle_interleaving_with_honest_ones_cannot_write_a_prior() {
        // The adversary votes after every honest vote, every hour for 200 hours, while two
        // honest vehicles an hour see the road free: the divider it fabricates never becomes
        // a prior (tags shared by chance, about 1 vote in 136, included).
        let hours = 200;
        let at = |id: &str, hour: i64| Voter::of(id, hour * FRESH_WINDOW_NS);
        let mut p = NEW;
        let mut top = 0;
        for hour in 0..hours {
            for _ in 0..3 {
                for honest in ["honest-1", "honest-2"] {
                    p = fresh_vote(p, SEEN, at("adversary", hour));
                    top = top.max(fresh_level(p[0]));
                    p = fresh_vote(p, FREE, at(honest, hour));
                }
            }
        }
        assert!(top < FRESH_PRIOR_LEVEL, "reached level {top}");
        // The same adversary erasing a prior two honest vehicles an hour keep seeing.
        let mut p = [5 * 42, 0, 0];
        let mut bottom = 5;
        for hour in 0..hours {
            for _ in 0..3 {
                for honest in ["honest-1", "honest-2"] {
                    p = fresh_vote(p, FREE, at("adversary", hour));
                    bottom = bottom.min(fresh_level(p[0]));
                    p = fresh_vote(p, SEEN, at(honest, hour));
                }
            }
        }
        assert!(bottom >= FRESH_PRIOR_LEVEL, "fell to level {bottom}");
        // Against one honest vehicle an hour it gets one vote an hour to their one: the
        // level stays where they left it, give or take a shared tag.
        let mut p = [0, 0, 0];
        for hour in 0..20 {
            for _ in 0..3 {
                p = fresh_vote(p, SEEN, at("adversary", hour));
                p = fresh_vote(p, FREE, at("honest-1", hour));
            }
        }
        assert!(fresh_level(p[0]) <= 1, "{p:?}");
    }

    #[test]
    fn tags_depend_on_the_vehicle_and_the_hour() {
        let t = 1_700_000_000_000_000_000i64;
        let hour_start = t - t.rem_euclid(FRESH_WINDOW_NS);
        let a = Voter::of("vehicle-a", hour_start);
        assert_eq!(a, Voter::of("vehicle-a", hour_start + FRESH_WINDOW_NS - 1));
        assert!((1..=271).contains(&a.tag()));
        // The hash is pinned (DESIGN.md): fmix64 of FNV-1a of the id then the hour, values
        // computed independently.
        let pinned: Vec<u16> = (0..3)
            .map(|d| Voter::of("replay-v0", d * 24 * FRESH_WINDOW_NS).tag())
            .collect();
        assert_eq!(pinned, PINNED);
        // Ids that differ in one character share a tag about 1 time in 271.
        let (mut same, mut pairs) = (0, 0);
        for hour in 0..2000i64 {
            for a in 0..6 {
                for b in a + 1..6 {
                    pairs += 1;
                    let t = hour * FRESH_WINDOW_NS;
                    same += usize::from(
                        Voter::of(&format!("replay-v{a}"), t)
                            == Voter::of(&format!("replay-v{b}"), t),
                    );
                }
            }
        }
        let rate = same as f64 / pairs as f64;
        assert!((0.001..0.008).contains(&rate), "{rate}");
    }

    /// `Voter::of("replay-v0", d days)` for d = 0, 1, 2.
    const PINNED: [u16; 3] = [38, 207, 112];
}
