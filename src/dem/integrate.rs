//! The simulation: velocity Verlet for translation and rotation of the free grains and for the
//! rigid top wall, the force evaluation (per contact, added to both grains in block-coloured
//! phases whose order does not depend on the thread count), and the quarantine that stops a
//! step producing non-finite numbers or runaway overlaps.
//!
//! One step: half kick and drift (positions at n+1, velocities at n+½; one parallel region) →
//! neighbour list rebuilt if a grain moved more than half the skin (grains reordered by cell
//! every few builds) → contact forces from positions at n+1 and velocities at n+½, phase A then
//! phase B, the second half kick fused into phase B (with the kick region, two parallel regions
//! per step when the list is not rebuilt, three when it is: see `Simulation::compute_forces`, and
//! `Simulation::force_phases_two` for the two-thread team, which keeps each block on one core)
//! → wall sums and the wall's kick (serial: the sums read the
//! wall grains' forces as their threads' finish copied them, and the top wall's grains get the
//! wall's velocity, on the two-thread team only after a run's last step; see `Simulation::run_each`).
//!
//! On the two-thread team a run's steps go in lockstep wherever the list allows (`lockstep`:
//! both threads inside one region for many steps, meeting once a step, the grains split between
//! them where their measured speeds balance; each grain's sum gets its terms in the same order,
//! so the same bits).

use super::contact::{self, BATCH, Batch, ContactLaw, GrainView, History, Pair, PassSettings};
use super::grains::{GrainKind, Grains};
use super::neighbours::{Blocks, NeighbourList, min_image};
use super::team::{Pinning, Relay, StopOnDrop, Team};
use super::walls::{TopWall, WallSample};

/// The shortest run that starts a helper thread (starting one costs tens of µs).
pub const TEAM_MIN_STEPS: u64 = 64;
use super::{DemError, PLACEMENT_OVERLAP_FRACTION, stability_limit_s};

mod lockstep;

/// Numerical settings of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationOptions {
    /// Time step (s).
    pub dt_s: f64,
    /// Periodic length in x (m), or None for an open domain.
    pub period_m: Option<f64>,
    /// Uniform body acceleration on free grains and the top wall (m/s²). None in the paper.
    pub gravity_m_s2: [f64; 2],
    /// Quarantine: overlap limit as a fraction of the smaller radius.
    pub max_overlap_fraction: f64,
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
struct Lap(std::time::Instant);

impl Lap {
    fn start() -> Lap {
        Lap(std::time::Instant::now())
    }

    /// Seconds since the start or the last lap; starts the next lap.
    fn lap_s(&mut self) -> f64 {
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
    wall_at_build_m: [f64; 2],
    walls: WallGrains,
    stability_limit_s: f64,
    /// Scratch of the contact pass: per grain (fx, fz, tangential force, 0), side by side so
    /// the six read–modify–writes of a pair touch two cache lines, not six. Zero between
    /// passes.
    grain_sums: Vec<[f64; 4]>,
    /// Scratch of the contact pass: phase A's updated pair history, held back until the
    /// step knows the list is not rebuilt (see [`Simulation::kick_drift_phase_a`]).
    side: Vec<History>,
    /// Scratch of the two-thread lockstep: what it writes in place, for a replay.
    checkpoint: lockstep::Checkpoint,
    /// The two-thread lockstep's split of the grains, kept across its runs.
    split: lockstep::Split,
}

/// The grains glued into the two walls, each wall's row with its grains' last forces.
#[derive(Debug, Clone, Default)]
struct WallGrains {
    top: WallRow,
    bottom: WallRow,
}

/// The grains glued into one wall (ascending indices) and their last forces, copied there by
/// the finish of the thread that owns each grain's block: the wall sum then reads one short
/// array instead of a force entry per wall grain spread over every block (whose cache lines the
/// serial sum moved to its core every step). The copies are summed in member order, so the sum
/// is that of the grains' own forces.
#[derive(Debug, Clone, Default)]
struct WallRow {
    members: Vec<u32>,
    force_n: Vec<[f64; 2]>,
    /// `rank[g]`: how many members have an index below g (g = 0..=n), so a window split at
    /// a grain finds its members' cut with one load: a split is on a region's serial path
    /// (a probe timed the two-thread region set-up, splits included, at ≈ 450 ns a step; how
    /// much of that the binary searches were, and what this saved, is below the bench's noise).
    rank: Vec<u32>,
}

impl WallRow {
    /// The wall's contact force: its grains' forces in member order (N).
    fn sum_n(&self) -> [f64; 2] {
        let mut s = [0.0; 2];
        for f in &self.force_n {
            s[0] += f[0];
            s[1] += f[1];
        }
        s
    }

    fn tap(&mut self) -> Tap<'_> {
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
    fn collect(&mut self, kind: &[GrainKind]) {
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

    fn is_empty(&self) -> bool {
        self.top.members.is_empty() && self.bottom.members.is_empty()
    }

    fn taps(&mut self) -> Taps<'_> {
        Taps {
            top: self.top.tap(),
            bottom: self.bottom.tap(),
        }
    }
}

/// One wall's grains in a window and the slots its finish copies their forces into.
struct Tap<'a> {
    members: &'a [u32],
    force_n: &'a mut [[f64; 2]],
    /// The row's [`WallRow::rank`], and the rank of this tap's first member in the row.
    rank: &'a [u32],
    first: u32,
}

impl<'a> Tap<'a> {
    /// The members before grain `at` and those from it on.
    fn split(self, at: usize) -> (Tap<'a>, Tap<'a>) {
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
    fn copy(&mut self, lo: usize, fx: &[f64], fz: &[f64]) {
        for (f, &i) in self.force_n.iter_mut().zip(self.members) {
            *f = [fx[i as usize - lo], fz[i as usize - lo]];
        }
    }
}

/// Both walls' taps of a window.
struct Taps<'a> {
    top: Tap<'a>,
    bottom: Tap<'a>,
}

impl<'a> Taps<'a> {
    fn split(self, at: usize) -> (Taps<'a>, Taps<'a>) {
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

fn check_finite(field: &'static str, value: f64, allowed: &str) -> Result<(), DemError> {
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

fn check_positive(field: &'static str, value: f64) -> Result<(), DemError> {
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

fn check_non_negative(field: &'static str, value: f64) -> Result<(), DemError> {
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
        let exec = if rayon::current_num_threads() > 1 {
            Exec::Rayon
        } else {
            Exec::Serial
        };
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

    fn check_placement(&self) -> Result<(), DemError> {
        let g = &self.grains;
        for p in &self.list.pairs {
            let (i, j) = (p.i as usize, p.j as usize);
            let dx = min_image(g.x_m[j] - g.x_m[i], self.opts.period_m);
            let dz = g.z_m[j] - g.z_m[i];
            let overlap = g.radius_m[i] + g.radius_m[j] - (dx * dx + dz * dz).sqrt();
            let rmin = g.radius_m[i].min(g.radius_m[j]);
            if overlap > PLACEMENT_OVERLAP_FRACTION * rmin {
                let (a, b) = (g.id[i].min(g.id[j]), g.id[i].max(g.id[j]));
                return Err(DemError::OverlappingPlacement {
                    a,
                    b,
                    overlap_m: overlap,
                    fraction: overlap / rmin,
                    limit: PLACEMENT_OVERLAP_FRACTION,
                });
            }
        }
        Ok(())
    }

    fn rebuild(&mut self, reorder: bool) {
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

    fn likely_cause(&self) -> String {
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
    fn compute_forces(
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
    fn forces_checked(&mut self, out: RegionOut, lap: &mut Lap) -> Result<usize, DemError> {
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
    fn force_phases(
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
    fn phase_a(&mut self, s: &PassSettings, exec: Exec) -> RegionOut {
        self.run_all_units(Job::PhaseA(s), exec)
    }

    /// The window of all grains, and the pairs, their blocks and their side buffer, borrowed
    /// apart for one region.
    fn all_parts(&mut self) -> (Win<'_>, &mut [Pair], &Blocks, &mut [History]) {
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
    fn run_all_units(&mut self, job: Job, exec: Exec) -> RegionOut {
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
    fn force_phases_two(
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
    fn size_scratch(&mut self) {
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
    fn kick_drift(&mut self, k: &KickSettings, exec: Exec) -> (usize, bool) {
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
    fn kick_drift_phase_a(&mut self, k: &KickSettings, s: &PassSettings, exec: Exec) -> RegionOut {
        self.size_scratch();
        self.run_all_units(Job::KickDriftPhaseA(k, s), exec)
    }

    /// The settings of the contact pass for a history increment over `dt_hist_s`.
    fn pass_settings(&self, dt_hist_s: f64) -> PassSettings {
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
    fn kick_settings(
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
    fn wall_kick_drift(&mut self, half_dt_s: f64, drift_dt_s: f64) -> Option<WallMove> {
        let period_m = self.opts.period_m;
        let w = self.top.as_mut()?;
        Some(WallMove::kick_drift(w, half_dt_s, drift_dt_s, period_m))
    }

    /// The top wall's second half kick; with `give_grains`, its grains given its velocity.
    /// Without, they keep the velocity of the step's first half kick, which the next step's
    /// kick region overwrites before anything reads it (see [`Self::run_each`]).
    fn wall_kick(&mut self, half_dt_s: f64, give_grains: bool) {
        if let Some(w) = &mut self.top {
            w.kick(half_dt_s);
        }
        if give_grains {
            self.give_wall_grains_velocity();
        }
    }

    /// The top wall's grains given its velocity.
    fn give_wall_grains_velocity(&mut self) {
        if let Some(w) = &self.top {
            let g = &mut self.grains;
            for &i in &self.walls.top.members {
                g.vx_m_s[i as usize] = w.v_m_s[0];
                g.vz_m_s[i as usize] = w.v_m_s[1];
            }
        }
    }

    fn non_finite_state(&self, index: usize) -> DemError {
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
        self.step_with(None, true)
    }

    /// [`Self::step`], with the helper thread of a run if there is one.
    /// `give_wall_grains`: see [`Self::wall_kick`].
    fn step_with(&mut self, team: Option<&Team>, give_wall_grains: bool) -> Result<(), DemError> {
        let exec = match team {
            Some(t) => Exec::Team(t),
            None if rayon::current_num_threads() > 1 => Exec::Rayon,
            None => Exec::Serial,
        };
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
    fn step_after_phase_a(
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
    fn step_end(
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
    fn drop_phase_a(&mut self) {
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
    /// On a pool of exactly two threads and a run of at least [`TEAM_MIN_STEPS`] steps, a
    /// helper thread is kept awake for the run (see `team.rs` for why `rayon::join` alone
    /// loses most of the second thread on a step of tens of µs), and the steps between two
    /// calls of `after` run in lockstep on it (`lockstep.rs`: both threads inside one region
    /// for many steps, meeting once a step) wherever the list allows, else one by one on it;
    /// the pool's own second thread then only serves the list rebuilds. Either way each thread
    /// computes the units rayon would, so the results are the same bits. Other thread counts
    /// use rayon. The two threads of the team are pinned to two CPUs for the run where
    /// [`Pinning`] says so (the caller gets its CPU set back after it, on every path out).
    ///
    /// On the team, the top wall's grains are given the wall's end-of-step velocity only after
    /// the last step (the serial write of a row of grains spread over both threads' blocks
    /// moved their cache lines every step, and the next kick overwrites it unread): `after`
    /// must read the wall's velocity from `top`, as `wall_sample` does, not from its grains.
    fn run_each(
        &mut self,
        steps: u64,
        every: u64,
        mut after: impl FnMut(&Simulation, u64),
    ) -> Result<(), DemError> {
        let every = every.max(1);
        if rayon::current_num_threads() == 2 && steps >= TEAM_MIN_STEPS {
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
                        k += self.team_steps(&team, until - k, until == steps)?;
                    }
                    after(self, k);
                }
                Ok(())
            });
        }
        for k in 1..=steps {
            self.step_with(None, true)?;
            if k.is_multiple_of(every) || k == steps {
                after(self, k);
            }
        }
        Ok(())
    }

    /// At most `steps` (≥ 1) steps on the team: in lockstep if the list allows, else one;
    /// returns how many ran. `ends_run`: the last of these steps is the run's last (its wall
    /// grains get the wall's velocity, see [`Self::wall_kick`]).
    fn team_steps(&mut self, team: &Team, steps: u64, ends_run: bool) -> Result<u64, DemError> {
        if !self.lockstep_fits() {
            self.step_with(Some(team), ends_run && steps == 1)?;
            return Ok(1);
        }
        let mut lap = Lap::start();
        let Some((done, stopped)) = self.lockstep(team, steps.min(lockstep::LOCKSTEP_RUN_STEPS))
        else {
            self.step_with(Some(team), ends_run && steps == 1)?;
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
                let exec = Exec::Team(team);
                self.step_after_phase_a(exec, a.bad_state, a.moved, None, &mut lap, give)?;
                Ok(done + 1)
            }
            lockstep::Stopped::Replay { steps: replay } => {
                // The state is as before the lockstep run: the same steps one by one meet
                // its error with the one-step path's state.
                for k in 1..=replay {
                    self.step_with(Some(team), ends_run && k == steps)?;
                }
                Ok(replay)
            }
        }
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

/// Which vector width the CPU gives the contact and kick loops. The law's loop over a batch
/// only pays off in vector registers of 4 or 8 doubles (with 2, the compiler's cost model keeps
/// it scalar), so those loops are compiled three times and the widest the CPU has is run
/// (8 doubles measured about 10 % faster than 4 on this project's machine). Neither form fuses
/// a·b + c into one rounding (Rust never contracts floating-point expressions, even where the
/// CPU has FMA), and vector sqrt and division round as the scalar ones, so every form gives the
/// same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Width {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// The vector width the DEM loops run at on this CPU (`FAULTMARGIN_DEM_WIDTH` may cap it):
/// "avx512", "avx2" or "scalar". Speed depends on it (on a Zen 1 host without AVX-512 the
/// one-thread step was ≈ 3× slower than on the AVX-512 hosts), so the bench reports it.
pub fn vector_width_name() -> &'static str {
    match width() {
        Width::Scalar => "scalar",
        #[cfg(target_arch = "x86_64")]
        Width::Avx2 => "avx2",
        #[cfg(target_arch = "x86_64")]
        Width::Avx512 => "avx512",
    }
}

/// The widest form the CPU runs, or a narrower one named by `FAULTMARGIN_DEM_WIDTH` (`scalar`,
/// `avx2`), which exists to check that every form gives the same bits. Read once.
#[inline]
fn width() -> Width {
    static WIDTH: std::sync::OnceLock<Width> = std::sync::OnceLock::new();
    *WIDTH.get_or_init(|| {
        let cap = std::env::var("FAULTMARGIN_DEM_WIDTH").unwrap_or_default();
        if cap == "scalar" {
            return Width::Scalar;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if cap != "avx2" && std::arch::is_x86_feature_detected!("avx512f") {
                return Width::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Width::Avx2;
            }
        }
        Width::Scalar
    })
}

/// Defines `$name`, which runs `$body` (an `#[inline(always)]` function with the same
/// arguments) compiled for the widest vector unit the CPU has (see [`Width`]).
macro_rules! dispatch_wide {
    ($name:ident, $body:ident, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                match width() {
                    // SAFETY: the CPU has the feature, detected at run time by `width`.
                    Width::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    Width::Avx2 => return unsafe { avx2($($arg),*) },
                    Width::Scalar => {}
                }
            }
            $body($($arg),*)
        }
    };
}

dispatch_wide!(scatter_pass, scatter_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_defer_pass, scatter_defer_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], side: &mut [History], acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_seam_pass, scatter_seam_pass_body, (s: &PassSettings, vi: &GrainView, vj: &GrainView, pairs: &mut [Pair], acc_i: &mut [[f64; 4]], acc_j: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_owned, scatter_owned_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], lo: usize, acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(kick_dispatch, kick_body, (s: &KickSettings, kind: Kick, offset: usize, a: KickArrays, sums: Option<Sums>) -> KickOut);

/// What one pass of [`kick_block`] over a block of grains does.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kick {
    /// A half kick.
    Half,
    /// A half kick and the drift.
    HalfDrift,
    /// Two half kicks with the same forces, then the drift: the second half kick of a step and
    /// the first of the next, as the two-thread lockstep runs them (nothing reads the state
    /// between them there).
    TwoHalvesDrift,
}

/// [`kick_block`] for the [`Kick`] chosen at run time, finishing `sums` first if given.
#[inline(always)]
fn kick_body(
    s: &KickSettings,
    kind: Kick,
    offset: usize,
    a: KickArrays,
    sums: Option<Sums>,
) -> KickOut {
    match (kind, sums) {
        (Kick::Half, None) => kick_block::<false, false, false>(s, offset, a, Sums::none()),
        (Kick::HalfDrift, None) => kick_block::<true, false, false>(s, offset, a, Sums::none()),
        (Kick::TwoHalvesDrift, None) => kick_block::<true, true, false>(s, offset, a, Sums::none()),
        (Kick::Half, Some(f)) => kick_block::<false, false, true>(s, offset, a, f),
        (Kick::HalfDrift, Some(f)) => kick_block::<true, false, true>(s, offset, a, f),
        (Kick::TwoHalvesDrift, Some(f)) => kick_block::<true, true, true>(s, offset, a, f),
    }
}

/// A pair's force (fx, fz) and tangential force ft added to the sums of its first grain …
#[inline(always)]
fn add_to_first(sum: &mut [f64; 4], f: [f64; 3]) {
    sum[0] += f[0];
    sum[1] += f[1];
    sum[2] += f[2];
}

/// … and to its second grain: the reaction (−fx, −fz); ft enters both grains' torque with the
/// same sign (each is later scaled by its own radius).
#[inline(always)]
fn add_to_second(sum: &mut [f64; 4], f: [f64; 3]) {
    sum[0] -= f[0];
    sum[1] -= f[1];
    sum[2] += f[2];
}

/// The contact pass over `pairs` (in list order), each pair's force added to both of its
/// grains at once. `acc` holds the sums of the grains of `view`'s window (grain k at
/// `k - view.lo`). Returns whether an overlap passed the quarantine alarm.
#[inline(always)]
fn scatter_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    acc: &mut [[f64; 4]],
) -> bool {
    scatter::<false>(s, view, pairs, &mut [], acc)
}

/// As [`scatter_pass_body`], the updated history held back in `side` (one entry per pair).
#[inline(always)]
fn scatter_defer_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    side: &mut [History],
    acc: &mut [[f64; 4]],
) -> bool {
    scatter::<true>(s, view, pairs, side, acc)
}

#[inline(always)]
fn scatter<const DEFER: bool>(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    side: &mut [History],
    acc: &mut [[f64; 4]],
) -> bool {
    let mut batch = Batch::default();
    let lo = view.lo;
    let mut any_overlap = false;
    for (c, chunk) in pairs.chunks_mut(BATCH).enumerate() {
        contact::evaluate_batch(s, view, view, chunk, &mut batch);
        if DEFER {
            batch.defer_history(&mut side[c * BATCH..c * BATCH + chunk.len()]);
        } else {
            batch.write_history(chunk);
        }
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let (i, j) = (
                (p.i as usize).wrapping_sub(lo),
                (p.j as usize).wrapping_sub(lo),
            );
            let (fx, fz, ft) = (batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]);
            add_to_first(&mut acc[i], [fx, fz, ft]);
            add_to_second(&mut acc[j], [fx, fz, ft]);
        }
    }
    any_overlap
}

/// The contact pass over `pairs` (in list order) of one thread of the lockstep, whose grains
/// are `lo..lo + acc.len()` (their sums in `acc`), for pairs that may reach into the other
/// thread's grains: each pair's terms go only to those of its grains that are this thread's
/// (the other thread adds the rest, from its own copy of the pair). `view` holds every grain
/// the pairs read (from index 0).
#[inline(always)]
fn scatter_owned_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    lo: usize,
    acc: &mut [[f64; 4]],
) -> bool {
    let mut batch = Batch::default();
    let mut any_overlap = false;
    let m = acc.len();
    for chunk in pairs.chunks_mut(BATCH) {
        contact::evaluate_batch(s, view, view, chunk, &mut batch);
        batch.write_history(chunk);
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let f = [batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]];
            let (i, j) = (
                (p.i as usize).wrapping_sub(lo),
                (p.j as usize).wrapping_sub(lo),
            );
            if i < m {
                add_to_first(&mut acc[i], f);
            }
            if j < m {
                add_to_second(&mut acc[j], f);
            }
        }
    }
    any_overlap
}

/// As [`scatter_pass_body`] for pairs whose first grain is in window `vi` (sums `acc_i`) and
/// second in window `vj` (sums `acc_j`): the pairs across the periodic seam.
#[inline(always)]
fn scatter_seam_pass_body(
    s: &PassSettings,
    vi: &GrainView,
    vj: &GrainView,
    pairs: &mut [Pair],
    acc_i: &mut [[f64; 4]],
    acc_j: &mut [[f64; 4]],
) -> bool {
    seam_pairs(s, vi, vj, pairs, acc_j, |p, f| {
        add_to_first(&mut acc_i[(p.i as usize).wrapping_sub(vi.lo)], f);
    })
}

/// The seam pairs' loop: each pair's terms go to its second grain's sum in `acc_j` (window
/// `vj`) and, through `first`, wherever the caller keeps its first grain's.
#[inline(always)]
fn seam_pairs(
    s: &PassSettings,
    vi: &GrainView,
    vj: &GrainView,
    pairs: &mut [Pair],
    acc_j: &mut [[f64; 4]],
    mut first: impl FnMut(&Pair, [f64; 3]),
) -> bool {
    let mut batch = Batch::default();
    let mut any_overlap = false;
    for chunk in pairs.chunks_mut(BATCH) {
        contact::evaluate_batch(s, vi, vj, chunk, &mut batch);
        batch.write_history(chunk);
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let f = [batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]];
            first(p, f);
            add_to_second(&mut acc_j[(p.j as usize).wrapping_sub(vj.lo)], f);
        }
    }
    any_overlap
}

/// Mutable windows of every grain array a step writes (and the read-only ones it needs), over
/// the consecutive grains `lo..lo + x.len()`. A region splits one window covering all grains
/// into disjoint windows, one per task, so the tasks share no mutable data (plain safe Rust,
/// no locks).
struct Win<'a> {
    lo: usize,
    x: &'a mut [f64],
    z: &'a mut [f64],
    vx: &'a mut [f64],
    vz: &'a mut [f64],
    rot: &'a mut [f64],
    om: &'a mut [f64],
    fx: &'a mut [f64],
    fz: &'a mut [f64],
    tq: &'a mut [f64],
    /// Per grain (fx, fz, tangential force, 0) of the contact pass, zero between passes.
    acc: &'a mut [[f64; 4]],
    r: &'a [f64],
    im: &'a [f64],
    ii: &'a [f64],
    ext_x: &'a [f64],
    ext_z: &'a [f64],
    rx: &'a [f64],
    rz: &'a [f64],
    kind: &'a [GrainKind],
    taps: Taps<'a>,
}

impl<'a> Win<'a> {
    /// The window of all grains. `rx`, `rz`: the positions at the last list build.
    fn new(
        g: &'a mut Grains,
        acc: &'a mut [[f64; 4]],
        rx: &'a [f64],
        rz: &'a [f64],
        walls: &'a mut WallGrains,
    ) -> Win<'a> {
        Win {
            lo: 0,
            x: &mut g.x_m,
            z: &mut g.z_m,
            vx: &mut g.vx_m_s,
            vz: &mut g.vz_m_s,
            rot: &mut g.rotation_rad,
            om: &mut g.omega_rad_s,
            fx: &mut g.fx_n,
            fz: &mut g.fz_n,
            tq: &mut g.torque_n_m,
            acc,
            r: &g.radius_m,
            im: &g.inv_mass_1_kg,
            ii: &g.inv_inertia_1_kg_m2,
            ext_x: &g.ext_fx_n,
            ext_z: &g.ext_fz_n,
            rx,
            rz,
            kind: &g.kind,
            taps: walls.taps(),
        }
    }

    /// Splits into the grains before `at` (an absolute index) and from `at` on.
    fn split(self, at: usize) -> (Win<'a>, Win<'a>) {
        let m = at - self.lo;
        macro_rules! cut {
            ($($f:ident),*; $($r:ident),*) => {{
                $(let $f = self.$f.split_at_mut(m);)*
                $(let $r = self.$r.split_at(m);)*
                let taps = self.taps.split(at);
                (
                    Win { lo: self.lo, $($f: $f.0,)* $($r: $r.0,)* taps: taps.0 },
                    Win { lo: at, $($f: $f.1,)* $($r: $r.1,)* taps: taps.1 },
                )
            }};
        }
        cut!(x, z, vx, vz, rot, om, fx, fz, tq, acc; r, im, ii, ext_x, ext_z, rx, rz, kind)
    }

    /// What the contact law reads, and the sums, of this window.
    fn view_acc(&mut self) -> (GrainView<'_>, &mut [[f64; 4]]) {
        (
            GrainView {
                lo: self.lo,
                x_m: self.x,
                z_m: self.z,
                vx_m_s: self.vx,
                vz_m_s: self.vz,
                omega_rad_s: self.om,
                radius_m: self.r,
            },
            self.acc,
        )
    }

    /// What a kick of this window reads and writes, moving `state` (a lockstep thread's mirror
    /// of these grains) if given, else this window's own; and the window's sums, for a kick that
    /// finishes them.
    fn kick_parts<'s>(&'s mut self, state: Option<State<'s>>) -> (KickArrays<'s>, Sums<'s>) {
        let state = state.unwrap_or(State {
            x: self.x,
            z: self.z,
            vx: self.vx,
            vz: self.vz,
            om: self.om,
        });
        let a = KickArrays {
            state,
            rot: self.rot,
            fx: self.fx,
            fz: self.fz,
            tq: self.tq,
            im: self.im,
            ii: self.ii,
            kind: self.kind,
            rx: self.rx,
            rz: self.rz,
            top: self.taps.top.members,
        };
        let sums = Sums {
            acc: self.acc,
            r: self.r,
            ext_x: self.ext_x,
            ext_z: self.ext_z,
        };
        (a, sums)
    }

    /// The finished sums of this window into forces (plus the external force) and torques,
    /// the sums reset to zero; with `kick`, its half kick in the same pass
    /// ([`Self::finish_kick`]). Returns the first grain whose force or torque is not finite,
    /// and the first whose state the kick made non-finite.
    fn finish(&mut self, kick: Option<&KickSettings>) -> (usize, usize) {
        if let Some(k) = kick {
            let o = self.finish_kick(k, Kick::Half, None);
            return (o.bad_force, o.bad_state);
        }
        let n = self.x.len();
        let (acc, r, ext_x, ext_z) = (
            &mut self.acc[..n],
            &self.r[..n],
            &self.ext_x[..n],
            &self.ext_z[..n],
        );
        let (fx, fz, tq) = (&mut self.fx[..n], &mut self.fz[..n], &mut self.tq[..n]);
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
    fn finish_kick(&mut self, k: &KickSettings, kind: Kick, state: Option<State<'_>>) -> KickOut {
        let lo = self.lo;
        let (a, sums) = self.kick_parts(state);
        let o = kick_dispatch(k, kind, lo, a, Some(sums));
        self.taps.top.copy(lo, self.fx, self.fz);
        self.taps.bottom.copy(lo, self.fx, self.fz);
        o
    }
}

/// What one task of a parallel region does with its unit (see [`Units`]).
#[derive(Clone, Copy)]
enum Job<'s> {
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
struct Head<'a> {
    w: Win<'a>,
    pairs: &'a mut [Pair],
    side: &'a mut [History],
}

/// The results of a region: or-flags and first indices (`usize::MAX`: none), whose
/// reductions do not depend on how the region was split.
#[derive(Debug, Clone, Copy)]
struct RegionOut {
    any_overlap: bool,
    bad_force: usize,
    bad_state: usize,
    moved: bool,
}

impl RegionOut {
    const NONE: RegionOut = RegionOut {
        any_overlap: false,
        bad_force: usize::MAX,
        bad_state: usize::MAX,
        moved: false,
    };

    /// With the (first bad force, first bad state) of a finish.
    fn finished(self, (bad_force, bad_state): (usize, usize)) -> RegionOut {
        RegionOut {
            bad_force: self.bad_force.min(bad_force),
            bad_state: self.bad_state.min(bad_state),
            ..self
        }
    }

    fn merge(self, o: RegionOut) -> RegionOut {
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
struct Units<'b> {
    blocks: &'b Blocks,
    n: usize,
}

impl Units<'_> {
    /// First grain of unit k of `phase` (k = B/2: the end).
    fn grain(&self, phase: usize, k: usize) -> usize {
        let nb = self.blocks.count();
        if k == nb / 2 {
            self.n
        } else {
            self.blocks.grain_start[2 * k + phase] as usize
        }
    }

    /// First pair of unit k of `phase` (k = B/2: the start of the leftovers).
    fn pair(&self, phase: usize, k: usize) -> usize {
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
enum Exec<'t> {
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
fn run_units(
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
fn leaf(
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

/// x moved back into [0, l) by one period, for x in (−l, 2l) (a drift of less than a period
/// from a wrapped position). There it gives the bits of `x.rem_euclid(l)`, which the top wall's
/// grains were once wrapped with: for x ≥ l both compute x − l (exact by Sterbenz), for x < 0
/// both compute x + l, and otherwise both return x (`tests::wrap_once_is_rem_euclid`).
#[inline(always)]
fn wrap_once(x: f64, l: f64) -> f64 {
    if x >= l {
        x - l
    } else if x < 0.0 {
        x + l
    } else {
        x
    }
}

/// The constants of one kick.
#[derive(Clone, Copy)]
struct KickSettings {
    half_dt_s: f64,
    drift_dt_s: f64,
    /// A squared displacement since the last build above this asks for a rebuild (m²).
    rebuild_d2_m2: f64,
    gx: f64,
    gz: f64,
    gamma: f64,
    period: Option<f64>,
    /// With `DRIFT`, the top wall's grains are moved rigidly with the wall by the thread that
    /// owns their block (not serially by the caller: a serial loop over a row of wall grains
    /// spread over every block moved their cache lines between the cores every step).
    top_wall: Option<WallMove>,
}

/// One step's rigid move of the top wall's grains: the wall's velocity, and its shift.
#[derive(Clone, Copy)]
struct WallMove {
    v_m_s: [f64; 2],
    shift_m: [f64; 2],
    period_m: Option<f64>,
}

impl WallMove {
    /// The wall `w`'s half kick and drift over `drift_dt_s`, and the move of its grains that
    /// follows (x wrapped into `period_m`).
    fn kick_drift(
        w: &mut TopWall,
        half_dt_s: f64,
        drift_dt_s: f64,
        period_m: Option<f64>,
    ) -> WallMove {
        let shift_m = w.kick_drift(half_dt_s, drift_dt_s);
        WallMove {
            v_m_s: w.v_m_s,
            shift_m,
            period_m,
        }
    }

    /// Moves one top-wall grain (its position, x wrapped into the period, and velocity). The
    /// kick and the lockstep's copies of the other thread's wall grains both move them here,
    /// so both hold the same bits.
    #[inline(always)]
    fn apply(&self, x: &mut f64, z: &mut f64, vx: &mut f64, vz: &mut f64) {
        let nx = *x + self.shift_m[0];
        *x = match self.period_m {
            Some(l) => wrap_once(nx, l),
            None => nx,
        };
        *z += self.shift_m[1];
        *vx = self.v_m_s[0];
        *vz = self.v_m_s[1];
    }
}

/// All ones for a free grain, else zero: the mask of [`pick`].
#[inline(always)]
fn free_mask(free: bool) -> u64 {
    0u64.wrapping_sub(u64::from(free))
}

/// `a` where `mask` is all ones, `b` where it is zero, by bits.
///
/// Why not `if`: an `if` whose other arm is the value already in the array is compiled (on
/// AVX2) into a masked store, which is slow on AMD's cores and from which a later load of the
/// same entry cannot be forwarded. The kick read its new state back for the finiteness test
/// and stalled there: on the Zen 3 host of session 20 the one-thread L = 72 d step took 0.91 of
/// the time (6 of 6 interleaved pairs) once that test used the values in registers, and
/// storing whole took about 4 % more off the kick's own time.
#[inline(always)]
fn pick(mask: u64, a: f64, b: f64) -> f64 {
    f64::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask))
}

/// The grain arrays one kick reads and writes (a contiguous block of grains).
struct KickArrays<'a> {
    state: State<'a>,
    rot: &'a mut [f64],
    /// Read by the kick; written first by a kick that finishes [`Sums`].
    fx: &'a mut [f64],
    fz: &'a mut [f64],
    tq: &'a mut [f64],
    im: &'a [f64],
    ii: &'a [f64],
    kind: &'a [GrainKind],
    rx: &'a [f64],
    rz: &'a [f64],
    /// The block's top-wall grains (ascending absolute indices), which `top_wall` moves.
    top: &'a [u32],
}

/// One grain's finished sums `[Σfx, Σfz, Σ(tangential force), _]`: its force (plus the
/// external force `ext`) and torque, and whether one of them is not finite (x·0 is NaN exactly
/// when x is not finite: one or-flag, no branch per grain).
#[inline(always)]
fn finish_grain(sum: [f64; 4], r: f64, ext_x: f64, ext_z: f64) -> ([f64; 3], bool) {
    let [sx, sz, sc, _] = sum;
    let t = r * sc;
    let bad = ((sx * 0.0 + sz * 0.0) + t * 0.0).is_nan();
    ([sx + ext_x, sz + ext_z, t], bad)
}

/// The first grain whose finished sums are not finite (what [`finish_grain`] flags).
fn first_bad_sum(acc: &[[f64; 4]], r: &[f64]) -> Option<usize> {
    (0..acc.len()).find(|&k| {
        let [sx, sz, sc, _] = acc[k];
        !(sx.is_finite() && sz.is_finite() && (r[k] * sc).is_finite())
    })
}

/// The positions and velocities a kick moves (a lockstep thread's mirror of its grains, or a
/// window's own).
struct State<'a> {
    x: &'a mut [f64],
    z: &'a mut [f64],
    vx: &'a mut [f64],
    vz: &'a mut [f64],
    om: &'a mut [f64],
}

/// The complete contact sums of a kick's grains, which a kick that finishes them turns into
/// their forces and torques (plus the external force), as [`Win::finish`] does, and resets to
/// zero.
struct Sums<'a> {
    acc: &'a mut [[f64; 4]],
    r: &'a [f64],
    ext_x: &'a [f64],
    ext_z: &'a [f64],
}

impl Sums<'_> {
    /// For a kick that finishes nothing.
    fn none() -> Sums<'static> {
        Sums {
            acc: &mut [],
            r: &[],
            ext_x: &[],
            ext_z: &[],
        }
    }
}

/// What one kick found: the first grain whose force or torque was not finite (a kick that
/// finished its sums; `usize::MAX`: none), the first whose state became non-finite, and whether
/// a free grain moved past the rebuild distance.
#[derive(Clone, Copy)]
struct KickOut {
    bad_force: usize,
    bad_state: usize,
    moved: bool,
}

/// Half kick (and with `DRIFT` the drift) of the free grains of one block whose first grain has
/// index `offset`, and with `DRIFT` and `top_wall` the rigid move of its top-wall grains
/// (see [`KickSettings`]): returns the first grain whose state became non-finite and whether a
/// free grain moved more than the rebuild distance since the last build (a NaN displacement
/// counts: it means "rebuild", and the finite check reports it), in a [`KickOut`].
///
/// Without branches on the grain: the wall grains are written back unchanged (bit selects,
/// [`pick`], instead of `continue`; the top wall's are moved after the loop, over the block's
/// members), and finiteness is tested once per block through x·0 (NaN exactly when x is not
/// finite), the offender looked up again only when there is one. The block's results are
/// or-reductions, not a running sum or maximum, so the compiler can evaluate several grains per
/// instruction. Every arithmetic expression is the one of the branching form.
///
/// With `TWICE`, the velocities take a first half kick with the same constants before the one
/// the drift uses, each the arithmetic of a half kick of its own (so the bits of two passes).
/// A free grain's state that is not finite after the first stays so after the second (a NaN
/// or infinite velocity or position does not become finite by a kick or a drift), so one test
/// at the end finds what two passes' tests would.
///
/// With `FINISH`, each grain's forces and torque are first made from its `sums`
/// ([`finish_grain`]) and stored, and the sums reset to zero after the loop, as
/// [`Win::finish`] without a kick does in a pass of its own (a pass that cost, with the memory
/// set, about 6 % of a one-thread L = 72 d step on the Zen 3 host of session 21, against 4 %
/// fused).
#[inline(always)]
fn kick_block<const DRIFT: bool, const TWICE: bool, const FINISH: bool>(
    s: &KickSettings,
    offset: usize,
    a: KickArrays,
    sums: Sums,
) -> KickOut {
    let n = a.state.x.len();
    let st = a.state;
    let (x, z, vx, vz, rot, om) = (
        &mut st.x[..n],
        &mut st.z[..n],
        &mut st.vx[..n],
        &mut st.vz[..n],
        &mut a.rot[..n],
        &mut st.om[..n],
    );
    let (fx, fz, tq) = (&mut a.fx[..n], &mut a.fz[..n], &mut a.tq[..n]);
    let m = if FINISH { n } else { 0 };
    let (acc, r, ext_x, ext_z) = (
        &mut sums.acc[..m],
        &sums.r[..m],
        &sums.ext_x[..m],
        &sums.ext_z[..m],
    );
    let (im, ii, kind, rx, rz) = (&a.im[..n], &a.ii[..n], &a.kind[..n], &a.rx[..n], &a.rz[..n]);
    let (h, gamma) = (s.half_dt_s, s.gamma);
    let (periodic, l) = match s.period {
        Some(l) => (true, l),
        None => (false, 0.0),
    };
    let wrap = |x: f64| if periodic { wrap_once(x, l) } else { x };
    let mut moved = false;
    let mut nonfinite = false;
    let mut bad_sum = false;
    for k in 0..n {
        let (fxk, fzk, tqk) = if FINISH {
            let (f, bad) = finish_grain(acc[k], r[k], ext_x[k], ext_z[k]);
            bad_sum |= bad;
            (fx[k], fz[k], tq[k]) = (f[0], f[1], f[2]);
            (f[0], f[1], f[2])
        } else {
            (fx[k], fz[k], tq[k])
        };
        let take_new = free_mask(kind[k] == GrainKind::Free);
        let free = take_new != 0;
        let (x0, z0, vx0, vz0, om0) = (x[k], z[k], vx[k], vz[k], om[k]);
        let mut nvx = vx0 + h * (fxk * im[k] + s.gx - gamma * vx0);
        let mut nvz = vz0 + h * (fzk * im[k] + s.gz - gamma * vz0);
        let mut nom = om0 + h * (tqk * ii[k] - gamma * om0);
        if TWICE {
            nvx = nvx + h * (fxk * im[k] + s.gx - gamma * nvx);
            nvz = nvz + h * (fzk * im[k] + s.gz - gamma * nvz);
            nom = nom + h * (tqk * ii[k] - gamma * nom);
        }
        let (vx1, vz1, om1) = (
            pick(take_new, nvx, vx0),
            pick(take_new, nvz, vz0),
            pick(take_new, nom, om0),
        );
        vx[k] = vx1;
        vz[k] = vz1;
        om[k] = om1;
        let (mut x1, mut z1) = (x0, z0);
        if DRIFT {
            let nx = wrap(x0 + s.drift_dt_s * nvx);
            let nz = z0 + s.drift_dt_s * nvz;
            let nrot = rot[k] + s.drift_dt_s * nom;
            (x1, z1) = (pick(take_new, nx, x0), pick(take_new, nz, z0));
            x[k] = x1;
            z[k] = z1;
            rot[k] = pick(take_new, nrot, rot[k]);
            let dx = if periodic {
                min_image(nx - rx[k], Some(l))
            } else {
                nx - rx[k]
            };
            let dz = nz - rz[k];
            let d2 = dx * dx + dz * dz;
            moved |= free & (d2 > s.rebuild_d2_m2 || d2.is_nan());
        }
        // From the values in registers, not read back from the arrays (see `pick`).
        let p = (x1 * 0.0 + z1 * 0.0) + (vx1 * 0.0 + vz1 * 0.0) + om1 * 0.0;
        nonfinite |= free & p.is_nan();
    }
    // The top wall's grains in a loop of their own: a third select per array in the loop above
    // cost more (on AVX2, 1.5 of its 7.7 ns per grain) than visiting the block's few members.
    if DRIFT && let Some(w) = &s.top_wall {
        for &g in a.top {
            let k = g as usize - offset;
            w.apply(&mut x[k], &mut z[k], &mut vx[k], &mut vz[k]);
        }
    }
    let mut bad = usize::MAX;
    if nonfinite {
        bad = (0..n)
            .find(|&k| {
                kind[k] == GrainKind::Free
                    && !(x[k].is_finite()
                        && z[k].is_finite()
                        && vx[k].is_finite()
                        && vz[k].is_finite()
                        && om[k].is_finite())
            })
            .map_or(usize::MAX, |k| offset + k);
    }
    let mut bad_force = usize::MAX;
    if FINISH {
        if bad_sum {
            bad_force = first_bad_sum(acc, r).map_or(usize::MAX, |k| offset + k);
        }
        acc.fill([0.0; 4]);
    }
    KickOut {
        bad_force,
        bad_state: bad,
        moved,
    }
}

#[cfg(test)]
mod tests {
    use super::wrap_once;
    use super::{Simulation, Team};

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
            team_run.step_with(Some(&team), true).expect("team step");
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
            let before = crate::dem::team::thread_cpus();
            two.run(200).expect("two threads");
            (before, crate::dem::team::thread_cpus())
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

    /// The drift's wrap against `rem_euclid` on the whole range a drift can reach: every bit
    /// the same (the top wall's grains were wrapped with `rem_euclid` before they moved in the
    /// kick region), including the ends of the period and values one ulp either side.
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
