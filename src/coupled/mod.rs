//! The coupled DEM–fluid surrogate (paper §2, Appendix B): the coupled step, the injection
//! driver, the failure detector and the observables of `fig:equilibration`, `fig:dilation` and
//! `fig:Kbeta`. `faultmargin simulate` and `faultmargin sweep` are its front ends.
//!
//! # The coupled step
//! Every DEM step is a velocity-Verlet step of [`crate::dem::Simulation`] with the fluid drag of
//! `eq:lin` as an external force on each free grain and the pore pressure's push on the
//! impermeable top wall subtracted from its applied normal force. Every
//! `coupled.fluid_every_steps` DEM steps the fluid ([`crate::fluid::Fluid`]) is advanced over
//! that interval: porosity and the grains' *mean* velocity over the interval (displacement / Δt,
//! so the ∇·u_s source integrates the skeleton's volume change exactly) are deposited on the
//! grid, `eq:pressure` is stepped implicitly with Dirichlet `P^b(t)` at x = 0 and x = L, and the
//! drag and wall force are refreshed (held constant until the next fluid step).
//!
//! # Protocol
//! The prepared packing (compacted under σn, cached with `bench dem`'s packings) is loaded with
//! σn and τ on the top wall and the pore pressure uniform at `P^b_0`, and left for
//! `coupled.equilibration_s`; then `P^b` rises by ΔP every (compressed) hold, the first step at
//! the start of injection (the scene's staircase); with `injection.protocol = "ramp"`, P^b
//! rises continuously at the mean rate instead (a drained ramp measures P_c without the
//! staircase's sudden ΔP, see `simulate --help`).
//!
//! # Failure
//! The top wall runs away: it leaves the quasi-static creep band and is not arrested
//! ([`detector`], `coupled.failure_detector = "runaway"`, the paper's "starts sliding under the
//! applied constant shear stress"); `coupled.failure_detector = "slip"` keeps the distance
//! criterion (slip > `coupled.failure_slip_diameters` d since injection started). `P^b_fail` is
//! the staircase level at the onset (the paper's definition; on a ramp, and on a drained
//! continuation on the ramp (`RunOptions::drain_ramp`), P^b at the onset);
//! `p_fail_ramp_pa` = P^b_0 + Ṗ^b t_fail is the equivalent on the mean ramp, the quantity
//! `eq:pfail` predicts without the step quantisation. Every run also reports the P^b_fail that
//! twelve detector settings (the default among them) find in it (`detector::sensitivity_grid`), and its validity
//! flags (suction below the vapour pressure, negative effective stress; `crate::validity`).
//!
//! # Packings
//! A run starts only from a packing that settled ([`prepare_packing`]); its porosity and
//! coordination are in the run's record.
//!
//! # Compression (named, each measured against a less compressed run)
//! - **time_compression c** (`coupled.time_compression` or `coupled.compressed_hold_s`,
//!   `--compression`, `--hold-s`): the hold t_h → t_h/c and κ → c κ, i.e. α → c α. α t_h/L²
//!   (the ratio of hold to diffusion time) and L² Ṗ^b/α (the drained lag of `eq:pfail`) are
//!   unchanged, as is the undrained response 1/(β_f φ) ∇·u_s (β_f is not touched), so the fluid
//!   side of the problem is the same in units of the hold. What changes is the ratio of the hold
//!   to the grains' mechanical relaxation (collision time t0, creep of the contact network): the
//!   compression is valid while the compressed hold is still long enough for h(t) to equilibrate
//!   within a step (`fig:equilibration`'s ζ_h ≪ t_h, reported per step).
//! - **fluid_every_steps k**: the fluid is solved every k DEM steps; the implicit solve is
//!   stable for any k, and the error is that of holding the drag for k dt (k dt ≪ the diffusion
//!   time of a grid cell's neighbourhood at moderate c).
//!
//! # Checkpoints
//! With `RunOptions::checkpoint` a run writes its whole state (`checkpoint.rs`) at a wall
//! interval and when stopped; `RunOptions::resume_from` continues it with the very bits of the
//! run left alone. `faultmargin campaign` (`crate::campaign`) runs many such runs.
//!
//! All pressures are excess pressures above hydrostatic (Pa).

use crate::dem::bench::{prepared, thread_cpu_s};
use crate::dem::neighbours::min_image;
use crate::dem::{DemParams, GrainKind, Simulation, TopWall};
use crate::fluid::{Fluid, FluidParams, SolidView, XBoundary, kozeny_prefactor_for};
use crate::scene::{CoupledSection, ProtocolKind, Scene};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use thiserror::Error;

pub mod checkpoint;
pub mod detector;
pub mod effective;
pub mod fit;

pub use checkpoint::{CheckpointOptions, ENGINE_COMMIT, ENGINE_VERSION};

/// What went wrong in a coupled run.
#[derive(Debug, Error)]
pub enum CoupledError {
    #[error("coupled surrogate: the scene needs {0}")]
    MissingInput(String),
    #[error(transparent)]
    Dem(#[from] crate::dem::DemError),
    #[error(transparent)]
    Fluid(#[from] crate::fluid::FluidError),
    #[error("cannot write {path}: {message}")]
    Output { path: String, message: String },
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error(
        "the prepared packing of scene {scene} did not settle after {steps} steps, so it is not \
         run: {}; give the preparation more steps (grains.compaction_max_steps, now {budget} per \
         phase), a smaller time step (grains.time_step_of_limit, grains.time_step_s) or another \
         preparation (grains.compaction_friction)",
        reasons.join("; ")
    )]
    UnsettledPacking {
        scene: String,
        steps: u64,
        budget: u64,
        reasons: Vec<String>,
    },
}

impl CoupledError {
    pub fn is_input_error(&self) -> bool {
        match self {
            CoupledError::MissingInput(_) => true,
            CoupledError::Dem(e) => e.is_input_error(),
            CoupledError::Fluid(e) => e.is_input_error(),
            CoupledError::Output { .. } => false,
            CoupledError::Checkpoint(e) => e.is_input_error(),
            CoupledError::UnsettledPacking { .. } => true,
        }
    }
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Time-series CSV (one row every `sample_every_steps`), written as the run goes.
    pub out_csv: Option<PathBuf>,
    /// Progress bar on stderr.
    pub progress: bool,
    /// Set to stop cleanly (Ctrl-C): the run returns what it has, `interrupted = true`.
    pub stop: Option<Arc<AtomicBool>>,
    /// Where prepared packings are cached (shared with `bench dem`).
    pub cache_dir: PathBuf,
    /// Step budget per compaction phase when a packing is prepared.
    pub compaction_steps: u64,
    /// Overrides the scene's compression (c ≥ 1).
    pub time_compression: Option<f64>,
    /// Overrides the scene's compressed hold (s).
    pub compressed_hold_s: Option<f64>,
    /// Run the fluid (false: the dry DEM under the same loads, for the bench).
    pub fluid: bool,
    /// Stop after this many DEM steps (bench); None: until failure or the pressure cap.
    pub max_steps: Option<u64>,
    /// Run drained (pore pressure uniform at P^b) whatever the scene's `coupled.drained`.
    pub drained: bool,
    /// Wet until the staircase reaches this level (Pa), drained from that level on: the P_c of
    /// the layer as the wet injection has left it, against the fresh packing's of `drained`.
    pub drain_from_pa: Option<f64>,
    /// With `drain_from_pa`: from the start of the drained level's hold on, P^b rises on the
    /// mean ramp, which starts there from the level below (the last wet level), instead of by
    /// ΔP at once. Every pressure from the last wet level up to the failure is then held
    /// drained, so P^b at failure measures that layer's P_c, as long as it fails clear of the
    /// last wet level (that level itself was held wet; a failure right after the switch says
    /// P_c ≤ P^b only).
    pub drain_ramp: bool,
    /// Write a checkpoint there: at its wall interval, and when `stop` is set.
    pub checkpoint: Option<CheckpointOptions>,
    /// Continue the run checkpointed in this file (refused if it is another scene, other
    /// options or another engine).
    pub resume_from: Option<PathBuf>,
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            out_csv: None,
            progress: false,
            stop: None,
            cache_dir: PathBuf::from("target/faultmargin-bench"),
            compaction_steps: 150_000,
            time_compression: None,
            compressed_hold_s: None,
            fluid: true,
            max_steps: None,
            drained: false,
            drain_from_pa: None,
            drain_ramp: false,
            checkpoint: None,
            resume_from: None,
        }
    }
}

/// One pressure step's equilibration (`fig:equilibration`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepSummary {
    /// Step number (0: the equilibration at P^b_0).
    pub index: u32,
    pub boundary_pa: f64,
    /// Thickness averaged over the last quarter of the hold (m).
    pub h_eq_m: f64,
    /// Mean pressure over the last quarter of the hold (Pa).
    pub p_mean_eq_pa: f64,
    /// Exponential time scales of h(t) and ⟨p⟩(t) within the hold (s, simulated), fitted by
    /// Levenberg–Marquardt ([`fit::fit_relaxation`]); None when the fit resolved no decay
    /// inside the hold.
    pub zeta_h_s: Option<f64>,
    pub zeta_p_s: Option<f64>,
    /// Their 95 % confidence intervals (s).
    #[serde(default)]
    pub zeta_h_interval_s: Option<[f64; 2]>,
    #[serde(default)]
    pub zeta_p_interval_s: Option<[f64; 2]>,
    /// K = ΔP/(Δh/h0) from the previous step (Pa); None for step 0 or Δh ≤ 0.
    pub k_pa: Option<f64>,
    /// K β with β = β_f φ (–).
    pub k_beta: Option<f64>,
    /// (h_eq − h_eq,0)/h0 (–).
    pub dilation: f64,
    /// Whether the step was held to its end (false for the step that failed).
    pub complete: bool,
}

/// A coupled run's result.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub scene: String,
    /// The packing generator's seed (`grains.seed`): runs on one packing share it.
    pub packing_seed: u64,
    pub failed: bool,
    pub interrupted: bool,
    /// The boundary pressure's schedule: the staircase, or a ramp at the mean rate.
    pub protocol: ProtocolKind,
    /// The staircase level at failure (Pa), on a ramp P^b at failure; the last reached if not
    /// failed.
    pub p_fail_pa: f64,
    /// P^b_0 + Ṗ^b t_fail (Pa), t_fail in the uncompressed time.
    pub p_fail_ramp_pa: f64,
    /// Injection time to failure in physical (uncompressed) time (s).
    pub t_fail_physical_s: Option<f64>,
    pub failure_slip_m: f64,
    pub rate_pa_s: f64,
    pub hold_s: f64,
    pub time_compression: f64,
    pub compressed_hold_s: f64,
    pub simulated_time_s: f64,
    pub wall_time_s: f64,
    /// CPU seconds of the thread that called [`run`]: the run's whole cost when it runs on a
    /// one-thread pool, as `simulate` and `sweep` run it (then it stays the run's own even when
    /// a sweep runs several at once); on a larger pool it leaves out the other threads' work.
    pub cpu_time_s: Option<f64>,
    pub steps: u64,
    pub grains: usize,
    pub particle_steps_per_s: f64,
    pub fluid_cells: [usize; 2],
    pub fluid_every_steps: u64,
    pub porosity: f64,
    pub h0_m: f64,
    pub kozeny_prefactor_m2: f64,
    /// α = κ/(η β_f φ) of the uncompressed fluid at the packing's porosity (m²/s).
    pub diffusivity_m2_s: f64,
    /// K from a linear fit of h_eq against P^b before failure (Pa).
    pub k_fit_pa: Option<f64>,
    pub k_beta_fit: Option<f64>,
    /// Exponent of Δh/h0 ∝ (ΔP^b/σn)^n (`fig:dilation` B).
    pub dilation_exponent: Option<f64>,
    /// P_c = σn − τ/μ with the scene's μ (Pa).
    pub p_c_pa: f64,
    /// `eq:pfail` with this run's α and the fitted Kβ, and the bounds Kβ = 0.05 and 1 (Pa).
    pub eq_pfail_fit_pa: Option<f64>,
    pub eq_pfail_kbeta_0_05_pa: f64,
    pub eq_pfail_kbeta_1_pa: f64,
    /// A drained run (pore pressure uniform at P^b): its P^b_fail measures the packing's P_c.
    pub drained: bool,
    /// The level (Pa) at the start of whose hold a wet run went on drained
    /// (`RunOptions::drain_from_pa`), if it got there below the pressure cap; its failure then
    /// bounds the P_c of the layer as the wet steps left it. With `drain_ramp`, P^b there
    /// starts from the level below, on the ramp.
    pub drained_from_pa: Option<f64>,
    /// The drained continuation went on on the mean ramp (`RunOptions::drain_ramp`).
    pub drain_ramp: bool,
    /// A drained staircase failure brackets P_c between the level below, held drained, and the
    /// level it failed at (Pa). None for a continuation (`drained_from_pa`) that failed in its
    /// first drained hold (the level below was held wet, so only `p_c_drained_at_most_pa`
    /// holds) and for a failure on a ramp (P^b at failure is the measurement itself).
    pub p_c_drained_range_pa: Option<[f64; 2]>,
    /// μ = τ/(σn − P) at those two levels (–).
    pub friction_drained_range: Option<[f64; 2]>,
    /// A drained failure's upper bound on P_c: the level it failed at, on a ramp P^b at
    /// failure (Pa).
    pub p_c_drained_at_most_pa: Option<f64>,
    pub steps_summary: Vec<StepSummary>,
    /// A hash of the run's final state (grains, wall, contact history, pore pressure; see
    /// [`Coupled::state_hash`]): equal for two runs exactly when they ended in the same bits.
    pub final_state_hash: String,
    /// How many times the run was resumed from a checkpoint (0: run in one go).
    pub resumes: u32,
    /// The prepared packing the run started from (settled, or the run is refused): its
    /// compaction steps, porosity and contacts per free grain.
    pub packing_compaction_steps: u64,
    pub packing_porosity: f64,
    pub packing_coordination: f64,
    /// The lowest and highest pore pressure of any fluid cell during the run (Pa, excess).
    pub lowest_pressure_pa: f64,
    pub highest_pressure_pa: f64,
    /// The limits of the model's validity the run crossed (`crate::validity`): suction below
    /// the vapour pressure, negative effective stress, failure beyond σn. Empty: none.
    pub validity: Vec<crate::validity::Validity>,
    /// The same flags of the linear model's forecast of the scene's protocol (the analytic
    /// rungs, up to the pressure cap).
    pub linear_model_validity: Vec<crate::validity::Validity>,
    /// The criterion that marked failure (`coupled.failure_detector`), and the runaway
    /// detector's settings.
    pub failure_detector: detector::FailureDetector,
    pub runaway_inertial_number: f64,
    pub runaway_arrest_s: f64,
    /// The slip criterion in mean diameters (`failure_slip_m` / d).
    pub failure_slip_diameters: f64,
    /// The wall's excursions out of the creep band (the latest `detector::MAX_EVENTS`), the
    /// failure's last when it failed by runaway; and how many there were in all.
    pub slip_events: Vec<detector::SlipEvent>,
    pub slip_event_count: u64,
    /// The wall's inertial number at the end of the pre-shear, and whether it was back inside
    /// the creep band then (false: the layer was still moving under τ when injection started,
    /// and `coupled.equilibration_s` is too short for it).
    pub preshear_end_inertial_number: f64,
    pub preshear_settled: bool,
    /// P^b_fail as other detector settings would have found it in this run (`None`: not
    /// within the run; see `coupled.run_on_after_failure_s`).
    pub detector_sensitivity: Vec<SensitivityResult>,
}

impl RunResult {
    /// Whether `s` are the settings of the detector that marked this run's failure.
    pub fn is_own_detector(&self, s: &detector::DetectorSettings) -> bool {
        match (self.failure_detector, s.kind) {
            (detector::FailureDetector::Runaway, detector::FailureDetector::Runaway) => {
                s.inertial_number == self.runaway_inertial_number
                    && s.arrest_s == self.runaway_arrest_s
            }
            (detector::FailureDetector::Slip, detector::FailureDetector::Slip) => {
                (s.slip_m - self.failure_slip_m).abs() <= 1e-9 * self.failure_slip_m
            }
            _ => false,
        }
    }
}

/// One row of [`RunResult::detector_sensitivity`].
#[derive(Debug, Clone, Serialize)]
pub struct SensitivityResult {
    pub settings: detector::DetectorSettings,
    pub p_fail_pa: Option<f64>,
    pub t_fail_physical_s: Option<f64>,
}

/// `eq:pfail`: σn − τ/μ + L² Ṗ (1 + 1/Kβ)/(8α).
pub fn eq_pfail_pa(
    p_c_pa: f64,
    length_m: f64,
    rate_pa_s: f64,
    alpha_m2_s: f64,
    k_beta: f64,
) -> f64 {
    p_c_pa + length_m * length_m * rate_pa_s * (1.0 + 1.0 / k_beta) / (8.0 * alpha_m2_s)
}

/// Least-squares slope and intercept.
pub(crate) fn linear_fit(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len();
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let mx = x.iter().sum::<f64>() / nf;
    let my = y.iter().sum::<f64>() / nf;
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let s = sxy / sxx;
    Some((s, my - s * mx))
}

/// The coupled state: DEM, fluid and the bookkeeping between them.
pub struct Coupled {
    pub sim: Simulation,
    pub fluid: Option<Fluid>,
    pub dem: DemParams,
    pub cfg: CoupledSection,
    pub applied_normal_force_n: f64,
    z_bottom_m: f64,
    z_top0_m: f64,
    prev_x_m: Vec<f64>,
    prev_z_m: Vec<f64>,
    prev_wall_z_m: f64,
    vx: Vec<f64>,
    vz: Vec<f64>,
    fx: Vec<f64>,
    fz: Vec<f64>,
    pub porosity: f64,
    pub kozeny_prefactor_m2: f64,
    pub fluid_time_s: f64,
}

/// The range of pore pressure over a fluid's cells (Pa): (lowest, highest).
fn pressure_range_pa(fluid: &Fluid) -> (f64, f64) {
    fluid
        .pressure_pa
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &p| {
            (lo.min(p), hi.max(p))
        })
}

/// The scene's prepared packing, from `opts.cache_dir` or compacted there (with the scene's
/// `grains.compaction_max_steps`, else `opts.compaction_steps`), with its compaction report:
/// what [`Coupled::new`] loads. A packing that fails a settling criterion
/// ([`crate::dem::packing::CompactionReport::unsettled`]) is refused, never run. A caller that
/// will run on one thread can call it first on a full pool, so that a fresh compaction uses
/// every core.
pub fn prepare_packing(
    scene: &Scene,
    opts: &RunOptions,
) -> Result<
    (
        crate::dem::packing::Packing,
        crate::dem::packing::CompactionReport,
    ),
    CoupledError,
> {
    let dem = DemParams::from_scene(scene)?;
    let budget = scene
        .file
        .grains
        .as_ref()
        .and_then(|g| g.compaction_max_steps)
        .unwrap_or(opts.compaction_steps);
    let (packing, report, _) = prepared(&dem, &opts.cache_dir, budget)?;
    let reasons = report.unsettled();
    if !reasons.is_empty() {
        return Err(CoupledError::UnsettledPacking {
            scene: scene.file.name.clone(),
            steps: report.steps,
            budget,
            reasons,
        });
    }
    Ok((packing, report))
}

impl Coupled {
    /// Loads the prepared packing of the scene under σn and τ, the fluid at `p0_pa`
    /// everywhere; `compression` multiplies κ.
    pub fn new(
        scene: &Scene,
        opts: &RunOptions,
        compression: f64,
        p0_pa: f64,
    ) -> Result<(Coupled, crate::dem::packing::CompactionReport), CoupledError> {
        let dem = DemParams::from_scene(scene)?;
        let mut cfg = scene.file.coupled.clone().unwrap_or_default();
        cfg.drained |= opts.drained;
        let (packing, report) = prepare_packing(scene, opts)?;
        let top = TopWall::from_stresses(
            dem.normal_stress_pa,
            dem.shear_stress_pa,
            packing.length_m,
            packing.depth_m,
        );
        let applied = top.normal_force_n;
        let sim = packing.simulation(&dem, dem.law, top, 0.0)?;
        let g = &sim.grains;
        let mean_z = |k: GrainKind| {
            let (s, n) = (0..g.len())
                .filter(|&i| g.kind[i] == k)
                .fold((0.0, 0usize), |(s, n), i| (s + g.z_m[i], n + 1));
            s / n.max(1) as f64
        };
        let (zb, zt) = (mean_z(GrainKind::BottomWall), mean_z(GrainKind::TopWall));
        let porosity = packing.porosity();
        let f = &scene.file.fluid;
        let need = |v: Option<f64>, what: &str| {
            v.ok_or_else(|| CoupledError::MissingInput(format!("fluid.{what}")))
        };
        let kc = match cfg.kozeny_prefactor_m2 {
            Some(k) => k,
            None => kozeny_prefactor_for(need(f.permeability_m2, "permeability_m2")?, porosity),
        };
        let params = FluidParams {
            kozeny_prefactor_m2: kc * compression,
            viscosity_pa_s: need(f.viscosity_pa_s, "viscosity_pa_s")?,
            compressibility_1_pa: need(f.compressibility_1_pa, "compressibility_1_pa")?,
            depth_m: dem.depth_m,
        };
        let spacing = cfg.grid_spacing_diameters * dem.mean_diameter_m;
        let nx = ((packing.length_m / spacing).round() as usize).max(2);
        let nz = (((zt - zb) / spacing).round() as usize).max(1);
        let n = g.len();
        let mut prev_x = vec![0.0; n];
        let mut prev_z = vec![0.0; n];
        for i in 0..n {
            prev_x[g.id[i] as usize] = g.x_m[i];
            prev_z[g.id[i] as usize] = g.z_m[i];
        }
        let fluid = if opts.fluid {
            let mut fl = Fluid::new(params, nx, nz, packing.length_m, zb, zt, p0_pa)?;
            let zeros = vec![0.0; n];
            let view = SolidView {
                x_m: &g.x_m,
                z_m: &g.z_m,
                radius_m: &g.radius_m,
                kind: &g.kind,
                vx_m_s: &zeros,
                vz_m_s: &zeros,
            };
            fl.deposit(&view, zb, zt, 0.0);
            fl.update_gradient();
            Some(fl)
        } else {
            None
        };
        let mut c = Coupled {
            sim,
            fluid,
            dem,
            cfg,
            applied_normal_force_n: applied,
            z_bottom_m: zb,
            z_top0_m: zt,
            prev_x_m: prev_x,
            prev_z_m: prev_z,
            prev_wall_z_m: 0.0,
            vx: vec![0.0; n],
            vz: vec![0.0; n],
            fx: vec![0.0; n],
            fz: vec![0.0; n],
            porosity,
            kozeny_prefactor_m2: kc,
            fluid_time_s: 0.0,
        };
        c.apply_fluid_forces();
        Ok((c, report))
    }

    /// Current layer thickness: wall centre lines (m).
    pub fn thickness_m(&self) -> f64 {
        self.z_top0_m + self.wall_dz_m() - self.z_bottom_m
    }

    fn wall_dz_m(&self) -> f64 {
        self.sim.top.as_ref().map_or(0.0, |w| w.displacement_m[1])
    }

    /// Top wall x displacement since the start (m).
    pub fn slip_m(&self) -> f64 {
        self.sim.top.as_ref().map_or(0.0, |w| w.displacement_m[0])
    }

    fn apply_fluid_forces(&mut self) {
        let Some(fl) = &self.fluid else { return };
        let g = &mut self.sim.grains;
        let view = SolidView {
            x_m: &g.x_m,
            z_m: &g.z_m,
            radius_m: &g.radius_m,
            kind: &g.kind,
            vx_m_s: &self.vx,
            vz_m_s: &self.vz,
        };
        fl.drag(&view, &mut self.fx, &mut self.fz);
        g.ext_fx_n.copy_from_slice(&self.fx);
        g.ext_fz_n.copy_from_slice(&self.fz);
        if let Some(w) = &mut self.sim.top {
            w.normal_force_n = self.applied_normal_force_n - fl.top_wall_force_n();
        }
    }

    /// Advances the fluid over the time since its last step with boundary pressure `pb_pa`.
    fn fluid_step(&mut self, pb_pa: f64) -> Result<(), CoupledError> {
        let dt = self.sim.time_s() - self.fluid_time_s;
        if dt <= 0.0 || self.fluid.is_none() {
            return Ok(());
        }
        let period = self.sim.opts.period_m;
        let g = &self.sim.grains;
        for i in 0..g.len() {
            let id = g.id[i] as usize;
            self.vx[i] = min_image(g.x_m[i] - self.prev_x_m[id], period) / dt;
            self.vz[i] = (g.z_m[i] - self.prev_z_m[id]) / dt;
            self.prev_x_m[id] = g.x_m[i];
            self.prev_z_m[id] = g.z_m[i];
        }
        let wall_dz = self.wall_dz_m();
        let top_vz = (wall_dz - self.prev_wall_z_m) / dt;
        self.prev_wall_z_m = wall_dz;
        let zt = self.z_top0_m + wall_dz;
        let zb = self.z_bottom_m;
        if let Some(fl) = &mut self.fluid {
            let view = SolidView {
                x_m: &g.x_m,
                z_m: &g.z_m,
                radius_m: &g.radius_m,
                kind: &g.kind,
                vx_m_s: &self.vx,
                vz_m_s: &self.vz,
            };
            fl.deposit(&view, zb, zt, top_vz);
            if self.cfg.drained {
                fl.hold_uniform(pb_pa);
            } else {
                fl.boundary = XBoundary::Pressure {
                    left_pa: pb_pa,
                    right_pa: pb_pa,
                };
                fl.step(dt)?;
            }
        }
        self.fluid_time_s = self.sim.time_s();
        self.apply_fluid_forces();
        Ok(())
    }

    /// One DEM step, and the fluid step when it is due.
    pub fn step(&mut self, pb_pa: f64) -> Result<(), CoupledError> {
        self.sim.step()?;
        if self.fluid.is_some() && self.sim.step.is_multiple_of(self.cfg.fluid_every_steps) {
            self.fluid_step(pb_pa)?;
        }
        Ok(())
    }

    /// The DEM's [`Simulation::state_hash`] and the fluid's [`Fluid::state_hash`], as 32 hex
    /// digits.
    pub fn state_hash(&self) -> String {
        format!(
            "{:016x}{:016x}",
            self.sim.state_hash(),
            self.fluid.as_ref().map_or(0, Fluid::state_hash)
        )
    }

    /// Mean pore pressure (Pa), P^b_0 for a dry run.
    pub fn mean_pressure_pa(&self) -> f64 {
        self.fluid.as_ref().map_or(0.0, |f| f.mean_pressure_pa())
    }

    /// Depth-averaged pressure at x = L/2 (Pa).
    pub fn mid_pressure_pa(&self) -> f64 {
        self.fluid
            .as_ref()
            .map_or(0.0, |f| f.depth_averaged_pa(0.5 * f.length_m))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Sample {
    t: f64,
    h: f64,
    p: f64,
    /// The boundary pressure of the step (Pa).
    pb: f64,
}

/// A hold's summary from its samples. A staircase hold is labelled by its level `level_pa`; a
/// hold on a ramp (`on_ramp`) by the mean P^b of the samples its equilibrated values average.
fn summarise_hold(
    index: u32,
    level_pa: f64,
    samples: &[Sample],
    complete: bool,
    on_ramp: bool,
) -> StepSummary {
    let n = samples.len();
    let tail = &samples[(3 * n / 4).min(n.saturating_sub(1))..];
    let mean =
        |f: &dyn Fn(&Sample) -> f64| tail.iter().map(f).sum::<f64>() / tail.len().max(1) as f64;
    let pb = if on_ramp && !tail.is_empty() {
        mean(&|s| s.pb)
    } else {
        level_pa
    };
    let t: Vec<f64> = samples.iter().map(|s| s.t).collect();
    let h: Vec<f64> = samples.iter().map(|s| s.h).collect();
    let p: Vec<f64> = samples.iter().map(|s| s.p).collect();
    let (zh, zp) = (fit::fit_relaxation(&t, &h), fit::fit_relaxation(&t, &p));
    StepSummary {
        index,
        boundary_pa: pb,
        h_eq_m: mean(&|s| s.h),
        p_mean_eq_pa: mean(&|s| s.p),
        zeta_h_s: zh.map(|f| f.zeta_s),
        zeta_p_s: zp.map(|f| f.zeta_s),
        zeta_h_interval_s: zh.map(|f| f.zeta_interval_s),
        zeta_p_interval_s: zp.map(|f| f.zeta_interval_s),
        k_pa: None,
        k_beta: None,
        dilation: 0.0,
        complete,
    }
}

/// The compression and compressed hold a run uses.
pub fn compression_for(scene: &Scene, opts: &RunOptions) -> (f64, f64) {
    let cfg = scene.file.coupled.clone().unwrap_or_default();
    let hold_target = opts.compressed_hold_s.or(cfg.compressed_hold_s);
    let c = match (opts.time_compression, hold_target) {
        (Some(c), _) => c,
        (None, Some(h)) => (scene.hold_s / h).max(1.0),
        (None, None) => cfg.time_compression,
    };
    (c, scene.hold_s / c)
}

/// The time-series CSV a run writes as it goes: header once, one row per sample, flushed each
/// row so that its length at a checkpoint is the length a resumed run continues from.
struct Csv {
    w: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl Csv {
    const HEADER: &'static str = "time_s,injection_time_physical_s,step,pressure_step,\
         boundary_pa,thickness_m,mean_pressure_pa,mid_pressure_pa,slip_m,wall_vx_m_s";

    fn error(path: &Path, e: impl std::fmt::Display) -> CoupledError {
        CoupledError::Output {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }

    /// A new CSV with its header.
    fn create(path: &Path) -> Result<Csv, CoupledError> {
        let file = std::fs::File::create(path).map_err(|e| Csv::error(path, e))?;
        let mut csv = Csv {
            w: std::io::BufWriter::new(file),
            path: path.to_path_buf(),
        };
        csv.line(format_args!("{}", Csv::HEADER))?;
        Ok(csv)
    }

    /// The CSV of a checkpointed run, cut back to its length at the checkpoint (rows written
    /// after it are written again by the resumed run).
    fn reopen(path: &Path, bytes: u64) -> Result<Csv, CoupledError> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| Csv::error(path, e))?;
        let len = file.metadata().map_err(|e| Csv::error(path, e))?.len();
        if len < bytes {
            return Err(Csv::error(
                path,
                format!(
                    "it has {len} bytes, but the checkpoint was taken after {bytes}: it is not \
                     this run's time series"
                ),
            ));
        }
        file.set_len(bytes).map_err(|e| Csv::error(path, e))?;
        let mut w = std::io::BufWriter::new(file);
        use std::io::Seek;
        w.seek(std::io::SeekFrom::End(0))
            .map_err(|e| Csv::error(path, e))?;
        Ok(Csv {
            w,
            path: path.to_path_buf(),
        })
    }

    fn line(&mut self, row: std::fmt::Arguments) -> Result<(), CoupledError> {
        writeln!(self.w, "{row}")
            .and_then(|_| self.w.flush())
            .map_err(|e| Csv::error(&self.path, e))
    }

    /// Bytes written so far (every row is flushed).
    fn bytes(&mut self) -> Result<u64, CoupledError> {
        use std::io::Seek;
        self.w
            .stream_position()
            .map_err(|e| Csv::error(&self.path, e))
    }
}

/// Where a run is in its protocol, its detector's state and what it has summarised so far:
/// with the [`Coupled`] state, everything the loop of [`run`] carries from one step to the next
/// (what a checkpoint adds to the grains and the fluid).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct DriverState {
    summaries: Vec<StepSummary>,
    hold_samples: Vec<Sample>,
    /// The staircase level in progress (0: the equilibration at P^b_0).
    level: u32,
    /// The top wall's slip when injection started (m): the detector measures from it.
    slip_at_injection_m: f64,
    /// The level from which a `drain_from_pa` run went on drained.
    drained_from_pa: Option<f64>,
    /// Whether the hold in progress is on the ramp.
    hold_on_ramp: bool,
    /// The layer thickness at the start (m).
    h0_m: f64,
    /// Length of the time-series CSV at the checkpoint (bytes), if the run writes one.
    csv_bytes: Option<u64>,
    /// Wall and CPU seconds of the segments before this one.
    wall_s: f64,
    cpu_s: Option<f64>,
    /// How many times the run was resumed from a checkpoint.
    resumes: u32,
    /// The packing the run started from: its compaction steps, porosity and coordination.
    packing_steps: u64,
    packing_porosity: f64,
    packing_coordination: f64,
    /// The lowest and highest pore pressure of any fluid cell since the start (Pa, excess).
    lowest_pressure_pa: f64,
    highest_pressure_pa: f64,
    /// The failure detector's record of the wall's excursions.
    detector: detector::Detector,
    /// The detector sensitivity table's detectors (`detector::sensitivity_grid`).
    sensitivity: Vec<detector::SensitivityRow>,
    /// The run's failure once the detector confirmed it (the run may go on after it, see
    /// `coupled.run_on_after_failure_s`), and when it was confirmed (s, simulated).
    failure: Option<detector::Failure>,
    confirmed_s: Option<f64>,
    /// The wall's inertial number at the last sample of the pre-shear (–).
    preshear_end_inertial_number: f64,
}

impl DriverState {
    fn fresh(
        h0_m: f64,
        packing: &crate::dem::packing::CompactionReport,
        mean_diameter_m: f64,
        p0_pa: f64,
    ) -> DriverState {
        DriverState {
            summaries: Vec::new(),
            hold_samples: Vec::new(),
            level: 0,
            slip_at_injection_m: 0.0,
            drained_from_pa: None,
            hold_on_ramp: false,
            h0_m,
            csv_bytes: None,
            wall_s: 0.0,
            cpu_s: Some(0.0),
            resumes: 0,
            packing_steps: packing.steps,
            packing_porosity: packing.porosity,
            packing_coordination: packing.mean_coordination,
            // The fluid starts uniform at P^b_0 (and a checkpoint holds only finite numbers).
            lowest_pressure_pa: p0_pa,
            highest_pressure_pa: p0_pa,
            detector: detector::Detector::default(),
            sensitivity: detector::sensitivity_grid(mean_diameter_m)
                .into_iter()
                .map(detector::SensitivityRow::new)
                .collect(),
            failure: None,
            confirmed_s: None,
            preshear_end_inertial_number: 0.0,
        }
    }
}

/// Wall and CPU time of a run's segment, added to those of the segments before it.
struct Clock {
    wall: Instant,
    cpu0: Option<f64>,
}

impl Clock {
    fn start() -> Clock {
        Clock {
            wall: Instant::now(),
            cpu0: thread_cpu_s(),
        }
    }

    /// (wall, cpu) seconds of every segment so far, this one included.
    fn totals(&self, st: &DriverState) -> (f64, Option<f64>) {
        let cpu = match (st.cpu_s, self.cpu0, thread_cpu_s()) {
            (Some(before), Some(a), Some(b)) => Some(before + b - a),
            _ => None,
        };
        (st.wall_s + self.wall.elapsed().as_secs_f64(), cpu)
    }
}

/// Runs injection to failure (or the pressure cap, or a stop). With `opts.checkpoint` it
/// writes a checkpoint at the wall interval and when stopped; with `opts.resume_from` it
/// continues a checkpointed run where it stopped, step for step as if never stopped.
pub fn run(scene: &Scene, opts: &RunOptions) -> Result<RunResult, CoupledError> {
    let clock = Clock::start();
    let inj = &scene.file.injection;
    let f = &scene.file.fault;
    let p0 = inj.initial_pressure_pa;
    let dp = inj.step_pa;
    let (c, hold) = compression_for(scene, opts);
    if !(c.is_finite() && c >= 1.0) {
        return Err(CoupledError::MissingInput(format!(
            "a time compression ≥ 1, got {c}"
        )));
    }
    let identity = checkpoint::RunIdentity::of(scene, opts, c, hold);
    let (mut cp, mut st) = match &opts.resume_from {
        Some(path) => {
            let ck = checkpoint::read(path)?;
            ck.header.check(path, &identity)?;
            let (cp, mut st) = ck.restore(scene, opts)?;
            st.resumes += 1;
            (cp, st)
        }
        None => {
            let (cp, packing) = Coupled::new(scene, opts, c, p0)?;
            let h0 = cp.thickness_m();
            let d = cp.dem.mean_diameter_m;
            (cp, DriverState::fresh(h0, &packing, d, p0))
        }
    };
    let cfg = cp.cfg.clone();
    let d = cp.dem.mean_diameter_m;
    let slip_limit = cfg.failure_slip_diameters * d;
    let detect = detector::DetectorSettings {
        kind: cfg.failure_detector,
        inertial_number: cfg.runaway_inertial_number,
        arrest_s: cfg.runaway_arrest_s,
        slip_m: slip_limit,
    };
    let wall_area_m2 = cp.sim.opts.period_m.unwrap_or(f.length_m) * cp.dem.depth_m;
    let t_eq = cfg.equilibration_s;
    let p_max = cfg.max_pressure_fraction * f.normal_stress_pa;
    let h0 = st.h0_m;
    let mut csv = match (
        &opts.out_csv,
        opts.resume_from.as_ref().map(|_| st.csv_bytes),
    ) {
        (Some(path), None) => Some(Csv::create(path)?),
        (Some(path), Some(Some(bytes))) => Some(Csv::reopen(path, bytes)?),
        (Some(path), Some(None)) => {
            return Err(Csv::error(
                path,
                "the checkpointed run wrote no time series: resume it without --out",
            ));
        }
        (None, _) => None,
    };
    let mut interrupted = false;
    let mut last_progress = Instant::now();
    let mut last_checkpoint = Instant::now();
    // A ramp (`injection.protocol = "ramp"`) raises P^b continuously at the mean rate; its
    // summaries are the same windows of one hold, each labelled by its P^b (see
    // `summarise_hold`).
    let ramp = inj.protocol == ProtocolKind::Ramp;
    // P^b is on the ramp: the protocol's, or a drained continuation's once it has begun.
    let on_ramp_after =
        |drained_from: Option<f64>| ramp || (opts.drain_ramp && drained_from.is_some());
    let n_levels_max = ((p_max - p0) / dp).ceil().max(1.0);
    let every = cfg.sample_every_steps;
    let save =
        |cp: &Coupled, st: &mut DriverState, csv: &mut Option<Csv>| -> Result<(), CoupledError> {
            let Some(ck) = &opts.checkpoint else {
                return Ok(());
            };
            st.csv_bytes = csv.as_mut().map(Csv::bytes).transpose()?;
            let (wall_s, cpu_s) = clock.totals(st);
            let segment = DriverState {
                wall_s,
                cpu_s,
                ..st.clone()
            };
            let written = checkpoint::write(&ck.path, &identity, cp, &segment)?;
            if ck.announce {
                eprintln!(
                    "checkpoint {}: step {}, {} bytes in {:.3} s",
                    ck.path.display(),
                    cp.sim.step,
                    written.bytes,
                    written.seconds
                );
            }
            Ok(())
        };
    loop {
        let t = cp.sim.time_s();
        let tau = t - t_eq;
        let want_level = if tau < 0.0 {
            0
        } else {
            (tau / hold).floor() as u32 + 1
        };
        if want_level != st.level {
            let done = summarise_hold(
                st.level,
                p0 + st.level as f64 * dp,
                &st.hold_samples,
                true,
                st.hold_on_ramp,
            );
            st.summaries.push(done);
            st.hold_samples.clear();
            if st.level == 0 {
                st.slip_at_injection_m = cp.slip_m();
            }
            st.level = want_level;
        }
        let level_pa = p0 + st.level as f64 * dp;
        if let Some(from) = opts.drain_from_pa
            && st.failure.is_none()
            && st.drained_from_pa.is_none()
            && !cp.cfg.drained
            && level_pa >= from
            && level_pa <= p_max
        {
            cp.cfg.drained = true;
            st.drained_from_pa = Some(level_pa);
        }
        // The mean ramp passes the last level at the start of each hold, so a drained ramp
        // from a level goes on from the wet layer's pressure without a jump.
        let on_ramp = on_ramp_after(st.drained_from_pa);
        st.hold_on_ramp = on_ramp && st.level > 0;
        let pb = if on_ramp {
            p0 + scene.rate_pa_s * tau.max(0.0) * c
        } else {
            level_pa
        };
        if pb > p_max {
            break;
        }
        if let Some(m) = opts.max_steps
            && cp.sim.step >= m
        {
            break;
        }
        cp.step(pb)?;
        let step = cp.sim.step;
        if let Some(fl) = &cp.fluid
            && step.is_multiple_of(cfg.fluid_every_steps)
        {
            let (lo, hi) = pressure_range_pa(fl);
            st.lowest_pressure_pa = st.lowest_pressure_pa.min(lo);
            st.highest_pressure_pa = st.highest_pressure_pa.max(hi);
        }
        if step.is_multiple_of(every) {
            let s = Sample {
                t: cp.sim.time_s(),
                h: cp.thickness_m(),
                p: cp.mean_pressure_pa(),
                pb,
            };
            if let Some(csv) = &mut csv {
                let vx = cp.sim.top.as_ref().map_or(0.0, |w| w.v_m_s[0]);
                csv.line(format_args!(
                    "{:.9e},{:.9e},{},{},{:.6},{:.9e},{:.6},{:.6},{:.6e},{:.6e}",
                    s.t,
                    (s.t - t_eq).max(0.0) * c,
                    step,
                    st.level,
                    pb,
                    s.h,
                    s.p,
                    cp.mid_pressure_pa(),
                    cp.slip_m() - st.slip_at_injection_m,
                    vx
                ))?;
            }
            st.hold_samples.push(s);
        }
        if step.is_multiple_of(every) {
            let slip = cp.slip_m()
                - if st.level == 0 {
                    0.0
                } else {
                    st.slip_at_injection_m
                };
            let (vx, normal_force_n) = cp
                .sim
                .top
                .as_ref()
                .map_or((0.0, 0.0), |w| (w.v_m_s[0], w.normal_force_n));
            let wall = detector::WallState {
                t_s: cp.sim.time_s(),
                vx_m_s: vx,
                slip_m: slip,
                thickness_m: cp.thickness_m(),
                effective_stress_pa: normal_force_n / wall_area_m2,
                level: st.level,
                boundary_pa: pb,
            };
            let rho = cp.dem.density_kg_m3;
            // The detectors are armed when injection starts: the pre-shear (σn and τ applied
            // at P^b_0, `coupled.equilibration_s`) lets the loading transient decay first, as
            // the paper's protocol does; how fast the wall still moved then is recorded.
            if st.level == 0 {
                st.preshear_end_inertial_number = detector::inertial_number(&wall, d, rho);
            }
            for row in st.sensitivity.iter_mut().filter(|_| st.level > 0) {
                row.observe(&wall, d, rho);
            }
            if st.level > 0
                && st.failure.is_none()
                && let Some(found) = st.detector.observe(&detect, &wall, d, rho)
            {
                st.failure = Some(found);
                st.confirmed_s = Some(wall.t_s);
            }
            if let Some(confirmed) = st.confirmed_s
                && wall.t_s - confirmed >= cfg.run_on_after_failure_s
            {
                break;
            }
        }
        if let Some(stop) = &opts.stop
            && stop.load(Ordering::Relaxed)
        {
            interrupted = true;
            save(&cp, &mut st, &mut csv)?;
            break;
        }
        if let Some(every_s) = opts.checkpoint.as_ref().and_then(|k| k.every_wall_s)
            && last_checkpoint.elapsed().as_secs_f64() >= every_s
        {
            save(&cp, &mut st, &mut csv)?;
            last_checkpoint = Instant::now();
        }
        if opts.progress && last_progress.elapsed().as_secs_f64() > 0.5 {
            last_progress = Instant::now();
            let el = clock.wall.elapsed().as_secs_f64();
            let t_end = t_eq + n_levels_max * hold;
            let eta = el * (t_end - cp.sim.time_s()).max(0.0) / cp.sim.time_s().max(1e-12);
            eprint!(
                "\r  t = {:.4} s (×{c:.0} = {:.2} s physical)  step {}  P^b step {} = {:.1} kPa  ⟨p⟩ = {:.2} kPa  slip {:.3} d  ETA ≤ {:.0} s   ",
                cp.sim.time_s(),
                tau.max(0.0) * c,
                step,
                st.level,
                pb / 1e3,
                cp.mean_pressure_pa() / 1e3,
                (cp.slip_m() - st.slip_at_injection_m) / d,
                eta
            );
        }
    }
    if opts.progress {
        eprintln!();
    }
    let (wall_s, cpu_s) = clock.totals(&st);
    let DriverState {
        mut summaries,
        hold_samples,
        level,
        drained_from_pa: drained_from,
        hold_on_ramp,
        resumes,
        packing_steps,
        packing_porosity,
        packing_coordination,
        lowest_pressure_pa,
        highest_pressure_pa,
        detector: detector_record,
        sensitivity,
        failure,
        preshear_end_inertial_number,
        ..
    } = st;
    let failed = failure.is_some();
    let t_fail = failure.map(|f| (f.t_s - t_eq).max(0.0));
    if !hold_samples.is_empty() {
        summaries.push(summarise_hold(
            level,
            p0 + level as f64 * dp,
            &hold_samples,
            false,
            hold_on_ramp,
        ));
    }
    // Observables, from the holds before the failure's: a run kept going after it
    // (`coupled.run_on_after_failure_s`, the arrest window) completes holds that are sliding.
    if let Some(f) = failure {
        for s in summaries.iter_mut().filter(|s| s.index >= f.level) {
            s.complete = false;
        }
    }
    let beta = cp
        .fluid
        .as_ref()
        .map_or(1e-7, |f| f.params.compressibility_1_pa)
        * cp.porosity;
    let h_ref = summaries.first().map_or(h0, |s| s.h_eq_m);
    for k in 0..summaries.len() {
        summaries[k].dilation = (summaries[k].h_eq_m - h_ref) / h0;
        if k > 0 && summaries[k].complete {
            let dh = summaries[k].h_eq_m - summaries[k - 1].h_eq_m;
            if dh > 0.0 {
                let kk = dp / (dh / h0);
                summaries[k].k_pa = Some(kk);
                summaries[k].k_beta = Some(kk * beta);
            }
        }
    }
    let done: Vec<&StepSummary> = summaries.iter().filter(|s| s.complete).collect();
    let k_fit = linear_fit(
        &done.iter().map(|s| s.boundary_pa).collect::<Vec<_>>(),
        &done.iter().map(|s| s.h_eq_m).collect::<Vec<_>>(),
    )
    .and_then(|(slope, _)| (slope > 0.0).then(|| h0 / slope));
    let (lx, ly): (Vec<f64>, Vec<f64>) = done
        .iter()
        .filter(|s| s.index > 0 && s.dilation > 0.0)
        .map(|s| {
            (
                ((s.boundary_pa - p0) / f.normal_stress_pa).ln(),
                s.dilation.ln(),
            )
        })
        .unzip();
    let dilation_exponent = if lx.len() >= 3 {
        linear_fit(&lx, &ly).map(|(s, _)| s)
    } else {
        None
    };
    let eta = scene.file.fluid.viscosity_pa_s.unwrap_or(1e-3);
    let perm = crate::fluid::kozeny_m2(cp.kozeny_prefactor_m2, cp.porosity);
    let alpha = perm / (eta * beta);
    let p_c = scene.threshold_pa();
    let l = f.length_m;
    let steps = cp.sim.step;
    let grains = cp.sim.grains.len();
    let p_fail_ramp =
        p0 + scene.rate_pa_s * t_fail.map_or((cp.sim.time_s() - t_eq).max(0.0), |t| t) * c;
    // On a ramp the failure pressure is P^b at the moment of failure, not a level.
    let ended_on_ramp = on_ramp_after(drained_from);
    // The failure's pressure is the onset's: the level (or, on a ramp, P^b) in force when the
    // wall left the creep band.
    let p_fail = match (failure, ended_on_ramp) {
        (Some(f), true) => f.boundary_pa,
        (Some(f), false) => p0 + f.level as f64 * dp,
        (None, true) => p_fail_ramp,
        (None, false) => p0 + level as f64 * dp,
    };
    let k_beta_fit = k_fit.map(|k| k * beta);
    let friction_at = |p_pa: f64| f.shear_stress_pa / (f.normal_stress_pa - p_pa);
    // A drained ramp passed every pressure below P^b_fail: it measures P_c itself (to the
    // detector's delay), not a bracket of the staircase.
    // Outside the model: the pore pressure the run reached, and its failure pressure.
    let (lowest, highest) = (lowest_pressure_pa, highest_pressure_pa);
    let validity = crate::validity::check(
        &crate::model::Problem::from_scene(scene),
        lowest,
        false,
        highest,
        failed.then_some(p_fail),
    );
    // What the linear model (the analytic forecast of the scene's own protocol up to the
    // pressure cap) says about the same scene's validity: a scene it takes below the vapour
    // pressure is flagged even where the run itself stays above it.
    let linear_model_validity = crate::forecast::forecast(
        scene,
        &crate::forecast::ForecastRequest {
            history: None,
            schedule: None,
            horizon_s: ((p_max - p0) / scene.rate_pa_s).max(0.0),
            tolerance_pa: 10.0,
        },
    )
    .map(|f| f.validity)
    .unwrap_or_default();
    let bracket = drained_bracket(
        cp.cfg.drained && failed && !ended_on_ramp,
        drained_from,
        p_fail,
        dp,
    );
    Ok(RunResult {
        scene: scene.file.name.clone(),
        packing_seed: scene.file.grains.as_ref().map_or(0, |g| g.seed),
        failed,
        interrupted,
        protocol: inj.protocol,
        p_fail_pa: p_fail,
        p_fail_ramp_pa: p_fail_ramp,
        t_fail_physical_s: t_fail.map(|t| t * c),
        failure_slip_m: slip_limit,
        rate_pa_s: scene.rate_pa_s,
        hold_s: scene.hold_s,
        time_compression: c,
        compressed_hold_s: hold,
        simulated_time_s: cp.sim.time_s(),
        wall_time_s: wall_s,
        cpu_time_s: cpu_s,
        steps,
        grains,
        particle_steps_per_s: steps as f64 * grains as f64 / wall_s.max(1e-9),
        fluid_cells: cp.fluid.as_ref().map_or([0, 0], |f| [f.nx, f.nz]),
        fluid_every_steps: cfg.fluid_every_steps,
        porosity: cp.porosity,
        h0_m: h0,
        kozeny_prefactor_m2: cp.kozeny_prefactor_m2,
        diffusivity_m2_s: alpha,
        k_fit_pa: k_fit,
        k_beta_fit,
        dilation_exponent,
        p_c_pa: p_c,
        eq_pfail_fit_pa: k_beta_fit.map(|kb| eq_pfail_pa(p_c, l, scene.rate_pa_s, alpha, kb)),
        eq_pfail_kbeta_0_05_pa: eq_pfail_pa(p_c, l, scene.rate_pa_s, alpha, 0.05),
        eq_pfail_kbeta_1_pa: eq_pfail_pa(p_c, l, scene.rate_pa_s, alpha, 1.0),
        drained: scene.file.coupled.as_ref().is_some_and(|c| c.drained) || opts.drained,
        drained_from_pa: drained_from,
        drain_ramp: opts.drain_ramp && drained_from.is_some(),
        p_c_drained_range_pa: bracket,
        friction_drained_range: bracket.map(|[lo, hi]| [friction_at(lo), friction_at(hi)]),
        p_c_drained_at_most_pa: (cp.cfg.drained && failed).then_some(p_fail),
        steps_summary: summaries,
        final_state_hash: cp.state_hash(),
        resumes,
        packing_compaction_steps: packing_steps,
        packing_porosity,
        packing_coordination,
        lowest_pressure_pa: lowest,
        highest_pressure_pa: highest,
        validity,
        linear_model_validity,
        failure_detector: cfg.failure_detector,
        runaway_inertial_number: cfg.runaway_inertial_number,
        runaway_arrest_s: cfg.runaway_arrest_s,
        failure_slip_diameters: cfg.failure_slip_diameters,
        preshear_end_inertial_number,
        preshear_settled: preshear_end_inertial_number <= cfg.runaway_inertial_number,
        slip_events: detector_record.events,
        slip_event_count: detector_record.event_count,
        detector_sensitivity: sensitivity
            .into_iter()
            .map(|row| SensitivityResult {
                settings: row.settings,
                p_fail_pa: row.failure.map(|f| match ended_on_ramp {
                    true => f.boundary_pa,
                    false => p0 + f.level as f64 * dp,
                }),
                t_fail_physical_s: row.failure.map(|f| (f.t_s - t_eq).max(0.0) * c),
            })
            .collect(),
    })
}

/// The P_c bracket of a drained failure at `p_fail_pa` on a staircase of `dp_pa`: the level
/// below bounds P_c from below only if the layer held it drained, so a continuation drained from
/// `drained_from_pa` that failed at that very level has no bracket (only P_c ≤ p_fail_pa).
fn drained_bracket(
    drained_failure: bool,
    drained_from_pa: Option<f64>,
    p_fail_pa: f64,
    dp_pa: f64,
) -> Option<[f64; 2]> {
    let below = p_fail_pa - dp_pa;
    (drained_failure && drained_from_pa.is_none_or(|from| below >= from - 0.5 * dp_pa))
        .then_some([below, p_fail_pa])
}

/// Writes a result's time series path-independent summary as JSON.
pub fn write_json(path: &Path, r: &RunResult) -> Result<(), CoupledError> {
    let text = serde_json::to_string_pretty(r).map_err(|e| CoupledError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|e| CoupledError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::drained_bracket;

    #[test]
    fn a_drained_failure_is_bracketed_only_by_a_level_held_drained() {
        // Drained from the start: the level below was held drained.
        assert_eq!(
            drained_bracket(true, None, 42_000.0, 1_000.0),
            Some([41_000.0, 42_000.0])
        );
        // Drained from 43 kPa, failed at 45: 44 was held drained.
        assert_eq!(
            drained_bracket(true, Some(43_000.0), 45_000.0, 1_000.0),
            Some([44_000.0, 45_000.0])
        );
        // Drained from 45 kPa and failed there: 44 was held wet, so no lower bound.
        assert_eq!(
            drained_bracket(true, Some(45_000.0), 45_000.0, 1_000.0),
            None
        );
        // No drained failure, no bracket.
        assert_eq!(drained_bracket(false, None, 45_000.0, 1_000.0), None);
    }
}
