//! How a DEM step's work is spread over threads, and the one place that chooses how:
//! [`Schedule::select`].
//!
//! | schedule | threads | what |
//! |---|---|---|
//! | [`Schedule::Serial`] | 1 | every unit of every region on the calling thread |
//! | [`Schedule::Blocks`] | any | each region's units split in halves with `rayon::join`, recursively |
//! | [`Schedule::Team`] | 2 | a helper thread kept awake for the run (`team.rs`); each region split once |
//! | [`Schedule::Lockstep`] | 2 | the team, both threads inside one region for many steps (`lockstep.rs`) |
//!
//! Every schedule computes the same units (`Units`: pairs of blocks fixed by the neighbour list
//! alone, never by the thread count), so every schedule on every thread count gives the same
//! bits. This file also holds the units, the jobs a region runs on them, and their splitting.

use super::integrate::Win;
use super::kernel::contact::{self, History, Pair, PassSettings};
use super::kernel::kick::{Kick, KickOut, KickSettings, kick_dispatch};
use super::kernel::scatter::{scatter_defer_pass, scatter_pass, scatter_seam_pass};
use super::neighbours::Blocks;
use team::Team;

pub mod check;
pub(crate) mod lockstep;
pub mod team;

/// The shortest run that starts the two-thread team (starting its helper costs tens of µs).
pub const TEAM_MIN_STEPS: u64 = 64;

/// How a run's steps are spread over threads. Speed only: every schedule gives the same bits
/// on every thread count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Schedule {
    /// Every region's units one after the other on the calling thread.
    Serial,
    /// Each region's units split in halves with `rayon::join`, recursively: any thread count.
    Blocks,
    /// Two threads: a helper thread kept awake for the run, each region split once between it
    /// and the caller.
    Team,
    /// Two threads: the team, the steps run in lockstep (both threads in one region for many
    /// steps, meeting once a step) wherever the list allows, else as [`Schedule::Team`].
    Lockstep,
}

impl Schedule {
    /// Every schedule.
    pub const ALL: [Schedule; 4] = [
        Schedule::Serial,
        Schedule::Blocks,
        Schedule::Team,
        Schedule::Lockstep,
    ];

    /// The schedule for a run of `steps` steps on a rayon pool of `threads` threads: serial on
    /// one, the lockstep team on exactly two when the run is long enough to pay for starting its
    /// helper, and rayon's blocks on every other count.
    pub fn select(threads: usize, steps: u64) -> Schedule {
        match threads {
            0 | 1 => Schedule::Serial,
            2 if steps >= TEAM_MIN_STEPS => Schedule::Lockstep,
            _ => Schedule::Blocks,
        }
    }

    /// How a step of this schedule runs its regions without the team (whose helper only a
    /// run starts): on the calling thread for [`Schedule::Serial`], with rayon otherwise.
    pub(crate) fn step_exec(self) -> Exec<'static> {
        match self {
            Schedule::Serial => Exec::Serial,
            _ => Exec::Rayon,
        }
    }

    /// The name used in reports: "serial", "blocks", "team", "lockstep".
    pub fn name(self) -> &'static str {
        match self {
            Schedule::Serial => "serial",
            Schedule::Blocks => "blocks",
            Schedule::Team => "team",
            Schedule::Lockstep => "lockstep",
        }
    }
}

/// What one task of a parallel region does with its unit (see [`Units`]).
#[derive(Clone, Copy)]
pub(crate) enum Job<'s> {
    /// Half kick and drift of the unit's grains.
    KickDrift(&'s KickSettings),
    /// Phase A: the pairs of the unit's even block.
    PhaseA(&'s PassSettings),
    /// Half kick and drift of the unit's grains, then phase A on them, the pairs' updated
    /// history held back in the side buffer (a rebuild found necessary after the region drops
    /// it; phase B commits it otherwise).
    KickDriftPhaseA(&'s KickSettings, &'s PassSettings),
    /// Phase B: the pairs of the unit's odd block (and the seam pairs, for the last); with
    /// `commit`, the held-back history of the even block after it (block 0 for the last unit);
    /// then, with `Some(kick)`, the finish of the unit's grains (their sums are complete then).
    PhaseB {
        pass: &'s PassSettings,
        commit: bool,
        finish: Option<Option<&'s KickSettings>>,
    },
    /// The finish of the unit's grains, after the leftover phase.
    Finish(Option<&'s KickSettings>),
}

/// Block 0 in phase B, handed to the last unit: its grains, its pairs and their side buffer.
pub(crate) struct Head<'a> {
    pub(crate) w: Win<'a>,
    pub(crate) pairs: &'a mut [Pair],
    pub(crate) side: &'a mut [History],
}

/// The results of a region: or-flags and first indices (`usize::MAX`: none), whose
/// reductions do not depend on how the region was split.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RegionOut {
    pub(crate) any_overlap: bool,
    pub(crate) bad_force: usize,
    pub(crate) bad_state: usize,
    pub(crate) moved: bool,
}

impl RegionOut {
    pub(crate) const NONE: RegionOut = RegionOut {
        any_overlap: false,
        bad_force: usize::MAX,
        bad_state: usize::MAX,
        moved: false,
    };

    /// With the (first bad force, first bad state) of a finish.
    pub(crate) fn finished(self, (bad_force, bad_state): (usize, usize)) -> RegionOut {
        RegionOut {
            bad_force: self.bad_force.min(bad_force),
            bad_state: self.bad_state.min(bad_state),
            ..self
        }
    }

    pub(crate) fn merge(self, o: RegionOut) -> RegionOut {
        RegionOut {
            any_overlap: self.any_overlap | o.any_overlap,
            bad_force: self.bad_force.min(o.bad_force),
            bad_state: self.bad_state.min(o.bad_state),
            moved: self.moved | o.moved,
        }
    }
}

/// The units of a region: in phase 0 (A, and the per-grain passes) unit k is blocks 2k and
/// 2k + 1; in phase 1 (B) it is blocks 2k + 1 and 2k + 2, the last one block B − 1 and (as the
/// separate "head" window) block 0.
pub(crate) struct Units<'b> {
    pub(crate) blocks: &'b Blocks,
    pub(crate) n: usize,
}

impl Units<'_> {
    /// First grain of unit k of `phase` (k = B/2: the end).
    pub(crate) fn grain(&self, phase: usize, k: usize) -> usize {
        let nb = self.blocks.count();
        if k == nb / 2 {
            self.n
        } else {
            self.blocks.grain_start[2 * k + phase] as usize
        }
    }

    /// First pair of unit k of `phase` (k = B/2: the start of the leftovers).
    pub(crate) fn pair(&self, phase: usize, k: usize) -> usize {
        let nb = self.blocks.count();
        if k == nb / 2 {
            self.blocks.seg[2 * nb] as usize
        } else {
            self.blocks.seg[2 * (2 * k + phase)] as usize
        }
    }
}

/// How a region's units are run.
#[derive(Clone, Copy)]
pub(crate) enum Exec<'t> {
    /// One after the other on this thread.
    Serial,
    /// Split in halves with `rayon::join`, recursively.
    Rayon,
    /// Split once: the first half on this thread, the second on the run's helper thread.
    Team(&'t Team),
}

/// Runs `job` on units `units` of `phase`, given their grains `w`, pairs `pairs` and the
/// pairs' side buffer `side`, split in halves at unit boundaries (see [`Exec`]). The head
/// (phase B) goes with the last unit. How it is split changes who computes a unit, never what
/// a unit computes: the units of a region touch disjoint grains and pairs.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_units(
    geo: &Units,
    job: Job,
    phase: usize,
    units: std::ops::Range<usize>,
    w: Win,
    pairs: &mut [Pair],
    side: &mut [History],
    head: Option<Head>,
    exec: Exec,
) -> RegionOut {
    if units.len() <= 1 {
        return leaf(geo, job, units.start, w, pairs, side, head);
    }
    let mid = units.start + units.len() / 2;
    let (wl, wr) = w.split(geo.grain(phase, mid));
    let at = geo.pair(phase, mid) - geo.pair(phase, units.start);
    let (pl, pr) = pairs.split_at_mut(at);
    let (sl, sr) = side.split_at_mut(at);
    let (left, right) = (units.start..mid, mid..units.end);
    let (a, b) = match exec {
        Exec::Rayon => rayon::join(
            || run_units(geo, job, phase, left, wl, pl, sl, None, exec),
            || run_units(geo, job, phase, right, wr, pr, sr, head, exec),
        ),
        Exec::Team(team) => team.join(
            || run_units(geo, job, phase, left, wl, pl, sl, None, Exec::Serial),
            || run_units(geo, job, phase, right, wr, pr, sr, head, Exec::Serial),
        ),
        Exec::Serial => (
            run_units(geo, job, phase, left, wl, pl, sl, None, exec),
            run_units(geo, job, phase, right, wr, pr, sr, head, exec),
        ),
    };
    a.merge(b)
}

/// One unit's task (see [`Job`]).
pub(crate) fn leaf(
    geo: &Units,
    job: Job,
    k: usize,
    mut w: Win,
    pairs: &mut [Pair],
    side: &mut [History],
    head: Option<Head>,
) -> RegionOut {
    let mut out = RegionOut::NONE;
    let blocks = geo.blocks;
    match job {
        Job::KickDrift(s) => {
            let KickOut {
                bad_state: bad,
                moved,
                ..
            } = kick_dispatch(s, Kick::HalfDrift, w.lo, w.kick_parts(None).0, None);
            out.bad_state = bad;
            out.moved = moved;
        }
        Job::PhaseA(s) => {
            let normal = blocks.normal_pairs(2 * k).len();
            let (view, acc) = w.view_acc();
            out.any_overlap = scatter_pass(s, &view, &mut pairs[..normal], acc);
        }
        Job::KickDriftPhaseA(ks, s) => {
            let KickOut {
                bad_state: bad,
                moved,
                ..
            } = kick_dispatch(ks, Kick::HalfDrift, w.lo, w.kick_parts(None).0, None);
            out.bad_state = bad;
            out.moved = moved;
            let normal = blocks.normal_pairs(2 * k).len();
            let (view, acc) = w.view_acc();
            out.any_overlap =
                scatter_defer_pass(s, &view, &mut pairs[..normal], &mut side[..normal], acc);
        }
        Job::PhaseB {
            pass: s,
            commit,
            finish,
        } => {
            let b = 2 * k + 1;
            let normal = blocks.normal_pairs(b).len();
            let seam = blocks.seam_pairs(b).len();
            let (normal_pairs, rest) = pairs.split_at_mut(normal);
            {
                let (view, acc) = w.view_acc();
                out.any_overlap = scatter_pass(s, &view, normal_pairs, acc);
            }
            let mut head = head;
            if let Some(h) = head.as_mut()
                && seam > 0
            {
                let (vi, acc_i) = h.w.view_acc();
                let (vj, acc_j) = w.view_acc();
                out.any_overlap |= scatter_seam_pass(s, &vi, &vj, &mut rest[..seam], acc_i, acc_j);
            }
            if commit {
                // The even block after b: the rest of this unit's pairs, or block 0.
                match head.as_mut() {
                    None => {
                        let e = blocks.normal_pairs(b + 1).len();
                        let from = normal + seam;
                        contact::commit_history(&mut pairs[from..from + e], &side[from..from + e]);
                    }
                    Some(h) => {
                        let e = blocks.normal_pairs(0).len();
                        contact::commit_history(&mut h.pairs[..e], &h.side[..e]);
                    }
                }
            }
            if let Some(kick) = finish {
                let (f, st) = w.finish(kick);
                out.bad_force = f;
                out.bad_state = st;
                if let Some(h) = head.as_mut() {
                    let (f, st) = h.w.finish(kick);
                    out.bad_force = out.bad_force.min(f);
                    out.bad_state = out.bad_state.min(st);
                }
            }
        }
        Job::Finish(kick) => {
            let (f, st) = w.finish(kick);
            out.bad_force = f;
            out.bad_state = st;
        }
    }
    out
}
