//! Rung 1: the closed form `eq:pfail`, P^b_fail = P_c + L² Ṗ (1 + 1/Kβ) / (8α), which drops the
//! decaying transient of the ramp solution.
//!
//! **Error bound.** Write the exact centre pressure as P0 + Ṗt − C + E(t) with
//! E(t) = A Σ_k (−1)^k e^{−λ(2k+1)²t}/(2k+1)³. E is an alternating series of decreasing terms,
//! so 0 ≤ E(t) ≤ A e^{−λt}; E(0) = C and E decreases, so also E ≤ C. The exact failure satisfies
//! P^b_fail = P_cf − E(t_s): the closed form is an upper bound, never below the exact value, and
//! off by at most min(C, A e^{−λ t_lo}) for any t_lo ≤ t_s; t_lo = (P_c − P0)/Ṗ is one (the centre
//! never leads the boundary), tightened by iteration in [`transient_bound_pa`]. The bound is small exactly when the paper's condition α(π/L)² t_s ≫ 1 holds.

use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};

/// `eq:pfail`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClosedForm;

/// The closed form's value (Pa) for a given threshold and Kβ, as `eq:pfail_phi` reuses it.
pub fn closed_form_pfail_pa(p: &Problem, threshold_pa: f64, k_beta: f64) -> f64 {
    threshold_pa
        + p.length_m * p.length_m * p.rate_pa_s * (1.0 + 1.0 / k_beta) / (8.0 * p.diffusivity_m2_s)
}

/// The bound on the dropped transient (Pa), for threshold P_c and Kβ: min(C, A e^{−λ t_lo}),
/// with the lower bound t_lo on t_s tightened by iteration — if E(t_s) ≤ b then
/// t_s ≥ (P_cf − P0 − b)/Ṗ, which gives a smaller b, and so on (a monotone sequence of valid
/// bounds that converges to ≈ A e^{−λ t_s}).
pub fn transient_bound_pa(p: &Problem, threshold_pa: f64, k_beta: f64) -> f64 {
    let source = p.rate_pa_s * (1.0 + 1.0 / k_beta);
    let c = source * p.length_m * p.length_m / (8.0 * p.diffusivity_m2_s);
    let a = c * 32.0 / std::f64::consts::PI.powi(3);
    let p_cf = threshold_pa + c;
    let mut t_lo = ((threshold_pa - p.initial_pressure_pa) / p.rate_pa_s).max(0.0);
    let mut bound = c.min(a * (-p.lambda_1_s() * t_lo).exp());
    for _ in 0..200 {
        let t_next = ((p_cf - p.initial_pressure_pa - bound) / p.rate_pa_s).max(t_lo);
        let next = c.min(a * (-p.lambda_1_s() * t_next).exp());
        if next >= bound {
            break;
        }
        (t_lo, bound) = (t_next, next);
    }
    bound
}

impl FailureModel for ClosedForm {
    fn kind(&self) -> RungKind {
        RungKind::ClosedForm
    }

    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        p.require_uniform_diffusivity("closed-form")?;
        let rung = "closed-form";
        let p_fail = finite(
            rung,
            "P^b_fail",
            closed_form_pfail_pa(p, p.threshold_pa, p.k_beta),
        )?;
        let t = finite(rung, "t_s", (p_fail - p.initial_pressure_pa) / p.rate_pa_s)?;
        let rounding = 4.0 * f64::EPSILON * p_fail.abs();
        let bound = transient_bound_pa(p, p.threshold_pa, p.k_beta) + rounding;
        Ok(FailurePrediction {
            p_fail_pa: p_fail,
            error_bound_pa: bound,
            t_fail_s: t,
            t_error_bound_s: bound / p.rate_pa_s,
            model: RungKind::ClosedForm,
            detail: format!(
                "λ t_lo = α(π/L)² (P_c − P0)/Ṗ = {:.3}; the exact value lies in [P − bound, P]",
                p.lambda_1_s() * (p.threshold_pa - p.initial_pressure_pa) / p.rate_pa_s
            ),
        })
    }
}
