//! Rung 2: the full failure condition `eq:pfail_full`, the ramp solution's first mode kept:
//!
//! F₁(t) = P0 + Ṗt − P_c − C + A e^{−λt} = 0, solved for the failure time t_s.
//!
//! F₁ is convex; it first falls (the sink) then rises, so its upward root lies right of the
//! minimum t_m = ln(Aλ/Ṗ)/λ and left of the closed form's t_cf. Near t = 0 the single mode
//! overstates the centre pressure (F₁(0) = P0 − P_c + 0.032 C); with a stiff packing (large Kβ,
//! little sag) and P0 within ~0.5 % of Ṗ/λ below P_c, F₁ never dips below zero and the condition
//! has no root: the rung says so.
//!
//! **Error bound** against the exact (all-mode) solution: the omitted modes sum to r(t) with
//! −(A/27) e^{−9λt} ≤ r(t) ≤ 0 (alternating, decreasing terms). So F_exact ≤ F₁, giving
//! t_s ≥ t₁, and F_exact ≥ F₁ − (A/27)e^{−9λt}, whose root t_b ≥ t_s. Both roots are found by
//! certified bisection; the reported bound covers [t₁, t_b].

use super::root::{bisect, bisect_bracketed};
use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};

/// `eq:pfail_full`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullCondition {
    /// Relative tolerance on t_s.
    pub rel_tol: f64,
}

impl Default for FullCondition {
    fn default() -> Self {
        FullCondition { rel_tol: 1e-14 }
    }
}

impl FailureModel for FullCondition {
    fn kind(&self) -> RungKind {
        RungKind::Full
    }

    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        p.require_uniform_diffusivity("full")?;
        let rung = "full";
        let lambda = p.lambda_1_s();
        let c = p.steady_lag_pa();
        let a = p.mode_amplitude_pa();
        let rate = p.rate_pa_s;
        let scale = p.initial_pressure_pa.abs() + p.threshold_pa.abs() + c + a;
        let f1 = |t: f64| -> f64 {
            p.initial_pressure_pa + rate * t - p.threshold_pa - c + a * (-lambda * t).exp()
        };
        let eval_err = |t: f64| 8.0 * f64::EPSILON * (scale + rate * t);
        let t_min = ((a * lambda / rate).ln() / lambda).max(0.0);
        let t_cf = (p.threshold_pa + c - p.initial_pressure_pa) / rate;
        finite(rung, "t_cf", t_cf)?;
        if f1(t_min) >= -eval_err(t_min) {
            return Err(ModelError::NotApplicable {
                rung,
                reason: format!(
                    "the n = 1 condition has no upward root: P_c − P0 = {:.4e} Pa is within the \
                     first mode's overshoot of the centre pressure (≈ 0.032 C = {:.4e} Pa); use \
                     the series rung",
                    p.threshold_pa - p.initial_pressure_pa,
                    0.032 * c
                ),
            });
        }
        let upper = t_cf.max(t_min) * (1.0 + 1e-12) + f64::MIN_POSITIVE;
        let r1 = bisect(
            rung,
            |t| Ok((f1(t), eval_err(t))),
            t_min,
            upper,
            self.rel_tol,
            0.0,
        );
        // When e^{−λ t_cf} underflows, F₁(t_cf) = 0 exactly and the root is t_cf itself.
        let r1 = match r1 {
            Ok(b) => b,
            Err(_) if f1(t_cf).abs() <= eval_err(t_cf) => super::root::Bracket {
                lo: t_cf,
                hi: t_cf,
                iterations: 0,
            },
            Err(e) => return Err(e),
        };
        let t1 = r1.mid();
        let f_lo = |t: f64| f1(t) - a / 27.0 * (-9.0 * lambda * t).exp();
        let rb = bisect_bracketed(
            |t| Ok((f_lo(t), eval_err(t))),
            r1.lo,
            upper,
            self.rel_tol,
            0.0,
        )?;
        let t_err = (t1 - r1.lo).max(rb.hi - t1) + 2.0 * f64::EPSILON * t1;
        let p_fail = finite(rung, "P^b_fail", p.initial_pressure_pa + rate * t1)?;
        Ok(FailurePrediction {
            p_fail_pa: p_fail,
            error_bound_pa: rate * t_err + 4.0 * f64::EPSILON * p_fail.abs(),
            t_fail_s: t1,
            t_error_bound_s: t_err,
            model: RungKind::Full,
            detail: format!(
                "{} + {} bisection steps; omitted modes ≤ (A/27) e^{{−9λt}} = {:.3e} Pa at t_s",
                r1.iterations,
                rb.iterations,
                a / 27.0 * (-9.0 * lambda * t1).exp()
            ),
        })
    }
}
