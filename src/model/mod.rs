//! The fidelity ladder: the same question — at what boundary pressure and when does the fault
//! fail, and how far is it from failure now — answered at rising cost. Every rung implements
//! [`FailureModel`] and returns its value *with* a rigorous error bound against the exact
//! solution of the rung's own equation, so a caller can pick the cheapest rung that is good
//! enough ("model only what a scene needs").
//!
//! | rung | file | equation |
//! |---|---|---|
//! | closed form | `closed_form.rs` | `eq:pfail` |
//! | porosity-dependent μ, K | `porosity.rs` | `eq:pfail_phi` |
//! | full condition, n = 1 | `full.rs` | `eq:pfail_full` |
//! | Fourier series (exact ramp) | `series.rs` | `eq:P_series` |
//! | staircase by superposition | `staircase.rs` | step responses + dilative sink |
//! | finite differences | `fd.rs` | `eq:diffusion_avg`, any boundary history |
//!
//! All pressures are excess pore pressures (Pa) above hydrostatic.

pub mod closed_form;
pub mod fd;
pub mod full;
pub mod porosity;
pub mod profile;
pub mod root;
pub mod series;
pub mod staircase;

use crate::scene::{PackingTable, Scene, StaircaseSink};
use serde::Serialize;
use thiserror::Error;

/// Why a rung could not answer.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum ModelError {
    #[error("{rung}: {reason}")]
    NotApplicable { rung: &'static str, reason: String },
    #[error("{rung}: no failure found up to t = {horizon_s:.4e} s ({reason})")]
    NoFailure {
        rung: &'static str,
        horizon_s: f64,
        reason: String,
    },
    #[error(
        "{rung}: the series needs more than {max_terms} terms to reach {tolerance_pa:.3e} Pa at \
         t = {t_s:.3e} s; raise the tolerance"
    )]
    SeriesDidNotConverge {
        rung: &'static str,
        max_terms: usize,
        tolerance_pa: f64,
        t_s: f64,
    },
    #[error("{rung}: non-finite intermediate value ({what}); check the scene's magnitudes")]
    NonFinite { rung: &'static str, what: String },
}

impl ModelError {
    /// A rung that could not answer is a failure at run time, not bad input.
    pub fn is_input_error(&self) -> bool {
        false
    }
}

/// Which rung answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RungKind {
    /// `eq:pfail`: P_c + L² Ṗ (1 + 1/Kβ) / (8α); the exponential transient dropped.
    ClosedForm,
    /// `eq:pfail_phi`: the closed form with μ and Kβ tabulated against dilation.
    Porosity,
    /// `eq:pfail_full`: the n = 1 failure condition, solved for t_s.
    Full,
    /// `eq:P_series`: the exact ramp solution, all modes, truncated by a tail bound.
    Series,
    /// The paper's staircase, exact by superposition of step responses.
    Staircase,
    /// Finite differences (Crank–Nicolson) under the scene's protocol or any history.
    Fd,
}

impl RungKind {
    pub fn name(self) -> &'static str {
        match self {
            RungKind::ClosedForm => "closed-form",
            RungKind::Porosity => "porosity",
            RungKind::Full => "full",
            RungKind::Series => "series",
            RungKind::Staircase => "staircase",
            RungKind::Fd => "fd",
        }
    }
}

/// The predicted failure of one rung, with bounds against its equation's exact solution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailurePrediction {
    /// Boundary pressure at failure P^b_fail (Pa, excess).
    pub p_fail_pa: f64,
    /// |P^b_fail − exact| ≤ this (Pa).
    pub error_bound_pa: f64,
    /// Time from the start of injection to failure t_s (s).
    pub t_fail_s: f64,
    /// |t_s − exact| ≤ this (s).
    pub t_error_bound_s: f64,
    pub model: RungKind,
    /// What the rung did (terms used, root iterations), for reports.
    pub detail: String,
}

/// A rung of the ladder.
pub trait FailureModel {
    fn kind(&self) -> RungKind;
    /// Predicts failure for the problem's protocol.
    fn predict(&self, problem: &Problem) -> Result<FailurePrediction, ModelError>;
}

/// The numbers every rung needs, in SI units, taken from a validated [`Scene`].
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub length_m: f64,
    pub diffusivity_m2_s: f64,
    pub k_beta: f64,
    /// P^b_0 = P(x, 0) (Pa).
    pub initial_pressure_pa: f64,
    /// P_c = σn − τ/μ (Pa).
    pub threshold_pa: f64,
    pub normal_stress_pa: f64,
    pub shear_stress_pa: f64,
    /// Mean rate Ṗ^b (Pa/s).
    pub rate_pa_s: f64,
    pub step_pa: f64,
    pub hold_s: f64,
    pub sink: StaircaseSink,
    /// The scene's protocol is the staircase (else the ramp).
    pub staircase: bool,
    pub table: Option<PackingTable>,
    pub dilation_law: Option<crate::scene::DilationLaw>,
    /// α(x) when it varies along the fault: only the finite-difference rung models that.
    pub diffusivity_table: Option<crate::scene::DiffusivityTable>,
    /// The hydrostatic reference the excess pressures are measured from (Pa, absolute).
    pub reference_pressure_pa: f64,
    /// The fluid's vapour pressure (Pa, absolute): see [`Problem::suction_limit_pa`].
    pub vapour_pressure_pa: f64,
}

impl Problem {
    pub fn from_scene(scene: &Scene) -> Problem {
        let f = &scene.file;
        Problem {
            length_m: f.fault.length_m,
            diffusivity_m2_s: scene.diffusivity_m2_s,
            k_beta: f.packing.k_beta,
            initial_pressure_pa: f.injection.initial_pressure_pa,
            threshold_pa: scene.threshold_pa(),
            normal_stress_pa: f.fault.normal_stress_pa,
            shear_stress_pa: f.fault.shear_stress_pa,
            rate_pa_s: scene.rate_pa_s,
            step_pa: f.injection.step_pa,
            hold_s: scene.hold_s,
            sink: f.injection.staircase_sink,
            staircase: f.injection.protocol == crate::scene::ProtocolKind::Staircase,
            table: f.packing.table.clone(),
            dilation_law: f.packing.dilation_law.clone(),
            diffusivity_table: f.fluid.diffusivity_table.clone(),
            reference_pressure_pa: f.fluid.reference_pressure_pa,
            vapour_pressure_pa: f.fluid.vapour_pressure_pa,
        }
    }

    /// The analytic rungs' guard: they solve a uniform-α layer and must not answer otherwise.
    pub fn require_uniform_diffusivity(&self, rung: &'static str) -> Result<(), ModelError> {
        match self.diffusivity_table {
            None => Ok(()),
            Some(_) => Err(ModelError::NotApplicable {
                rung,
                reason: "α varies along the fault (fluid.diffusivity_table): only the fd rung \
                         models a heterogeneous layer"
                    .into(),
            }),
        }
    }

    /// α(x) (m²/s): the table where given, else the uniform α.
    pub fn diffusivity_at_m2_s(&self, x_m: f64) -> f64 {
        match &self.diffusivity_table {
            Some(table) => table.at(x_m),
            None => self.diffusivity_m2_s,
        }
    }

    /// The lowest excess pressure at which the fluid stays liquid: its vapour pressure less the
    /// reference (Pa). Below it the linear model's answer is outside its validity.
    pub fn suction_limit_pa(&self) -> f64 {
        self.vapour_pressure_pa - self.reference_pressure_pa
    }

    /// Decay rate of the first mode, λ = α (π/L)² (1/s).
    pub fn lambda_1_s(&self) -> f64 {
        let k = std::f64::consts::PI / self.length_m;
        self.diffusivity_m2_s * k * k
    }

    /// Total source strength of the ramp, S = Ṗ (1 + 1/Kβ) (Pa/s): the boundary's rise plus
    /// the dilative sink, both of which the interior must catch up with by diffusion.
    pub fn ramp_source_pa_s(&self) -> f64 {
        self.rate_pa_s * (1.0 + 1.0 / self.k_beta)
    }

    /// Steady lag of the centre behind the boundary, C = S L² / (8α) (Pa).
    pub fn steady_lag_pa(&self) -> f64 {
        self.ramp_source_pa_s() * self.length_m * self.length_m / (8.0 * self.diffusivity_m2_s)
    }

    /// Amplitude of the mode sum, A = 4 L² S / (π³ α) (Pa); A = 32 C / π³.
    pub fn mode_amplitude_pa(&self) -> f64 {
        4.0 * self.length_m * self.length_m * self.ramp_source_pa_s()
            / (std::f64::consts::PI.powi(3) * self.diffusivity_m2_s)
    }

    /// A pressure scale for tolerances: the largest pressure in play (Pa).
    pub fn pressure_scale_pa(&self) -> f64 {
        self.threshold_pa
            .abs()
            .max(self.steady_lag_pa())
            .max(self.initial_pressure_pa.abs())
            .max(self.step_pa)
    }
}

/// Work ceiling of the fd rung, checked from an estimate before it solves: beyond it the rung
/// refuses with the estimate and the ceiling rather than run for minutes. About half a second
/// on one core of a 2020s x86 (an fd cell-step costs ~2.5 ns). The staircase rung's own
/// ceiling is [`staircase::Staircase::max_term_evaluations`].
pub const MAX_FD_CELL_STEPS: f64 = 2.0e8;

/// The refusal of a rung whose estimated work is past its ceiling.
pub(crate) fn over_work_bound(
    rung: &'static str,
    estimate: f64,
    ceiling: f64,
    unit: &str,
    hint: &str,
) -> ModelError {
    ModelError::NotApplicable {
        rung,
        reason: format!(
            "work bound: about {estimate:.2e} {unit} needed, beyond the ceiling of {ceiling:.0e}; \
             {hint}"
        ),
    }
}

/// Builds the rung of the given kind with its default settings.
pub fn rung(kind: RungKind) -> Box<dyn FailureModel + Send + Sync> {
    match kind {
        RungKind::ClosedForm => Box::new(closed_form::ClosedForm),
        RungKind::Porosity => Box::new(porosity::PorosityDependent::default()),
        RungKind::Full => Box::new(full::FullCondition::default()),
        RungKind::Series => Box::new(series::SeriesRamp::default()),
        RungKind::Staircase => Box::new(staircase::Staircase::default()),
        RungKind::Fd => Box::new(fd::FiniteDifference::default()),
    }
}

/// Guards a computed value: every rung passes its outputs through here so that a NaN or an
/// infinity never reaches an operator as a number.
pub(crate) fn finite(rung: &'static str, what: &str, v: f64) -> Result<f64, ModelError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ModelError::NonFinite {
            rung,
            what: format!("{what} = {v}"),
        })
    }
}
