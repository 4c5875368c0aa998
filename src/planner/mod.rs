//! The planner: stepwise boundary-pressure schedules that reach a target under an absolute
//! safety envelope, or say why they cannot and propose the highest safe level.
//!
//! It owns the operator's constraints ([`Constraints`]), the envelope of pump and operator
//! limits and its final check ([`envelope`]), the strategies it compares ([`search`]) and the
//! independent margin curve used for reports and tests ([`verify`]).
//!
//! **Why a level bound decides most plans.** The margin is `P_c − min_x P`, and the boundary is a
//! point of the layer, so `min_x P ≤ P^b` at every instant, whatever the history, the rate or the
//! sink: the margin is never below `P_c − P^b(t)`. A schedule whose levels all stay at or below
//! `P_c − m` therefore keeps a margin of at least `m` over any horizon *and* after a shut-in at
//! any of its levels. This bound is exact, costs nothing, and judges the constant-rate staircase
//! and the tapered ("slow down as the margin shrinks") staircase: within it every rate is safe,
//! so they go as fast as the envelope allows. Its only uncertainty is the measured `P^b` itself
//! (4σ of the history's noise), which enters the required margin.
//!
//! **Above the level bound** the rate matters (`eq:pfail`: the centre lags the boundary by up to
//! `C = L² Ṗ (1 + 1/Kβ)/(8α)`), and only a transient visit is possible: the cyclic
//! injection–withdrawal option rises at the fastest allowed rate to the target and withdraws to
//! the highest safe level before the centre catches up. Withdrawal compacts the layer, which in
//! this model adds `ΔP/(Kβ)` to the interior, so such a plan is judged by the finite-difference
//! rung (the forecast with the proposed `Schedule::Steps`), after a closed-form screen that
//! rejects targets beyond `P_c − m + C + ΔP`. Reductions from an unsafe level are judged the same
//! way.
//!
//! Every proposal passes [`Envelope::check`] before it leaves the planner; one that does not is
//! dropped and named in the reason (a planner bug, never an unsafe schedule).

pub mod envelope;
pub mod search;
pub mod verify;

pub use envelope::{Envelope, EnvelopeError, StepSizes};

use crate::forecast::{CLIMB_FACTOR, ForecastError, NOISE_SIGMAS};
use crate::protocol::{MeasuredHistory, ProtocolError};
use crate::scene::Scene;
use serde::Serialize;
use std::time::Instant;
use thiserror::Error;

/// A plan that cannot be made.
#[derive(Debug, Error)]
pub enum PlanError {
    #[error(transparent)]
    Envelope(#[from] EnvelopeError),
    #[error("{field} = {value}: {allowed}")]
    Setting {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error(transparent)]
    Forecast(#[from] ForecastError),
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
}

impl PlanError {
    /// The envelope, the settings and the history are what the user gave; a forecast that failed
    /// inside the planner answers for itself.
    pub fn is_input_error(&self) -> bool {
        match self {
            PlanError::Envelope(e) => e.is_input_error(),
            PlanError::Setting { .. } | PlanError::Protocol(_) => true,
            PlanError::Forecast(e) => e.is_input_error(),
        }
    }
}

/// What the operator asks for and allows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Constraints {
    /// Boundary pressure to reach (Pa, excess).
    pub target_pa: f64,
    pub envelope: Envelope,
    /// Margin to keep at all times (Pa).
    pub min_margin_pa: f64,
    /// … and at least this many times the judging forecast's error bound (–).
    pub min_margin_bounds: f64,
    /// The final level must stay safe when held forever (then it is < P_c − margin).
    pub hold_safe_forever: bool,
    /// Horizon of the forecasts that judge transient plans (s); extended to cover each plan.
    pub horizon_s: f64,
    /// Error those forecasts may carry (Pa).
    pub tolerance_pa: f64,
}

impl Constraints {
    /// Defaults for a scene: the scene's step ΔP as the largest pump step (a tenth of it as the
    /// smallest), its rate as the largest, holds from a tenth of its t_h to 100 t_h, a margin of
    /// 0.005 σn and 3× the error bound, no level above the target, and a safe final hold.
    pub fn for_scene(scene: &Scene, target_pa: f64) -> Constraints {
        let step = scene.step_pa();
        Constraints {
            target_pa,
            envelope: Envelope {
                max_pressure_pa: target_pa,
                max_rate_pa_s: scene.rate_pa_s,
                step_sizes: StepSizes::Range {
                    min_pa: 0.1 * step,
                    max_pa: step,
                },
                min_hold_s: 0.1 * scene.hold_s,
                max_hold_s: 100.0 * scene.hold_s,
            },
            min_margin_pa: 0.005 * scene.normal_stress_pa(),
            min_margin_bounds: CLIMB_FACTOR,
            hold_safe_forever: true,
            horizon_s: 600.0,
            tolerance_pa: 10.0,
        }
    }

    fn validate(&self) -> Result<(), PlanError> {
        let bad = |field, value, allowed| PlanError::Setting {
            field,
            value,
            allowed,
        };
        if !self.target_pa.is_finite() {
            return Err(bad("target_pa", self.target_pa, "a finite pressure in Pa"));
        }
        // A negative margin is allowed on purpose: it studies the edge (the plan may take the
        // centre past P_c by that much), and the CLI says so beside the plan.
        if !self.min_margin_pa.is_finite() {
            return Err(bad(
                "min_margin_pa",
                self.min_margin_pa,
                "a finite pressure in Pa (negative lets the centre pass P_c by that much)",
            ));
        }
        if !(self.min_margin_bounds.is_finite() && self.min_margin_bounds >= 0.0) {
            return Err(bad(
                "min_margin_bounds",
                self.min_margin_bounds,
                "a factor ≥ 0",
            ));
        }
        if !(self.horizon_s.is_finite() && self.horizon_s > 0.0) {
            return Err(bad("horizon_s", self.horizon_s, "a positive time in s"));
        }
        if !(self.tolerance_pa.is_finite() && self.tolerance_pa > 0.0) {
            return Err(bad(
                "tolerance_pa",
                self.tolerance_pa,
                "a positive pressure in Pa",
            ));
        }
        self.envelope.validate()?;
        Ok(())
    }
}

/// The strategies compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// Equal steps at the fastest allowed rate.
    ConstantRate,
    /// Slowing down as the margin shrinks (the rate falls to a quarter near the safe level).
    Tapered,
    /// Up to the target at the fastest rate, then withdraw to the highest safe level.
    Cyclic,
    /// Down to a safe level (or the target below the present level).
    Reduce,
    /// Stay at the present level.
    Hold,
}

impl Strategy {
    pub fn name(self) -> &'static str {
        match self {
            Strategy::ConstantRate => "constant-rate staircase",
            Strategy::Tapered => "tapered staircase",
            Strategy::Cyclic => "cyclic injection–withdrawal",
            Strategy::Reduce => "reduce",
            Strategy::Hold => "hold",
        }
    }
}

/// The advice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Action {
    Raise,
    Hold,
    Reduce,
    Stop,
}

impl Action {
    pub fn name(self) -> &'static str {
        match self {
            Action::Raise => "raise",
            Action::Hold => "hold",
            Action::Reduce => "reduce",
            Action::Stop => "stop",
        }
    }
}

/// Step times (s after now) and levels (Pa): P^b = level k from time k on, the last held.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct PlanSchedule {
    pub step_times_s: Vec<f64>,
    pub step_pressures_pa: Vec<f64>,
}

impl PlanSchedule {
    pub fn as_schedule(&self) -> crate::protocol::Schedule {
        crate::protocol::Schedule::Steps {
            times_s: self.step_times_s.clone(),
            pressures_pa: self.step_pressures_pa.clone(),
        }
    }
    pub fn last_time_s(&self) -> f64 {
        self.step_times_s.last().copied().unwrap_or(0.0)
    }
    pub fn final_pa(&self, now_pa: f64) -> f64 {
        self.step_pressures_pa.last().copied().unwrap_or(now_pa)
    }
    pub fn peak_pa(&self, now_pa: f64) -> f64 {
        self.step_pressures_pa
            .iter()
            .copied()
            .fold(now_pa, f64::max)
    }
}

/// One candidate, judged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Proposal {
    pub strategy: Strategy,
    pub schedule: PlanSchedule,
    /// Safe: its margin stays ≥ the required margin over the horizon and, where the final hold
    /// must be safe, forever.
    pub safe: bool,
    /// It reaches the target (within the smallest pump step).
    pub reaches_target: bool,
    /// When the target (or the final level) is first reached (s after now).
    pub time_to_target_s: Option<f64>,
    pub final_pa: f64,
    pub peak_pa: f64,
    /// Mean rate of its rise (Pa/s).
    pub equivalent_rate_pa_s: f64,
    /// Lower bound of its margin over the horizon, by the judge (Pa).
    pub min_margin_pa: f64,
    /// Lower bound of the margin now, by the judge (Pa).
    pub margin_now_pa: f64,
    /// What judged it: `level-bound` (exact: min_x P ≤ P^b), or a forecast rung's name.
    pub judged_by: String,
    /// The judge's error bound (Pa).
    pub error_bound_pa: f64,
    pub note: String,
}

/// The planner's answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    /// The target is reached safely.
    pub feasible: bool,
    pub action: Action,
    pub strategy: Strategy,
    pub judged_by: String,
    pub schedule: PlanSchedule,
    /// The smallest margin the chosen plan keeps (Pa).
    pub min_margin_pa: f64,
    /// The margin required (Pa): max(min_margin_pa, bounds × error bound).
    pub required_margin_pa: f64,
    pub time_to_target_s: Option<f64>,
    pub equivalent_rate_pa_s: f64,
    pub target_pa: f64,
    /// The highest level that is safe to hold forever, within the envelope (Pa).
    pub highest_safe_pa: f64,
    pub final_pa: f64,
    pub threshold_pa: f64,
    pub now_s: f64,
    pub now_pa: f64,
    /// eq:pfail: the smallest ramp rate whose centre lag lets P^b reach the target with the
    /// required margin, from an equilibrated start (Pa/s); None when the target is below the
    /// safe level (any rate is safe).
    pub min_rate_to_target_pa_s: Option<f64>,
    /// The centre lag at the envelope's largest rate, C = L² Ṗ (1 + 1/Kβ)/(8α) (Pa).
    pub lag_at_max_rate_pa: f64,
    pub reason: String,
    /// Every candidate compared, the chosen one first.
    pub proposals: Vec<Proposal>,
    pub compute_time_s: f64,
    /// The limits of the model's validity the plan crosses (a calibrated scene outside the
    /// conditions its runs covered); empty when within them.
    pub validity: Vec<crate::validity::Validity>,
}

/// Plans from `history` (None: the scene's equilibrated start at P^b_0).
///
/// ```no_run
/// use faultmargin::planner::{Constraints, plan};
/// let scene = faultmargin::scene::Scene::builtin_default();
/// let constraints = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
/// let p = plan(&scene, None, &constraints)?;
/// println!("{:?} by {}: keeps {:.1} Pa of margin", p.action, p.judged_by, p.min_margin_pa);
/// # Ok::<(), faultmargin::planner::PlanError>(())
/// ```
pub fn plan(
    scene: &Scene,
    history: Option<&MeasuredHistory>,
    constraints: &Constraints,
) -> Result<Plan, PlanError> {
    let started = Instant::now();
    constraints.validate()?;
    let (now_s, now_pa, noise_pa) = match history.and_then(|h| h.last().map(|l| (h, l))) {
        Some((h, (t, p))) => (t, p, h.noise_pa()),
        None => (0.0, scene.initial_pressure_pa(), 0.0),
    };
    let threshold = scene.threshold_pa();
    let env = &constraints.envelope;
    // The level bound's only uncertainty is the measured P^b.
    let level_error = NOISE_SIGMAS * noise_pa;
    // A negative margin asks, on purpose, for plans that pass P_c by that much (a study of the
    // edge): the error term does not lift it back to zero.
    let required = if constraints.min_margin_pa < 0.0 {
        constraints.min_margin_pa
    } else {
        constraints
            .min_margin_pa
            .max(constraints.min_margin_bounds * level_error)
    };
    let safe_level = (threshold - required).min(env.max_pressure_pa);
    let problem = crate::model::Problem::from_scene(scene);
    let diffusion_s = problem.length_m * problem.length_m / problem.diffusivity_m2_s;
    let lag_per_rate = problem.steady_lag_pa() / problem.rate_pa_s;
    let ctx = search::Context {
        min_spacing_s: env.min_hold_s.max(1e-6 * diffusion_s).max(1e-9),
        lag_per_rate_s: lag_per_rate,
        scene,
        history,
        constraints,
        now_pa,
        threshold_pa: threshold,
        required_margin_pa: required,
        level_error_pa: level_error,
        safe_level_pa: safe_level,
    };
    let mut proposals = search::propose(&ctx)?;
    // The boundary of the planner: nothing leaves it unchecked.
    let mut dropped = Vec::new();
    proposals.retain(|p| {
        match env.check(
            now_pa,
            &p.schedule.step_times_s,
            &p.schedule.step_pressures_pa,
        ) {
            Ok(()) => true,
            Err(e) => {
                dropped.push(format!("{} dropped: {e}", p.strategy.name()));
                false
            }
        }
    });
    search::rank(&mut proposals);
    let lag_at_max = lag_per_rate * env.max_rate_pa_s;
    let min_rate = (constraints.target_pa > safe_level)
        .then(|| (constraints.target_pa - threshold + required) / lag_per_rate);
    let chosen = proposals
        .first()
        .cloned()
        .unwrap_or_else(|| search::hold(&ctx));
    let action = search::action(&ctx, &chosen);
    let feasible = chosen.safe && chosen.reaches_target;
    let mut reason = search::explain(&ctx, &chosen, action, feasible, min_rate);
    for d in dropped {
        reason.push_str("; ");
        reason.push_str(&d);
    }
    Ok(Plan {
        feasible,
        action,
        strategy: chosen.strategy,
        judged_by: chosen.judged_by.clone(),
        schedule: chosen.schedule.clone(),
        min_margin_pa: chosen.min_margin_pa,
        required_margin_pa: required,
        time_to_target_s: chosen.time_to_target_s,
        equivalent_rate_pa_s: chosen.equivalent_rate_pa_s,
        target_pa: constraints.target_pa,
        highest_safe_pa: ctx.highest_safe_reachable_pa()?,
        final_pa: chosen.final_pa,
        threshold_pa: threshold,
        now_s,
        now_pa,
        min_rate_to_target_pa_s: min_rate,
        lag_at_max_rate_pa: lag_at_max,
        reason,
        proposals,
        compute_time_s: started.elapsed().as_secs_f64(),
        validity: crate::validity::check(
            &crate::model::Problem::from_scene(scene),
            f64::INFINITY,
            true,
            chosen.final_pa.max(now_pa),
            None,
        ),
    })
}
