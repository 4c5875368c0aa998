//! The forecast: from what the boundary pressure has done (a measured history) and will do (a
//! schedule), how far the fault is from failure now, over a horizon, and after a shut-in; which
//! rung answered, why, how sure it is, and what it cost.
//!
//! **Fidelity selection** ("model only what a scene needs"). The analytic rungs assume the
//! scene's own protocol at a constant rate from an equilibrated start and a uniform α; they
//! answer only then, cheapest first (closed form, then the exact series or staircase rung), and
//! only if their bound meets the tolerance *and* the smallest margin over the horizon is not
//! within [`CLIMB_FACTOR`] × the bound of zero (where the bound could flip the verdict). A measured
//! history, an explicit schedule or a tabulated α(x) go to the finite-difference rung.
//!
//! **The finite-difference forecast's error budget**, each term stated in the output:
//! - discretisation: the run repeated on a grid twice as fine in space and time; the fine run is
//!   reported and |coarse − fine| bounds its error (three times the asymptotic estimate of a
//!   second-order method); the grid is refined until this meets the tolerance;
//! - memory: only the last few diffusion times of a long history are integrated, from a uniform
//!   state; the initial error R decays at least as R (4/π) e^{−λ₁Δt}/(1 − e^{−8λ₁Δt});
//! - noise: 4σ of the sample noise σ (robustly estimated) reaching the layer through the boundary
//!   and, amplified by 1/(Kβ), through the moving-average sink;
//! - gaps: a gap over which P^b changed by ΔP hides when it changed; its effect is at most
//!   ΔP (1 + 1/(Kβ)) and decays like the memory term after the gap.
//!
//! Shut-in: with P^b held at its present value the sink stops once the moving average has caught
//! up, so the layer tends to P^b everywhere: the fault fails after shut-in exactly when P^b now
//! exceeds P_c. When it does, the finite-difference run gives the time.

use crate::model::fd::{self, BoundaryHistory, FdState, FiniteDifference, Grid, Stepping};
use crate::model::series::{SeriesRamp, Summed, ramp_pressure};
use crate::model::staircase::Staircase;
use crate::model::{ModelError, Problem, RungKind, rung};
use crate::protocol::{BoundaryPath, MeasuredHistory, Schedule};
use crate::scene::{ProtocolKind, Scene, StaircaseSink};
use crate::validity::{self, Validity};
use serde::Serialize;
use std::f64::consts::PI;
use std::time::Instant;
use thiserror::Error;

pub mod live;

/// Time steps per diffusion time on the fd rung's base grid (the first of its refinements).
pub(crate) const BASE_STEPS: usize = fd::BASE_STEPS;

/// Cells of the fd rung's base grid.
pub(crate) const BASE_CELLS: usize = 64;

/// How many times the fd forecast may double its grid before it gives up.
pub(crate) const MAX_REFINEMENTS: usize = 4;

/// Climb when the smallest margin is within this multiple of the error bound of zero.
pub const CLIMB_FACTOR: f64 = 3.0;

/// Noise reaches the output as at most this many standard deviations (a 4σ band).
pub const NOISE_SIGMAS: f64 = 4.0;

/// A gap is an interval longer than this multiple of the median sampling interval.
pub const GAP_FACTOR: f64 = 5.0;

/// A forecast that cannot be made.
#[derive(Debug, Error)]
pub enum ForecastError {
    #[error("{field} = {value}: {allowed}")]
    Setting {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(
        "the finite-difference forecast did not reach the tolerance {tolerance_pa:.3e} Pa after \
         {refinements} refinements (discretisation error {achieved_pa:.3e} Pa at {cells} cells); \
         raise --tolerance-pa"
    )]
    NotConverged {
        tolerance_pa: f64,
        achieved_pa: f64,
        refinements: usize,
        cells: usize,
    },
}

impl ForecastError {
    /// A setting out of range is bad input; a model that could not answer or a forecast that
    /// did not converge is a failure at run time.
    pub fn is_input_error(&self) -> bool {
        match self {
            ForecastError::Setting { .. } => true,
            ForecastError::Model(e) => e.is_input_error(),
            ForecastError::NotConverged { .. } => false,
        }
    }
}

/// What to forecast.
#[derive(Debug, Clone, PartialEq)]
pub struct ForecastRequest {
    /// The measured boundary pressure so far (excess Pa); None = the scene's equilibrated start.
    pub history: Option<MeasuredHistory>,
    /// What P^b does after now; None = the scene's own protocol (from t = 0 without a history,
    /// continued from the last sample at the scene's rate with one).
    pub schedule: Option<Schedule>,
    /// How far ahead to look (s).
    pub horizon_s: f64,
    /// The error the answer may carry (Pa).
    pub tolerance_pa: f64,
}

/// Where the error bound of a finite-difference forecast comes from (Pa).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ErrorBudget {
    pub discretisation_pa: f64,
    pub memory_pa: f64,
    pub noise_pa: f64,
    pub gaps_pa: f64,
    /// On a calibrated scene: how far the band's worst case, which the forecast reports, lies
    /// from the band's value (Pa). Not part of [`ErrorBudget::total_pa`]: the answer already
    /// is that worst case.
    pub parameters_pa: f64,
}

impl ErrorBudget {
    /// The numerical error bound: discretisation, memory, noise and gaps.
    pub fn total_pa(&self) -> f64 {
        self.discretisation_pa + self.memory_pa + self.noise_pa + self.gaps_pa
    }
}

/// The answer. Times are seconds after `now_s`; pressures are excess Pa.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Forecast {
    /// "Now": the last measured sample's time, or 0 at the scene's start (s).
    pub now_s: f64,
    pub boundary_pressure_pa: f64,
    /// P_c = σn − τ/μ (Pa).
    pub threshold_pa: f64,
    /// P_c − min_x P now (Pa; positive = stable).
    pub margin_pa: f64,
    /// The smallest margin over the horizon under the schedule (Pa), unclamped: negative when
    /// the fault fails within the horizon (how far past P_c the layer goes by its end; past
    /// the failure it is followed on a longer step, and the error bound covers the failure's
    /// time and pressure, not this figure).
    pub min_margin_pa: f64,
    pub horizon_s: f64,
    pub fails_within_horizon: bool,
    /// When the margin reaches zero, s after now (None: not within the horizon).
    pub t_fail_s: Option<f64>,
    /// P^b then (Pa).
    pub p_fail_pa: Option<f64>,
    /// Whether holding P^b at its present value from now on fails the fault (ever).
    pub shut_in_fails: bool,
    /// When, s after now.
    pub shut_in_t_fail_s: Option<f64>,
    /// The smallest margin after shut-in (Pa): its limit P_c − P^b when the fault holds.
    pub shut_in_min_margin_pa: f64,
    /// Fraction of the layer with P ≥ P_c now (–).
    pub fraction_above_threshold: f64,
    /// The rung that answered.
    pub model: RungKind,
    /// Bound on the error of every pressure above (Pa).
    pub error_bound_pa: f64,
    /// Bound on the error of `t_fail_s` (s); 0 when there is no failure.
    pub t_error_bound_s: f64,
    pub error_budget: ErrorBudget,
    /// Why this rung, and what the cheaper ones said.
    pub reason: String,
    /// Grid used by the finite-difference rung (cells, steps per diffusion time), if it answered.
    pub grid: Option<(usize, usize)>,
    pub compute_time_s: f64,
    /// The lowest pressure anywhere in the layer from now to the horizon and after shut-in
    /// (Pa): computed by the fd rung, a proven lower bound from the analytic rungs.
    pub lowest_pressure_pa: f64,
    /// The highest boundary pressure from now to the horizon (or the failure) (Pa).
    pub highest_pressure_pa: f64,
    /// The limits of the model's validity this forecast crosses; empty when within them.
    pub validity: Vec<Validity>,
}

/// Forecasts with the cheapest rung that meets the tolerance.
///
/// ```no_run
/// use faultmargin::forecast::{ForecastRequest, forecast};
/// let scene = faultmargin::scene::Scene::builtin_default();
/// let request = ForecastRequest { history: None, schedule: None, horizon_s: 300.0, tolerance_pa: 10.0 };
/// let f = forecast(&scene, &request)?;
/// println!("margin {:.1} Pa ± {:.1e} Pa, fails within 300 s: {}", f.margin_pa, f.error_bound_pa, f.fails_within_horizon);
/// # Ok::<(), faultmargin::forecast::ForecastError>(())
/// ```
pub fn forecast(scene: &Scene, request: &ForecastRequest) -> Result<Forecast, ForecastError> {
    let started = Instant::now();
    check_request(request)?;
    let problem = Problem::from_scene(scene);
    let mut reasons: Vec<String> = Vec::new();
    let analytic = if request.history.is_some() {
        reasons.push(
            "a measured history: the analytic rungs assume a constant-rate start from equilibrium"
                .into(),
        );
        false
    } else if request.schedule.is_some() {
        reasons
            .push("an explicit schedule: the analytic rungs know only the scene's protocol".into());
        false
    } else if problem.diffusivity_table.is_some() {
        reasons.push("α varies along the fault: the analytic rungs assume a uniform α".into());
        false
    } else {
        true
    };
    if analytic {
        for kind in analytic_ladder(&problem) {
            match analytic_forecast(&problem, kind, request) {
                Ok(f) => {
                    let near = verdict_uncertain(
                        f.margin_pa,
                        f.min_margin_pa,
                        f.t_fail_s,
                        f.t_error_bound_s,
                        f.error_bound_pa,
                        f.horizon_s,
                    );
                    if f.error_bound_pa <= request.tolerance_pa && !near {
                        reasons.push(format!(
                            "{}: bound {:.3e} Pa meets the tolerance {:.3e} Pa",
                            kind.name(),
                            f.error_bound_pa,
                            request.tolerance_pa
                        ));
                        return Ok(finish(f, reasons, started));
                    }
                    reasons.push(if near {
                        format!(
                            "{}: its verdict is within {CLIMB_FACTOR}× its bound ({:.3e} Pa, \
                             {:.3e} s) of flipping",
                            kind.name(),
                            f.error_bound_pa,
                            f.t_error_bound_s
                        )
                    } else {
                        format!(
                            "{}: bound {:.3e} Pa exceeds the tolerance {:.3e} Pa",
                            kind.name(),
                            f.error_bound_pa,
                            request.tolerance_pa
                        )
                    });
                }
                Err(e) => reasons.push(format!("{}: {e}", kind.name())),
            }
        }
    }
    let f = fd_forecast(scene, &problem, request)?;
    reasons.push(format!(
        "fd: {} cells, discretisation {:.3e} Pa",
        f.grid.map(|g| g.0).unwrap_or(0),
        f.error_budget.discretisation_pa
    ));
    Ok(finish(f, reasons, started))
}

/// The horizon and tolerance must be positive numbers.
fn check_request(request: &ForecastRequest) -> Result<(), ForecastError> {
    if !(request.horizon_s.is_finite() && request.horizon_s > 0.0) {
        return Err(ForecastError::Setting {
            field: "horizon_s",
            value: request.horizon_s,
            allowed: "a positive number of seconds",
        });
    }
    if !(request.tolerance_pa.is_finite() && request.tolerance_pa > 0.0) {
        return Err(ForecastError::Setting {
            field: "tolerance_pa",
            value: request.tolerance_pa,
            allowed: "a positive pressure in Pa",
        });
    }
    Ok(())
}

/// Whether the error bound could flip a verdict: the margin now near zero, a failure near the
/// horizon's end, or no failure but a smallest margin near zero.
fn verdict_uncertain(
    margin_pa: f64,
    min_margin_pa: f64,
    t_fail_s: Option<f64>,
    t_error_bound_s: f64,
    error_bound_pa: f64,
    horizon_s: f64,
) -> bool {
    let band = CLIMB_FACTOR * error_bound_pa;
    margin_pa.abs() < band
        || match t_fail_s {
            Some(t) => t + CLIMB_FACTOR * t_error_bound_s > horizon_s,
            None => min_margin_pa < band,
        }
}

fn finish(mut f: Forecast, reasons: Vec<String>, started: Instant) -> Forecast {
    f.reason = reasons.join("; ");
    f.compute_time_s = started.elapsed().as_secs_f64();
    f
}

/// The analytic rungs that can answer the scene's protocol, cheapest first.
fn analytic_ladder(p: &Problem) -> Vec<RungKind> {
    if !p.staircase {
        vec![RungKind::ClosedForm, RungKind::Series]
    } else if p.sink == StaircaseSink::Uniform {
        // The closed form is a ramp proxy: with the uniform sink the staircase's centre lies
        // between the ramp's and the ramp's + ΔP (comparison principle), so it can still answer
        // a loose tolerance.
        vec![RungKind::ClosedForm, RungKind::Staircase]
    } else {
        vec![RungKind::Staircase]
    }
}

/// The centre pressure at `t_s` under the scene's protocol, with a bound, by the given rung.
fn analytic_centre_pa(p: &Problem, kind: RungKind, t_s: f64) -> Result<Summed, ModelError> {
    let centre = 0.5 * p.length_m;
    match kind {
        RungKind::ClosedForm => {
            // eq:pfail's profile: the boundary minus the steady lag; the dropped modes sum to at
            // most A Σ_odd n⁻³ e^{−n²λt} ≤ A (7ζ(3)/8) e^{−λt}.
            let ramp = p.initial_pressure_pa + p.rate_pa_s * t_s - p.steady_lag_pa();
            let bound = p.mode_amplitude_pa() * 1.051_800 * (-p.lambda_1_s() * t_s).exp();
            // The staircase's centre lies in [ramp + lo, ramp + hi] (`Staircase::
            // lead_over_ramp_pa`): the band's middle, with its half-width added to the bound.
            let (lo, hi) = if p.staircase {
                Staircase::lead_over_ramp_pa(p)
            } else {
                (0.0, 0.0)
            };
            Ok(Summed {
                value: ramp + 0.5 * (lo + hi),
                error_bound: bound + 0.5 * (hi - lo),
                terms: 0,
            })
        }
        RungKind::Series => ramp_pressure(p, &SeriesRamp::default(), centre, t_s),
        // Where the modes would run to millions (the L²/α of a tight clay), a bound answers.
        RungKind::Staircase => Staircase::default().centre_pa(p, t_s),
        other => Err(ModelError::NotApplicable {
            rung: other.name(),
            reason: "not an analytic forecast rung".into(),
        }),
    }
}

fn analytic_forecast(
    p: &Problem,
    kind: RungKind,
    request: &ForecastRequest,
) -> Result<Forecast, ModelError> {
    let horizon = request.horizon_s;
    // The centre never exceeds the boundary (maximum principle), so no failure can come before
    // the boundary reaches P_c: past the horizon, the failure search (whose work grows with the
    // time to failure, hours of holds for a clay gouge) is not needed to answer "not within it".
    let boundary_reaches_pc_s = if p.staircase {
        ((p.threshold_pa - p.initial_pressure_pa) / p.step_pa - 1.0)
            .ceil()
            .max(0.0)
            * p.hold_s
    } else {
        (p.threshold_pa - p.initial_pressure_pa) / p.rate_pa_s
    };
    let prediction = if boundary_reaches_pc_s > horizon {
        None
    } else if kind == RungKind::Staircase {
        // Its search walks hold by hold: only those within the horizon matter here.
        Staircase::default().predict_within(p, horizon)?
    } else {
        Some(rung(kind).predict(p)?)
    };
    let Some(prediction) = prediction else {
        return no_failure_within_horizon(p, kind, request);
    };
    let (mut p_bound, mut t_bound) = (prediction.error_bound_pa, prediction.t_error_bound_s);
    let (mut p_fail, t_fail) = (prediction.p_fail_pa, prediction.t_fail_s);
    if kind == RungKind::ClosedForm && p.staircase {
        // The staircase fails between the ramp's crossings of P_c − ΔP and P_c (see
        // analytic_ladder), at a boundary pressure within ΔP of the ramp's.
        p_bound += p.step_pa;
        t_bound += p.hold_s;
        p_fail = p_fail.max(p.initial_pressure_pa + p.step_pa);
    }
    analytic_answer(
        p,
        kind,
        request,
        fails_at(t_fail, p_fail, t_bound, horizon),
        p_bound,
    )
}

/// (failure time, boundary pressure then, time bound) when it falls within `horizon_s`.
fn fails_at(t_fail: f64, p_fail: f64, t_bound: f64, horizon_s: f64) -> Option<(f64, f64, f64)> {
    (t_fail <= horizon_s).then_some((t_fail, p_fail, t_bound))
}

/// The analytic forecast when the boundary cannot reach P_c within the horizon: no failure
/// search, the margins from the centre at the horizon.
fn no_failure_within_horizon(
    p: &Problem,
    kind: RungKind,
    request: &ForecastRequest,
) -> Result<Forecast, ModelError> {
    analytic_answer(p, kind, request, None, 0.0)
}

/// The analytic forecast from the failure (if within the horizon) and its pressure bound.
fn analytic_answer(
    p: &Problem,
    kind: RungKind,
    request: &ForecastRequest,
    failure: Option<(f64, f64, f64)>,
    p_bound: f64,
) -> Result<Forecast, ModelError> {
    let horizon = request.horizon_s;
    let centre = analytic_centre_pa(p, kind, horizon)?;
    let fails = failure.is_some();
    // Under the impulsive sink each step drops the centre at once and it recovers through the
    // hold, so the highest centre before the horizon may be the one just before the last step.
    let completed = (horizon / p.hold_s).floor();
    let before_last_step = if p.staircase && p.sink == StaircaseSink::Impulsive && completed >= 1.0
    {
        let t = completed * p.hold_s - 1e-6 * p.hold_s;
        Some(analytic_centre_pa(p, kind, t)?.value)
    } else {
        None
    };
    let highest_centre_pa = before_last_step.map_or(centre.value, |c| c.max(centre.value));
    // Unclamped: past a failure the centre is above P_c and the margin negative.
    let min_margin =
        (p.threshold_pa - highest_centre_pa).min(p.threshold_pa - p.initial_pressure_pa);
    let boundary_now = if p.staircase {
        // At t = 0 the first step is applied.
        p.initial_pressure_pa + p.step_pa
    } else {
        p.initial_pressure_pa
    };
    let shut_in_fails = boundary_now > p.threshold_pa;
    let until_s = failure.map_or(horizon, |f| f.0.min(horizon));
    let highest_pa = if p.staircase {
        Staircase::boundary_pressure_pa(p, until_s)
    } else {
        p.initial_pressure_pa + p.rate_pa_s * until_s
    };
    let lowest_pa = analytic_lowest_pressure_pa(p, until_s);
    let validity = validity::check(p, lowest_pa, true, highest_pa, failure.map(|f| f.1));
    Ok(Forecast {
        now_s: 0.0,
        boundary_pressure_pa: boundary_now,
        threshold_pa: p.threshold_pa,
        margin_pa: p.threshold_pa - p.initial_pressure_pa,
        min_margin_pa: min_margin,
        horizon_s: horizon,
        fails_within_horizon: fails,
        t_fail_s: failure.map(|f| f.0),
        p_fail_pa: failure.map(|f| f.1),
        shut_in_fails,
        shut_in_t_fail_s: None,
        shut_in_min_margin_pa: p.threshold_pa - boundary_now,
        fraction_above_threshold: 0.0,
        model: kind,
        error_bound_pa: p_bound.max(centre.error_bound),
        t_error_bound_s: failure.map_or(0.0, |f| f.2),
        error_budget: ErrorBudget {
            discretisation_pa: p_bound.max(centre.error_bound),
            ..Default::default()
        },
        reason: String::new(),
        grid: None,
        compute_time_s: 0.0,
        lowest_pressure_pa: lowest_pa,
        highest_pressure_pa: highest_pa,
        validity,
    })
}

/// A lower bound on the pressure anywhere in the layer up to `until_s` under the scene's
/// protocol (Pa). The boundary only raises the layer above P0 (comparison principle), so only
/// the dilative sink lowers it: its deficit at the centre, the least pressurised point, is
/// (Ṗ/Kβ) ∫₀ᵗ G for the ramp and the uniform sink, where G ≤ 1 is one step's remaining deficit
/// and ∫₀^∞ G = L²/(8α); the impulsive sink's is (ΔP/Kβ) Σ_j G(τ + j t_h), within one term of
/// that integral over t_h.
fn analytic_lowest_pressure_pa(p: &Problem, until_s: f64) -> f64 {
    let exposure_s = until_s.min(p.length_m * p.length_m / (8.0 * p.diffusivity_m2_s));
    let sink_pa = if p.staircase && p.sink == StaircaseSink::Impulsive {
        p.step_pa / p.k_beta * (exposure_s / p.hold_s + 1.0)
    } else {
        p.rate_pa_s / p.k_beta * exposure_s
    };
    p.initial_pressure_pa - sink_pa
}

/// The schedule P^b follows after now under `request`: its own, or the scene's protocol (the
/// first step one hold after the last measured sample, or at the scene's start).
pub fn schedule_after_now(scene: &Scene, request: &ForecastRequest) -> Schedule {
    request.schedule.clone().unwrap_or_else(|| {
        let first_step_s = if request.history.is_some() {
            scene.hold_s
        } else {
            0.0
        };
        protocol_schedule(scene, first_step_s)
    })
}

/// The scene's protocol as a schedule from an equilibrated start at `now`.
pub(crate) fn protocol_schedule(scene: &Scene, first_step_s: f64) -> Schedule {
    match scene.file.injection.protocol {
        ProtocolKind::Ramp => Schedule::Ramp {
            rate_pa_s: scene.rate_pa_s,
        },
        ProtocolKind::Staircase => Schedule::Staircase {
            step_pa: scene.file.injection.step_pa,
            hold_s: scene.hold_s,
            first_step_s,
        },
    }
}

/// What one grid's run found.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RunResult {
    margin_pa: f64,
    fraction_above: f64,
    min_margin_pa: f64,
    fail: Option<(f64, f64)>,
    shut_in_min_margin_pa: f64,
    shut_in_fail_s: Option<f64>,
    /// The pressure range the layer went through, now to the horizon and after shut-in (Pa).
    range: PressureRange,
}

/// The lowest pressure anywhere in the layer and the highest at its boundary over a run (Pa).
#[derive(Debug, Clone, Copy, PartialEq)]
struct PressureRange {
    lowest_pa: f64,
    highest_pa: f64,
}

impl PressureRange {
    fn of(state: &FdState, boundary_pa: f64) -> PressureRange {
        PressureRange {
            lowest_pa: min_pressure(state, boundary_pa),
            highest_pa: boundary_pa,
        }
    }

    fn widen(&mut self, other: PressureRange) {
        self.lowest_pa = self.lowest_pa.min(other.lowest_pa);
        self.highest_pa = self.highest_pa.max(other.highest_pa);
    }
}

/// What [`scan`] saw.
struct Scanned {
    min_margin_pa: f64,
    fail: Option<(f64, f64)>,
    range: PressureRange,
}

/// Minimum over the interior nodes (the boundary is never below its neighbours' minimum for a
/// boundary-driven layer, but include it for safety).
fn min_pressure(state: &FdState, boundary_pa: f64) -> f64 {
    state
        .interior_pa
        .iter()
        .copied()
        .fold(boundary_pa, f64::min)
}

/// Fraction of [0, L] where the piecewise-linear profile is ≥ `threshold`.
fn fraction_above(state: &FdState, boundary_pa: f64, threshold: f64) -> f64 {
    let n = state.interior_pa.len() + 1;
    let node = |i: usize| {
        if i == 0 || i == n {
            boundary_pa
        } else {
            state.interior_pa[i - 1]
        }
    };
    let mut above = 0.0;
    for i in 0..n {
        let (a, b) = (node(i) - threshold, node(i + 1) - threshold);
        above += if a >= 0.0 && b >= 0.0 {
            1.0
        } else if a < 0.0 && b < 0.0 {
            0.0
        } else {
            a.max(b) / (a - b).abs()
        };
    }
    above / n as f64
}

/// How much longer the solver step is past a failure, where only the smallest margin is still
/// wanted (see [`scan`]).
const POST_FAILURE_STEP_FACTOR: f64 = 8.0;

/// Runs `path` from `state` to `t_end_s`, returning the smallest margin over the whole span
/// (negative past a failure), the first crossing (time, boundary pressure) and the pressures
/// passed through up to it.
fn scan(
    solver: &FiniteDifference,
    grid: &Grid,
    path: &BoundaryPath,
    stepping: Stepping,
    state: &mut FdState,
    t_end_s: f64,
    threshold: f64,
) -> Scanned {
    let b0 = path.pressure_pa(state.t_s);
    let m0 = threshold - min_pressure(state, b0);
    let mut min_margin = m0;
    // A step exactly at the start (the scene's first step at t = 0) is not a jump the solver
    // sees; apply its impulsive drop here.
    let drop = path.interior_drop_at_jump_pa(state.t_s);
    if drop != 0.0 {
        state.interior_pa.iter_mut().for_each(|u| *u -= drop);
    }
    let mut range = PressureRange::of(state, b0);
    let fail = if m0 <= 0.0 {
        Some((state.t_s, b0))
    } else {
        solver
            .first_crossing(grid, path, stepping, state, t_end_s, threshold, |s, b| {
                min_margin = min_margin.min(threshold - min_pressure(s, b));
                range.widen(PressureRange::of(s, b));
            })
            .map(|t| (t, path.pressure_left_pa(t)))
    };
    if fail.is_some() {
        min_margin = min_margin.min(0.0);
        // The smallest margin is reported unclamped (negative = beyond failure): follow the
        // layer on to the end, with a threshold no pressure reaches. Past the failure the
        // figure says how far beyond P_c the layer goes, not when: a step
        // POST_FAILURE_STEP_FACTOR times longer (Crank–Nicolson is stable at any step, and
        // every jump is still landed on) keeps that cheap on long horizons.
        let coarse = Stepping {
            dt_s: stepping.dt_s * POST_FAILURE_STEP_FACTOR,
            ..stepping
        };
        solver.first_crossing(grid, path, coarse, state, t_end_s, f64::INFINITY, |s, b| {
            min_margin = min_margin.min(threshold - min_pressure(s, b));
        });
    }
    Scanned {
        min_margin_pa: min_margin,
        fail,
        range,
    }
}

fn fd_forecast(
    scene: &Scene,
    p: &Problem,
    request: &ForecastRequest,
) -> Result<Forecast, ForecastError> {
    // Without a history: the scene's equilibrated start, its protocol from now.
    let schedule = schedule_after_now(scene, request);
    let history = match &request.history {
        Some(h) => h.clone(),
        None => MeasuredHistory::new(vec![0.0], vec![p.initial_pressure_pa], "scene start")
            .map_err(|e| ModelError::NotApplicable {
                rung: "fd",
                reason: e.to_string(),
            })?,
    };
    let stats = HistoryStats::of(&history, p.k_beta);
    let plan = FdPlan::new(scene, p, request, &history, &stats, schedule);

    // Memory: integrate only the last stretch of a long history, from a uniform state whose
    // error is at most the range of pressures the layer can have seen.
    let mut t_start = history.times_s()[0];
    let mut memory_pa = 0.0;
    if plan.range_pa > 0.0 {
        let age = plan.memory_age_s();
        if plan.now_s - age > t_start {
            t_start = plan.now_s - age;
            memory_pa = plan.memory_error_pa(age);
        }
    }
    plan.refine(&mut |plan, grid, solver, dt| {
        let mut state = FdState {
            t_s: t_start,
            interior_pa: vec![plan.path.pressure_pa(t_start); solver.cells - 1],
        };
        if t_start < plan.now_s {
            solver.run(grid, &plan.path, dt, &mut state, plan.now_s, |_, _| true);
        }
        (state, memory_pa)
    })
}

/// An fd forecast but for the layer's state now: the boundary path past and future, the error
/// terms that do not depend on the grid, and the time steps. [`FdPlan::refine`] takes the state
/// now from a closure, so a one-off forecast integrates the history and the live forecaster
/// (`forecast::live`) hands over the states it keeps.
pub(crate) struct FdPlan<'a> {
    p: &'a Problem,
    horizon_s: f64,
    tolerance_pa: f64,
    pub(crate) path: BoundaryPath,
    shut_in: BoundaryPath,
    pub(crate) now_s: f64,
    b_now_pa: f64,
    k_beta: f64,
    window_s: f64,
    lambda_min_per_s: f64,
    diffusion_time_s: f64,
    /// The range of pressures the layer can have seen, sink included (Pa).
    range_pa: f64,
    memory_target_pa: f64,
    noise_pa: f64,
    gaps_pa: f64,
    staircase_hold_s: Option<f64>,
}

/// The layer's state now on a grid: (plan, grid, solver, past time step) → the state at
/// `now_s` and the error it carries from having started from a uniform state (Pa).
pub(crate) type StateAtNow<'s> =
    dyn FnMut(&FdPlan<'_>, &Grid, &FiniteDifference, f64) -> (FdState, f64) + 's;

/// What the fd forecast's error budget reads from a measured history.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HistoryStats {
    /// Robust estimate of the sensor noise σ (Pa).
    pub noise_sigma_pa: f64,
    /// Median sampling interval (s).
    pub median_interval_s: f64,
    /// Gaps as (start s, end s, |ΔP| Pa).
    pub gaps: Vec<(f64, f64, f64)>,
    /// Range of pressures plus total variation through the sink (Pa): what the layer can have
    /// seen, which bounds the error of starting from a uniform state.
    pub range_pa: f64,
}

impl HistoryStats {
    pub(crate) fn of(history: &MeasuredHistory, k_beta: f64) -> HistoryStats {
        HistoryStats {
            noise_sigma_pa: history.noise_pa(),
            median_interval_s: history.median_interval_s(),
            gaps: history.gaps(GAP_FACTOR),
            range_pa: pressure_range_pa(history.pressures_pa(), k_beta),
        }
    }
}

/// (max − min) + total variation / Kβ of a pressure series (Pa).
pub(crate) fn pressure_range_pa(pressures_pa: &[f64], k_beta: f64) -> f64 {
    let (lo, hi) = pressures_pa
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let tv: f64 = pressures_pa.windows(2).map(|w| (w[1] - w[0]).abs()).sum();
    (hi - lo) + tv / k_beta
}

impl<'a> FdPlan<'a> {
    /// A plan for the boundary path `history` then `schedule`; `stats` are the history's (or,
    /// live, those of the kept samples while `history` is only the stretch the sink needs).
    pub(crate) fn new(
        scene: &Scene,
        p: &'a Problem,
        request: &ForecastRequest,
        history: &MeasuredHistory,
        stats: &HistoryStats,
        schedule: Schedule,
    ) -> FdPlan<'a> {
        let k_beta = p.k_beta;
        let window_s = scene.sink_smoothing_s;
        let sigma = stats.noise_sigma_pa;
        let path = BoundaryPath::new(history, schedule, k_beta, window_s)
            .landing_on_changes_over(landing_threshold_pa(request.tolerance_pa, sigma));
        let shut_in = path.with_schedule(Schedule::Hold);
        let now_s = path.now_s();
        let b_now_pa = path.now_pa();
        let (alpha_min, alpha_max) = diffusivity_range(p);
        let mut plan = FdPlan {
            p,
            horizon_s: request.horizon_s,
            tolerance_pa: request.tolerance_pa,
            staircase_hold_s: aligned_hold_s(path.schedule()),
            path,
            shut_in,
            now_s,
            b_now_pa,
            k_beta,
            window_s,
            lambda_min_per_s: alpha_min * (PI / p.length_m).powi(2),
            diffusion_time_s: p.length_m * p.length_m / alpha_max,
            range_pa: stats.range_pa,
            memory_target_pa: 1e-3 * request.tolerance_pa,
            noise_pa: 0.0,
            gaps_pa: 0.0,
        };
        // Noise and gaps: what discretisation cannot remove.
        let dt_sample = stats.median_interval_s;
        plan.noise_pa = if sigma > 0.0 {
            let through_sink = (dt_sample / window_s.max(dt_sample)).sqrt();
            NOISE_SIGMAS * sigma * (1.0 + (1.0 + through_sink) / k_beta)
        } else {
            0.0
        };
        plan.gaps_pa = stats
            .gaps
            .iter()
            .map(|&(_, end, dp)| dp * (1.0 + 1.0 / k_beta) * plan.decay(now_s - end))
            .fold(0.0, |a, b| a + b);
        plan
    }

    /// Bound on the relative remainder of a disturbance `age_s` old (the slowest mode's decay).
    fn decay(&self, age_s: f64) -> f64 {
        if age_s <= 0.0 {
            return 1.0;
        }
        let x = self.lambda_min_per_s * age_s;
        (4.0 / PI * (-x).exp() / (1.0 - (-8.0 * x).exp())).min(1.0)
    }

    /// How much history to integrate so that starting from a uniform state leaves an error under
    /// the memory target: the smallest age whose decay brings the range under it, at least two
    /// diffusion times, plus the sink's window.
    pub(crate) fn memory_age_s(&self) -> f64 {
        let age = ((4.0 / PI) * self.range_pa / self.memory_target_pa)
            .ln()
            .max(1.0)
            / self.lambda_min_per_s;
        age.max(2.0 * self.diffusion_time_s) + self.window_s
    }

    /// The error of having started `age_s` ago from a uniform state (Pa).
    pub(crate) fn memory_error_pa(&self, age_s: f64) -> f64 {
        self.memory_error_with_range_pa(self.range_pa, age_s)
    }

    /// As [`FdPlan::memory_error_pa`] for pressures that ranged over `range_pa` (sink included).
    pub(crate) fn memory_error_with_range_pa(&self, range_pa: f64, age_s: f64) -> f64 {
        range_pa * self.decay(age_s - self.window_s)
    }

    /// Time step for `steps` per diffusion time (BASE_STEPS on the base grid); under a staircase
    /// schedule a whole number of steps per hold, at least fd::MIN_STEPS_PER_HOLD on the base
    /// grid, so every step lands on the jumps and refinement halves every step (see fd.rs).
    pub(crate) fn time_step_s(&self, steps: usize) -> f64 {
        time_step_s(self.diffusion_time_s, self.staircase_hold_s, steps)
    }

    /// Refuses a grid whose estimated work (cell-steps over the horizon, the shut-in scan if
    /// it runs, and the memory stretch before now) is past [`crate::model::MAX_FD_CELL_STEPS`].
    fn check_work(&self, cells: usize, steps: usize) -> Result<(), ForecastError> {
        let dt = self.time_step_s(steps);
        let span_s =
            2.0 * self.horizon_s + self.memory_age_s().min(self.now_s - self.path.start_s());
        let per_step = match self.staircase_hold_s {
            // Between jumps closer than its window the solver cuts the interval into a fixed
            // number of steps (fd::per_close_interval), whatever dt.
            Some(hold) => {
                let base = self.diffusion_time_s / BASE_STEPS as f64;
                (fd::per_close_interval(base, dt) as f64).max(hold / dt) * dt / hold
            }
            None => 1.0,
        };
        let work = cells as f64 * span_s / dt * per_step;
        if work <= crate::model::MAX_FD_CELL_STEPS {
            Ok(())
        } else {
            Err(crate::model::over_work_bound(
                "fd",
                work,
                crate::model::MAX_FD_CELL_STEPS,
                &format!("cell-steps on the {cells}-cell grid"),
                "raise --tolerance-pa, shorten --horizon, or forecast the scene's own protocol \
                 without a history (the analytic rungs)",
            )
            .into())
        }
    }

    /// One grid's forecast from its state now.
    fn run_grid(&self, grid: &Grid, solver: &FiniteDifference, state: FdState) -> RunResult {
        let threshold = self.p.threshold_pa;
        let (now, b_now) = (self.now_s, self.b_now_pa);
        // One span for every level of refinement, so each refines the substeps too.
        let stepping = Stepping {
            dt_s: self.time_step_s(solver.steps_per_diffusion_time),
            jump_resolve_s: fd::CROSSING_JUMP_STEPS as f64 * self.time_step_s(BASE_STEPS),
        };
        let margin = threshold - min_pressure(&state, b_now);
        let fraction = fraction_above(&state, b_now, threshold);
        let mut future = state.clone();
        let mut range = PressureRange::of(&state, b_now);
        let horizon = scan(
            solver,
            grid,
            &self.path,
            stepping,
            &mut future,
            now + self.horizon_s,
            threshold,
        );
        range.widen(horizon.range);
        // After shut-in the layer tends to P^b now. The least-pressurised point can pass P_c
        // only if P^b does, or if a falling moving average (compaction) still acts as a source:
        // otherwise the verdict is "holds" with the limit P_c − P^b, and no run is needed.
        let source_pa = (self.shut_in.smoothed_pa(now, false) - b_now).max(0.0) / self.k_beta;
        let (shut_min, shut_fail) = if b_now + source_pa < threshold - self.tolerance_pa {
            (threshold - b_now, None)
        } else {
            let mut held = state;
            // Run until it fails, or long enough that the remaining transient is below the
            // memory target.
            let settle = (((4.0 / PI) * (self.range_pa + (b_now - threshold).abs() + source_pa)
                / self.memory_target_pa)
                .ln()
                .max(1.0)
                / self.lambda_min_per_s)
                .max(self.horizon_s)
                + self.window_s;
            let held = scan(
                solver,
                grid,
                &self.shut_in,
                stepping,
                &mut held,
                now + settle,
                threshold,
            );
            range.widen(held.range);
            (held.min_margin_pa, held.fail)
        };
        RunResult {
            margin_pa: margin,
            fraction_above: fraction,
            min_margin_pa: horizon.min_margin_pa,
            fail: horizon.fail,
            shut_in_min_margin_pa: shut_min.min(threshold - b_now),
            shut_in_fail_s: shut_fail.map(|(t, _)| t),
            range,
        }
    }

    /// Refines the grid (cells and steps doubled each time, from 64 cells and BASE_STEPS) until
    /// the coarse–fine difference meets the tolerance; the fine run answers.
    pub(crate) fn refine(
        &self,
        state_at_now: &mut StateAtNow<'_>,
    ) -> Result<Forecast, ForecastError> {
        let p = self.p;
        let (now, b_now, threshold) = (self.now_s, self.b_now_pa, p.threshold_pa);
        let mut run_grid = |cells: usize, steps: usize| -> (RunResult, f64) {
            let grid = Grid::new(p.length_m, cells, |x| p.diffusivity_at_m2_s(x));
            let solver = FiniteDifference {
                cells,
                steps_per_diffusion_time: steps,
            };
            let (state, memory_pa) = state_at_now(self, &grid, &solver, self.time_step_s(steps));
            (self.run_grid(&grid, &solver, state), memory_pa)
        };
        let (mut cells, mut steps) = (BASE_CELLS, BASE_STEPS);
        let max_refinements = MAX_REFINEMENTS;
        let mut refinements = 0;
        self.check_work(cells, steps)?;
        let (mut coarse, mut coarse_memory_pa) = run_grid(cells, steps);
        loop {
            self.check_work(2 * cells, 2 * steps)?;
            let (fine, fine_memory_pa) = run_grid(2 * cells, 2 * steps);
            let memory_pa = coarse_memory_pa.max(fine_memory_pa);
            let d = |a: f64, b: f64| (a - b).abs();
            let mut disc = d(coarse.margin_pa, fine.margin_pa)
                .max(d(coarse.shut_in_min_margin_pa, fine.shut_in_min_margin_pa));
            if coarse.fail.is_none() && fine.fail.is_none() {
                // With a failure the smallest margin is 0 by definition; the failure pressure and
                // time carry the error instead.
                disc = disc.max(d(coarse.min_margin_pa, fine.min_margin_pa));
            }
            let mut t_err = 0.0;
            match (coarse.fail, fine.fail) {
                (Some((tc, pc)), Some((tf, pf))) => {
                    disc = disc.max(d(pc, pf));
                    t_err = d(tc, tf);
                }
                (None, None) => {}
                // The grids disagree on whether the fault fails within the horizon.
                _ => disc = disc.max(coarse.min_margin_pa.abs().max(fine.min_margin_pa.abs())),
            }
            if let (Some(a), Some(b)) = (coarse.shut_in_fail_s, fine.shut_in_fail_s) {
                t_err = t_err.max(d(a, b));
            }
            let budget = ErrorBudget {
                discretisation_pa: disc,
                memory_pa,
                noise_pa: self.noise_pa,
                gaps_pa: self.gaps_pa,
                parameters_pa: 0.0,
            };
            let near = verdict_uncertain(
                fine.margin_pa,
                fine.min_margin_pa,
                fine.fail.map(|(t, _)| t - now),
                t_err,
                budget.total_pa(),
                self.horizon_s,
            );
            // Refining helps only while discretisation is a sizeable part of the budget.
            let done = disc <= self.tolerance_pa && (!near || disc <= 0.1 * budget.total_pa());
            if done || refinements == max_refinements {
                if disc > self.tolerance_pa {
                    return Err(ForecastError::NotConverged {
                        tolerance_pa: self.tolerance_pa,
                        achieved_pa: disc,
                        refinements,
                        cells: 2 * cells,
                    });
                }
                let fail = fine.fail;
                let validity = validity::check(
                    p,
                    fine.range.lowest_pa,
                    false,
                    fine.range.highest_pa,
                    fail.map(|(_, p_fail)| p_fail),
                );
                return Ok(Forecast {
                    now_s: now,
                    boundary_pressure_pa: b_now,
                    threshold_pa: threshold,
                    margin_pa: fine.margin_pa,
                    min_margin_pa: fine.min_margin_pa,
                    horizon_s: self.horizon_s,
                    fails_within_horizon: fail.is_some(),
                    t_fail_s: fail.map(|(t, _)| t - now),
                    p_fail_pa: fail.map(|(_, p)| p),
                    shut_in_fails: b_now > threshold || fine.shut_in_fail_s.is_some(),
                    shut_in_t_fail_s: fine.shut_in_fail_s.map(|t| t - now),
                    shut_in_min_margin_pa: fine.shut_in_min_margin_pa,
                    fraction_above_threshold: fine.fraction_above,
                    model: RungKind::Fd,
                    error_bound_pa: budget.total_pa(),
                    t_error_bound_s: t_err,
                    error_budget: budget,
                    reason: String::new(),
                    grid: Some((2 * cells, 2 * steps)),
                    compute_time_s: 0.0,
                    lowest_pressure_pa: fine.range.lowest_pa,
                    highest_pressure_pa: fine.range.highest_pa,
                    validity,
                });
            }
            coarse = fine;
            coarse_memory_pa = fine_memory_pa;
            cells *= 2;
            steps *= 2;
            refinements += 1;
        }
    }
}

/// A measured kink (second difference, for even sampling) larger than this is a step the fd
/// solver lands on (`BoundaryPath::landing_on_changes_over`): above the tolerance, and twice the
/// 4σ band of the second difference of pure noise (whose standard deviation is √6 σ): 8 of its
/// standard deviations, which Gaussian noise exceeds about once in 10¹⁵ samples.
pub(crate) fn landing_threshold_pa(tolerance_pa: f64, noise_sigma_pa: f64) -> f64 {
    tolerance_pa.max(2.0 * NOISE_SIGMAS * 6f64.sqrt() * noise_sigma_pa)
}

/// (α_min, α_max) over the layer (m²/s), sampled at 65 points.
fn diffusivity_range(p: &Problem) -> (f64, f64) {
    (0..=64)
        .map(|i| p.diffusivity_at_m2_s(p.length_m * i as f64 / 64.0))
        .fold((f64::INFINITY, 0.0), |(lo, hi), a| (lo.min(a), hi.max(a)))
}

/// The hold of a staircase whose steps fall on whole holds from now (the fd time step is then
/// cut to a whole number of steps per hold), else None.
pub(crate) fn aligned_hold_s(schedule: &Schedule) -> Option<f64> {
    match schedule {
        Schedule::Staircase {
            hold_s,
            first_step_s,
            ..
        } if (first_step_s / hold_s).fract() == 0.0 => Some(*hold_s),
        _ => None,
    }
}

/// The fd time step for `steps` per diffusion time, whole steps per staircase hold if any.
pub(crate) fn time_step_s(
    diffusion_time_s: f64,
    staircase_hold_s: Option<f64>,
    steps: usize,
) -> f64 {
    let dt = diffusion_time_s / steps as f64;
    match staircase_hold_s {
        Some(hold) => {
            let min_per_hold = fd::MIN_STEPS_PER_HOLD * steps / BASE_STEPS;
            hold / ((hold / dt).ceil() as usize).max(min_per_hold.max(1)) as f64
        }
        None => dt,
    }
}
