//! The lockstep run of the two-thread team: both threads stay inside one [`Team::join`] for
//! many steps, each doing its half of every stage of every step, and meet once a step.
//!
//! Why one meeting: every meeting and every cache line that crosses between the cores costs a
//! step of tens of µs a visible share of its time (`examples/lockstep_null_probe.rs` measures
//! a lockstep of two threads that share nothing against one that moves a strip of lines
//! across each step). So here the threads share as little as a split of the layer into two
//! x-strips can: the grains at the two boundaries, one way each, once a step, and the top
//! wall's row.
//!
//! **Who owns what.** The caller owns grains `0..c` and the helper `c..n`, with their sums,
//! forces and state; `c` may be any grain, inside a block or at its edge ([`Split`] chooses
//! it, see below). The pair list is cut where it meets `c`: the caller takes the list up to the
//! first pair of `c`'s block whose first grain is at or past `c`, the helper the rest (the
//! periodic seam's pairs included). Pairs whose grains lie on both sides are evaluated by *both*
//! threads (each has a private copy of those of the other's pairs that reach into its grains),
//! and each adds a pair's terms only to its own grains. The law is the same arithmetic on the
//! same inputs, so both copies of a pair hold the same force and history to the bit, and every
//! grain's sum receives the same terms in the same order as on one thread (the phases, the
//! blocks and the list, `compute_forces`): so the bits of every other thread count, whatever
//! `c` is, and the split can follow the load.
//!
//! **The split follows the load.** The blocks (so the bits) are fixed by the pair list; only
//! `c` moves. Each run of at most [`LOCKSTEP_RUN_STEPS`] steps times each thread's work (the
//! step less its wait at the meeting), and [`Split::choose`] puts `c` where a cost model (a
//! thread's pairs plus [`GRAIN_COST_IN_PAIRS`] per grain, scaled by that thread's measured
//! seconds per unit) gives both threads the same time. Why: on shared virtual machines two
//! vCPUs may run at speeds that differ for minutes at a time, and a lockstep waits for the
//! slower one every step.
//!
//! **What crosses.** Each thread reads grain state from a private full-length copy
//! ([`Mirror`]): its own grains, which it integrates there, and the other thread's *strip*
//! (the free grains its boundary pairs read), which the other thread posts once a step into a
//! mailbox ([`Mail`]) and this thread copies in. The mailbox and the meeting's posts are
//! double-buffered by the parity of the meeting, so a thread never writes a slot the other
//! may still be reading: it writes a parity's slot again only after the other has answered
//! the meeting in between, which it does after its reads. The grains' canonical arrays are
//! written back from the mirrors when the run stops.
//!
//! **The top wall** couples the two halves every step: its shift of step k + 1 needs the sum
//! of its grains' forces of step k, in member order (the caller's members first). The caller
//! posts its members' partial sum with its flags, the helper its members' forces in its
//! mailbox; after the meeting both finish the same sum from the caller's partial, set the
//! wall's acceleration, kick and drift it, and only then move the top wall's grains: each its
//! own, and its copies of those of the other's that its pairs read, by the same shift and with
//! the same arithmetic (so the wall's grains never travel in the mailbox; the bottom wall's
//! never move).
//!
//! **A step**, for each thread, from the meeting of step k on: (1) finish the top wall's step
//! k − 1 and kick and drift it for step k; move the top wall's grains; copy the other's strip
//! in. (2) The contact pass of step k over its pairs and copies. (3) In one pass over its
//! grains, their finish (forces, torques, wall rows), the second half kick of step k and,
//! unless it is the run's last step, the first half kick and drift of step k + 1 of its free
//! grains (nothing reads the state in between, so one pass over the arrays serves all three);
//! then, after an overlap alarm, the exact check of its pairs. (4) Its strip into the mailbox, and
//! the meeting of step k + 1 with both threads' flags. Before the first step, a prologue
//! kicks and drifts step 1 and meets.
//!
//! **Stopping.** A meeting whose flags ask for a list rebuild (a grain or the wall moved past
//! the rebuild distance) or show a non-finite state after the prologue's kick stops both
//! threads there, after the kick and drift of the step that needs it: the caller ends that
//! step on the usual path (`step_after_phase_a`). A meeting whose flags show an overlap past
//! its limit, a non-finite force, a non-finite state in the kicks, or a non-finite wall
//! acceleration, is an error of step k, but each thread has by then kicked and drifted its
//! own grains for step k + 1. So the run is replayed instead ([`Stopped::Replay`]): the
//! caller restores the state it saved before the run ([`Checkpoint`]: what the run writes in
//! place) and steps again on the one-step path, which meets the same error at the same step
//! with the same state. Replays happen only on the way to an error.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use super::team::{AbortOnPanic, Post, Team};
use super::{Blocks, RegionOut};
use crate::dem::grains::{GrainKind, GrainPtrs, Grains, Mirror, STATE_FIELDS, StripGrain, Written};
use crate::dem::integrate::{Simulation, Tap, Taps, WallGrains, WallRow, Win};
use crate::dem::kernel::contact::{GrainView, Pair, PassSettings};
use crate::dem::kernel::kick::{Kick, KickSettings, WallMove, kick_dispatch};
use crate::dem::kernel::scatter::{scatter_owned, scatter_pass};
use crate::dem::walls::TopWall;

/// Where a lockstep run stopped.
pub(crate) enum Stopped {
    /// Every step asked for ran to its end.
    Done,
    /// The next step stopped after its kick and drift (flags merged from both threads): a
    /// list rebuild, or a non-finite state.
    AfterKickDrift(RegionOut),
    /// One of the next `steps` steps (counted from the run's start) fails; the state is not
    /// the one-thread state: restore the [`Checkpoint`] and run them on the one-step path.
    Replay { steps: u64 },
}

/// What a lockstep run writes in place (the rest of the state it writes only when it stops,
/// from the mirrors): enough to restore the state before the run for a replay.
#[derive(Debug, Clone, Default)]
pub(crate) struct Checkpoint {
    grains: Written,
    pairs: Vec<Pair>,
    top_row_n: Vec<[f64; 2]>,
    bottom_row_n: Vec<[f64; 2]>,
}

impl Checkpoint {
    fn save(&mut self, g: &Grains, pairs: &[Pair], walls: &WallGrains) {
        self.grains.save(g);
        self.pairs.clear();
        self.pairs.extend_from_slice(pairs);
        self.top_row_n.clear();
        self.top_row_n.extend_from_slice(&walls.top.force_n);
        self.bottom_row_n.clear();
        self.bottom_row_n.extend_from_slice(&walls.bottom.force_n);
    }

    fn restore(&self, g: &mut Grains, pairs: &mut [Pair], walls: &mut WallGrains) {
        self.grains.restore(g);
        pairs.copy_from_slice(&self.pairs);
        walls.top.force_n.copy_from_slice(&self.top_row_n);
        walls.bottom.force_n.copy_from_slice(&self.bottom_row_n);
    }
}

impl Mirror {
    fn view<'a>(&'a self, radius_m: &'a [f64]) -> GrainView<'a> {
        GrainView {
            lo: 0,
            x_m: &self.x,
            z_m: &self.z,
            vx_m_s: &self.vx,
            vz_m_s: &self.vz,
            omega_rad_s: &self.om,
            radius_m,
        }
    }
}

/// The mailboxes: per meeting parity and per sender, the sender's strip and (the helper's)
/// top-wall members' forces. Written by the sender before it posts the meeting of that
/// parity, read by the other after receiving it (module docs).
struct Mail {
    strip: [[UnsafeCell<Vec<StripGrain>>; 2]; 2],
    row: [UnsafeCell<Vec<[f64; 2]>>; 2],
}

// SAFETY: each slot has one writer, and writes and reads of a slot are ordered by the posts of
// the meetings (Release / Acquire) as the module docs say.
unsafe impl Sync for Mail {}

impl Mail {
    fn new(strip_len: [usize; 2], row_len: usize) -> Mail {
        let strip = |s: usize| UnsafeCell::new(vec![[0.0; STATE_FIELDS]; strip_len[s]]);
        let row = || UnsafeCell::new(vec![[0.0; 2]; row_len]);
        Mail {
            strip: [[strip(0), strip(1)], [strip(0), strip(1)]],
            row: [row(), row()],
        }
    }

    /// The sender's slot of `parity`.
    ///
    /// # Safety
    /// Called by `sender` only, before it posts the meeting of this parity and after it has
    /// received the other's answer to the previous meeting of this parity.
    #[allow(clippy::mut_from_ref)]
    unsafe fn write(&self, parity: usize, sender: usize) -> (&mut [StripGrain], &mut [[f64; 2]]) {
        // SAFETY: the caller's guarantee: the reader is done with this slot.
        unsafe {
            (
                &mut *self.strip[parity][sender].get(),
                &mut *self.row[parity].get(),
            )
        }
    }

    /// The other's slot of `parity`.
    ///
    /// # Safety
    /// Called by the thread that is not `sender`, after receiving `sender`'s post of this
    /// parity's current meeting and before answering the next meeting.
    unsafe fn read(&self, parity: usize, sender: usize) -> (&[StripGrain], &[[f64; 2]]) {
        // SAFETY: the caller's guarantee: the writer is done with this slot.
        unsafe { (&*self.strip[parity][sender].get(), &*self.row[parity].get()) }
    }
}

/// One thread's message at a meeting.
#[derive(Clone, Copy)]
struct Flags {
    out: RegionOut,
    /// A pair of this thread's passes is past its own overlap limit.
    overlap_past_limit: bool,
    /// The caller's top-wall members' force sum in member order (the helper: unused).
    partial_top_n: [f64; 2],
}

impl Flags {
    const NONE: Flags = Flags {
        out: RegionOut::NONE,
        overlap_past_limit: false,
        partial_top_n: [0.0; 2],
    };
}

/// The meetings' posts, double-buffered by parity (index: parity, then sender).
struct Posts {
    meet: [[Post<Flags>; 2]; 2],
    abort: AtomicBool,
}

/// Raw access to the arrays both threads of a lockstep run write in place, each only its own
/// grains' entries (and pairs); the reads of the other thread's grains go through the mirrors.
struct Shared<'a> {
    grains: GrainPtrs<'a>,
    acc: *mut [f64; 4],
    rx: &'a [f64],
    rz: &'a [f64],
    pairs: *mut Pair,
    n_pairs: usize,
    rows: [RawRow<'a>; 2],
}

/// One wall's row ([`WallRow`]) with its forces behind a raw pointer.
struct RawRow<'a> {
    members: &'a [u32],
    rank: &'a [u32],
    force_n: *mut [f64; 2],
}

// SAFETY: the pointers come from exclusive borrows held for the whole run (`'a`), and the
// two threads touch disjoint parts of them (each its own grains and pairs).
unsafe impl Sync for Shared<'_> {}

impl<'a> Shared<'a> {
    fn new(
        g: &'a mut Grains,
        acc: &'a mut [[f64; 4]],
        pairs: &'a mut [Pair],
        (rx, rz): (&'a [f64], &'a [f64]),
        walls: &'a mut WallGrains,
    ) -> Shared<'a> {
        let row = |w: &'a mut WallRow| RawRow {
            members: &w.members,
            rank: &w.rank,
            force_n: w.force_n.as_mut_ptr(),
        };
        let WallGrains { top, bottom } = walls;
        Shared {
            grains: GrainPtrs::new(g),
            acc: acc.as_mut_ptr(),
            rx,
            rz,
            n_pairs: pairs.len(),
            pairs: pairs.as_mut_ptr(),
            rows: [row(top), row(bottom)],
        }
    }

    /// The window of grains `lo..hi` of the canonical arrays.
    ///
    /// # Safety
    /// No other live window (on either thread) overlaps `lo..hi` until this one is dropped.
    unsafe fn win(&self, lo: usize, hi: usize) -> Win<'_> {
        // SAFETY: exclusive by the caller's guarantee; `slices` checks the bounds.
        let (st, g) = unsafe { self.grains.slices(lo, hi) };
        let tap = |row: &RawRow<'a>| {
            let (c0, c1) = (row.rank[lo] as usize, row.rank[hi] as usize);
            Tap {
                members: &row.members[c0..c1],
                // SAFETY: a window's members are its own grains', exclusive as they are.
                force_n: unsafe { std::slice::from_raw_parts_mut(row.force_n.add(c0), c1 - c0) },
                rank: row.rank,
                first: c0 as u32,
            }
        };
        Win {
            lo,
            st,
            g,
            // SAFETY: as the grain arrays (the same length, checked by `slices`).
            acc: unsafe { std::slice::from_raw_parts_mut(self.acc.add(lo), hi - lo) },
            rx: &self.rx[lo..hi],
            rz: &self.rz[lo..hi],
            taps: Taps {
                top: tap(&self.rows[0]),
                bottom: tap(&self.rows[1]),
            },
        }
    }

    /// Pairs `lo..hi`.
    ///
    /// # Safety
    /// As [`Self::win`], for pairs.
    #[allow(clippy::mut_from_ref)]
    unsafe fn pairs(&self, lo: usize, hi: usize) -> &mut [Pair] {
        assert!(lo <= hi && hi <= self.n_pairs);
        // SAFETY: in bounds, and exclusive by the caller's guarantee.
        unsafe { std::slice::from_raw_parts_mut(self.pairs.add(lo), hi - lo) }
    }

    /// The top row's forces of members `c0..c1`.
    ///
    /// # Safety
    /// Those members are the calling thread's grains' and no window of it is alive.
    unsafe fn top_row(&self, c0: usize, c1: usize) -> &[[f64; 2]] {
        assert!(c0 <= c1 && c1 <= self.rows[0].members.len());
        // SAFETY: in bounds; only this thread writes these entries (its finish), not now.
        unsafe { std::slice::from_raw_parts(self.rows[0].force_n.add(c0), c1 - c0) }
    }
}

/// One pass of a thread's contact pass: a run of pairs in list order, either its own (in the
/// list) or its copies of the other's, and whether every pair of it has both grains in the
/// thread's range (the plain pass) or some reach out (the pass that adds to own grains only).
#[derive(Debug, Clone)]
struct Task {
    own: bool,
    pairs: std::ops::Range<usize>,
    both_grains_own: bool,
}

/// One thread's share of a lockstep run.
#[derive(Debug, Clone)]
struct Side {
    /// Its grains.
    lo: usize,
    hi: usize,
    /// The pairs whose records it writes (indices into the list).
    pairs: std::ops::Range<usize>,
    /// Its contact pass: phase A's blocks, then phase B's, each block's pairs in list order.
    tasks: Vec<Task>,
    /// Its private copies of the other thread's pairs that touch its grains, in list order.
    copies: Vec<Pair>,
    /// The list index of each copy, to refresh them from the list before a run.
    copy_of: Vec<u32>,
    /// The other thread's free grains its passes read (ascending), copied in from the mailbox.
    reads: Vec<u32>,
    /// The other thread's top-wall grains its passes read: not posted (a wall's grains move
    /// rigidly with it, so this thread moves its copies itself, with the same arithmetic; the
    /// bottom wall's never move).
    reads_top: Vec<u32>,
    /// Its grains the other thread reads (the other's `reads`), posted in the mailbox.
    sends: Vec<u32>,
    /// Its top-wall members (a range of the row).
    top_members: std::ops::Range<usize>,
    /// Seconds it worked (the run less its waits at the meetings).
    busy_s: f64,
}

/// The two threads' shares for the split at grain `c` (the caller's grains `0..c`), from the
/// list: who writes which pair records, which pairs each evaluates for the other too, the
/// order of each one's contact pass, and which grains cross. `None` unless `0 < c < n`.
///
/// Any `c` gives the same bits: a grain's sum receives its terms in the order of the phases,
/// the blocks and the list (`compute_forces`), whichever thread adds them, and each thread runs
/// every pair that touches its grains in that order. So the split can follow the load.
fn sides(
    blocks: &Blocks,
    c: usize,
    pairs: &[Pair],
    walls: &WallGrains,
    kind: &[GrainKind],
) -> Option<[Side; 2]> {
    let nb = blocks.count();
    let n = blocks.grain_start[nb] as usize;
    if c == 0 || c >= n {
        return None;
    }
    // The caller writes the records before the first pair of the list whose first grain is
    // past the split and that lies in a normal block segment after the caller's last...:
    // with rows in grain order, the records of the caller's pairs form the list's prefix up
    // to the first pair of c's block with its first grain from c on (the seam pairs, at the
    // end, are the helper's).
    let bc = (0..nb)
        .find(|&b| (blocks.grain_start[b + 1] as usize) > c)
        .unwrap_or(nb - 1);
    let seg = blocks.normal_pairs(bc);
    let split_pair = seg.start + pairs[seg.clone()].partition_point(|p| (p.i as usize) < c);
    let owner = |k: usize| usize::from(k >= split_pair);
    let range = [0..c, c..n];
    let touches = |s: usize, p: &Pair| {
        range[s].contains(&(p.i as usize)) || range[s].contains(&(p.j as usize))
    };
    let both_in = |s: usize, p: &Pair| {
        range[s].contains(&(p.i as usize)) && range[s].contains(&(p.j as usize))
    };
    let mut out: [Side; 2] = std::array::from_fn(|s| Side {
        lo: range[s].start,
        hi: range[s].end,
        pairs: if s == 0 {
            0..split_pair
        } else {
            split_pair..pairs.len()
        },
        tasks: Vec::new(),
        copies: Vec::new(),
        copy_of: Vec::new(),
        reads: Vec::new(),
        reads_top: Vec::new(),
        sends: Vec::new(),
        top_members: 0..0,
        busy_s: 0.0,
    });
    for (s, side) in out.iter_mut().enumerate() {
        for phase in 0..2 {
            for b in (phase..nb).step_by(2) {
                for seg in [blocks.normal_pairs(b), blocks.seam_pairs(b)] {
                    // Each segment's part before the ownership cut, then after it: list order.
                    let cut = split_pair.clamp(seg.start, seg.end);
                    for part in [seg.start..cut, cut..seg.end] {
                        if part.is_empty() {
                            continue;
                        }
                        if owner(part.start) == s {
                            let all_own = pairs[part.clone()].iter().all(|p| both_in(s, p));
                            side.tasks.push(Task {
                                own: true,
                                pairs: part,
                                both_grains_own: all_own,
                            });
                        } else {
                            let from = side.copies.len();
                            for k in part.filter(|&k| touches(s, &pairs[k])) {
                                side.copies.push(pairs[k]);
                                side.copy_of.push(k as u32);
                            }
                            if side.copies.len() > from {
                                side.tasks.push(Task {
                                    own: false,
                                    pairs: from..side.copies.len(),
                                    both_grains_own: false,
                                });
                            }
                        }
                    }
                }
            }
        }
    }
    // Each thread reads the other's grains of the pairs it evaluates.
    for s in 0..2 {
        let other = 1 - s;
        let side = &out[s];
        let own_pairs = side
            .tasks
            .iter()
            .filter(|t| t.own)
            .flat_map(|t| &pairs[t.pairs.clone()]);
        let mut reads: Vec<u32> = own_pairs
            .chain(&side.copies)
            .flat_map(|p| [p.i, p.j])
            .filter(|&g| range[other].contains(&(g as usize)))
            .collect();
        reads.sort_unstable();
        reads.dedup();
        let (free, wall_grains): (Vec<u32>, Vec<u32>) = reads
            .into_iter()
            .partition(|&g| kind[g as usize] == GrainKind::Free);
        out[s].reads_top = wall_grains
            .into_iter()
            .filter(|&g| kind[g as usize] == GrainKind::TopWall)
            .collect();
        out[other].sends.clone_from(&free);
        out[s].reads = free;
    }
    let split_member = walls.top.rank[c] as usize;
    out[0].top_members = 0..split_member;
    out[1].top_members = split_member..walls.top.members.len();
    Some(out)
}

/// The split of a lockstep run between the two threads, kept from one run to the next: the
/// caller's grains `0..c`, and each thread's time per unit of the cost model, measured.
#[derive(Debug, Clone, Default)]
pub(crate) struct Split {
    /// The caller's last grain + 1 (0: not chosen yet for these grains).
    c: usize,
    /// For the grain count `c` was chosen for.
    n: usize,
    /// Seconds per cost unit of each thread, smoothed over the runs (0: not measured).
    s_per_unit: [f64; 2],
    /// The cost model's table ([`Split::costs`]) for the list of the build it was made for.
    costs: Option<(u64, Vec<[f64; 2]>)>,
    /// The two threads' shares ([`sides`]) of the last run, for its list's build and split:
    /// both stay as they are until the list is rebuilt or the split moves (they read the
    /// grains' kinds and the walls' rows too, which only a rebuild with reordering changes;
    /// making them is most of a run's set-up).
    sides: Option<(u64, usize, [Side; 2])>,
    /// The threads' mirrors, kept for their arrays.
    mirrors: [Mirror; 2],
    /// A split forced for tests (any split gives the same bits).
    #[cfg(test)]
    pub(crate) forced: Option<usize>,
}

/// Relative cost of a grain (kicks, finish) against a pair evaluation in the contact pass,
/// from the one-thread stage profile of `examples/dem_probe.rs` (integrate and contacts per
/// grain-step, pairs per grain).
const GRAIN_COST_IN_PAIRS: f64 = 0.5;

/// A lockstep run of fewer steps keeps the split's measurement out: its fixed costs weigh.
const SPLIT_MEASURE_MIN_STEPS: u64 = 200;

/// Steps of one lockstep run at most, so that the split can follow the two CPUs' speeds.
pub(crate) const LOCKSTEP_RUN_STEPS: u64 = 500;

/// The helper's seconds per cost unit over the caller's (the smoothed ones of [`Split`]) after
/// the last measured run of any simulation of this process (`f64` bits; 0: none yet), which a
/// simulation's runs start from, instead of equal speeds, until both of its own are measured.
/// Why: the two CPUs' speeds are the machine's, not a simulation's, and a first run split as if
/// they were equal waits for the slower one every step, which a process that runs simulation
/// after simulation (the bench's repeats, a planner's forecasts) would pay each time.
static LAST_SPEED_RATIO: AtomicU64 = AtomicU64::new(0);

impl Split {
    /// Each thread's cost (in pair evaluations) for the split at every grain c = 0..=n.
    fn costs(pairs: &[Pair], n: usize) -> Vec<[f64; 2]> {
        // A pair is evaluated by the caller if a grain is below c, by the helper if one is at
        // or above c.
        let mut low = vec![0u32; n + 1];
        let mut high = vec![0u32; n + 1];
        for p in pairs {
            let (a, b) = (p.i.min(p.j) as usize, p.i.max(p.j) as usize);
            low[a] += 1;
            high[b] += 1;
        }
        let total_high: u32 = high.iter().sum();
        let mut out = Vec::with_capacity(n + 1);
        let (mut below_low, mut below_high) = (0u32, 0u32);
        for c in 0..=n {
            let caller = c as f64 * GRAIN_COST_IN_PAIRS + below_low as f64;
            let helper = (n - c) as f64 * GRAIN_COST_IN_PAIRS + (total_high - below_high) as f64;
            out.push([caller, helper]);
            if c < n {
                below_low += low[c];
                below_high += high[c];
            }
        }
        out
    }

    /// [`Split::costs`] for the list of build `build`, made once per build.
    fn costs_for(&mut self, pairs: &[Pair], n: usize, build: u64) -> &[[f64; 2]] {
        if !matches!(&self.costs, Some((b, t)) if *b == build && t.len() == n + 1) {
            self.costs = Some((build, Split::costs(pairs, n)));
        }
        match &self.costs {
            Some((_, t)) => t,
            None => &[],
        }
    }

    /// The two threads' shares for the split at `c` of the list of build `build`: those of
    /// the last run if they were made for the same, with its copies of the other's pairs
    /// refreshed from the list; else new ones.
    fn take_sides(
        &mut self,
        build: u64,
        c: usize,
        list: (&Blocks, &[Pair]),
        walls: &WallGrains,
        kind: &[GrainKind],
    ) -> Option<[Side; 2]> {
        let (blocks, pairs) = list;
        match self.sides.take() {
            Some((b, kept_c, mut kept)) if b == build && kept_c == c => {
                for side in &mut kept {
                    for (copy, &k) in side.copies.iter_mut().zip(&side.copy_of) {
                        *copy = pairs[k as usize];
                    }
                    side.busy_s = 0.0;
                }
                Some(kept)
            }
            _ => sides(blocks, c, pairs, walls, kind),
        }
    }

    /// Keeps a run's shares for the next run.
    fn keep_sides(&mut self, build: u64, c: usize, sides: [Side; 2]) {
        self.sides = Some((build, c, sides));
    }

    /// The split for the next run: the one that balances the two threads' predicted times.
    fn choose(&mut self, pairs: &[Pair], n: usize, build: u64) -> usize {
        #[cfg(test)]
        if let Some(c) = self.forced {
            return c;
        }
        let (c_now, n_now, [u0, u1]) = (self.c, self.n, self.s_per_unit);
        let costs = self.costs_for(pairs, n, build);
        let [u0, u1] = if u0 > 0.0 && u1 > 0.0 {
            [u0, u1]
        } else {
            let ratio = f64::from_bits(LAST_SPEED_RATIO.load(Ordering::Relaxed));
            [
                1.0,
                if ratio.is_finite() && ratio > 0.0 {
                    ratio
                } else {
                    1.0
                },
            ]
        };
        let predicted = |c: usize| (u0 * costs[c][0]).max(u1 * costs[c][1]);
        let best = (1..n).min_by(|&a, &b| predicted(a).total_cmp(&predicted(b)));
        let best = best.unwrap_or(n / 2);
        // Move only for a predicted gain of more than half a per cent: each run's measurement
        // is noisy, and a split that moves makes the threads' shares anew.
        if n_now == n && c_now > 0 && c_now < n && predicted(best) > 0.995 * predicted(c_now) {
            return c_now;
        }
        self.c = best;
        self.n = n;
        best
    }

    /// A run of `steps` steps with the split at `c`, each thread busy `busy_s`.
    fn measured(&mut self, list: (&[Pair], u64), n: usize, c: usize, steps: u64, busy_s: [f64; 2]) {
        if steps < SPLIT_MEASURE_MIN_STEPS || n != self.n {
            return;
        }
        let (pairs, build) = list;
        let cost = self.costs_for(pairs, n, build)[c];
        for s in 0..2 {
            if cost[s] > 0.0 && busy_s[s] > 0.0 {
                let u = busy_s[s] / (cost[s] * steps as f64);
                self.s_per_unit[s] = if self.s_per_unit[s] > 0.0 {
                    0.5 * (self.s_per_unit[s] + u)
                } else {
                    u
                };
            }
        }
        let [u0, u1] = self.s_per_unit;
        if u0 > 0.0 && u1 > 0.0 {
            LAST_SPEED_RATIO.store((u1 / u0).to_bits(), Ordering::Relaxed);
        }
    }
}

/// What both threads of a lockstep run need besides the grain data.
struct Plan {
    pass: PassSettings,
    /// The first kick of a step, without the wall's velocity and shift; with
    /// [`Kick::TwoHalvesDrift`] also the previous step's second kick, whose constants are the
    /// same but for the drift.
    first: KickSettings,
    /// The second kick of the run's last step (every other step's runs with the next step's
    /// first).
    second: KickSettings,
    half_dt_s: f64,
    dt_s: f64,
    rebuild_d2_m2: f64,
    gravity_m_s2: [f64; 2],
    wall_at_build_m: [f64; 2],
    max_overlap_fraction: f64,
    period_m: Option<f64>,
    steps: u64,
}

/// One thread's result: the steps it completed, where it stopped, and its copy of the wall.
struct SideOut {
    done: u64,
    stopped: Stopped,
    top: Option<TopWall>,
}

impl Simulation {
    /// Whether [`Self::lockstep`] can take the next steps: a list built for these grains
    /// (its reference positions), with at least four blocks and no leftover pairs.
    pub(crate) fn lockstep_fits(&self) -> bool {
        let b = &self.list.blocks;
        let nb = b.count();
        nb >= 4
            && b.leftover(self.list.pairs.len()) == 0
            && self.list.reference_positions().0.len() == self.grains.len()
    }

    /// Up to `steps` steps in lockstep on the team (module docs): returns the steps completed
    /// and where it stopped; a stopped step is left for the caller (see [`Stopped`]). Call only
    /// inside the team's run (its helper serving) and when [`Self::lockstep_fits`]; `None`
    /// (nothing done) if the list's pairs do not allow it after all.
    pub(crate) fn lockstep(&mut self, team: &Team, steps: u64) -> Option<(u64, Stopped)> {
        self.size_scratch();
        let n = self.grains.len();
        let build = self.list.builds;
        let c = self.split.choose(&self.list.pairs, n, build);
        let [side0, side1] = self.split.take_sides(
            build,
            c,
            (&self.list.blocks, &self.list.pairs),
            &self.walls,
            &self.grains.kind,
        )?;
        self.checkpoint
            .save(&self.grains, &self.list.pairs, &self.walls);
        let dt = self.opts.dt_s;
        let h = 0.5 * dt;
        let rebuild_d2 = 0.25 * self.opts.skin_m * self.opts.skin_m;
        let plan_pass = self.pass_settings(dt);
        let first = self.kick_settings(h, dt, rebuild_d2, None);
        let second = self.kick_settings(h, 0.0, rebuild_d2, None);
        let top = self.top.clone();
        let mut mirrors = std::mem::take(&mut self.split.mirrors);
        for m in &mut mirrors {
            m.copy_of(&self.grains);
        }
        let mail = Mail::new(
            [side0.sends.len(), side1.sends.len()],
            side1.top_members.len(),
        );
        let (pairs, _, rx, rz) = self.list.parts();
        let plan = Plan {
            pass: plan_pass,
            first,
            second,
            half_dt_s: h,
            dt_s: dt,
            rebuild_d2_m2: rebuild_d2,
            gravity_m_s2: self.opts.gravity_m_s2,
            wall_at_build_m: self.wall_at_build_m,
            max_overlap_fraction: self.opts.max_overlap_fraction,
            period_m: self.opts.period_m,
            steps,
        };
        let shared = Shared::new(
            &mut self.grains,
            &mut self.grain_sums,
            pairs,
            (rx, rz),
            &mut self.walls,
        );
        let posts = Posts {
            meet: [
                [Post::new(Flags::NONE), Post::new(Flags::NONE)],
                [Post::new(Flags::NONE), Post::new(Flags::NONE)],
            ],
            abort: AtomicBool::new(false),
        };
        let helper_top = top.clone();
        let [m0, m1] = &mut mirrors;
        let (mut side0, mut side1) = (side0, side1);
        let (caller, helper) = team.join(
            || {
                let _abort = AbortOnPanic(&posts.abort);
                team.wait_for_helper();
                run_side(0, &plan, &shared, &posts, &mail, &mut side0, m0, top)
            },
            || {
                let _abort = AbortOnPanic(&posts.abort);
                run_side(1, &plan, &shared, &posts, &mail, &mut side1, m1, helper_top)
            },
        );
        debug_assert_eq!(caller.done, helper.done);
        let busy_s = [side0.busy_s, side1.busy_s];
        self.split
            .measured((&self.list.pairs, build), n, c, caller.done, busy_s);
        if let Stopped::Replay { .. } = caller.stopped {
            // The canonical arrays were written in place; the checkpoint restores them.
            let (pairs, _, _, _) = self.list.parts();
            self.checkpoint
                .restore(&mut self.grains, pairs, &mut self.walls);
            self.grain_sums.fill([0.0; 4]);
            self.split.keep_sides(build, c, [side0, side1]);
            self.split.mirrors = mirrors;
            return Some((0, caller.stopped));
        }
        debug_assert_eq!(caller.top, helper.top);
        // The mirrors' own grains into the canonical arrays.
        let g = &mut self.grains;
        for (m, s) in [(&mirrors[0], &side0), (&mirrors[1], &side1)] {
            m.write_back(g, s.lo..s.hi);
        }
        self.top = caller.top;
        self.split.keep_sides(build, c, [side0, side1]);
        self.split.mirrors = mirrors;
        Some((caller.done, caller.stopped))
    }
}

/// The meeting numbered `q` (from 1): posts `mine`, returns the other's (None: the other
/// panicked).
fn meet(posts: &Posts, me: usize, q: u64, mine: Flags) -> Option<Flags> {
    let parity = (q % 2) as usize;
    // Each parity's posts carry every other meeting: message (q + 1) / 2 on them.
    let seq = q.div_ceil(2);
    // SAFETY: one sender per post; the reader took this post's previous message (meeting
    // q − 2) before answering meeting q − 1, which this thread has received.
    unsafe { posts.meet[parity][me].send(seq, mine) };
    posts.meet[parity][1 - me].recv(seq, &posts.abort)
}

/// The kick `k` of this thread's free grains in its mirror (the top wall's grains too if `k`
/// moves them), without a finish (the prologue's): the first non-finite grain, and whether one
/// moved past the rebuild distance.
fn kick_mirror(
    k: &KickSettings,
    kind: Kick,
    side: &Side,
    shared: &Shared,
    m: &mut Mirror,
) -> (usize, bool) {
    let (lo, hi) = (side.lo, side.hi);
    // SAFETY: this thread's grains, which the other thread never touches, and no other window
    // of them is alive (the prologue runs before the first contact pass).
    let mut own = unsafe { shared.win(lo, hi) };
    let (a, _) = own.kick_parts(Some(m.state(lo, hi)));
    let o = kick_dispatch(k, kind, lo, a, None);
    (o.bad_state, o.moved)
}

/// This thread's strip, from its mirror, into the mailbox slot of meeting `q`; the helper's
/// top-wall members' forces too.
fn post_strip(me: usize, q: u64, side: &Side, shared: &Shared, mail: &Mail, m: &Mirror) {
    // SAFETY: this thread is the sender, before meeting q and after the other's answer to
    // meeting q − 1, which came after its reads of this slot (meeting q − 2's).
    let (strip, row) = unsafe { mail.write((q % 2) as usize, me) };
    for (s, &g) in strip.iter_mut().zip(&side.sends) {
        let g = g as usize;
        *s = m.get(g);
    }
    if me == 1 {
        // SAFETY: the helper's own members; its finish is over.
        let own = unsafe { shared.top_row(side.top_members.start, side.top_members.end) };
        row.copy_from_slice(own);
    }
}

/// Copies the other thread's strip of meeting `q` into the mirror, and moves the mirror's copies
/// of the other's top-wall grains by `wall`, as their owner moves them.
fn take_strip(
    me: usize,
    q: u64,
    side: &Side,
    mail: &Mail,
    m: &mut Mirror,
    wall: Option<&WallMove>,
) {
    // SAFETY: the other thread posted meeting q after writing this slot, this thread has
    // received it, and answers meeting q + 1 only after these reads.
    let (strip, _) = unsafe { mail.read((q % 2) as usize, 1 - me) };
    for (s, &g) in strip.iter().zip(&side.reads) {
        let g = g as usize;
        m.set(g, *s);
    }
    if let Some(w) = wall {
        for &g in &side.reads_top {
            m.move_with_wall(w, g as usize);
        }
    }
}

impl Mirror {
    /// Moves the mirror's top-wall grain `g` by `w`, as `kick_block` moves its own.
    fn move_with_wall(&mut self, w: &WallMove, g: usize) {
        w.apply(
            &mut self.x[g],
            &mut self.z[g],
            &mut self.vx[g],
            &mut self.vz[g],
        );
    }
}

/// Whether a pair of `pairs` is past its own overlap limit (the check `forces_checked` makes
/// after an alarm).
fn past_limit(pairs: &[Pair], r: &[f64], fraction: f64) -> bool {
    pairs
        .iter()
        .any(|p| p.overlap_m > fraction * r[p.i as usize].min(r[p.j as usize]))
}

/// One thread's steps of a lockstep run; `me`: 0 the caller, 1 the helper.
#[allow(clippy::too_many_arguments)]
fn run_side(
    me: usize,
    plan: &Plan,
    shared: &Shared,
    posts: &Posts,
    mail: &Mail,
    side: &mut Side,
    m: &mut Mirror,
    mut top: Option<TopWall>,
) -> SideOut {
    let (lo, hi) = (side.lo, side.hi);
    let mut since = std::time::Instant::now();
    let stop = |done: u64, stopped: Stopped, top: Option<TopWall>| SideOut { done, stopped, top };
    let s = &plan.pass;
    let wall_moved = |top: &Option<TopWall>| {
        let d2 = top
            .as_ref()
            .map_or(0.0, |w| w.moved_d2_m2(plan.wall_at_build_m));
        d2.is_nan() || d2 > plan.rebuild_d2_m2
    };

    // Prologue: the first step's kick and drift, as on the one-step path (the wall's shift is
    // known: the caller ended the previous step).
    let mut kick = plan.first;
    if let Some(w) = top.as_mut() {
        kick.top_wall = Some(WallMove::kick_drift(
            w,
            plan.half_dt_s,
            plan.dt_s,
            plan.period_m,
        ));
    }
    let (bad, moved) = kick_mirror(&kick, Kick::HalfDrift, side, shared, m);
    let mut q = 1;
    post_strip(me, q, side, shared, mail, m);
    let mine = Flags {
        out: RegionOut {
            bad_state: bad,
            moved,
            ..RegionOut::NONE
        },
        ..Flags::NONE
    };
    side.busy_s += since.elapsed().as_secs_f64();
    let Some(theirs) = meet(posts, me, q, mine) else {
        return stop(0, Stopped::Done, top);
    };
    since = std::time::Instant::now();
    let a = mine.out.merge(theirs.out);
    if a.bad_state != usize::MAX || a.moved || wall_moved(&top) {
        return stop(0, Stopped::AfterKickDrift(a), top);
    }
    take_strip(me, q, side, mail, m, kick.top_wall.as_ref());

    for k in 1..=plan.steps {
        // The contact pass of step k: phase A (even blocks), then phase B (odd blocks and the
        // pairs that reach into the other's grains), as each grain's sum must receive them.
        let mut o = RegionOut::NONE;
        {
            let view = m.view(shared.grains.r);
            // SAFETY: this thread's sums and pairs; the other never touches them.
            let mut own = unsafe { shared.win(lo, hi) };
            let pairs = unsafe { shared.pairs(side.pairs.start, side.pairs.end) };
            let local =
                |r: &std::ops::Range<usize>| r.start - side.pairs.start..r.end - side.pairs.start;
            let from = view.from(lo);
            for t in &side.tasks {
                o.any_overlap |= match (t.own, t.both_grains_own) {
                    (true, true) => scatter_pass(s, &from, &mut pairs[local(&t.pairs)], own.acc),
                    (true, false) => {
                        scatter_owned(s, &view, &mut pairs[local(&t.pairs)], lo, own.acc)
                    }
                    (false, _) => {
                        scatter_owned(s, &view, &mut side.copies[t.pairs.clone()], lo, own.acc)
                    }
                };
            }
            // The finish of its grains, the second half kick of step k and, unless it is the
            // last, the first half kick and drift of step k + 1 of the free grains (the wall's
            // grains wait for its shift), in one pass over the grains.
            let (kick, kind) = if k == plan.steps {
                (&plan.second, Kick::Half)
            } else {
                (&plan.first, Kick::TwoHalvesDrift)
            };
            let out = own.finish_kick(kick, kind, Some(m.state(lo, hi)));
            o = o.finished((out.bad_force, out.bad_state));
            o.moved = out.moved;
        }
        let mut overlap_past_limit = false;
        if o.any_overlap {
            // SAFETY: as above; no other reference to these pairs is alive now.
            let pairs = unsafe { shared.pairs(side.pairs.start, side.pairs.end) };
            let f = plan.max_overlap_fraction;
            overlap_past_limit = past_limit(pairs, shared.grains.r, f)
                || past_limit(&side.copies, shared.grains.r, f);
        }
        let last = k == plan.steps;
        q += 1;
        post_strip(me, q, side, shared, mail, m);
        let mut partial = [0.0; 2];
        if me == 0 {
            // SAFETY: the caller's own members; its finish is over.
            for f in unsafe { shared.top_row(side.top_members.start, side.top_members.end) } {
                partial[0] += f[0];
                partial[1] += f[1];
            }
        }
        let mine = Flags {
            out: o,
            overlap_past_limit,
            partial_top_n: partial,
        };
        side.busy_s += since.elapsed().as_secs_f64();
        let Some(theirs) = meet(posts, me, q, mine) else {
            return stop(k - 1, Stopped::Done, top);
        };
        since = std::time::Instant::now();
        let out = mine.out.merge(theirs.out);
        let replay = Stopped::Replay {
            steps: if last { k } else { k + 1 },
        };
        if mine.overlap_past_limit
            || theirs.overlap_past_limit
            || out.bad_force != usize::MAX
            || out.bad_state != usize::MAX
        {
            return stop(k - 1, replay, top);
        }
        // The top wall's step k: its grains' forces in member order, from the caller's partial
        // sum on through the helper's members.
        let mut wall = None;
        if let Some(w) = top.as_mut() {
            let mut f = if me == 0 {
                partial
            } else {
                theirs.partial_top_n
            };
            let row: &[[f64; 2]] = if me == 0 {
                // SAFETY: the helper wrote its slot of meeting q before posting it, and this
                // thread has received that post.
                unsafe { mail.read((q % 2) as usize, 1) }.1
            } else {
                // SAFETY: the helper's own members; its finish is over.
                unsafe { shared.top_row(side.top_members.start, side.top_members.end) }
            };
            for e in row {
                f[0] += e[0];
                f[1] += e[1];
            }
            w.set_forces(f, plan.gravity_m_s2);
            if !(w.accel_m_s2[0].is_finite() && w.accel_m_s2[1].is_finite()) {
                return stop(k - 1, replay, top);
            }
            w.kick(plan.half_dt_s);
            if last {
                break;
            }
            wall = Some(WallMove::kick_drift(
                w,
                plan.half_dt_s,
                plan.dt_s,
                plan.period_m,
            ));
        }
        if last {
            break;
        }
        // Step k + 1's move of this thread's top-wall grains.
        if let Some(w) = &wall {
            for &g in &shared.rows[0].members[side.top_members.clone()] {
                m.move_with_wall(w, g as usize);
            }
        }
        if out.moved || wall_moved(&top) {
            return stop(k, Stopped::AfterKickDrift(out), top);
        }
        take_strip(me, q, side, mail, m, wall.as_ref());
    }
    stop(plan.steps, Stopped::Done, top)
}
