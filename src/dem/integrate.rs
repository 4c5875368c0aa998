//! The simulation: velocity Verlet for translation and rotation of the free grains and for the
//! rigid top wall, the force evaluation (per contact, then a fixed-order gather per grain), and
//! the quarantine that stops a step producing non-finite numbers or runaway overlaps.
//!
//! One step: half kick and drift (positions at n+1, velocities at n+½) → neighbour list rebuilt
//! if a grain moved more than half the skin (grains reordered by cell every few builds) →
//! contact forces from positions at n+1 and velocities at n+½ → gather → second half kick.

use super::contact::{self, BATCH, Batch, ContactLaw, GrainView, Pair, PairForce, PassSettings};
use super::grains::{GrainKind, Grains};
use super::neighbours::{NeighbourList, min_image};
use super::walls::{TopWall, WallSample};
use super::{DemError, PLACEMENT_OVERLAP_FRACTION, stability_limit_s};
use rayon::prelude::*;

/// Grains per parallel task in the per-grain passes.
const CHUNK: usize = 1024;
/// Pairs per parallel task in the contact pass.
const PAIR_CHUNK: usize = 2048;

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
    /// Contact law, per pair.
    pub contacts_s: f64,
    /// Per-grain gather of the pair forces and the wall sums.
    pub gather_s: f64,
}

/// A DEM run: grains, walls, contact law, neighbour list, clock.
#[derive(Debug, Clone)]
pub struct Simulation {
    pub grains: Grains,
    pub law: ContactLaw,
    pub opts: SimulationOptions,
    pub top: Option<TopWall>,
    pub list: NeighbourList,
    /// Steps taken.
    pub step: u64,
    /// Force of the layer on the bottom wall in the last evaluation (N).
    pub bottom_force_n: [f64; 2],
    /// Time per stage.
    pub timers: StageTimers,
    /// The top wall's displacement at the last list build (m).
    wall_at_build_m: [f64; 2],
    top_members: Vec<u32>,
    bottom_members: Vec<u32>,
    stability_limit_s: f64,
    /// Scratch of the threaded contact pass: the force of each pair.
    pair_forces: Vec<PairForce>,
    /// Scratch of the one-thread contact pass (boxed: it is a few kB).
    batch: Box<Batch>,
    /// Scratch of the one-thread contact pass: per grain (fx, fz, tangential force, 0).
    grain_sums: Vec<[f64; 4]>,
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
            bottom_force_n: [0.0; 2],
            timers: StageTimers::default(),
            wall_at_build_m: [0.0; 2],
            top_members: Vec::new(),
            bottom_members: Vec::new(),
            stability_limit_s: limit,
            pair_forces: Vec::new(),
            batch: Box::default(),
            grain_sums: Vec::new(),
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
                .top_members
                .iter()
                .map(|&i| sim.grains.mass_kg[i as usize])
                .sum();
            // The wall grains move with the wall.
            for &i in &sim.top_members {
                sim.grains.vx_m_s[i as usize] = w.v_m_s[0];
                sim.grains.vz_m_s[i as usize] = w.v_m_s[1];
            }
        }
        sim.check_placement()?;
        // Initial forces: no tangential increment (dt 0) so a restart does not slip.
        sim.compute_forces(0.0)?;
        Ok(sim)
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
        if reorder || self.top_members.len() + self.bottom_members.len() == 0 {
            self.top_members.clear();
            self.bottom_members.clear();
            for (i, k) in self.grains.kind.iter().enumerate() {
                match k {
                    GrainKind::TopWall => self.top_members.push(i as u32),
                    GrainKind::BottomWall => self.bottom_members.push(i as u32),
                    GrainKind::Free => {}
                }
            }
        }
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

    /// Contact forces from the current positions and velocities, gathered per grain, then the
    /// wall forces. `dt_hist_s` is the time over which the tangential history is incremented.
    ///
    /// Every grain sums its contributions in one fixed order: first the pairs in which it is the
    /// second grain (`rev`, increasing pair index), then its own pairs (increasing j). On one
    /// thread the pairs are evaluated in list order and each force is added to both grains at
    /// once (Newton's third law); since a pair (i, j) with i < j lies before every pair of j's
    /// own row, that is exactly this order, so the result is the same to the bit as the
    /// two-pass form used on several threads (forces per pair into a scratch array, then a
    /// per-grain gather in that order).
    fn compute_forces(&mut self, dt_hist_s: f64) -> Result<(), DemError> {
        let law = self.law;
        let period = self.opts.period_m;
        let max_frac = self.opts.max_overlap_fraction;
        let inv_kt = if law.tangential_stiffness_n_m > 0.0 {
            1.0 / law.tangential_stiffness_n_m
        } else {
            0.0
        };
        let clock = std::time::Instant::now();
        let settings = PassSettings {
            law,
            inv_kt,
            dt_s: dt_hist_s,
            period_m: period,
            overlap_alarm_m: max_frac * self.list.min_radius_m,
        };
        let (any_overlap, bad_grain) = if rayon::current_num_threads() == 1 {
            self.forces_one_thread(&settings)
        } else {
            self.forces_threaded(&settings)
        };
        self.timers.contacts_s += clock.elapsed().as_secs_f64();
        let clock = std::time::Instant::now();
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

        let g = &self.grains;
        let sum = |members: &[u32]| {
            let mut s = [0.0; 2];
            for &i in members {
                s[0] += g.fx_n[i as usize];
                s[1] += g.fz_n[i as usize];
            }
            s
        };
        self.bottom_force_n = sum(&self.bottom_members);
        let top_force = sum(&self.top_members);
        self.timers.gather_s += clock.elapsed().as_secs_f64();
        if let Some(w) = &mut self.top {
            w.set_forces(top_force, self.opts.gravity_m_s2);
            if !(w.accel_m_s2[0].is_finite() && w.accel_m_s2[1].is_finite()) {
                let grain = self.top_members.first().map_or(0, |&i| g.id[i as usize]);
                return Err(DemError::NonFinite {
                    step: self.step,
                    time_s: self.time_s(),
                    grain,
                    field: "top-wall acceleration (this grain is in the top wall)",
                    cause: self.likely_cause(),
                });
            }
        }
        Ok(())
    }

    /// The contact pass on one thread: each pair's force added to both of its grains in list
    /// order. Returns whether some pair's overlap passed the quarantine limit and the first grain
    /// whose force or torque is not finite (`usize::MAX` if none).
    fn forces_one_thread(&mut self, s: &PassSettings) -> (bool, usize) {
        let g = &mut self.grains;
        let view = GrainView {
            x_m: &g.x_m,
            z_m: &g.z_m,
            vx_m_s: &g.vx_m_s,
            vz_m_s: &g.vz_m_s,
            omega_rad_s: &g.omega_rad_s,
            radius_m: &g.radius_m,
        };
        // The sums of one grain side by side (fx, fz, tangential force, padding): the six
        // read–modify–writes of a pair then touch two cache lines, not six.
        let acc = &mut self.grain_sums;
        acc.clear();
        acc.resize(g.len(), [0.0; 4]);
        let any_overlap = scatter_pass(s, &view, &mut self.list.pairs, &mut self.batch, acc);
        let mut bad = usize::MAX;
        let (r, ext_x, ext_z) = (&g.radius_m, &g.ext_fx_n, &g.ext_fz_n);
        for (i, a) in acc.iter().enumerate() {
            let [sx, sz, sc, _] = *a;
            let t = r[i] * sc;
            if !(sx.is_finite() && sz.is_finite() && t.is_finite()) && bad == usize::MAX {
                bad = i;
            }
            g.fx_n[i] = sx + ext_x[i];
            g.fz_n[i] = sz + ext_z[i];
            g.torque_n_m[i] = t;
        }
        (any_overlap, bad)
    }

    /// The contact pass on several threads: forces per pair into a scratch array (pairs split
    /// into fixed chunks), then a per-grain gather in the fixed order of [`Self::compute_forces`].
    fn forces_threaded(&mut self, s: &PassSettings) -> (bool, usize) {
        let g = &self.grains;
        let view = GrainView {
            x_m: &g.x_m,
            z_m: &g.z_m,
            vx_m_s: &g.vx_m_s,
            vz_m_s: &g.vz_m_s,
            omega_rad_s: &g.omega_rad_s,
            radius_m: &g.radius_m,
        };
        let forces = &mut self.pair_forces;
        forces.resize(self.list.pairs.len(), PairForce::default());
        let any_overlap = self
            .list
            .pairs
            .par_chunks_mut(PAIR_CHUNK)
            .zip(forces.par_chunks_mut(PAIR_CHUNK))
            .map(|(chunk, out)| {
                let mut batch = Box::<Batch>::default();
                store_pass(s, &view, chunk, out, &mut batch)
            })
            .reduce(|| false, |a, b| a || b);

        let list = &self.list;
        let forces = &self.pair_forces;
        let (start, rev_start, rev) = (&list.start, &list.rev_start, &list.rev);
        let g = &mut self.grains;
        let radius = &g.radius_m;
        let (ext_x, ext_z) = (&g.ext_fx_n, &g.ext_fz_n);
        let bad_grain = (
            g.fx_n.par_chunks_mut(CHUNK),
            g.fz_n.par_chunks_mut(CHUNK),
            g.torque_n_m.par_chunks_mut(CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .map(|(c, (fx, fz, tq))| {
                let mut bad = usize::MAX;
                for k in 0..fx.len() {
                    let i = c * CHUNK + k;
                    let (mut sx, mut sz, mut sc) = (0.0, 0.0, 0.0);
                    for &q in &rev[rev_start[i] as usize..rev_start[i + 1] as usize] {
                        let f = &forces[q as usize];
                        sx -= f.fx_n;
                        sz -= f.fz_n;
                        sc += f.ft_n;
                    }
                    for f in &forces[start[i] as usize..start[i + 1] as usize] {
                        sx += f.fx_n;
                        sz += f.fz_n;
                        sc += f.ft_n;
                    }
                    let t = radius[i] * sc;
                    fx[k] = sx + ext_x[i];
                    fz[k] = sz + ext_z[i];
                    tq[k] = t;
                    if !(sx.is_finite() && sz.is_finite() && t.is_finite()) && bad == usize::MAX {
                        bad = i;
                    }
                }
                bad
            })
            .min()
            .unwrap_or(usize::MAX);
        (any_overlap, bad_grain)
    }

    /// Half kick of the free grains; with `drift_dt_s > 0` also the drift. Returns the index of
    /// the first grain whose state became non-finite and whether a free grain's squared
    /// displacement since the last list build exceeds `rebuild_d2_m2` (or is NaN; true if there
    /// is no list yet).
    fn kick(&mut self, half_dt_s: f64, drift_dt_s: f64, rebuild_d2_m2: f64) -> (usize, bool) {
        let k = KickSettings {
            half_dt_s,
            drift_dt_s,
            rebuild_d2_m2,
            gx: self.opts.gravity_m_s2[0],
            gz: self.opts.gravity_m_s2[1],
            gamma: self.opts.background_damping_1_s,
            period: self.opts.period_m,
        };
        let g = &mut self.grains;
        let (ref_x, ref_z) = self.list.reference_positions();
        if ref_x.len() != g.len() {
            return (usize::MAX, true);
        }
        let run = |offset: usize, a: KickArrays| kick_dispatch(&k, drift_dt_s > 0.0, offset, a);
        if rayon::current_num_threads() == 1 {
            // No task splitting on one thread: one pass over the whole arrays.
            return run(
                0,
                KickArrays {
                    x: &mut g.x_m,
                    z: &mut g.z_m,
                    vx: &mut g.vx_m_s,
                    vz: &mut g.vz_m_s,
                    rot: &mut g.rotation_rad,
                    om: &mut g.omega_rad_s,
                    fx: &g.fx_n,
                    fz: &g.fz_n,
                    tq: &g.torque_n_m,
                    im: &g.inv_mass_1_kg,
                    ii: &g.inv_inertia_1_kg_m2,
                    kind: &g.kind,
                    rx: ref_x,
                    rz: ref_z,
                },
            );
        }
        (
            g.x_m.par_chunks_mut(CHUNK),
            g.z_m.par_chunks_mut(CHUNK),
            g.vx_m_s.par_chunks_mut(CHUNK),
            g.vz_m_s.par_chunks_mut(CHUNK),
            g.rotation_rad.par_chunks_mut(CHUNK),
            g.omega_rad_s.par_chunks_mut(CHUNK),
            g.fx_n.par_chunks(CHUNK),
            g.fz_n.par_chunks(CHUNK),
            g.torque_n_m.par_chunks(CHUNK),
            g.inv_mass_1_kg.par_chunks(CHUNK),
            g.inv_inertia_1_kg_m2.par_chunks(CHUNK),
            g.kind.par_chunks(CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .map(|(c, (x, z, vx, vz, rot, om, fx, fz, tq, im, ii, kind))| {
                let lo = c * CHUNK;
                let (rx, rz) = (&ref_x[lo..lo + x.len()], &ref_z[lo..lo + x.len()]);
                let a = KickArrays {
                    x,
                    z,
                    vx,
                    vz,
                    rot,
                    om,
                    fx,
                    fz,
                    tq,
                    im,
                    ii,
                    kind,
                    rx,
                    rz,
                };
                run(lo, a)
            })
            .reduce(|| (usize::MAX, false), |a, b| (a.0.min(b.0), a.1 || b.1))
    }

    fn wall_kick(&mut self, half_dt_s: f64, drift_dt_s: f64) {
        let period = self.opts.period_m;
        if let Some(w) = &mut self.top {
            w.kick(half_dt_s);
            let g = &mut self.grains;
            if drift_dt_s > 0.0 {
                let dx = drift_dt_s * w.v_m_s[0];
                let dz = drift_dt_s * w.v_m_s[1];
                w.displacement_m[0] += dx;
                w.displacement_m[1] += dz;
                for &i in &self.top_members {
                    let i = i as usize;
                    let mut x = g.x_m[i] + dx;
                    if let Some(l) = period {
                        x = x.rem_euclid(l);
                    }
                    g.x_m[i] = x;
                    g.z_m[i] += dz;
                }
            }
            for &i in &self.top_members {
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
    pub fn step(&mut self) -> Result<(), DemError> {
        let dt = self.opts.dt_s;
        let h = 0.5 * dt;
        let clock = std::time::Instant::now();
        let rebuild_d2 = 0.25 * self.opts.skin_m * self.opts.skin_m;
        let (bad, moved_free) = self.kick(h, dt, rebuild_d2);
        self.wall_kick(h, dt);
        self.step += 1;
        if bad != usize::MAX {
            return Err(self.non_finite_state(bad));
        }
        let clock2 = std::time::Instant::now();
        self.timers.integrate_s += (clock2 - clock).as_secs_f64();
        // The top wall moves rigidly: its displacement since the last build.
        let d2_wall = self.top.as_ref().map_or(0.0, |w| {
            let dx = w.displacement_m[0] - self.wall_at_build_m[0];
            let dz = w.displacement_m[1] - self.wall_at_build_m[1];
            dx * dx + dz * dz
        });
        if moved_free || d2_wall.is_nan() || d2_wall > rebuild_d2 {
            let every = self.opts.reorder_every_builds;
            let reorder = every > 0 && self.list.builds.is_multiple_of(every);
            self.rebuild(reorder);
        }
        self.timers.neighbours_s += clock2.elapsed().as_secs_f64();
        self.compute_forces(dt)?;
        let clock = std::time::Instant::now();
        let (bad, _) = self.kick(h, 0.0, rebuild_d2);
        self.wall_kick(h, 0.0);
        self.timers.integrate_s += clock.elapsed().as_secs_f64();
        if bad != usize::MAX {
            return Err(self.non_finite_state(bad));
        }
        Ok(())
    }

    /// `steps` steps.
    pub fn run(&mut self, steps: u64) -> Result<(), DemError> {
        for _ in 0..steps {
            self.step()?;
        }
        Ok(())
    }

    /// `steps` steps, recording the top wall every `every` steps (and after the last).
    pub fn run_recording(
        &mut self,
        steps: u64,
        every: u64,
        out: &mut Vec<WallSample>,
    ) -> Result<(), DemError> {
        let every = every.max(1);
        for k in 1..=steps {
            self.step()?;
            if (k.is_multiple_of(every) || k == steps)
                && let Some(s) = self.wall_sample()
            {
                out.push(s);
            }
        }
        Ok(())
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

dispatch_wide!(scatter_pass, scatter_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], batch: &mut Batch, acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(store_pass, store_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], out: &mut [PairForce], batch: &mut Batch) -> bool);
dispatch_wide!(kick_dispatch, kick_body, (s: &KickSettings, drift: bool, offset: usize, a: KickArrays) -> (usize, bool));

/// [`kick_block`] with the drift chosen at run time.
#[inline(always)]
fn kick_body(s: &KickSettings, drift: bool, offset: usize, a: KickArrays) -> (usize, bool) {
    if drift {
        kick_block::<true>(s, offset, a)
    } else {
        kick_block::<false>(s, offset, a)
    }
}

/// The one-thread contact pass: every pair in list order, its force added to both grains at
/// once. Returns whether an overlap passed the quarantine limit.
#[inline(always)]
fn scatter_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    batch: &mut Batch,
    acc: &mut [[f64; 4]],
) -> bool {
    let mut any_overlap = false;
    for chunk in pairs.chunks_mut(BATCH) {
        contact::evaluate_batch(s, view, chunk, batch);
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let (i, j) = (p.i as usize, p.j as usize);
            let (fx, fz, ft) = (batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]);
            let a = &mut acc[i];
            a[0] += fx;
            a[1] += fz;
            a[2] += ft;
            let b = &mut acc[j];
            b[0] -= fx;
            b[1] -= fz;
            b[2] += ft;
        }
    }
    any_overlap
}

/// The contact pass of one chunk on several threads: each pair's force stored in `out`.
/// Returns whether an overlap passed the quarantine limit.
#[inline(always)]
fn store_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    out: &mut [PairForce],
    batch: &mut Batch,
) -> bool {
    let mut any = false;
    for (pc, oc) in pairs.chunks_mut(BATCH).zip(out.chunks_mut(BATCH)) {
        contact::evaluate_batch(s, view, pc, batch);
        any |= batch.any_overlap;
        for (k, f) in oc.iter_mut().enumerate() {
            *f = PairForce {
                fx_n: batch.fx_n[k],
                fz_n: batch.fz_n[k],
                ft_n: batch.ft_n[k],
            };
        }
    }
    any
}

/// The constants of one kick.
struct KickSettings {
    half_dt_s: f64,
    drift_dt_s: f64,
    /// A squared displacement since the last build above this asks for a rebuild (m²).
    rebuild_d2_m2: f64,
    gx: f64,
    gz: f64,
    gamma: f64,
    period: Option<f64>,
}

/// The grain arrays one kick reads and writes (a contiguous block of grains).
struct KickArrays<'a> {
    x: &'a mut [f64],
    z: &'a mut [f64],
    vx: &'a mut [f64],
    vz: &'a mut [f64],
    rot: &'a mut [f64],
    om: &'a mut [f64],
    fx: &'a [f64],
    fz: &'a [f64],
    tq: &'a [f64],
    im: &'a [f64],
    ii: &'a [f64],
    kind: &'a [GrainKind],
    rx: &'a [f64],
    rz: &'a [f64],
}

/// Half kick (and with `DRIFT` the drift) of the free grains of one block whose first grain has
/// index `offset`: returns the index of the first grain whose state became non-finite and
/// whether a free grain moved more than the rebuild distance since the last build (a NaN
/// displacement counts: it means "rebuild", and the finite check reports it).
///
/// Without branches on the grain: wall grains are written back unchanged (selects instead of
/// `continue`), and finiteness is tested once per block through x·0 (NaN exactly when x is not
/// finite), the offender looked up again only when there is one. The block's results are
/// or-reductions, not a running sum or maximum, so the compiler can evaluate several grains per
/// instruction. Every arithmetic expression is the one of the branching form.
#[inline(always)]
fn kick_block<const DRIFT: bool>(s: &KickSettings, offset: usize, a: KickArrays) -> (usize, bool) {
    let n = a.x.len();
    let (x, z, vx, vz, rot, om) = (
        &mut a.x[..n],
        &mut a.z[..n],
        &mut a.vx[..n],
        &mut a.vz[..n],
        &mut a.rot[..n],
        &mut a.om[..n],
    );
    let (fx, fz, tq, im, ii, kind, rx, rz) = (
        &a.fx[..n],
        &a.fz[..n],
        &a.tq[..n],
        &a.im[..n],
        &a.ii[..n],
        &a.kind[..n],
        &a.rx[..n],
        &a.rz[..n],
    );
    let (h, gamma) = (s.half_dt_s, s.gamma);
    let (periodic, l) = match s.period {
        Some(l) => (true, l),
        None => (false, 0.0),
    };
    let mut moved = false;
    let mut nonfinite = false;
    for k in 0..n {
        let free = kind[k] == GrainKind::Free;
        let nvx = vx[k] + h * (fx[k] * im[k] + s.gx - gamma * vx[k]);
        let nvz = vz[k] + h * (fz[k] * im[k] + s.gz - gamma * vz[k]);
        let nom = om[k] + h * (tq[k] * ii[k] - gamma * om[k]);
        vx[k] = if free { nvx } else { vx[k] };
        vz[k] = if free { nvz } else { vz[k] };
        om[k] = if free { nom } else { om[k] };
        if DRIFT {
            let mut nx = x[k] + s.drift_dt_s * nvx;
            let nz = z[k] + s.drift_dt_s * nvz;
            let nrot = rot[k] + s.drift_dt_s * nom;
            if periodic {
                nx = if nx >= l {
                    nx - l
                } else if nx < 0.0 {
                    nx + l
                } else {
                    nx
                };
            }
            x[k] = if free { nx } else { x[k] };
            z[k] = if free { nz } else { z[k] };
            rot[k] = if free { nrot } else { rot[k] };
            let dx = if periodic {
                min_image(nx - rx[k], Some(l))
            } else {
                nx - rx[k]
            };
            let dz = nz - rz[k];
            let d2 = dx * dx + dz * dz;
            moved |= free & (d2 > s.rebuild_d2_m2 || d2.is_nan());
        }
        let p = (x[k] * 0.0 + z[k] * 0.0) + (vx[k] * 0.0 + vz[k] * 0.0) + om[k] * 0.0;
        nonfinite |= free & p.is_nan();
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
    (bad, moved)
}
