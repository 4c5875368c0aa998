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
//! unimodal). Within a hold the centre is sampled at `samples_per_hold` times and the first
//! sign change is bisected. A crossing and recrossing narrower than one sampling interval can
//! be missed; the sample count is a setting. P^b_fail is the hold's boundary pressure, exact
//! unless the bracket straddles a step.
//!
//! **Which holds.** The staircase's centre stays within a fixed band of the ramp proxy's (the
//! series rung, same mean rate Ṗ = ΔP/t_h) at every time, so only the few holds where the ramp
//! is within that band of P_c need a search, however many holds come before. The boundary
//! leads the ramp's by ΔP(1 − τ/t_h) ∈ (0, ΔP], τ the time into the hold, and with the uniform
//! sink that is the only difference: by the comparison principle the staircase's centre lies
//! in [ramp, ramp + ΔP]. The impulsive sink's deficit is (ΔP/Kβ) Σ_j G(τ + j t_h) against the
//! ramp sink's (Ṗ/Kβ) ∫₀ᵗ G; G (one step's remaining deficit at the centre) falls from 1 to 0,
//! so the sum is within one term, 1, of the integral over t_h, and the centre lies in
//! [ramp − ΔP/Kβ, ramp + ΔP(1 + 1/Kβ)]. With that lead [lo, hi] the first failure lies
//! between the ramp's crossings of P_c − hi and P_c − lo (the ramp's centre is convex in t and
//! rises through each level once). When even those holds cost more than
//! [`Staircase::max_term_evaluations`] (a layer whose L²/α is 10¹² s needs ~10⁶ modes per
//! point), that window itself is the answer, with half its width as the bound.

use super::root::bisect_bracketed;
use super::series::{SeriesRamp, Summed, cubic_mode_sum, ramp_pressure, sin_n_pi_theta};
use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};
use crate::scene::StaircaseSink;
use std::f64::consts::PI;

/// Settings that trade speed for accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staircase {
    pub tolerance_rel: f64,
    pub max_terms: usize,
    pub samples_per_hold: usize,
    /// The most mode terms a hold-by-hold search may sum (estimated before it starts); past it
    /// the ramp-proxy window answers. About 4 ms on one core at ~40 ns a term.
    pub max_term_evaluations: f64,
}

impl Default for Staircase {
    fn default() -> Self {
        Staircase {
            tolerance_rel: 1e-13,
            max_terms: 4_000_000,
            samples_per_hold: 16,
            max_term_evaluations: 1.0e5,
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
        let (t_a, t_b) = Self::failure_window_s(p)?;
        let (first, end) = Self::window_holds(p, t_a, t_b);
        if !self.search_affordable(p, end.saturating_sub(first)) {
            return Ok(Self::window_answer(p, t_a, t_b));
        }
        self.scan(p, first, end)?
            .ok_or_else(|| ModelError::NoFailure {
                rung: RUNG,
                horizon_s: end as f64 * p.hold_s,
                reason: format!(
                    "no sign change sampled in holds {first}..{end}, where the ramp proxy \
                     brackets the failure; raise samples_per_hold"
                ),
            })
    }
}

impl Staircase {
    /// The first hold whose boundary pressure reaches P_c: no failure is possible before.
    fn first_possible_hold(p: &Problem) -> u64 {
        ((p.threshold_pa - p.initial_pressure_pa) / p.step_pa - 1.0)
            .ceil()
            .max(0.0) as u64
    }

    /// The band [lo, hi] (Pa) that the staircase's centre keeps about the ramp proxy's at every
    /// time (see the module doc): [0, ΔP] under the uniform sink, [−ΔP/Kβ, ΔP(1 + 1/Kβ)] under
    /// the impulsive one.
    pub(crate) fn lead_over_ramp_pa(p: &Problem) -> (f64, f64) {
        match p.sink {
            StaircaseSink::Uniform => (0.0, p.step_pa),
            StaircaseSink::Impulsive => (-p.step_pa / p.k_beta, p.step_pa * (1.0 + 1.0 / p.k_beta)),
        }
    }

    /// When the ramp proxy's centre first reaches `level_pa`, as a certified interval (s);
    /// [0, 0] when it starts there.
    fn ramp_crossing_s(p: &Problem, level_pa: f64) -> Result<(f64, f64), ModelError> {
        if level_pa <= p.initial_pressure_pa {
            return Ok((0.0, 0.0));
        }
        let mut ramp = p.clone();
        ramp.threshold_pa = level_pa;
        ramp.staircase = false;
        let crossing = SeriesRamp::default().predict(&ramp)?;
        Ok((
            (crossing.t_fail_s - crossing.t_error_bound_s).max(0.0),
            crossing.t_fail_s + crossing.t_error_bound_s,
        ))
    }

    /// The times [t_a, t_b] (s) between which the staircase first fails: the ramp proxy's
    /// crossings of P_c − hi and P_c − lo, and no earlier than the boundary reaches P_c.
    pub(crate) fn failure_window_s(p: &Problem) -> Result<(f64, f64), ModelError> {
        let (lo, hi) = Self::lead_over_ramp_pa(p);
        let earliest = Self::first_possible_hold(p) as f64 * p.hold_s;
        let t_a = Self::ramp_crossing_s(p, p.threshold_pa - hi)?
            .0
            .max(earliest);
        let t_b = Self::ramp_crossing_s(p, p.threshold_pa - lo)?.1.max(t_a);
        Ok((finite(RUNG, "t_a", t_a)?, finite(RUNG, "t_b", t_b)?))
    }

    /// The holds `first..end` that cover [t_a, t_b].
    fn window_holds(p: &Problem, t_a: f64, t_b: f64) -> (u64, u64) {
        let first = Self::completed_holds(p, t_a).max(Self::first_possible_hold(p));
        let end = Self::completed_holds(p, t_b)
            .saturating_add(1)
            .max(first.saturating_add(1));
        (first, end)
    }

    /// Mode terms one centre evaluation sums, estimated: the older steps' kernel runs to the
    /// mode n where λn²t_h ≈ 40 (e^{−40} is far below any tolerance), odd n only, and the
    /// uniform sink's series needs no more.
    fn terms_per_point(p: &Problem) -> f64 {
        let lambda_hold = p.lambda_1_s() * p.hold_s;
        2.0 * (0.5 * (40.0 / lambda_hold).sqrt() + 1.0)
    }

    /// Whether sampling `holds` holds (and bisecting the one that fails) fits
    /// [`Self::max_term_evaluations`].
    fn search_affordable(&self, p: &Problem, holds: u64) -> bool {
        let points = holds as f64 * self.samples_per_hold.max(1) as f64 + 64.0;
        points * Self::terms_per_point(p) <= self.max_term_evaluations
    }

    /// The failure from the window alone: the boundary is non-decreasing, so P^b_fail lies
    /// between its values at t_a and t_b.
    fn window_answer(p: &Problem, t_a: f64, t_b: f64) -> FailurePrediction {
        let (p_a, p_b) = (
            Self::boundary_pressure_pa(p, t_a),
            Self::boundary_pressure_pa(p, t_b),
        );
        FailurePrediction {
            p_fail_pa: 0.5 * (p_a + p_b),
            error_bound_pa: 0.5 * (p_b - p_a) + 2.0 * f64::EPSILON * p_b.abs(),
            t_fail_s: 0.5 * (t_a + t_b),
            t_error_bound_s: 0.5 * (t_b - t_a) + 2.0 * f64::EPSILON * t_b,
            model: RungKind::Staircase,
            detail: format!(
                "between the ramp proxy's crossings of P_c − lead (t = {t_a:.6e} … {t_b:.6e} s, \
                 {} holds of t_h = {:.4e} s); a hold-by-hold search there would sum ~{:.1e} mode \
                 terms per point",
                Self::window_holds(p, t_a, t_b).1 - Self::window_holds(p, t_a, t_b).0,
                p.hold_s,
                Self::terms_per_point(p)
            ),
        }
    }

    /// The failure if it comes by `horizon_s`, else None: only the holds up to the horizon
    /// that the window leaves are searched.
    pub fn predict_within(
        &self,
        p: &Problem,
        horizon_s: f64,
    ) -> Result<Option<FailurePrediction>, ModelError> {
        p.require_uniform_diffusivity("staircase")?;
        if Self::boundary_reach_at_centre_pa(p, horizon_s).is_some() {
            return Ok(None);
        }
        let (t_a, t_b) = Self::failure_window_s(p)?;
        if t_a > horizon_s {
            return Ok(None);
        }
        let (first, end) = Self::window_holds(p, t_a, t_b);
        let end = end.min(Self::completed_holds(p, horizon_s).saturating_add(1));
        if !self.search_affordable(p, end.saturating_sub(first)) {
            if t_b <= horizon_s {
                return Ok(Some(Self::window_answer(p, t_a, t_b)));
            }
            return Err(super::over_work_bound(
                RUNG,
                (end.saturating_sub(first)) as f64
                    * self.samples_per_hold.max(1) as f64
                    * Self::terms_per_point(p),
                self.max_term_evaluations,
                "mode terms (holds × samples × modes), with the horizon inside the failure window",
                "the fd rung answers",
            ));
        }
        match self.scan(p, first, end)? {
            Some(f) => Ok((f.t_fail_s <= horizon_s).then_some(f)),
            // The window proves a failure by t_b: a sampled search that missed it (a crossing
            // and recrossing inside one sampling interval) must not read as "no failure".
            None if t_b <= horizon_s => Ok(Some(Self::window_answer(p, t_a, t_b))),
            None => Ok(None),
        }
    }

    /// The centre pressure at `t_s` (Pa, excess) with its bound, by the cheapest way the work
    /// allows: the exact sum where its modes are few, else the tighter of the short-time
    /// similarity bound and the ramp-proxy band.
    pub(crate) fn centre_pa(&self, p: &Problem, t_s: f64) -> Result<Summed, ModelError> {
        let centre = 0.5 * p.length_m;
        let short = Self::short_time_centre(p, t_s);
        // The sum's tolerance is relative to the scene's largest pressure, the steady lag,
        // which for a tight layer dwarfs what the centre sees in a short horizon.
        let sum_tolerance_pa = self.tolerance_rel * p.pressure_scale_pa();
        if let Some(short) = short.filter(|s| s.error_bound <= sum_tolerance_pa) {
            return Ok(short);
        }
        if Self::terms_per_point(p) <= self.max_term_evaluations {
            return self.pressure(p, centre, t_s);
        }
        let ramp = ramp_pressure(p, &SeriesRamp::default(), centre, t_s)?;
        let (lo, hi) = Self::lead_over_ramp_pa(p);
        let band = Summed {
            value: ramp.value + 0.5 * (lo + hi),
            error_bound: ramp.error_bound + 0.5 * (hi - lo) + 4.0 * f64::EPSILON * ramp.value.abs(),
            terms: ramp.terms,
        };
        Ok(match short {
            Some(short) if short.error_bound < band.error_bound => short,
            _ => band,
        })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    /// The paper's scene with the given overrides, as the staircase sees it.
    fn problem(sets: &[String]) -> Problem {
        let refs: Vec<&str> = sets.iter().map(String::as_str).collect();
        let scene = Scene::builtin_default()
            .with_overrides(&refs)
            .expect("a valid scene");
        Problem::from_scene(&scene)
    }

    /// Scenes across L²/α (10⁻²–10⁴ s against a 1.5 s hold), both sinks, Kβ from 0.05 to 5.
    fn scenes() -> Vec<Problem> {
        let mut out = Vec::new();
        for (l, alpha) in [
            (0.1, 1.0),
            (0.1, 1e-2),
            (1.0, 1e-2),
            (1.0, 1e-4),
            (0.1, 1e-6),
        ] {
            for sink in ["uniform", "impulsive"] {
                for k_beta in [0.05, 0.5, 5.0] {
                    out.push(problem(&[
                        format!("fault.length_m={l:e}"),
                        format!("fluid.diffusivity_m2_s={alpha:e}"),
                        format!("injection.staircase_sink=\"{sink}\""),
                        format!("packing.k_beta={k_beta:e}"),
                    ]));
                }
            }
        }
        out
    }

    /// The first failure by a search of every hold from the first the boundary can fail in,
    /// which knows nothing of the window.
    fn search_every_hold(rung: &Staircase, p: &Problem) -> FailurePrediction {
        let first = Staircase::first_possible_hold(p);
        rung.scan(p, first, first + 2_000_000)
            .expect("the full search runs")
            .expect("the full search finds a failure")
    }

    #[test]
    fn the_window_search_finds_the_failure_a_search_of_every_hold_finds() {
        let rung = Staircase {
            max_term_evaluations: f64::INFINITY,
            ..Staircase::default()
        };
        for (i, p) in scenes().iter().enumerate() {
            let windowed = rung.predict(p).expect("the windowed search answers");
            let every = search_every_hold(&rung, p);
            assert_eq!(windowed.t_fail_s, every.t_fail_s, "scene {i}");
            assert_eq!(windowed.p_fail_pa, every.p_fail_pa, "scene {i}");
        }
    }

    #[test]
    fn the_window_answer_contains_the_searched_failure() {
        let rung = Staircase {
            max_term_evaluations: f64::INFINITY,
            ..Staircase::default()
        };
        for (i, p) in scenes().iter().enumerate() {
            let searched = search_every_hold(&rung, p);
            let (t_a, t_b) = Staircase::failure_window_s(p).expect("a window");
            let window = Staircase::window_answer(p, t_a, t_b);
            assert!(
                (searched.t_fail_s - window.t_fail_s).abs() <= window.t_error_bound_s,
                "scene {i}: t {} outside {} ± {}",
                searched.t_fail_s,
                window.t_fail_s,
                window.t_error_bound_s
            );
            assert!(
                (searched.p_fail_pa - window.p_fail_pa).abs() <= window.error_bound_pa,
                "scene {i}: P {} outside {} ± {}",
                searched.p_fail_pa,
                window.p_fail_pa,
                window.error_bound_pa
            );
        }
    }

    #[test]
    fn the_centre_band_contains_the_exact_centre() {
        let exact = Staircase::default();
        let banded = Staircase {
            max_term_evaluations: 0.0,
            ..Staircase::default()
        };
        for (i, p) in scenes().iter().enumerate() {
            for t in [0.0, 0.7, 3.0, 40.0, 900.0] {
                let e = exact.pressure(p, 0.5 * p.length_m, t).expect("exact");
                let b = banded.centre_pa(p, t).expect("banded");
                assert!(
                    (e.value - b.value).abs() <= b.error_bound + e.error_bound,
                    "scene {i}, t {t}: exact {} vs {} ± {}",
                    e.value,
                    b.value,
                    b.error_bound
                );
            }
        }
    }
}
