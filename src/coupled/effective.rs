//! The effective P_c (so μ) and Kβ that bring `eq:pfail` to one packing's wet runs at several
//! rates: the paper's own comparison (`fig:theory`, its Table 1 μ an effective 0.21–0.27), made
//! explicit and falsifiable.
//!
//! `eq:pfail` reads P^b_fail = P_c + g (1 + 1/Kβ) with g = L² Ṗ^b/(8α), the lag per unit of
//! 1 + 1/Kβ at the run's rate. With Kβ anywhere in [Kβ_lo, Kβ_hi] (the paper's 0.05–1) a run
//! lies inside the band of a P_c exactly when
//!
//!   P − g (1 + 1/Kβ_lo) ≤ P_c ≤ P − g (1 + 1/Kβ_hi),
//!
//! so one P_c holds every rate of a packing iff the largest lower end is at most the smallest
//! upper end. That interval (or, where it is empty, its gap: how far the rate dependence is
//! outside what the band allows) is the test; it is not a fit that can always be made, because
//! the ends move with g, i.e. with the rate: between two rates it allows a change
//! P₂ − P₁ only within [(1 + 1/Kβ_hi) g₂ − (1 + 1/Kβ_lo) g₁, (1 + 1/Kβ_lo) g₂ − (1 + 1/Kβ_hi) g₁],
//! so a rise too steep, or a fall of more than (1 + 1/Kβ_lo) g₁ − (1 + 1/Kβ_hi) g₂, leaves it
//! empty (a loose test where the band is wide, as the paper's bounds are). Beside it, the least-squares line P = P_c + s g gives a fitted
//! Kβ = 1/(s − 1) (where s > 1) and the residual, which says how far the runs are from a
//! straight line in the rate (the paper: "sub-linear").
//!
//! Against a packing's *measured* drained P_c the same band is stricter
//! (`scripts/pfail_band.py`); the difference between the two P_c is what the wet history adds.

use thiserror::Error;

/// One wet run of the packing: its rate and its failure pressure on the mean ramp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateFailure {
    pub rate_pa_s: f64,
    /// The ramp equivalent P^b_0 + Ṗ^b t_fail (Pa): what `eq:pfail` predicts.
    pub p_fail_pa: f64,
    /// g = L² Ṗ^b/(8α) (Pa) with the run's uncompressed α.
    pub lag_unit_pa: f64,
}

impl RateFailure {
    pub fn new(
        rate_pa_s: f64,
        p_fail_pa: f64,
        length_m: f64,
        alpha_m2_s: f64,
    ) -> Result<RateFailure, EffectiveError> {
        for (field, v) in [
            ("rate_pa_s", rate_pa_s),
            ("length_m", length_m),
            ("diffusivity_m2_s", alpha_m2_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(EffectiveError::NotPositive { field, value: v });
            }
        }
        if !p_fail_pa.is_finite() {
            return Err(EffectiveError::NotPositive {
                field: "p_fail_ramp_pa",
                value: p_fail_pa,
            });
        }
        Ok(RateFailure {
            rate_pa_s,
            p_fail_pa,
            lag_unit_pa: length_m * length_m * rate_pa_s / (8.0 * alpha_m2_s),
        })
    }

    /// P_c for which this run sits on the `eq:pfail` line of `k_beta`.
    pub fn p_c_on_line_pa(&self, k_beta: f64) -> f64 {
        self.p_fail_pa - self.lag_unit_pa * (1.0 + 1.0 / k_beta)
    }

    /// The Kβ whose line through `p_c_pa` passes through this run (None where the run is at
    /// or below P_c + g, the Kβ → ∞ line).
    pub fn k_beta_at(&self, p_c_pa: f64) -> Option<f64> {
        let excess = self.p_fail_pa - p_c_pa - self.lag_unit_pa;
        (excess > 0.0).then(|| self.lag_unit_pa / excess)
    }
}

/// What went wrong.
#[derive(Debug, Error, PartialEq)]
pub enum EffectiveError {
    #[error("effective eq:pfail fit: {field} = {value} must be finite and positive")]
    NotPositive { field: &'static str, value: f64 },
    #[error(
        "effective eq:pfail fit: needs runs at two or more rates of one packing, got {rates} \
         distinct rate(s); run `faultmargin sweep --rates 20,40,100,200kPa/min` or add the \
         other rates' `simulate --json` rows"
    )]
    TooFewRates { rates: usize },
    #[error("effective eq:pfail fit: Kβ bounds [{lo}, {hi}] must be finite, positive and ordered")]
    BadBounds { lo: f64, hi: f64 },
    #[error(
        "effective eq:pfail fit: every run has the same lag L² Ṗ/(8α), so no line in it can be \
         fitted; give runs of one α at two or more rates"
    )]
    SameLag,
}

/// The effective `eq:pfail` of one packing's runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectiveFit {
    pub k_beta_bounds: [f64; 2],
    /// The largest lower end and smallest upper end of P_c over the runs (Pa): one P_c holds
    /// every run inside the band iff `p_c_range_pa[0] <= p_c_range_pa[1]`.
    pub p_c_range_pa: [f64; 2],
    /// Least-squares P = P_c + s g: intercept (Pa) and slope s = 1 + 1/Kβ.
    pub p_c_fit_pa: f64,
    pub slope: f64,
    /// 1/(s − 1) where s > 1 (a rate effect the lag term can carry), else None.
    pub k_beta_fit: Option<f64>,
    /// Root-mean-square residual of the line (Pa).
    pub rms_residual_pa: f64,
}

impl EffectiveFit {
    /// Whether one P_c puts every run inside the band.
    pub fn consistent(&self) -> bool {
        self.p_c_range_pa[0] <= self.p_c_range_pa[1]
    }

    /// How far apart the two ends are where no P_c fits (Pa, > 0), 0 where one does.
    pub fn gap_pa(&self) -> f64 {
        (self.p_c_range_pa[0] - self.p_c_range_pa[1]).max(0.0)
    }
}

/// The effective P_c range and the least-squares line of one packing's runs.
pub fn fit(runs: &[RateFailure], k_beta_bounds: [f64; 2]) -> Result<EffectiveFit, EffectiveError> {
    let [lo, hi] = k_beta_bounds;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
        return Err(EffectiveError::BadBounds { lo, hi });
    }
    let mut rates: Vec<f64> = runs.iter().map(|r| r.rate_pa_s).collect();
    rates.sort_by(f64::total_cmp);
    rates.dedup();
    if rates.len() < 2 {
        return Err(EffectiveError::TooFewRates { rates: rates.len() });
    }
    // The low Kβ bound is the steep line, so it gives each run's lowest admissible P_c.
    let p_c_lo = runs
        .iter()
        .map(|r| r.p_c_on_line_pa(lo))
        .fold(f64::NEG_INFINITY, f64::max);
    let p_c_hi = runs
        .iter()
        .map(|r| r.p_c_on_line_pa(hi))
        .fold(f64::INFINITY, f64::min);
    let g: Vec<f64> = runs.iter().map(|r| r.lag_unit_pa).collect();
    let p: Vec<f64> = runs.iter().map(|r| r.p_fail_pa).collect();
    let (slope, p_c_fit_pa) = super::linear_fit(&g, &p).ok_or(EffectiveError::SameLag)?;
    let rms_residual_pa = (g
        .iter()
        .zip(&p)
        .map(|(gi, pi)| (pi - p_c_fit_pa - slope * gi).powi(2))
        .sum::<f64>()
        / runs.len() as f64)
        .sqrt();
    Ok(EffectiveFit {
        k_beta_bounds,
        p_c_range_pa: [p_c_lo, p_c_hi],
        p_c_fit_pa,
        slope,
        k_beta_fit: (slope > 1.0).then(|| 1.0 / (slope - 1.0)),
        rms_residual_pa,
    })
}

/// μ = τ/(σn − P_c): the friction whose Mohr–Coulomb line is P_c (None where P_c ≥ σn).
pub fn friction_for(normal_stress_pa: f64, shear_stress_pa: f64, p_c_pa: f64) -> Option<f64> {
    (p_c_pa < normal_stress_pa).then(|| shear_stress_pa / (normal_stress_pa - p_c_pa))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coupled::eq_pfail_pa;

    const L_M: f64 = 0.72;
    const ALPHA: f64 = 0.598;
    const BAND: [f64; 2] = [0.05, 1.0];

    fn rates_pa_s() -> [f64; 4] {
        [20.0, 40.0, 100.0, 200.0].map(|kpa_min| kpa_min * 1e3 / 60.0)
    }

    fn run_on(p_c: f64, rate: f64, k_beta: f64) -> RateFailure {
        let p = eq_pfail_pa(p_c, L_M, rate, ALPHA, k_beta);
        RateFailure::new(rate, p, L_M, ALPHA).expect("valid")
    }

    /// One run per rate, each on the eq:pfail line of its own Kβ.
    fn runs_with(p_c: f64, kbs: [f64; 4]) -> Vec<RateFailure> {
        rates_pa_s()
            .iter()
            .zip(kbs)
            .map(|(&r, kb)| run_on(p_c, r, kb))
            .collect()
    }

    #[test]
    fn runs_on_one_eq_pfail_line_give_back_its_p_c_and_k_beta() {
        let (p_c, kb) = (43_000.0, 0.2);
        let runs: Vec<_> = rates_pa_s().iter().map(|&r| run_on(p_c, r, kb)).collect();
        let f = fit(&runs, BAND).expect("fits");
        assert!((f.p_c_fit_pa - p_c).abs() / p_c < 1e-9, "{}", f.p_c_fit_pa);
        let kb_fit = f.k_beta_fit.expect("rate effect");
        assert!((kb_fit - kb).abs() / kb < 1e-9, "{kb_fit}");
        assert!(f.rms_residual_pa < 1e-9 * p_c);
        assert!(f.consistent());
        assert!(f.p_c_range_pa[0] <= p_c && p_c <= f.p_c_range_pa[1]);
        // Every run's own Kβ at the true P_c is the line's.
        for r in &runs {
            let k = r.k_beta_at(p_c).expect("above the Kβ → ∞ line");
            assert!((k - kb).abs() / kb < 1e-9);
        }
    }

    #[test]
    fn the_range_is_the_intersection_of_each_runs_band() {
        // Each run with its own Kβ inside the band: one P_c (the true one) holds them all.
        let p_c = 40_000.0;
        let kbs = [0.9, 0.06, 0.3, 0.12];
        let runs = runs_with(p_c, kbs);
        let f = fit(&runs, BAND).expect("fits");
        assert!(f.consistent());
        assert!(f.p_c_range_pa[0] <= p_c && p_c <= f.p_c_range_pa[1]);
        let lo = runs
            .iter()
            .map(|r| r.p_fail_pa - 21.0 * r.lag_unit_pa)
            .fold(f64::NEG_INFINITY, f64::max);
        let hi = runs
            .iter()
            .map(|r| r.p_fail_pa - 2.0 * r.lag_unit_pa)
            .fold(f64::INFINITY, f64::min);
        assert!((f.p_c_range_pa[0] - lo).abs() <= 1e-9 * p_c);
        assert!((f.p_c_range_pa[1] - hi).abs() <= 1e-9 * p_c);
        // At either end of the range every run's Kβ is inside the bounds (to rounding).
        for end in f.p_c_range_pa {
            for r in &runs {
                let k = r.k_beta_at(end).expect("above the Kβ → ∞ line");
                assert!((0.05 * (1.0 - 1e-9)..=1.0 + 1e-9).contains(&k), "{k}");
            }
        }
    }

    #[test]
    fn a_rise_steeper_than_the_band_allows_leaves_no_p_c() {
        // Kβ = 0.01 at the fast rates, 1 at the slow: more rise than Kβ ≥ 0.05 can give.
        let p_c = 40_000.0;
        let kbs = [1.0, 1.0, 0.01, 0.01];
        let runs = runs_with(p_c, kbs);
        let f = fit(&runs, BAND).expect("fits");
        assert!(!f.consistent());
        // The gap is that between the 200 kPa/min run's lowest P_c and the 20's highest.
        let g20 = runs[0].lag_unit_pa;
        let g200 = runs[3].lag_unit_pa;
        let expected = (p_c + 101.0 * g200 - 21.0 * g200) - (p_c + 2.0 * g20 - 2.0 * g20);
        assert!((f.gap_pa() - expected).abs() < 1e-9 * p_c, "{}", f.gap_pa());
    }

    #[test]
    fn a_fall_with_rate_leaves_no_p_c_and_no_k_beta() {
        let runs: Vec<_> = rates_pa_s()
            .iter()
            .enumerate()
            .map(|(i, &r)| RateFailure::new(r, 45_000.0 - 500.0 * i as f64, L_M, ALPHA).unwrap())
            .collect();
        let f = fit(&runs, BAND).expect("fits");
        assert!(!f.consistent());
        assert!(f.slope < 0.0 && f.k_beta_fit.is_none());
    }

    #[test]
    fn bad_input_is_named() {
        assert!(matches!(
            RateFailure::new(f64::NAN, 4e4, L_M, ALPHA),
            Err(EffectiveError::NotPositive {
                field: "rate_pa_s",
                ..
            })
        ));
        assert!(matches!(
            RateFailure::new(1.0, f64::INFINITY, L_M, ALPHA),
            Err(EffectiveError::NotPositive {
                field: "p_fail_ramp_pa",
                ..
            })
        ));
        assert!(matches!(
            RateFailure::new(1.0, 4e4, L_M, 0.0),
            Err(EffectiveError::NotPositive {
                field: "diffusivity_m2_s",
                ..
            })
        ));
        let one = [run_on(4e4, 100.0, 0.1), run_on(4e4, 100.0, 0.2)];
        assert_eq!(
            fit(&one, BAND),
            Err(EffectiveError::TooFewRates { rates: 1 })
        );
        let two = [run_on(4e4, 100.0, 0.1), run_on(4e4, 200.0, 0.2)];
        assert!(matches!(
            fit(&two, [1.0, 0.05]),
            Err(EffectiveError::BadBounds { .. })
        ));
    }

    #[test]
    fn friction_is_the_mohr_coulomb_inverse() {
        let mu = friction_for(1e5, 2.2e4, 43_900.0).expect("below σn");
        assert!((1e5 - 2.2e4 / mu - 43_900.0).abs() < 1e-9 * 1e5);
        assert_eq!(friction_for(1e5, 2.2e4, 1e5), None);
    }
}
