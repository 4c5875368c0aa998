//! The simulation: one velocity-Verlet step of the free grains and the rigid top wall, in the
//! order of its stages, the walls' rows of grains, the quarantine that stops a step producing
//! non-finite numbers or runaway overlaps, and the windows (`Win`) of grain arrays the
//! schedules hand their tasks. The arithmetic is in `kernel/`, how the work is spread over
//! threads in `schedule/`; a run asks [`Simulation::schedule`] which schedule it takes.
//!
//! One step: half kick and drift (positions at n+1, velocities at n+½; one parallel region) →
//! neighbour list rebuilt if a grain moved more than half the skin (grains reordered by cell
//! every few builds) → contact forces from positions at n+1 and velocities at n+½, phase A then
//! phase B, the second half kick fused into phase B (with the kick region, two parallel
//! regions per step when the list is not rebuilt, three when it is: see
//! `Simulation::compute_forces`, and `Simulation::force_phases_two` for the two-thread team,
//! which keeps each block on one core) → wall sums and the wall's kick (serial: the sums read
//! the wall grains' forces as their threads' finish copied them, and the top wall's grains get
//! the wall's velocity, on the two-thread team only after a run's last step; see
//! `Simulation::run_each`).

use super::grains::{GrainKind, Grains, Rest, State};
use super::kernel::contact::{self, ContactLaw, GrainView, History, Pair, PassSettings};
use super::kernel::kick::{
    Kick, KickArrays, KickOut, KickSettings, Sums, WallMove, finish_grain, first_bad_sum,
    kick_dispatch,
};
use super::kernel::scatter::{scatter_pass, scatter_seam_pass};
use super::neighbours::{Blocks, NeighbourList, min_image};
use super::schedule::team::{Pinning, Relay, StopOnDrop, Team};
use super::schedule::{Exec, Head, Job, RegionOut, Schedule, Units, lockstep, run_units};
use super::walls::{TopWall, WallSample};
use super::{DemError, PLACEMENT_OVERLAP_FRACTION, stability_limit_s};

/// Numerical settings of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimulationOptions {
    /// Time step (s).
    pub dt_s: f64,
    /// Periodic length in x (m), or None for an open domain.
    pub period_m: Option<f64>,
    /// Uniform body acceleration on free grains and the top wall (m/s²). None in the paper.
    pub gravity_m_s2: [f64; 2],
    /// Quarantine: overlap limit as a fraction of the smaller radius.
    pub max_overlap_fraction: f64,
    /// Overlaps above this fraction of the smaller radius before the first step are a
    /// placement error (default [`PLACEMENT_OVERLAP_FRACTION`]; a packing loaded under stress
    /// raises it to what its stiffness and σn make plausible).
    pub placement_overlap_fraction: f64,
    /// Verlet skin (m).
    pub skin_m: f64,
    /// A viscous drag −γ m v on free grains, for packing preparation only (1/s). 0 in runs.
    pub background_damping_1_s: f64,
    /// Reorder grains by cell every this many list builds (0: never).
    pub reorder_every_builds: u64,
    /// Pairs per block of the contact pass's partition (0: the default,
    /// [`super::neighbours::DEFAULT_PAIRS_PER_BLOCK`]). Speed only: results are the same bits
    /// for any thread count whatever this is (but change with it: it fixes the summation order).
    pub pairs_per_block: usize,
}

impl SimulationOptions {
    /// Options with the given time step, no periodicity, no gravity, skin `skin_m` and the
    /// default quarantine limit 0.2.
    pub fn new(dt_s: f64, skin_m: f64) -> SimulationOptions {
        SimulationOptions {
            dt_s,
            period_m: None,
            gravity_m_s2: [0.0; 2],
            max_overlap_fraction: 0.2,
            placement_overlap_fraction: PLACEMENT_OVERLAP_FRACTION,
            skin_m,
            background_damping_1_s: 0.0,
            reorder_every_builds: 16,
            pairs_per_block: 0,
        }
    }
}

/// Wall-clock time spent in each stage since the simulation was built (s).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageTimers {
    /// Kicks and drifts of grains and wall.
    pub integrate_s: f64,
    /// Displacement check and list rebuilds (with reordering).
    pub neighbours_s: f64,
    /// Contact law and per-grain sums, and the second half kick fused with them.
    pub contacts_s: f64,
    /// The wall sums and the force checks (the per-grain finish is in `contacts_s`).
    pub gather_s: f64,
    /// Not a time: steps run in lockstep on the two-thread team. Their whole time (kicks,
    /// contacts, wall sums) is in `contacts_s`.
    pub lockstep_steps: u64,
}

/// The stage clock of a step: one clock read per stage boundary (a read is about 35 ns on
/// this project's VM, and a step of the L = 72 d layer on two threads about 30 µs).
pub(crate) struct Lap(std::time::Instant);

impl Lap {
    pub(crate) fn start() -> Lap {
        Lap(std::time::Instant::now())
    }

    /// Seconds since the start or the last lap; starts the next lap.
    pub(crate) fn lap_s(&mut self) -> f64 {
        let now = std::time::Instant::now();
        let s = (now - self.0).as_secs_f64();
        self.0 = now;
        s
    }
}

/// A DEM run: grains, walls, contact law, neighbour list, clock.
#[derive(Debug, Clone)]
pub struct Simulation {
    pub grains: Grains,
    pub law: ContactLaw,
    pub opts: SimulationOptions,
    pub top: Option<TopWall>,
    /// Read outside through [`Simulation::list`]: only a rebuild changes its pairs' set and
    /// order (and counts the build), which the lockstep's kept shares rely on; their history
    /// changes every step.
    pub(crate) list: NeighbourList,
    /// Steps taken.
    pub step: u64,
    /// Time per stage (and the lockstep step count).
    pub timers: StageTimers,
    /// The top wall's displacement at the last list build (m).
    pub(crate) wall_at_build_m: [f64; 2],
    pub(crate) walls: WallGrains,
    pub(crate) stability_limit_s: f64,
    /// Scratch of the contact pass: per grain (fx, fz, tangential force, 0), side by side so
    /// the six read–modify–writes of a pair touch two cache lines, not six. Zero between
    /// passes.
    pub(crate) grain_sums: Vec<[f64; 4]>,
    /// Scratch of the contact pass: phase A's updated pair history, held back until the
    /// step knows the list is not rebuilt (see [`Simulation::kick_drift_phase_a`]).
    pub(crate) side: Vec<History>,
    /// Scratch of the two-thread lockstep: what it writes in place, for a replay.
    pub(crate) checkpoint: lockstep::Checkpoint,
    /// The two-thread lockstep's split of the grains, kept across its runs.
    pub(crate) split: lockstep::Split,
    /// The schedule every run takes, if not the one [`Schedule::select`] picks.
    pub(crate) forced_schedule: Option<Schedule>,
}

/// Everything a [`Simulation`] carries from one step to the next: the grains in their current
/// order, the top wall, the neighbour list (pairs in their order, blocks, contact history,
/// build count) and the clock. What it leaves out is scratch the schedules rebuild, and the
/// lockstep's split, which moves the work between threads but never the bits; so a restored
/// run takes the very steps the original would have.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SimulationState {
    grains: Grains,
    law: ContactLaw,
    opts: SimulationOptions,
    top: Option<TopWall>,
    list: NeighbourList,
    step: u64,
    wall_at_build_m: [f64; 2],
    walls: WallGrains,
    stability_limit_s: f64,
}

/// The grains glued into the two walls, each wall's row with its grains' last forces.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct WallGrains {
    pub(crate) top: WallRow,
    pub(crate) bottom: WallRow,
}

/// The grains glued into one wall (ascending indices) and their last forces, copied there by
/// the finish of the thread that owns each grain's block: the wall sum then reads one short
/// array instead of a force entry per wall grain spread over every block (whose cache lines the
/// serial sum moved to its core every step). The copies are summed in member order, so the sum
/// is that of the grains' own forces.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct WallRow {
    pub(crate) members: Vec<u32>,
    pub(crate) force_n: Vec<[f64; 2]>,
    /// `rank[g]`: how many members have an index below g (g = 0..=n), so a window split at
    /// a grain finds its members' cut with one load (a split is on a region's serial path).
    pub(crate) rank: Vec<u32>,
}

impl WallRow {
    /// The wall's contact force: its grains' forces in member order (N).
    pub(crate) fn sum_n(&self) -> [f64; 2] {
        let mut s = [0.0; 2];
        for f in &self.force_n {
            s[0] += f[0];
            s[1] += f[1];
        }
        s
    }

    pub(crate) fn tap(&mut self) -> Tap<'_> {
        Tap {
            members: &self.members,
            force_n: &mut self.force_n,
            rank: &self.rank,
            first: 0,
        }
    }
}

impl WallGrains {
    /// The members of each wall from the grains' kinds, and a force slot per member.
    pub(crate) fn collect(&mut self, kind: &[GrainKind]) {
        for row in [&mut self.top, &mut self.bottom] {
            row.members.clear();
        }
        for (i, k) in kind.iter().enumerate() {
            match k {
                GrainKind::TopWall => self.top.members.push(i as u32),
                GrainKind::BottomWall => self.bottom.members.push(i as u32),
                GrainKind::Free => {}
            }
        }
        for row in [&mut self.top, &mut self.bottom] {
            row.force_n.resize(row.members.len(), [0.0; 2]);
            row.rank.clear();
            row.rank.resize(kind.len() + 1, 0);
            for &m in &row.members {
                row.rank[m as usize + 1] += 1;
            }
            for g in 0..kind.len() {
                row.rank[g + 1] += row.rank[g];
            }
        }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.top.members.is_empty() && self.bottom.members.is_empty()
    }

    pub(crate) fn taps(&mut self) -> Taps<'_> {
        Taps {
            top: self.top.tap(),
            bottom: self.bottom.tap(),
        }
    }
}

/// One wall's grains in a window and the slots its finish copies their forces into.
pub(crate) struct Tap<'a> {
    pub(crate) members: &'a [u32],
    pub(crate) force_n: &'a mut [[f64; 2]],
    /// The row's [`WallRow::rank`], and the rank of this tap's first member in the row.
    pub(crate) rank: &'a [u32],
    pub(crate) first: u32,
}

impl<'a> Tap<'a> {
    /// The members before grain `at` and those from it on.
    pub(crate) fn split(self, at: usize) -> (Tap<'a>, Tap<'a>) {
        let cut = self.rank[at];
        let m = (cut - self.first) as usize;
        let (members_l, members_r) = self.members.split_at(m);
        let (force_l, force_r) = self.force_n.split_at_mut(m);
        (
            Tap {
                members: members_l,
                force_n: force_l,
                rank: self.rank,
                first: self.first,
            },
            Tap {
                members: members_r,
                force_n: force_r,
                rank: self.rank,
                first: cut,
            },
        )
    }

    /// The members' forces from the window's `fx`, `fz`, whose first grain is `lo`.
    pub(crate) fn copy(&mut self, lo: usize, fx: &[f64], fz: &[f64]) {
        for (f, &i) in self.force_n.iter_mut().zip(self.members) {
            *f = [fx[i as usize - lo], fz[i as usize - lo]];
        }
    }
}

/// Both walls' taps of a window.
pub(crate) struct Taps<'a> {
    pub(crate) top: Tap<'a>,
    pub(crate) bottom: Tap<'a>,
}

impl<'a> Taps<'a> {
    pub(crate) fn split(self, at: usize) -> (Taps<'a>, Taps<'a>) {
        let (top_l, top_r) = self.top.split(at);
        let (bottom_l, bottom_r) = self.bottom.split(at);
        (
            Taps {
                top: top_l,
                bottom: bottom_l,
            },
            Taps {
                top: top_r,
                bottom: bottom_r,
            },
        )
    }
}

pub(crate) fn check_finite(field: &'static str, value: f64, allowed: &str) -> Result<(), DemError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(DemError::BadParameter {
            field,
            value,
            allowed: format!("must be a finite number; {allowed}"),
        })
    }
}

pub(crate) fn check_positive(field: &'static str, value: f64) -> Result<(), DemError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(DemError::BadParameter {
            field,
            value,
            allowed: "must be a finite number > 0".to_string(),
        })
    }
}

pub(crate) fn check_non_negative(field: &'static str, value: f64) -> Result<(), DemError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(DemError::BadParameter {
            field,
            value,
            allowed: "must be a finite number ≥ 0".to_string(),
        })
    }
}

impl Simulation {
    /// Checks the input, builds the neighbour list and evaluates the initial forces.
    ///
    /// Errors: a non-finite number anywhere, a time step above [`stability_limit_s`], grains
    /// placed overlapping, top-wall grains without a [`TopWall`] (or the reverse), a periodic
    /// length shorter than two cut-offs.
    pub fn new(
        grains: Grains,
        law: ContactLaw,
        top: Option<TopWall>,
        opts: SimulationOptions,
    ) -> Result<Simulation, DemError> {
        Simulation::new_with_history(grains, law, top, opts, &[])
    }

    /// As [`Simulation::new`], starting from the tangential contact history `history`
    /// (id a, id b, t), e.g. of a saved packing.
    pub fn new_with_history(
        mut grains: Grains,
        law: ContactLaw,
        top: Option<TopWall>,
        opts: SimulationOptions,
        history: &[(u32, u32, f64)],
    ) -> Result<Simulation, DemError> {
        for &(a, b, t) in history {
            if !t.is_finite() {
                return Err(DemError::NonFiniteInput {
                    grain: a.min(b),
                    field: "contact history",
                    value: t,
                });
            }
        }
        grains.validate()?;
        check_positive("dt_s", opts.dt_s)?;
        check_positive("skin_m", opts.skin_m)?;
        check_positive("max_overlap_fraction", opts.max_overlap_fraction)?;
        check_non_negative("normal_stiffness_n_m", law.normal_stiffness_n_m)?;
        check_non_negative("tangential_stiffness_n_m", law.tangential_stiffness_n_m)?;
        check_non_negative("normal_damping_1_s", law.normal_damping_1_s)?;
        check_non_negative("friction", law.friction)?;
        check_non_negative("background_damping_1_s", opts.background_damping_1_s)?;
        check_finite("gravity_m_s2[0]", opts.gravity_m_s2[0], "any value")?;
        check_finite("gravity_m_s2[1]", opts.gravity_m_s2[1], "any value")?;
        if let Some(l) = opts.period_m {
            check_positive("period_m", l)?;
        }
        if grains.is_empty() {
            return Err(DemError::Setup("no grains".to_string()));
        }
        let (free, _, n_top) = grains.counts();
        match (&top, n_top) {
            (Some(_), 0) => {
                return Err(DemError::Setup(
                    "a top wall is loaded but no grain is glued into it".to_string(),
                ));
            }
            (None, n) if n > 0 => {
                return Err(DemError::Setup(format!(
                    "{n} grains are glued into the top wall but no top-wall load is given"
                )));
            }
            _ => {}
        }
        if let Some(w) = &top {
            check_finite("top wall normal_force_n", w.normal_force_n, "N")?;
            match w.x_drive {
                super::XDrive::Force { force_n } => {
                    check_finite("top wall shear force_n", force_n, "N")?
                }
                super::XDrive::Velocity { v_m_s } => {
                    check_finite("top wall velocity v_m_s", v_m_s, "m/s")?
                }
                super::XDrive::Fixed => {}
            }
        }
        // Stability: two of the lightest free grains (or of any grains if none is free).
        let mass_min = (0..grains.len())
            .filter(|&i| free == 0 || grains.kind[i] == GrainKind::Free)
            .map(|i| grains.mass_kg[i])
            .fold(f64::INFINITY, f64::min);
        let limit = stability_limit_s(&law, mass_min);
        if opts.dt_s > limit {
            return Err(DemError::UnstableTimeStep {
                dt_s: opts.dt_s,
                limit_s: limit,
                ratio: opts.dt_s / limit,
                mass_min_kg: mass_min,
                normal_stiffness_n_m: law.normal_stiffness_n_m,
                tangential_stiffness_n_m: law.tangential_stiffness_n_m,
                damping_1_s: law.normal_damping_1_s,
            });
        }
        if let Some(l) = opts.period_m {
            for x in &mut grains.x_m {
                *x = x.rem_euclid(l);
            }
        }
        let mut sim = Simulation {
            list: NeighbourList::new(opts.skin_m),
            grains,
            law,
            opts,
            top,
            step: 0,
            timers: StageTimers::default(),
            wall_at_build_m: [0.0; 2],
            walls: WallGrains::default(),
            stability_limit_s: limit,
            grain_sums: Vec::new(),
            side: Vec::new(),
            checkpoint: lockstep::Checkpoint::default(),
            split: lockstep::Split::default(),
            forced_schedule: None,
        };
        if let Some(l) = sim.opts.period_m {
            let cutoff = sim.list.cutoff_m(&sim.grains);
            if l < 2.0 * cutoff {
                return Err(DemError::Setup(format!(
                    "the periodic length {l} m is shorter than two neighbour cut-offs \
                     (2 × {cutoff:.4e} m): make the layer longer"
                )));
            }
        }
        sim.rebuild(sim.opts.reorder_every_builds > 0);
        sim.list.set_history(&sim.grains, history);
        if let Some(w) = &mut sim.top {
            w.mass_kg = sim
                .walls
                .top
                .members
                .iter()
                .map(|&i| sim.grains.mass_kg[i as usize])
                .sum();
            // The wall grains move with the wall.
            for &i in &sim.walls.top.members {
                sim.grains.vx_m_s[i as usize] = w.v_m_s[0];
                sim.grains.vz_m_s[i as usize] = w.v_m_s[1];
            }
        }
        sim.check_placement()?;
        // Initial forces: no tangential increment (dt 0) so a restart does not slip.
        let exec = sim.schedule(1).step_exec();
        sim.compute_forces(&sim.pass_settings(0.0), None, None, exec, &mut Lap::start())?;
        Ok(sim)
    }

    /// The neighbour list: the pairs with their contact history, and its blocks.
    pub fn list(&self) -> &NeighbourList {
        &self.list
    }

    /// The two-grain stability limit of this run (s).
    pub fn stability_limit_s(&self) -> f64 {
        self.stability_limit_s
    }

    /// Time since the start (s).
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.opts.dt_s
    }

    /// The state a checkpoint keeps (see [`SimulationState`]).
    pub fn snapshot(&self) -> SimulationState {
        SimulationState {
            grains: self.grains.clone(),
            law: self.law,
            opts: self.opts.clone(),
            top: self.top.clone(),
            list: self.list.clone(),
            step: self.step,
            wall_at_build_m: self.wall_at_build_m,
            walls: self.walls.clone(),
            stability_limit_s: self.stability_limit_s,
        }
    }

    /// The simulation a [`Simulation::snapshot`] was taken of, ready to take its next step:
    /// the same bits as the run it was taken from. No force is recomputed (the forces of the
    /// last step are part of the state). A state whose arrays do not fit together (a damaged
    /// or edited file) is refused, never indexed out of bounds.
    pub fn restore(s: SimulationState) -> Result<Simulation, DemError> {
        let bad = |what: String| DemError::Setup(format!("checkpoint state: {what}"));
        if !s.grains.lengths_agree() {
            return Err(bad("the per-grain arrays differ in length".into()));
        }
        s.grains.validate()?;
        let n = s.grains.len();
        s.list.check_fits(n).map_err(bad)?;
        for (name, row) in [("top", &s.walls.top), ("bottom", &s.walls.bottom)] {
            if row.members.iter().any(|&m| m as usize >= n)
                || row.force_n.len() != row.members.len()
                || row.rank.len() != n + 1
            {
                return Err(bad(format!(
                    "the {name} wall's row does not fit {n} grains"
                )));
            }
        }
        Ok(Simulation {
            grains: s.grains,
            law: s.law,
            opts: s.opts,
            top: s.top,
            list: s.list,
            step: s.step,
            timers: StageTimers::default(),
            wall_at_build_m: s.wall_at_build_m,
            walls: s.walls,
            stability_limit_s: s.stability_limit_s,
            grain_sums: Vec::new(),
            side: Vec::new(),
            checkpoint: lockstep::Checkpoint::default(),
            split: lockstep::Split::default(),
            forced_schedule: None,
        })
    }

    pub(crate) fn check_placement(&self) -> Result<(), DemError> {
        let g = &self.grains;
        for p in &self.list.pairs {
            let (i, j) = (p.i as usize, p.j as usize);
            let dx = min_image(g.x_m[j] - g.x_m[i], self.opts.period_m);
            let dz = g.z_m[j] - g.z_m[i];
            let overlap = g.radius_m[i] + g.radius_m[j] - (dx * dx + dz * dz).sqrt();
            let rmin = g.radius_m[i].min(g.radius_m[j]);
            if overlap > self.opts.placement_overlap_fraction * rmin {
                let (a, b) = (g.id[i].min(g.id[j]), g.id[i].max(g.id[j]));
                return Err(DemError::OverlappingPlacement {
                    a,
                    b,
                    overlap_m: overlap,
                    fraction: overlap / rmin,
                    limit: self.opts.placement_overlap_fraction,
                });
            }
        }
        Ok(())
    }

    pub(crate) fn rebuild(&mut self, reorder: bool) {
        if reorder {
            let order = self.list.cell_order(&self.grains, self.opts.period_m);
            self.grains.permute(&order);
        }
        if reorder || self.walls.is_empty() {
            self.walls.collect(&self.grains.kind);
        }
        self.list.pairs_per_block = self.opts.pairs_per_block;
        self.list.build(&self.grains, self.opts.period_m);
        if let Some(w) = &self.top {
            self.wall_at_build_m = w.displacement_m;
        }
    }

    pub(crate) fn likely_cause(&self) -> String {
        let ratio = self.opts.dt_s / self.stability_limit_s;
        let base = format!(
            "the time step dt = {:.3e} s is {:.2} of the two-grain stability limit {:.3e} s \
             (k_n = {:.3e} N/m, k_t = {:.3e} N/m)",
            self.opts.dt_s,
            ratio,
            self.stability_limit_s,
            self.law.normal_stiffness_n_m,
            self.law.tangential_stiffness_n_m
        );
        if ratio > 0.5 {
            format!(
                "{base}; a grain with several contacts needs dt well below that limit: lower \
                 grains.time_step_fraction or grains.time_step_s, or the stiffness"
            )
        } else {
            format!(
                "{base}, so more likely loads too large for the stiffness (overlaps grow), \
                 grains placed overlapping, or a non-finite external input"
            )
        }
    }

    /// Contact forces from the current positions and velocities, summed per grain, then the
    /// wall forces; with `kick`, also the free grains' second half kick (fused into the same
    /// parallel region, see below). `dt_hist_s` is the time over which the tangential history is
    /// incremented (in `settings`). `phase_a`: the result of phase A if it already ran, fused
    /// with the kick and drift. Returns the first grain whose state the kick made non-finite
    /// (`usize::MAX` if none or without kick).
    ///
    /// **Order of the sums, and why it does not depend on the thread count.** The pairs are
    /// grouped by the block of grains that owns them (`neighbours::Blocks`): block b's pairs
    /// touch only blocks b and b + 1 (mod B). Each pair's force is added to both of its grains
    /// at once (Newton's third law) in three phases: A, the even blocks; B, the odd blocks;
    /// then the leftover pairs (those no block owns; none in a freshly reordered layer). The
    /// blocks of one phase touch disjoint grains, so they run in parallel without two threads
    /// writing one sum, and each block adds its pairs in list order on one thread. A grain's
    /// sum therefore receives its terms in one sequence fixed by the list alone; on one thread
    /// the same phases run block after block, so every thread count gives the same bits.
    ///
    /// **Fewer parallel regions.** After a phase-B task for odd block b has added its pairs,
    /// the sums of blocks b and b + 1 are complete (their other terms came in phase A), so the
    /// same task turns them into forces and torques and kicks those grains: the forces of a
    /// step take two parallel regions, not a pass per stage. With leftover pairs the finish is
    /// a third region after the serial leftover phase. (The two-thread team instead hands the
    /// two blocks at the seams back to their owners to keep blocks on their core:
    /// [`Self::force_phases_two`].)
    /// So the final kick happens before the
    /// force checks below; a step that fails them returns an error with the kick applied (the
    /// run is stopped either way).
    pub(crate) fn compute_forces(
        &mut self,
        settings: &PassSettings,
        kick: Option<&KickSettings>,
        phase_a: Option<RegionOut>,
        exec: Exec,
        lap: &mut Lap,
    ) -> Result<usize, DemError> {
        let mut out = self.force_phases(settings, kick, phase_a.is_some(), exec);
        if let Some(a) = phase_a {
            out.any_overlap |= a.any_overlap;
        }
        self.timers.contacts_s += lap.lap_s();
        self.forces_checked(out, lap)
    }

    /// The checks after a contact pass whose results (phase A's overlap flag included) are
    /// `out`, then the wall sums and the top wall's acceleration; returns the first grain whose
    /// state the fused kick made non-finite (`usize::MAX` if none).
    pub(crate) fn forces_checked(
        &mut self,
        out: RegionOut,
        lap: &mut Lap,
    ) -> Result<usize, DemError> {
        let max_frac = self.opts.max_overlap_fraction;
        let (any_overlap, bad_grain) = (out.any_overlap, out.bad_force);
        let g = &self.grains;
        if any_overlap {
            // Some overlap is large enough to look: the first pair past its own limit in list
            // order (the same on every thread count), if any.
            let r = &g.radius_m;
            if let Some(p) = self
                .list
                .pairs
                .iter()
                .find(|p| p.overlap_m > max_frac * r[p.i as usize].min(r[p.j as usize]))
            {
                let (i, j) = (p.i as usize, p.j as usize);
                let rmin = r[i].min(r[j]);
                return Err(DemError::RunawayOverlap {
                    step: self.step,
                    time_s: self.time_s(),
                    a: g.id[i].min(g.id[j]),
                    b: g.id[i].max(g.id[j]),
                    overlap_m: p.overlap_m,
                    fraction: p.overlap_m / rmin,
                    limit: max_frac,
                    cause: self.likely_cause(),
                });
            }
        }
        if bad_grain != usize::MAX {
            return Err(DemError::NonFinite {
                step: self.step,
                time_s: self.time_s(),
                grain: self.grains.id[bad_grain],
                field: "contact force or torque",
                cause: self.likely_cause(),
            });
        }

        // The wall grains' forces as the finish copied them (see `WallRow`); the bottom wall's
        // only when asked for (`bottom_force_n`): nothing in the step needs it.
        let top_force = self.walls.top.sum_n();
        let g = &self.grains;
        self.timers.gather_s += lap.lap_s();
        if let Some(w) = &mut self.top {
            w.set_forces(top_force, self.opts.gravity_m_s2);
            if !(w.accel_m_s2[0].is_finite() && w.accel_m_s2[1].is_finite()) {
                let grain = self
                    .walls
                    .top
                    .members
                    .first()
                    .map_or(0, |&i| g.id[i as usize]);
                return Err(DemError::NonFinite {
                    step: self.step,
                    time_s: self.time_s(),
                    grain,
                    field: "top-wall acceleration (this grain is in the top wall)",
                    cause: self.likely_cause(),
                });
            }
        }
        Ok(out.bad_state)
    }

    /// The phases of the contact pass (see [`Self::compute_forces`]), with the finish (sums to
    /// forces and torques, and the kick if any) fused into phase B when there are no leftover
    /// pairs. With `phase_a_done`, phase A already ran (fused with the kick and drift, see
    /// [`Self::kick_drift_phase_a`]) and its held-back history is committed in phase B.
    pub(crate) fn force_phases(
        &mut self,
        s: &PassSettings,
        kick: Option<&KickSettings>,
        phase_a_done: bool,
        exec: Exec,
    ) -> RegionOut {
        self.size_scratch();
        let n = self.grains.len();
        let blocks = &self.list.blocks;
        let nb = blocks.count();
        let n_pairs = self.list.pairs.len();
        let leftover_from = blocks.seg[2 * nb] as usize;
        if let Exec::Team(team) = exec
            && nb >= 4
            && leftover_from == n_pairs
        {
            return self.force_phases_two(s, kick, phase_a_done, team);
        }
        let mut out = RegionOut::NONE;
        if !phase_a_done {
            out = self.phase_a(s, exec);
        }
        let (pairs, blocks, rx, rz) = self.list.parts();
        let side = &mut self.side[..];
        let geo = Units { blocks, n };
        let fused = leftover_from == n_pairs;
        let (hw, rest) = Win::new(
            &mut self.grains,
            &mut self.grain_sums,
            rx,
            rz,
            &mut self.walls,
        )
        .split(blocks.grain_start[1] as usize);
        let at = blocks.seg[2] as usize;
        let (hp, rp) = pairs.split_at_mut(at);
        let (hs, rs) = side.split_at_mut(at);
        let head = Head {
            w: hw,
            pairs: hp,
            side: hs,
        };
        let job = Job::PhaseB {
            pass: s,
            commit: phase_a_done,
            finish: if fused { Some(kick) } else { None },
        };
        out = out.merge(run_units(
            &geo,
            job,
            1,
            0..nb / 2,
            rest,
            rp,
            rs,
            Some(head),
            exec,
        ));
        if !fused {
            // The leftover pairs, in list order, on this thread; then the finish.
            let mut whole = Win::new(
                &mut self.grains,
                &mut self.grain_sums,
                rx,
                rz,
                &mut self.walls,
            );
            let (view, acc) = whole.view_acc();
            out.any_overlap |= scatter_pass(s, &view, &mut pairs[leftover_from..], acc);
            out = out.merge(run_units(
                &geo,
                Job::Finish(kick),
                0,
                0..nb / 2,
                whole,
                &mut pairs[..],
                &mut side[..],
                None,
                exec,
            ));
        }
        out
    }

    /// Phase A on its own (when it was not fused with the kick and drift): the even blocks.
    pub(crate) fn phase_a(&mut self, s: &PassSettings, exec: Exec) -> RegionOut {
        self.run_all_units(Job::PhaseA(s), exec)
    }

    /// The window of all grains, and the pairs, their blocks and their side buffer, borrowed
    /// apart for one region.
    pub(crate) fn all_parts(&mut self) -> (Win<'_>, &mut [Pair], &Blocks, &mut [History]) {
        let (pairs, blocks, rx, rz) = self.list.parts();
        let all = Win::new(
            &mut self.grains,
            &mut self.grain_sums,
            rx,
            rz,
            &mut self.walls,
        );
        (all, pairs, blocks, &mut self.side[..])
    }

    /// One region of `job` over every unit (the even-block phase's units: all grains).
    pub(crate) fn run_all_units(&mut self, job: Job, exec: Exec) -> RegionOut {
        let n = self.grains.len();
        let (all, pairs, blocks, side) = self.all_parts();
        let units = 0..blocks.count() / 2;
        run_units(
            &Units { blocks, n },
            job,
            0,
            units,
            all,
            pairs,
            side,
            None,
            exec,
        )
    }

    /// The contact pass on the two-thread team, each thread on the blocks it kicked and drifted
    /// in phase A, so that no block's grains move between the two cores' caches in the middle
    /// of a step (on a 40 µs step of the L = 72 d layer that traffic, not the arithmetic, was
    /// what kept the second thread from paying off: each half of phase B took 13.5 µs on two
    /// threads against 10 µs when one thread ran both), and phase B and the finish in one
    /// region.
    ///
    /// The caller owns blocks 0..2m and the helper 2m..B (2m = the unit split of
    /// [`run_units`], so phase A already ran on these). In phase B each runs the odd blocks of
    /// its own range; two of them reach into the other range: block 2m − 1's pairs touch block
    /// 2m, and block B − 1's seam pairs block 0. So the caller starts the region owning block
    /// 2m's grains as well and the helper block 0's: each runs that reaching block first,
    /// adding its pairs' terms straight into the borrowed block's sums, then hands the block
    /// (its mutable window) back to its owner through a [`Relay`], runs its other odd blocks,
    /// finishes its own blocks, and last finishes the block handed back. Every grain's sum
    /// receives the same terms in the same order as on one thread (phase A's, then its one
    /// phase-B block's in list order), so the bits are those of every other thread count.
    ///
    /// Only the helper ever waits for the caller: the caller waits for block 0 only while the
    /// helper is running its half, which hands block 0 back before it waits for anything (a
    /// helper that has not taken its half yet may be asleep, and the caller cannot run it
    /// before its own half ends). A caller that gets no block 0 in its half finishes it after
    /// the join.
    pub(crate) fn force_phases_two(
        &mut self,
        s: &PassSettings,
        kick: Option<&KickSettings>,
        phase_a_done: bool,
        team: &Team,
    ) -> RegionOut {
        let mut out = RegionOut::NONE;
        if !phase_a_done {
            out = self.phase_a(s, Exec::Team(team));
        }
        let (all, pairs, blocks, side) = self.all_parts();
        let nb = blocks.count();
        // The first block of the helper: the split of `run_units` at unit (B/2)/2.
        let m2 = 2 * ((nb / 2) / 2);
        let split_pair = blocks.seg[2 * m2] as usize;
        let at = |b: usize| blocks.grain_start[b] as usize;
        // Block 0 | blocks 1..2m | block 2m | blocks 2m + 1..B.
        let (head, rest) = all.split(at(1));
        let (mut near, mut far) = rest.split(at(m2 + 1));
        let (pairs_l, pairs_r) = pairs.split_at_mut(split_pair);
        let (side_l, side_r) = side.split_at_mut(split_pair);
        let local = |r: std::ops::Range<usize>, at: usize| r.start - at..r.end - at;
        let commit = phase_a_done;
        let mut block_2m: Relay<Win> = Relay::default();
        let mut block_0: Relay<Win> = Relay::default();
        let (block_2m_tx, block_2m_rx) = block_2m.split();
        let (block_0_tx, block_0_rx) = block_0.split();
        let (mut a, b) = team.join(
            || {
                let mut o = RegionOut::NONE;
                {
                    let (view, acc) = near.view_acc();
                    let r = blocks.normal_pairs(m2 - 1);
                    o.any_overlap |= scatter_pass(s, &view, &mut pairs_l[r], acc);
                }
                let (mut own, lent) = near.split(at(m2));
                block_2m_tx.send(lent);
                {
                    let (view, acc) = own.view_acc();
                    for b in (1..m2 - 1).step_by(2) {
                        let r = blocks.normal_pairs(b);
                        o.any_overlap |= scatter_pass(s, &view, &mut pairs_l[r], acc);
                    }
                }
                if commit {
                    for e in (0..m2).step_by(2) {
                        let r = blocks.normal_pairs(e);
                        contact::commit_history(&mut pairs_l[r.clone()], &side_l[r]);
                    }
                }
                o = o.finished(own.finish(kick));
                match block_0_rx.recv_while(|| team.helper_runs_posted()) {
                    Ok(Some(mut w)) => (o.finished(w.finish(kick)), None),
                    Ok(None) => (o, None),
                    Err(rx) => (o, Some(rx)),
                }
            },
            || {
                let mut o = RegionOut::NONE;
                let mut head = head;
                {
                    let (vj, acc_j) = far.view_acc();
                    let r = local(blocks.normal_pairs(nb - 1), split_pair);
                    o.any_overlap |= scatter_pass(s, &vj, &mut pairs_r[r], acc_j);
                    let (vi, acc_i) = head.view_acc();
                    let r = local(blocks.seam_pairs(nb - 1), split_pair);
                    o.any_overlap |= scatter_seam_pass(s, &vi, &vj, &mut pairs_r[r], acc_i, acc_j);
                }
                block_0_tx.send(head);
                {
                    let (view, acc) = far.view_acc();
                    for b in (m2 + 1..nb - 1).step_by(2) {
                        let r = local(blocks.normal_pairs(b), split_pair);
                        o.any_overlap |= scatter_pass(s, &view, &mut pairs_r[r], acc);
                    }
                }
                if commit {
                    for e in (m2..nb).step_by(2) {
                        let r = local(blocks.normal_pairs(e), split_pair);
                        contact::commit_history(&mut pairs_r[r.clone()], &side_r[r]);
                    }
                }
                o = o.finished(far.finish(kick));
                // None only if the caller's half panicked; the join then re-raises it.
                if let Some(mut w) = block_2m_rx.recv() {
                    o = o.finished(w.finish(kick));
                }
                o
            },
        );
        if let Some(rx) = a.1.take()
            && let Some(mut w) = rx.recv()
        {
            // The helper handed block 0 back after the caller stopped waiting for it.
            a.0 = a.0.finished(w.finish(kick));
        }
        out.merge(a.0).merge(b)
    }

    /// The per-grain sums and the side buffer sized to the grains and pairs. The finish leaves
    /// every sum at zero, so the sums are re-made only when the grain count changes.
    pub(crate) fn size_scratch(&mut self) {
        let n = self.grains.len();
        if self.grain_sums.len() != n {
            self.grain_sums = vec![[0.0; 4]; n];
        }
        self.side.resize(self.list.pairs.len(), [0.0; 2]);
    }

    /// Half kick of the free grains and the drift (one parallel region). Returns the index of
    /// the first grain whose state became non-finite and whether a free grain's squared
    /// displacement since the last list build exceeds the rebuild distance (or is NaN; true if
    /// there is no list yet).
    pub(crate) fn kick_drift(&mut self, k: &KickSettings, exec: Exec) -> (usize, bool) {
        self.size_scratch();
        let n = self.grains.len();
        if self.list.reference_positions().0.len() != n || self.list.blocks.count() == 0 {
            // No list yet: unreachable after `new`, which builds one of at least two blocks.
            return (usize::MAX, true);
        }
        let out = self.run_all_units(Job::KickDrift(k), exec);
        (out.bad_state, out.moved)
    }

    /// The half kick and drift and phase A in one parallel region: each task kicks and drifts
    /// the grains of blocks 2k and 2k + 1, then adds block 2k's pairs, which touch only those
    /// grains. Phase A must see the list the step will use, and whether the list must be
    /// rebuilt is known only after every grain has drifted; so the pairs' updated history is
    /// held back in the side buffer (phase B commits it), and a rebuild found necessary after
    /// the region just drops it and the sums (the pairs are as before the step; the forces are
    /// then computed from scratch on the new list). The arithmetic is that of the separate
    /// passes, so the bits are the same.
    pub(crate) fn kick_drift_phase_a(
        &mut self,
        k: &KickSettings,
        s: &PassSettings,
        exec: Exec,
    ) -> RegionOut {
        self.size_scratch();
        self.run_all_units(Job::KickDriftPhaseA(k, s), exec)
    }

    /// The settings of the contact pass for a history increment over `dt_hist_s`.
    pub(crate) fn pass_settings(&self, dt_hist_s: f64) -> PassSettings {
        let law = self.law;
        PassSettings {
            law,
            inv_kt: if law.tangential_stiffness_n_m > 0.0 {
                1.0 / law.tangential_stiffness_n_m
            } else {
                0.0
            },
            dt_s: dt_hist_s,
            period_m: self.opts.period_m,
            overlap_alarm_m: self.opts.max_overlap_fraction * self.list.min_radius_m,
        }
    }

    /// The settings of a kick; `top_wall`: the top wall's move this step, for a kick with
    /// drift that moves the wall's grains (see [`KickSettings`]).
    pub(crate) fn kick_settings(
        &self,
        half_dt_s: f64,
        drift_dt_s: f64,
        rebuild_d2_m2: f64,
        top_wall: Option<WallMove>,
    ) -> KickSettings {
        KickSettings {
            half_dt_s,
            drift_dt_s,
            rebuild_d2_m2,
            gx: self.opts.gravity_m_s2[0],
            gz: self.opts.gravity_m_s2[1],
            gamma: self.opts.background_damping_1_s,
            period: self.opts.period_m,
            top_wall,
        }
    }

    /// The top wall's half kick and its drift over `drift_dt_s`; returns this step's move of
    /// its grains for the kick that moves them (None without a top wall).
    pub(crate) fn wall_kick_drift(&mut self, half_dt_s: f64, drift_dt_s: f64) -> Option<WallMove> {
        let period_m = self.opts.period_m;
        let w = self.top.as_mut()?;
        Some(WallMove::kick_drift(w, half_dt_s, drift_dt_s, period_m))
    }

    /// The top wall's second half kick; with `give_grains`, its grains given its velocity.
    /// Without, they keep the velocity of the step's first half kick, which the next step's
    /// kick region overwrites before anything reads it (see [`Self::run_each`]).
    pub(crate) fn wall_kick(&mut self, half_dt_s: f64, give_grains: bool) {
        if let Some(w) = &mut self.top {
            w.kick(half_dt_s);
        }
        if give_grains {
            self.give_wall_grains_velocity();
        }
    }

    /// The top wall's grains given its velocity.
    pub(crate) fn give_wall_grains_velocity(&mut self) {
        if let Some(w) = &self.top {
            let g = &mut self.grains;
            for &i in &self.walls.top.members {
                g.vx_m_s[i as usize] = w.v_m_s[0];
                g.vz_m_s[i as usize] = w.v_m_s[1];
            }
        }
    }

    pub(crate) fn non_finite_state(&self, index: usize) -> DemError {
        DemError::NonFinite {
            step: self.step,
            time_s: self.time_s(),
            grain: self.grains.id[index],
            field: "position or velocity",
            cause: self.likely_cause(),
        }
    }

    /// One velocity-Verlet step.
    ///
    /// On several threads it takes two parallel regions when the list is not rebuilt (kick,
    /// drift and phase A; phase B, finish and kick), on one thread the same work in the same
    /// order per grain without them. Either way the top wall's body is kicked and drifted
    /// first (serially, a few scalars); its grains move with it inside the kick region, each by
    /// the thread of its block and before phase A reads them.
    pub fn step(&mut self) -> Result<(), DemError> {
        let exec = self.schedule(1).step_exec();
        self.step_with(exec, true)
    }

    /// The schedule a run of `steps` steps takes: the one [`Simulation::force_schedule`] set,
    /// else the one [`Schedule::select`] picks for the current rayon pool.
    pub fn schedule(&self, steps: u64) -> Schedule {
        self.forced_schedule
            .unwrap_or_else(|| Schedule::select(rayon::current_num_threads(), steps))
    }

    /// Runs every later step on `schedule` (None: the one [`Schedule::select`] picks). Speed
    /// only: every schedule gives the same bits.
    pub fn force_schedule(&mut self, schedule: Option<Schedule>) {
        self.forced_schedule = schedule;
    }

    /// [`Self::step`] on `exec`. `give_wall_grains`: see [`Self::wall_kick`].
    pub(crate) fn step_with(&mut self, exec: Exec, give_wall_grains: bool) -> Result<(), DemError> {
        let dt = self.opts.dt_s;
        let h = 0.5 * dt;
        let mut lap = Lap::start();
        let rebuild_d2 = 0.25 * self.opts.skin_m * self.opts.skin_m;
        let wall = self.wall_kick_drift(h, dt);
        let first = self.kick_settings(h, dt, rebuild_d2, wall);
        let n = self.grains.len();
        let fuse = !matches!(exec, Exec::Serial)
            && self.list.blocks.count() > 2
            && self.list.reference_positions().0.len() == n;
        let (bad, moved_free, phase_a) = if fuse {
            let a = self.kick_drift_phase_a(&first, &self.pass_settings(dt), exec);
            (a.bad_state, a.moved, Some(a))
        } else {
            let (bad, moved) = self.kick_drift(&first, exec);
            (bad, moved, None)
        };
        self.timers.integrate_s += lap.lap_s();
        self.step_after_phase_a(exec, bad, moved_free, phase_a, &mut lap, give_wall_grains)
    }

    /// The rest of a step after its kick and drift (and phase A with `phase_a`), whose first
    /// non-finite grain was `bad` and whose free grains `moved_free` past the rebuild distance.
    pub(crate) fn step_after_phase_a(
        &mut self,
        exec: Exec,
        bad: usize,
        moved_free: bool,
        phase_a: Option<RegionOut>,
        lap: &mut Lap,
        give_wall_grains: bool,
    ) -> Result<(), DemError> {
        let h = 0.5 * self.opts.dt_s;
        let rebuild_d2 = 0.25 * self.opts.skin_m * self.opts.skin_m;
        self.step += 1;
        if bad != usize::MAX {
            self.drop_phase_a();
            return Err(self.non_finite_state(bad));
        }
        // The top wall moves rigidly: its displacement since the last build.
        let d2_wall = self
            .top
            .as_ref()
            .map_or(0.0, |w| w.moved_d2_m2(self.wall_at_build_m));
        let mut phase_a = phase_a;
        if moved_free || d2_wall.is_nan() || d2_wall > rebuild_d2 {
            if phase_a.take().is_some() {
                // Phase A ran on the old list: drop its sums (its history was held back).
                self.drop_phase_a();
            }
            let every = self.opts.reorder_every_builds;
            let reorder = every > 0 && self.list.builds.is_multiple_of(every);
            self.rebuild(reorder);
        }
        self.timers.neighbours_s += lap.lap_s();
        // The free grains' second half kick runs inside the force pass (see compute_forces),
        // so its time counts as contacts.
        let second = self.kick_settings(h, 0.0, rebuild_d2, None);
        let bad = self.compute_forces(
            &self.pass_settings(self.opts.dt_s),
            Some(&second),
            phase_a,
            exec,
            lap,
        )?;
        self.step_end(bad, lap, give_wall_grains)
    }

    /// The end of a step whose contact pass and fused kick are done and checked: the top
    /// wall's second half kick, then the error for `bad`, the first grain the kick made
    /// non-finite (`usize::MAX`: none).
    pub(crate) fn step_end(
        &mut self,
        bad: usize,
        lap: &mut Lap,
        give_wall_grains: bool,
    ) -> Result<(), DemError> {
        self.wall_kick(0.5 * self.opts.dt_s, give_wall_grains);
        self.timers.integrate_s += lap.lap_s();
        if bad != usize::MAX {
            return Err(self.non_finite_state(bad));
        }
        Ok(())
    }

    /// Forgets the sums of a phase A whose list is not used (they must be zero for the next
    /// pass); its history was only held back, so the pairs are as they were.
    pub(crate) fn drop_phase_a(&mut self) {
        self.grain_sums.fill([0.0; 4]);
    }

    /// `steps` steps.
    pub fn run(&mut self, steps: u64) -> Result<(), DemError> {
        self.run_each(steps, steps, |_, _| {})
    }

    /// `steps` steps, recording the top wall every `every` steps (and after the last).
    pub fn run_recording(
        &mut self,
        steps: u64,
        every: u64,
        out: &mut Vec<WallSample>,
    ) -> Result<(), DemError> {
        self.run_each(steps, every.max(1), |sim, _| {
            if let Some(s) = sim.wall_sample() {
                out.push(s);
            }
        })
    }

    /// `steps` steps, calling `after(self, k)` after step k (from 1) when k is a multiple of
    /// `every` (≥ 1) and after the last.
    ///
    /// The schedule is [`Self::schedule`]'s. On the two-thread team ([`Schedule::Team`],
    /// [`Schedule::Lockstep`]) a helper thread is kept awake for the run (see `team.rs` for why
    /// `rayon::join` alone loses most of the second thread on a step of tens of µs); with the
    /// lockstep, the steps between two calls of `after` run in lockstep on it (`lockstep.rs`:
    /// both threads inside one region for many steps, meeting once a step) wherever the list
    /// allows, else one by one on it; the pool's own threads then only serve the list
    /// rebuilds. Every schedule computes the same units, so the results are the same bits. The
    /// two threads of the team are pinned to two CPUs for the run where [`Pinning`] says so
    /// (the caller gets its CPU set back after it, on every path out).
    ///
    /// On the team, the top wall's grains are given the wall's end-of-step velocity only after
    /// the last step (the serial write of a row of grains spread over both threads' blocks
    /// moved their cache lines every step, and the next kick overwrites it unread): `after`
    /// must read the wall's velocity from `top`, as `wall_sample` does, not from its grains.
    pub(crate) fn run_each(
        &mut self,
        steps: u64,
        every: u64,
        mut after: impl FnMut(&Simulation, u64),
    ) -> Result<(), DemError> {
        let every = every.max(1);
        let schedule = self.schedule(steps);
        if let Schedule::Team | Schedule::Lockstep = schedule {
            let lockstep = schedule == Schedule::Lockstep;
            let team = Team::default();
            let pinning = Pinning::new();
            let helper_pin = pinning.as_ref().map(Pinning::helper);
            return std::thread::scope(|scope| {
                scope.spawn(|| {
                    if let Some(p) = helper_pin {
                        p.apply();
                    }
                    team.serve()
                });
                let _stop = StopOnDrop(&team);
                let mut k = 0;
                while k < steps {
                    let until = (k / every + 1).saturating_mul(every).min(steps);
                    while k < until {
                        k += self.team_steps(&team, until - k, until == steps, lockstep)?;
                    }
                    after(self, k);
                }
                Ok(())
            });
        }
        let exec = schedule.step_exec();
        for k in 1..=steps {
            self.step_with(exec, true)?;
            if k.is_multiple_of(every) || k == steps {
                after(self, k);
            }
        }
        Ok(())
    }

    /// At most `steps` (≥ 1) steps on the team: in lockstep if the list allows, else one;
    /// returns how many ran. `ends_run`: the last of these steps is the run's last (its wall
    /// grains get the wall's velocity, see [`Self::wall_kick`]).
    pub(crate) fn team_steps(
        &mut self,
        team: &Team,
        steps: u64,
        ends_run: bool,
        lockstep: bool,
    ) -> Result<u64, DemError> {
        let exec = Exec::Team(team);
        if !(lockstep && self.lockstep_fits()) {
            self.step_with(exec, ends_run && steps == 1)?;
            return Ok(1);
        }
        let mut lap = Lap::start();
        let Some((done, stopped)) = self.lockstep(team, steps.min(lockstep::LOCKSTEP_RUN_STEPS))
        else {
            self.step_with(exec, ends_run && steps == 1)?;
            return Ok(1);
        };
        self.step += done;
        self.timers.lockstep_steps += done;
        self.timers.contacts_s += lap.lap_s();
        let give = ends_run && done + 1 == steps;
        match stopped {
            lockstep::Stopped::Done => {
                if ends_run && done == steps {
                    self.give_wall_grains_velocity();
                }
                Ok(done)
            }
            lockstep::Stopped::AfterKickDrift(a) => {
                self.step_after_phase_a(exec, a.bad_state, a.moved, None, &mut lap, give)?;
                Ok(done + 1)
            }
            lockstep::Stopped::Replay { steps: replay } => {
                // The state is as before the lockstep run: the same steps one by one meet
                // its error with the one-step path's state.
                for k in 1..=replay {
                    self.step_with(exec, ends_run && k == steps)?;
                }
                Ok(replay)
            }
        }
    }

    /// An FNV-1a hash of the bits of every per-grain field, the top wall's state and every
    /// pair's history: equal for two runs exactly when they hold the same state (barring a
    /// collision), whatever schedule, thread count or vector width ran them.
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bits: u64| h = (h ^ bits).wrapping_mul(0x0100_0000_01b3);
        eat(self.step);
        self.grains.for_each_bits(&mut eat);
        if let Some(w) = &self.top {
            for v in [w.displacement_m, w.v_m_s, w.contact_force_n, w.accel_m_s2] {
                eat(v[0].to_bits());
                eat(v[1].to_bits());
            }
        }
        for p in &self.list.pairs {
            eat(u64::from(p.i) << 32 | u64::from(p.j));
            eat(p.t_m.to_bits());
            eat(p.overlap_m.to_bits());
        }
        h
    }

    /// Force of the layer on the bottom wall in the last force evaluation (N).
    pub fn bottom_force_n(&self) -> [f64; 2] {
        self.walls.bottom.sum_n()
    }

    /// The top wall's current state, if there is a top wall.
    pub fn wall_sample(&self) -> Option<WallSample> {
        self.top.as_ref().map(|w| WallSample {
            step: self.step,
            time_s: self.time_s(),
            displacement_m: w.displacement_m,
            velocity_m_s: w.v_m_s,
            contact_force_n: w.contact_force_n,
        })
    }

    /// Elastic energy stored in the contacts, ½ k_n δ² + ½ k_t |t|² (J).
    pub fn elastic_energy_j(&self) -> f64 {
        let kn = self.law.normal_stiffness_n_m;
        let kt = self.law.tangential_stiffness_n_m;
        self.list
            .pairs
            .iter()
            .filter(|p| p.overlap_m > 0.0)
            .map(|p| 0.5 * kn * p.overlap_m * p.overlap_m + 0.5 * kt * p.t_m * p.t_m)
            .sum()
    }

    /// Kinetic energy of the free grains and the top wall (J).
    pub fn kinetic_energy_j(&self) -> f64 {
        let wall = self.top.as_ref().map_or(0.0, |w| {
            0.5 * w.mass_kg * (w.v_m_s[0] * w.v_m_s[0] + w.v_m_s[1] * w.v_m_s[1])
        });
        self.grains.kinetic_energy_j() + wall
    }

    /// Mean number of touching contacts per free grain (walls included as partners).
    pub fn mean_coordination(&self) -> f64 {
        let g = &self.grains;
        let mut total = 0usize;
        for p in &self.list.pairs {
            if p.overlap_m > 0.0 {
                total += (g.kind[p.i as usize] == GrainKind::Free) as usize;
                total += (g.kind[p.j as usize] == GrainKind::Free) as usize;
            }
        }
        let (free, _, _) = g.counts();
        if free == 0 {
            0.0
        } else {
            total as f64 / free as f64
        }
    }

    /// Mean contacts per free grain over the grains that carry load (two contacts or more:
    /// rattlers left out), the coordination a packing's mechanical stability is judged by.
    pub fn backbone_coordination(&self) -> f64 {
        let g = &self.grains;
        let mut count = vec![0u32; g.len()];
        for p in self.list.pairs.iter().filter(|p| p.overlap_m > 0.0) {
            count[p.i as usize] += 1;
            count[p.j as usize] += 1;
        }
        let (n, total) = (0..g.len())
            .filter(|&i| g.kind[i] == GrainKind::Free && count[i] >= 2)
            .fold((0usize, 0u64), |(n, t), i| (n + 1, t + count[i] as u64));
        if n == 0 { 0.0 } else { total as f64 / n as f64 }
    }

    /// Number of touching contacts.
    pub fn contacts(&self) -> usize {
        self.list.pairs.iter().filter(|p| p.overlap_m > 0.0).count()
    }

    /// Largest overlap of any contact as a fraction of the mean radius of its pair.
    pub fn max_overlap_fraction(&self) -> f64 {
        let g = &self.grains;
        self.list
            .pairs
            .iter()
            .map(|p| p.overlap_m * 2.0 / (g.radius_m[p.i as usize] + g.radius_m[p.j as usize]))
            .fold(0.0, f64::max)
    }

    /// Largest speed of a free grain (m/s).
    pub fn max_free_speed_m_s(&self) -> f64 {
        let g = &self.grains;
        (0..g.len())
            .filter(|&i| g.kind[i] == GrainKind::Free)
            .map(|i| g.vx_m_s[i].hypot(g.vz_m_s[i]))
            .fold(0.0, f64::max)
    }
}

/// Mutable windows of every grain array a step writes (and the read-only ones it needs), over
/// the consecutive grains `lo..lo + x.len()`. A region splits one window covering all grains
/// into disjoint windows, one per task, so the tasks share no mutable data (plain safe Rust,
/// no locks).
pub(crate) struct Win<'a> {
    pub(crate) lo: usize,
    /// What a kick moves and the contact law reads.
    pub(crate) st: State<'a>,
    /// The rest of the grain arrays a step writes in place or reads.
    pub(crate) g: Rest<'a>,
    /// Per grain (fx, fz, tangential force, 0) of the contact pass, zero between passes.
    pub(crate) acc: &'a mut [[f64; 4]],
    pub(crate) rx: &'a [f64],
    pub(crate) rz: &'a [f64],
    pub(crate) taps: Taps<'a>,
}

impl<'a> Win<'a> {
    /// The window of all grains. `rx`, `rz`: the positions at the last list build.
    pub(crate) fn new(
        g: &'a mut Grains,
        acc: &'a mut [[f64; 4]],
        rx: &'a [f64],
        rz: &'a [f64],
        walls: &'a mut WallGrains,
    ) -> Win<'a> {
        let (st, g) = g.slices();
        Win {
            lo: 0,
            st,
            g,
            acc,
            rx,
            rz,
            taps: walls.taps(),
        }
    }

    /// Splits into the grains before `at` (an absolute index) and from `at` on.
    pub(crate) fn split(self, at: usize) -> (Win<'a>, Win<'a>) {
        let m = at - self.lo;
        let st = self.st.split_at(m);
        let g = self.g.split_at(m);
        let acc = self.acc.split_at_mut(m);
        let rx = self.rx.split_at(m);
        let rz = self.rz.split_at(m);
        let taps = self.taps.split(at);
        (
            Win {
                lo: self.lo,
                st: st.0,
                g: g.0,
                acc: acc.0,
                rx: rx.0,
                rz: rz.0,
                taps: taps.0,
            },
            Win {
                lo: at,
                st: st.1,
                g: g.1,
                acc: acc.1,
                rx: rx.1,
                rz: rz.1,
                taps: taps.1,
            },
        )
    }

    /// Grains in the window.
    pub(crate) fn len(&self) -> usize {
        self.st.x.len()
    }

    /// What the contact law reads, and the sums, of this window.
    pub(crate) fn view_acc(&mut self) -> (GrainView<'_>, &mut [[f64; 4]]) {
        (
            GrainView {
                lo: self.lo,
                x_m: self.st.x,
                z_m: self.st.z,
                vx_m_s: self.st.vx,
                vz_m_s: self.st.vz,
                omega_rad_s: self.st.om,
                radius_m: self.g.r,
            },
            self.acc,
        )
    }

    /// What a kick of this window reads and writes, moving `state` (a lockstep thread's mirror
    /// of these grains) if given, else this window's own; and the window's sums, for a kick that
    /// finishes them.
    pub(crate) fn kick_parts<'s>(
        &'s mut self,
        state: Option<State<'s>>,
    ) -> (KickArrays<'s>, Sums<'s>) {
        let state = state.unwrap_or(self.st.reborrow());
        let sums = Sums {
            acc: self.acc,
            r: self.g.r,
            ext_x: self.g.ext_x,
            ext_z: self.g.ext_z,
        };
        let a = KickArrays {
            state,
            g: self.g.reborrow(),
            rx: self.rx,
            rz: self.rz,
            top: self.taps.top.members,
        };
        (a, sums)
    }

    /// The finished sums of this window into forces (plus the external force) and torques,
    /// the sums reset to zero; with `kick`, its half kick in the same pass
    /// ([`Self::finish_kick`]). Returns the first grain whose force or torque is not finite,
    /// and the first whose state the kick made non-finite.
    pub(crate) fn finish(&mut self, kick: Option<&KickSettings>) -> (usize, usize) {
        if let Some(k) = kick {
            let o = self.finish_kick(k, Kick::Half, None);
            return (o.bad_force, o.bad_state);
        }
        let n = self.len();
        let g = &mut self.g;
        let (acc, r, ext_x, ext_z) = (&mut self.acc[..n], &g.r[..n], &g.ext_x[..n], &g.ext_z[..n]);
        let (fx, fz, tq) = (&mut g.fx[..n], &mut g.fz[..n], &mut g.tq[..n]);
        let mut bad_force = false;
        for k in 0..n {
            let (f, bad) = finish_grain(acc[k], r[k], ext_x[k], ext_z[k]);
            bad_force |= bad;
            (fx[k], fz[k], tq[k]) = (f[0], f[1], f[2]);
        }
        self.taps.top.copy(self.lo, fx, fz);
        self.taps.bottom.copy(self.lo, fx, fz);
        let mut first_bad = usize::MAX;
        if bad_force {
            first_bad = first_bad_sum(acc, r).map_or(usize::MAX, |k| self.lo + k);
        }
        acc.fill([0.0; 4]);
        (first_bad, usize::MAX)
    }

    /// [`Self::finish`] and the kick `kind` of `k` in one pass over the grains; the kick moves
    /// `state` (a lockstep thread's mirror of these grains) if given, else this window's.
    pub(crate) fn finish_kick(
        &mut self,
        k: &KickSettings,
        kind: Kick,
        state: Option<State<'_>>,
    ) -> KickOut {
        let lo = self.lo;
        let (a, sums) = self.kick_parts(state);
        let o = kick_dispatch(k, kind, lo, a, Some(sums));
        self.taps.top.copy(lo, self.g.fx, self.g.fz);
        self.taps.bottom.copy(lo, self.g.fx, self.g.fz);
        o
    }
}

#[cfg(test)]
mod tests {
    use super::{Exec, Simulation, Team};
    use crate::dem::kernel::kick::wrap_once;

    /// The loose 24 d × 10 d layer of the paper scene's grains under σn and a shear force of
    /// 0.3 σn, its contact pass split into blocks of about `pairs_per_block` pairs.
    fn sheared_small_layer(pairs_per_block: usize) -> Simulation {
        use crate::dem::packing::Packing;
        use crate::dem::{DemParams, TopWall, XDrive};
        use crate::scene::{Override, Scene};
        let ov: Vec<Override> = ["fault.length_m=0.24", "fault.thickness_m=0.1"]
            .iter()
            .map(|o| o.parse().expect("a valid override"))
            .collect();
        let scene = Scene::from_toml_str(
            include_str!("../../configs/paper_L72.toml"),
            "paper_L72",
            &ov,
        )
        .expect("the paper scene parses");
        let p = DemParams::from_scene(&scene).expect("valid DEM parameters");
        let loose = Packing::generate(&p, p.length_m, p.thickness_m).expect("a packing");
        let load_n = p.normal_stress_pa * loose.length_m * loose.depth_m;
        let top = TopWall::new(
            load_n,
            XDrive::Force {
                force_n: 0.3 * load_n,
            },
        );
        let mut sim = loose.simulation(&p, p.law, top, 0.0).expect("a simulation");
        sim.opts.pairs_per_block = pairs_per_block;
        sim
    }

    /// The two-thread path with a team whose helper never runs: the caller runs both halves of
    /// every region, the second after the first, so in the contact pass it cannot wait for
    /// block 0 and must finish it after the join. Same bits as one thread.
    #[test]
    fn team_without_helper_finishes_block_0_after_the_join_with_the_same_bits() {
        let mut serial = sheared_small_layer(100);
        let mut team_run = serial.clone();
        let team = Team::default();
        let mut team_steps = 0;
        for _ in 0..1500 {
            serial.step().expect("serial step");
            let b = &team_run.list.blocks;
            let nb = b.count();
            team_steps += usize::from(nb >= 4 && b.leftover(team_run.list.pairs.len()) == 0);
            team_run
                .step_with(Exec::Team(&team), true)
                .expect("team step");
        }
        assert!(
            team_steps > 500,
            "the team's contact pass ran {team_steps} times"
        );
        assert_eq!(serial.grains, team_run.grains);
        assert_eq!(serial.top, team_run.top);
        assert_eq!(serial.list.pairs, team_run.list.pairs);
    }

    /// A two-thread run long enough for the team leaves the calling thread (a rayon worker) on
    /// the CPUs it had, whether the run pinned it or not, and gives one thread's bits.
    #[test]
    fn a_team_run_gives_the_calling_thread_its_cpus_back() {
        let mut one = sheared_small_layer(100);
        let mut two = one.clone();
        let pool = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .expect("a pool")
        };
        pool(1).install(|| one.run(200)).expect("one thread");
        let (before, after) = pool(2).install(|| {
            let before = crate::dem::schedule::team::thread_cpus();
            two.run(200).expect("two threads");
            (before, crate::dem::schedule::team::thread_cpus())
        });
        assert_eq!(before, after);
        assert_eq!(one.grains, two.grains);
    }

    /// The lockstep's split of the grains between its two threads may be anywhere, inside a
    /// block or at its edge, down to one grain on a side: the bits are one thread's.
    #[test]
    fn any_split_of_the_lockstep_gives_the_bits_of_one_thread() {
        let pool = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .expect("a pool")
        };
        let mut base = sheared_small_layer(75);
        // Compacted a little first, and the list built again with its small blocks.
        pool(1).install(|| base.run(400)).expect("one thread");
        base.rebuild(false);
        let mut one = base.clone();
        pool(1).install(|| one.run(600)).expect("one thread");
        let n = base.grains.len();
        let b = &base.list.blocks;
        let nb = b.count();
        assert!(nb >= 4, "{nb} blocks");
        let at = |k: usize| b.grain_start[k] as usize;
        for c in [
            1,
            at(1) - 1,
            at(1),
            at(1) + 3,
            n / 2,
            at(nb - 1),
            at(nb - 1) + 1,
            n - 1,
        ] {
            let mut two = base.clone();
            two.split.forced = Some(c);
            pool(2).install(|| two.run(600)).expect("two threads");
            assert!(
                two.timers.lockstep_steps > 300,
                "split at {c}: {} steps in lockstep",
                two.timers.lockstep_steps
            );
            assert_eq!(one.grains, two.grains, "split at {c} of {n}");
            assert_eq!(one.top, two.top, "split at {c} of {n}");
            assert_eq!(one.list.pairs, two.list.pairs, "split at {c} of {n}");
        }
    }

    /// The drift's wrap against `rem_euclid` (which wraps the positions a simulation is given)
    /// on the whole range a drift can reach: every bit the same, including the ends of the
    /// period and values one ulp either side.
    #[test]
    fn wrap_once_is_rem_euclid() {
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for l in [0.72, 1.92, 3.84, 1.0, 0.1 + 0.2] {
            let mut xs = vec![
                0.0,
                l,
                -0.0 + 1e-300,
                l - f64::EPSILON * l,
                l + f64::EPSILON * l,
            ];
            xs.extend([
                f64::from_bits(l.to_bits() - 1),
                f64::from_bits(l.to_bits() + 1),
            ]);
            xs.extend([
                -1e-12,
                -1e-18,
                -f64::MIN_POSITIVE,
                2.0 * l - 1e-12,
                -l + 1e-12,
            ]);
            for _ in 0..200_000 {
                // A wrapped position plus a drift of up to a period either way.
                xs.push(next() * l + (2.0 * next() - 1.0) * l * 0.999_999);
            }
            for &x in &xs {
                assert!(x > -l && x < 2.0 * l);
                assert_eq!(
                    wrap_once(x, l).to_bits(),
                    x.rem_euclid(l).to_bits(),
                    "x = {x:e}, l = {l}"
                );
            }
        }
    }
}
