//! Rung 3: the exact solution of `eq:diffusion_sink` for a constant-rate ramp from an
//! equilibrated start, `eq:P_series`:
//!
//! P(x,t) = P0 + Ṗt − S x(L−x)/(2α) + A Σ_{n odd} e^{−λ n² t} sin(nπx/L) / n³,
//! S = Ṗ(1 + 1/Kβ), A = 4L²S/(π³α), λ = α(π/L)².
//!
//! **Tail bound.** For the first omitted odd index M, |sin| ≤ 1, e^{−λn²t} ≤ e^{−λM²t} and
//! Σ_{n = M, M+2, …} n⁻³ ≤ M⁻³ + ½∫_M^∞ x⁻³ dx = M⁻³ + 1/(4M²), so the omitted terms are bounded
//! by A e^{−λM²t} (M⁻³ + 1/(4M²)). Summation stops when that bound is below the tolerance; the
//! reported error adds a floating-point rounding bound. At t → 0 the exponentials no longer help
//! and the number of terms grows like (A/tol)^{1/2}; beyond `max_terms` the rung says so.
//!
//! **Failure time.** F(t) = P(L/2,t) − P_c is convex in t with F(0) = P0 − P_c < 0 (the centre
//! first sags under the sink, then rises at Ṗ), so it has one root t_s, and it is bracketed
//! analytically by t_lo = (P_c − P0)/Ṗ (the centre never exceeds the boundary) and the closed
//! form's t_cf (the mode sum at the centre is ≥ 0). A certified bisection pins it down.

use super::root::bisect_bracketed;
use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};
use std::f64::consts::PI;

/// Settings that trade speed for accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesRamp {
    /// Target truncation error, relative to the problem's pressure scale.
    pub tolerance_rel: f64,
    /// Most odd terms summed before giving up.
    pub max_terms: usize,
}

impl Default for SeriesRamp {
    fn default() -> Self {
        SeriesRamp {
            tolerance_rel: 1e-13,
            max_terms: 4_000_000,
        }
    }
}

/// sin(nπθ) with the phase reduced first, so large n keep their accuracy.
pub(crate) fn sin_n_pi_theta(n: u64, theta: f64) -> f64 {
    let phase = (n as f64 * theta) % 2.0;
    (PI * phase).sin()
}

/// A sum and a bound on its error (truncation + rounding).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summed {
    pub value: f64,
    pub error_bound: f64,
    pub terms: usize,
}

/// Σ_{n odd} amp e^{−λn²t} sin(nπθ)/n³ to within `tol` (absolute).
pub(crate) fn cubic_mode_sum(
    rung: &'static str,
    lambda: f64,
    t: f64,
    theta: f64,
    amp: f64,
    tol: f64,
    max_terms: usize,
) -> Result<Summed, ModelError> {
    let mut sum = 0.0;
    let mut abs_sum = 0.0;
    let mut n: u64 = 1;
    let mut terms = 0;
    loop {
        let nf = n as f64;
        let tail =
            amp.abs() * (-lambda * nf * nf * t).exp() * (1.0 / (nf * nf * nf) + 0.25 / (nf * nf));
        if tail <= tol {
            let rounding = (terms as f64 + 2.0) * f64::EPSILON * abs_sum;
            return Ok(Summed {
                value: sum,
                error_bound: tail + rounding,
                terms,
            });
        }
        if terms >= max_terms {
            return Err(ModelError::SeriesDidNotConverge {
                rung,
                max_terms,
                tolerance_pa: tol,
                t_s: t,
            });
        }
        let term = amp * (-lambda * nf * nf * t).exp() * sin_n_pi_theta(n, theta) / (nf * nf * nf);
        sum += term;
        abs_sum += term.abs();
        terms += 1;
        n += 2;
    }
}

/// Depth-averaged pressure of the ramp at (x, t) (Pa, excess), with its error bound.
pub fn ramp_pressure(
    problem: &Problem,
    settings: &SeriesRamp,
    x_m: f64,
    t_s: f64,
) -> Result<Summed, ModelError> {
    let rung = "series";
    problem.require_uniform_diffusivity(rung)?;
    let l = problem.length_m;
    let tol = settings.tolerance_rel * problem.pressure_scale_pa();
    let modes = cubic_mode_sum(
        rung,
        problem.lambda_1_s(),
        t_s,
        x_m / l,
        problem.mode_amplitude_pa(),
        tol,
        settings.max_terms,
    )?;
    let boundary = problem.initial_pressure_pa + problem.rate_pa_s * t_s;
    let steady = problem.ramp_source_pa_s() * x_m * (l - x_m) / (2.0 * problem.diffusivity_m2_s);
    let value = finite(rung, "P(x,t)", boundary - steady + modes.value)?;
    let rounding = 4.0
        * f64::EPSILON
        * (problem.initial_pressure_pa.abs() + boundary.abs() + steady.abs() + modes.value.abs());
    Ok(Summed {
        value,
        error_bound: modes.error_bound + rounding,
        terms: modes.terms,
    })
}

impl SeriesRamp {
    /// F(t) = P(L/2, t) − P_c with its error bound.
    fn centre_excess(&self, p: &Problem, t: f64) -> Result<(f64, f64), ModelError> {
        let s = ramp_pressure(p, self, 0.5 * p.length_m, t)?;
        Ok((
            s.value - p.threshold_pa,
            s.error_bound + f64::EPSILON * p.threshold_pa.abs(),
        ))
    }
}

impl FailureModel for SeriesRamp {
    fn kind(&self) -> RungKind {
        RungKind::Series
    }

    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        p.require_uniform_diffusivity("series")?;
        let rung = "series";
        let t_lo = (p.threshold_pa - p.initial_pressure_pa) / p.rate_pa_s;
        let t_hi = (p.threshold_pa + p.steady_lag_pa() - p.initial_pressure_pa) / p.rate_pa_s;
        finite(rung, "t_hi", t_hi)?;
        let bracket = bisect_bracketed(|t| self.centre_excess(p, t), t_lo, t_hi, 1e-15, 0.0)?;
        let t = bracket.mid();
        let p_fail = finite(rung, "P^b_fail", p.initial_pressure_pa + p.rate_pa_s * t)?;
        let t_err = bracket.half_width() + 2.0 * f64::EPSILON * t;
        let last = ramp_pressure(p, self, 0.5 * p.length_m, t)?;
        Ok(FailurePrediction {
            p_fail_pa: p_fail,
            error_bound_pa: p.rate_pa_s * t_err + 2.0 * f64::EPSILON * p_fail.abs(),
            t_fail_s: t,
            t_error_bound_s: t_err,
            model: RungKind::Series,
            detail: format!(
                "{} odd terms at t_s, {} bisection steps, bracket [{:.12e}, {:.12e}] s",
                last.terms, bracket.iterations, bracket.lo, bracket.hi
            ),
        })
    }
}
