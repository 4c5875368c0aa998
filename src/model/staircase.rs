//! Rung 3b: the paper's staircase protocol, exact by superposition of step responses.
//!
//! The boundary rises by ΔP at t_k = k t_h, k = 0, 1, … (the first step at t = 0, from an
//! equilibrated layer at P0), so P^b(t) = P0 + (⌊t/t_h⌋ + 1) ΔP, which leads the ramp proxy
//! P0 + Ṗt (Ṗ = ΔP/t_h) by at most ΔP and tends to it as ΔP → 0 at fixed Ṗ.
//!
//! **Sink model** (`injection.staircase_sink`). `eq:Kdot`, K ḣ/h = Ṗ^b, is a statement about
//! the trend: the paper measures h at the *end* of each step and finds it grows linearly in
//! time (`fig:dilation` A), and the staircase was chosen precisely so that dilation and
//! pressure equilibrate together without transient pressure drops. So the default `uniform`
//! model runs the sink at the mean rate Ṗ/(Kβ) at all times; it is the model under which the
//! staircase tends to the paper's ramp. The alternative `impulsive` model applies `eq:Kdot`
//! literally to the staircase: each step dilates the layer at once, lowering the interior by
//! ΔP/(Kβ) in an instant. Both are linear, so both are exact by superposition:
//!
//! P(x,t) = P0 + (K+1)ΔP − c ΔP Σ_{j=0}^{K} G(x, t − t_j) − w_s(x,t),
//! G(x,τ) = Σ_{n odd} (4/(πn)) sin(nπx/L) e^{−λn²τ} (one unit step's remaining deficit),
//!
//! with c = 1 and w_s the uniform-sink deficit (the ramp series at rate Ṗ/(Kβ)) for `uniform`,
//! c = 1 + 1/(Kβ) and w_s = 0 for `impulsive`. The sum over past steps is geometric in each
//! mode, so a point costs O(modes), not O(steps). The newest step is summed by images
//! (erfc, fast at small τ) when λτ < 0.3 and by modes otherwise; every sum has a tail bound.
//!
//! **Failure.** The centre is the least pressurised point (each piece is symmetric and
//! unimodal). Holds whose boundary pressure is below P_c are skipped (the interior never
//! exceeds the boundary); within a hold the centre is sampled at `samples_per_hold` times and
//! the first sign change is bisected. A crossing and recrossing narrower than one sampling
//! interval can be missed; the sample count is a setting. P^b_fail is the hold's boundary
//! pressure, exact unless the bracket straddles a step.

use super::root::bisect_bracketed;
use super::series::{Summed, cubic_mode_sum, sin_n_pi_theta};
use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};
use crate::scene::StaircaseSink;
use std::f64::consts::PI;

/// Settings that trade speed for accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staircase {
    pub tolerance_rel: f64,
    pub max_terms: usize,
    pub samples_per_hold: usize,
    pub max_holds: u64,
}

impl Default for Staircase {
    fn default() -> Self {
        Staircase {
            tolerance_rel: 1e-13,
            max_terms: 4_000_000,
            samples_per_hold: 16,
            max_holds: 50_000_000,
        }
    }
}

const RUNG: &str = "staircase";

/// Σ_{n odd} (4/(πn)) sin(nπθ) e^{−λn²τ} — the deficit left by one unit boundary step after τ.
fn newest_step_kernel(
    lambda: f64,
    tau: f64,
    theta: f64,
    tol: f64,
    max_terms: usize,
) -> Result<Summed, ModelError> {
    if tau <= 0.0 {
        let interior = theta > 0.0 && theta < 1.0;
        return Ok(Summed {
            value: if interior { 1.0 } else { 0.0 },
            error_bound: 0.0,
            terms: 0,
        });
    }
    if lambda * tau < 0.3 {
        // Images: the unit step response is Σ_m (−1)^m [erfc((m+θ)/s) + erfc((m+1−θ)/s)],
        // s = 2√(ατ)/L = (2/π)√(λτ); alternating with decreasing pairs.
        let s = 2.0 / PI * (lambda * tau).sqrt();
        let mut u = 0.0;
        let mut abs_sum = 0.0;
        for m in 0..64u32 {
            let mf = f64::from(m);
            let pair = libm::erfc((mf + theta) / s) + libm::erfc((mf + 1.0 - theta) / s);
            if pair <= tol {
                let rounding = (f64::from(m) + 4.0) * 2.0 * f64::EPSILON * (abs_sum + 1.0);
                return Ok(Summed {
                    value: 1.0 - u,
                    error_bound: pair + rounding,
                    terms: m as usize,
                });
            }
            u += if m % 2 == 0 { pair } else { -pair };
            abs_sum += pair;
        }
        return Err(ModelError::SeriesDidNotConverge {
            rung: RUNG,
            max_terms: 64,
            tolerance_pa: tol,
            t_s: tau,
        });
    }
    geometric_step_kernel(lambda, tau, 0.0, 1, theta, tol, max_terms)
}

/// Σ_{n odd} (4/(πn)) sin(nπθ) e^{−λn²τ} Σ_{j=0}^{k−1} e^{−λn² j t_h}: k steps, the youngest τ old.
fn geometric_step_kernel(
    lambda: f64,
    tau: f64,
    hold: f64,
    k: u64,
    theta: f64,
    tol: f64,
    max_terms: usize,
) -> Result<Summed, ModelError> {
    let mut sum = 0.0;
    let mut abs_sum = 0.0;
    let mut n: u64 = 1;
    let mut terms = 0;
    let kf = k as f64;
    loop {
        let nf = n as f64;
        let decay = lambda * nf * nf;
        // 1 + q + … + q^{k−1} = (1 − q^k)/(1 − q), q = e^{−λn² t_h}; k when t_h = 0.
        let one_minus_q = -(-decay * hold).exp_m1();
        let geometric = if one_minus_q > 0.0 {
            -(-decay * hold * kf).exp_m1() / one_minus_q
        } else {
            kf
        };
        let bound_geometric = if one_minus_q > 0.0 {
            1.0 / one_minus_q
        } else {
            kf
        };
        let tail = 4.0 / (PI * nf) * (-decay * tau).exp() * bound_geometric
            / (-(-4.0 * lambda * tau * nf).exp_m1());
        if tail <= tol {
            let rounding = (terms as f64 + 4.0) * 2.0 * f64::EPSILON * abs_sum;
            return Ok(Summed {
                value: sum,
                error_bound: tail + rounding,
                terms,
            });
        }
        if terms >= max_terms {
            return Err(ModelError::SeriesDidNotConverge {
                rung: RUNG,
                max_terms,
                tolerance_pa: tol,
                t_s: tau,
            });
        }
        let term = 4.0 / (PI * nf) * sin_n_pi_theta(n, theta) * (-decay * tau).exp() * geometric;
        sum += term;
        abs_sum += term.abs();
        terms += 1;
        n += 2;
    }
}

impl Staircase {
    /// Boundary pressure at t (Pa): P0 + (⌊t/t_h⌋ + 1) ΔP.
    pub fn boundary_pressure_pa(p: &Problem, t_s: f64) -> f64 {
        p.initial_pressure_pa + (Self::completed_holds(p, t_s) as f64 + 1.0) * p.step_pa
    }

    fn completed_holds(p: &Problem, t_s: f64) -> u64 {
        (t_s / p.hold_s).floor().max(0.0) as u64
    }

    /// Depth-averaged pressure at (x, t) under the staircase (Pa, excess), with its error bound.
    pub fn pressure(&self, p: &Problem, x_m: f64, t_s: f64) -> Result<Summed, ModelError> {
        p.require_uniform_diffusivity("staircase")?;
        let theta = x_m / p.length_m;
        let lambda = p.lambda_1_s();
        let k = Self::completed_holds(p, t_s);
        let tau = t_s - k as f64 * p.hold_s;
        let c = match p.sink {
            StaircaseSink::Uniform => 1.0,
            StaircaseSink::Impulsive => 1.0 + 1.0 / p.k_beta,
        };
        let tol_pa = self.tolerance_rel * p.pressure_scale_pa();
        let kernel_tol = tol_pa / (c * p.step_pa) / 3.0;
        let newest = newest_step_kernel(lambda, tau, theta, kernel_tol, self.max_terms)?;
        let older = if k > 0 {
            geometric_step_kernel(
                lambda,
                tau + p.hold_s,
                p.hold_s,
                k,
                theta,
                kernel_tol,
                self.max_terms,
            )?
        } else {
            Summed {
                value: 0.0,
                error_bound: 0.0,
                terms: 0,
            }
        };
        let sink = match p.sink {
            StaircaseSink::Impulsive => Summed {
                value: 0.0,
                error_bound: 0.0,
                terms: 0,
            },
            StaircaseSink::Uniform => {
                let s = p.rate_pa_s / p.k_beta;
                let l = p.length_m;
                let amp = 4.0 * l * l * s / (PI.powi(3) * p.diffusivity_m2_s);
                let modes =
                    cubic_mode_sum(RUNG, lambda, t_s, theta, amp, tol_pa / 3.0, self.max_terms)?;
                let steady = s * x_m * (l - x_m) / (2.0 * p.diffusivity_m2_s);
                Summed {
                    value: steady - modes.value,
                    error_bound: modes.error_bound
                        + 2.0 * f64::EPSILON * (steady.abs() + modes.value.abs()),
                    terms: modes.terms,
                }
            }
        };
        let boundary = Self::boundary_pressure_pa(p, t_s);
        let deficit = c * p.step_pa * (newest.value + older.value);
        let value = finite(RUNG, "P(x,t)", boundary - deficit - sink.value)?;
        let rounding = 4.0 * f64::EPSILON * (boundary.abs() + deficit.abs() + sink.value.abs());
        Ok(Summed {
            value,
            error_bound: c * p.step_pa * (newest.error_bound + older.error_bound)
                + sink.error_bound
                + rounding,
            terms: newest.terms + older.terms + sink.terms,
        })
    }

    fn centre_excess(&self, p: &Problem, t: f64) -> Result<(f64, f64), ModelError> {
        let s = self.pressure(p, 0.5 * p.length_m, t)?;
        Ok((
            s.value - p.threshold_pa,
            s.error_bound + f64::EPSILON * p.threshold_pa.abs(),
        ))
    }
}

impl FailureModel for Staircase {
    fn kind(&self) -> RungKind {
        RungKind::Staircase
    }

    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        p.require_uniform_diffusivity("staircase")?;
        let first = Self::first_possible_hold(p);
        // Work estimate: the ramp proxy fails at t_cf (eq:pfail), the staircase within about a
        // hold of it; every hold from `first` to there is sampled.
        let t_cf = (p.threshold_pa + p.steady_lag_pa() - p.initial_pressure_pa) / p.rate_pa_s;
        let holds = (t_cf / p.hold_s + 1.0 - first as f64).max(1.0);
        self.check_work(holds)?;
        match self.scan(p, first, first.saturating_add(self.max_holds))? {
            Some(prediction) => Ok(prediction),
            None => Err(ModelError::NoFailure {
                rung: RUNG,
                horizon_s: (first.saturating_add(self.max_holds)) as f64 * p.hold_s,
                reason: format!("searched {} holds", self.max_holds),
            }),
        }
    }
}

impl Staircase {
    /// The first hold whose boundary pressure reaches P_c: no failure is possible before.
    fn first_possible_hold(p: &Problem) -> u64 {
        ((p.threshold_pa - p.initial_pressure_pa) / p.step_pa - 1.0)
            .ceil()
            .max(0.0) as u64
    }

    /// Refuses a scan of `holds` holds past [`super::MAX_STAIRCASE_POINTS`] centre evaluations.
    fn check_work(&self, holds: f64) -> Result<(), ModelError> {
        let points = holds * self.samples_per_hold.max(1) as f64;
        if points <= super::MAX_STAIRCASE_POINTS {
            Ok(())
        } else {
            Err(super::over_work_bound(
                RUNG,
                points,
                super::MAX_STAIRCASE_POINTS,
                "centre evaluations (holds × samples per hold)",
                "the ramp rungs (closed-form, series) answer the ramp proxy",
            ))
        }
    }

    /// The failure if it comes by `horizon_s`, else None: the search covers only the holds up
    /// to the horizon, so its work is bounded by the horizon, not by the time to failure.
    pub fn predict_within(
        &self,
        p: &Problem,
        horizon_s: f64,
    ) -> Result<Option<FailurePrediction>, ModelError> {
        p.require_uniform_diffusivity("staircase")?;
        let first = Self::first_possible_hold(p);
        let last = (horizon_s / p.hold_s).floor().max(0.0) + 1.0;
        if last <= first as f64 {
            return Ok(None);
        }
        if Self::boundary_reach_at_centre_pa(p, horizon_s).is_some() {
            return Ok(None);
        }
        self.check_work(last - first as f64)?;
        Ok(self
            .scan(p, first, last as u64)?
            .filter(|f| f.t_fail_s <= horizon_s))
    }

    /// Whether the centre provably stays below P_c up to `horizon_s` because the boundary has
    /// not reached it: short against L²/α, the layer's centre sees the boundaries only through
    /// the half-space similarity solution, erfc(ξ) with ξ = (L/2)/√(4αt), from each end (the
    /// images beyond the nearest add less than a tenth more). Everything the boundaries can
    /// raise it by — their rise plus the sink they compensate — times 2.2 erfc(ξ) at the horizon
    /// bounds the centre above P0 (the sink itself only lowers it). A clay gouge metres long
    /// forecast over minutes answers here without summing the modes of thousands of holds.
    /// Returns that bound (Pa) when it keeps the centre below P_c, else None.
    pub(crate) fn boundary_reach_at_centre_pa(p: &Problem, horizon_s: f64) -> Option<f64> {
        let xi = 0.5 * p.length_m / (4.0 * p.diffusivity_m2_s * horizon_s).sqrt();
        let reach_pa =
            2.2 * libm::erfc(xi) * (Self::rise_pa(p, horizon_s) + Self::sink_pa(p, horizon_s));
        (reach_pa.is_finite() && p.initial_pressure_pa + reach_pa < p.threshold_pa)
            .then_some(reach_pa)
    }

    /// How far the boundary has risen above P0 by `t_s` (Pa): the steps taken, the first at 0.
    fn rise_pa(p: &Problem, t_s: f64) -> f64 {
        ((t_s / p.hold_s).floor() + 1.0) * p.step_pa
    }

    /// How far the sink has lowered the layer by `t_s` (Pa): ΔP/(Kβ) per step taken (the
    /// impulsive sink) or Ṗ t/(Kβ) (the uniform one).
    fn sink_pa(p: &Problem, t_s: f64) -> f64 {
        match p.sink {
            StaircaseSink::Impulsive => Self::rise_pa(p, t_s) / p.k_beta,
            StaircaseSink::Uniform => p.rate_pa_s * t_s / p.k_beta,
        }
    }

    /// The centre at `t_s` where the boundary has not reached it ([`Self::
    /// boundary_reach_at_centre_pa`]): P0 lowered by the sink, with the reach as its bound.
    pub(crate) fn short_time_centre(p: &Problem, t_s: f64) -> Option<Summed> {
        let reach_pa = Self::boundary_reach_at_centre_pa(p, t_s)?;
        Some(Summed {
            value: p.initial_pressure_pa - Self::sink_pa(p, t_s),
            error_bound: reach_pa,
            terms: 0,
        })
    }

    /// The first failure in holds `first..end`, bisected, or None.
    fn scan(
        &self,
        p: &Problem,
        first: u64,
        end: u64,
    ) -> Result<Option<FailurePrediction>, ModelError> {
        let samples = self.samples_per_hold.max(1);
        for k in first..end {
            let t0 = k as f64 * p.hold_s;
            let mut prev = t0;
            for j in 1..=samples {
                // The last sample sits just inside the hold, before the next step.
                let t = if j == samples {
                    t0 + p.hold_s * (1.0 - 1e-12)
                } else {
                    t0 + p.hold_s * j as f64 / samples as f64
                };
                let (f, e) = self.centre_excess(p, t)?;
                if f > -e {
                    let (f_prev, e_prev) = self.centre_excess(p, prev)?;
                    // The root lies between a certainly negative and a certainly positive
                    // value; `t` may only be "not certainly negative", so walk on to a certain
                    // positive (the centre keeps rising) before bisecting.
                    let (lo, hi) = if f_prev > -e_prev {
                        (prev, prev)
                    } else {
                        let stride = (t - prev).max(f64::EPSILON * t.abs());
                        let mut hi = t;
                        let (mut f_hi, mut e_hi) = (f, e);
                        let mut walked = 0;
                        while f_hi <= e_hi && walked < 256 {
                            hi += stride / 4.0;
                            (f_hi, e_hi) = self.centre_excess(p, hi)?;
                            walked += 1;
                        }
                        (prev, hi)
                    };
                    let b = if hi > lo {
                        bisect_bracketed(|x| self.centre_excess(p, x), lo, hi, 1e-14, 0.0)?
                    } else {
                        super::root::Bracket {
                            lo,
                            hi,
                            iterations: 0,
                        }
                    };
                    let t_fail = b.mid();
                    let p_fail = Self::boundary_pressure_pa(p, t_fail);
                    let straddles =
                        Self::completed_holds(p, b.lo) != Self::completed_holds(p, b.hi);
                    let t_err = b.half_width() + 2.0 * f64::EPSILON * t_fail;
                    return Ok(Some(FailurePrediction {
                        p_fail_pa: finite(RUNG, "P^b_fail", p_fail)?,
                        error_bound_pa: if straddles { p.step_pa } else { 0.0 },
                        t_fail_s: t_fail,
                        t_error_bound_s: t_err,
                        model: RungKind::Staircase,
                        detail: format!(
                            "fails in hold {k} (ΔP = {:.4e} Pa, t_h = {:.4e} s, {} sink), {} samples per hold",
                            p.step_pa,
                            p.hold_s,
                            match p.sink {
                                StaircaseSink::Uniform => "uniform",
                                StaircaseSink::Impulsive => "impulsive",
                            },
                            samples
                        ),
                    }));
                }
                prev = t;
            }
        }
        Ok(None)
    }
}
