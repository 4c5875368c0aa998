//! Least-squares fits of the run's observables: the relaxation y(t) = a + b exp(−(t − t₀)/ζ)
//! of h and ⟨p⟩ within a pressure step (`fig:equilibration`), by Levenberg–Marquardt on
//! nalgebra, with the confidence interval of ζ from the fit's covariance and Student's t.
//!
//! The fit works in (a, b, ln ζ), which keeps ζ positive and makes the problem better scaled
//! across the decades ζ spans; it starts from the linear fit at ζ = a third of the window and
//! accepts ζ only when it is resolved inside the window (between the sampling interval and
//! twice the window) with a finite interval.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The confidence level of the fitted intervals (two-sided).
pub const CONFIDENCE: f64 = 0.95;

/// A fitted relaxation time with its interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZetaFit {
    /// ζ (s).
    pub zeta_s: f64,
    /// The [`CONFIDENCE`] interval of ζ (s), from the interval of ln ζ.
    pub zeta_interval_s: [f64; 2],
    /// The fitted plateau a and amplitude b (units of y).
    pub plateau: f64,
    pub amplitude: f64,
    /// Root-mean-square residual (units of y).
    pub rms_residual: f64,
}

/// The model and its Jacobian in (a, b, ln ζ) at time offset τ.
fn model(p: &Vector3<f64>, tau: f64) -> (f64, Vector3<f64>) {
    let zeta = p[2].exp();
    let e = (-tau / zeta).exp();
    // d/d(ln ζ) of b e^{−τ/ζ} = b e^{−τ/ζ} τ/ζ.
    (p[0] + p[1] * e, Vector3::new(1.0, e, p[1] * e * tau / zeta))
}

fn residual_sum(p: &Vector3<f64>, tau: &[f64], y: &[f64]) -> f64 {
    tau.iter()
        .zip(y)
        .map(|(&t, &v)| (v - model(p, t).0).powi(2))
        .sum()
}

/// The linear least-squares (a, b) at a fixed ζ.
fn linear_at(zeta: f64, tau: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = tau.len() as f64;
    let e: Vec<f64> = tau.iter().map(|&t| (-t / zeta).exp()).collect();
    let (se, see) = e.iter().fold((0.0, 0.0), |s, &v| (s.0 + v, s.1 + v * v));
    let sy: f64 = y.iter().sum();
    let sey: f64 = e.iter().zip(y).map(|(a, b)| a * b).sum();
    let det = n * see - se * se;
    (det.abs() > 1e-300).then(|| {
        let b = (n * sey - se * sy) / det;
        ((sy - b * se) / n, b)
    })
}

/// Fits a + b exp(−(t − t₀)/ζ) to (t, y), t₀ the first time; None when there are fewer than 6 points, the
/// window is empty, the decay is not resolved inside the window, or the fit does not converge.
pub fn fit_relaxation(t: &[f64], y: &[f64]) -> Option<ZetaFit> {
    let n = t.len();
    if n < 6 || y.len() != n || t.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let span = t[n - 1] - t[0];
    if span <= 0.0 {
        return None;
    }
    let tau: Vec<f64> = t.iter().map(|&v| v - t[0]).collect();
    let dt = (t[1] - t[0]).max(span * 1e-3);
    // The scale of y, so the damping and the convergence test are relative.
    let y_scale = y
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let zeta0 = span / 3.0;
    let (a0, b0) = linear_at(zeta0, &tau, y)?;
    let mut p = Vector3::new(a0, b0, zeta0.ln());
    let mut cost = residual_sum(&p, &tau, y);
    let mut lambda = 1e-3;
    let mut converged = false;
    for _ in 0..200 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (&ti, &yi) in tau.iter().zip(y) {
            let (m, j) = model(&p, ti);
            jtj += j * j.transpose();
            jtr += j * (yi - m);
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut damped = jtj;
            for k in 0..3 {
                damped[(k, k)] += lambda * jtj[(k, k)].max(1e-300);
            }
            let Some(step) = damped.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let trial = p + step;
            let trial_cost = residual_sum(&trial, &tau, y);
            if trial_cost.is_finite() && trial_cost <= cost {
                let small = step[2].abs() < 1e-10
                    && step[0].abs() < 1e-12 * y_scale
                    && step[1].abs() < 1e-12 * y_scale;
                let flat = cost - trial_cost <= 1e-14 * cost.max(f64::MIN_POSITIVE);
                p = trial;
                cost = trial_cost;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                converged = small || flat;
                break;
            }
            lambda *= 10.0;
        }
        if !improved || converged {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let zeta = p[2].exp();
    if !(zeta > dt && zeta < 2.0 * span) {
        return None;
    }
    // Covariance s² (JᵀJ)⁻¹ at the optimum; the interval of ln ζ with Student's t.
    let mut jtj = Matrix3::zeros();
    for &ti in &tau {
        let j = model(&p, ti).1;
        jtj += j * j.transpose();
    }
    let dof = (n - 3) as f64;
    let s2 = cost / dof;
    let cov = jtj.try_inverse()? * s2;
    let var = cov[(2, 2)];
    if !(var.is_finite() && var >= 0.0) {
        return None;
    }
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let t_quantile = StudentsT::new(0.0, 1.0, dof)
        .ok()?
        .inverse_cdf(0.5 + 0.5 * CONFIDENCE);
    // A relaxation only where its amplitude is resolved: on a series flat to rounding (a
    // drained hold's pressure) the fit's ζ is arbitrary.
    let amplitude_sd = cov[(1, 1)].max(0.0).sqrt();
    if p[1].abs() <= t_quantile * amplitude_sd || p[1].is_nan() {
        return None;
    }
    let half = t_quantile * var.sqrt();
    Some(ZetaFit {
        zeta_s: zeta,
        zeta_interval_s: [(p[2] - half).exp(), (p[2] + half).exp()],
        plateau: p[0],
        amplitude: p[1],
        rms_residual: (cost / n as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic noise in [−1, 1).
    fn noise(k: usize) -> f64 {
        let x = (k as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn an_exact_relaxation_is_recovered_to_rounding() {
        let t: Vec<f64> = (0..80).map(|k| 1.0 + k as f64 * 2.5e-4).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&v| 0.2013 - 3e-5 * (-(v - 1.0) / 3.3e-3).exp())
            .collect();
        let f = fit_relaxation(&t, &y).expect("fit");
        assert!((f.zeta_s / 3.3e-3 - 1.0).abs() < 1e-6, "{f:?}");
        assert!((f.plateau - 0.2013).abs() < 1e-12);
    }

    #[test]
    fn the_interval_covers_the_truth_under_noise_at_about_its_confidence() {
        // 200 noisy series of the same relaxation: the 95 % interval holds the true ζ in
        // 85–100 % of them (binomial spread of 200 draws at 0.95 is ±3 %).
        let truth = 2.0e-3;
        let mut covered = 0;
        let trials = 200;
        for s in 0..trials {
            let t: Vec<f64> = (0..60).map(|k| k as f64 * 2e-4).collect();
            let y: Vec<f64> = t
                .iter()
                .enumerate()
                .map(|(k, &v)| 5.0 + 2.0 * (-v / truth).exp() + 0.02 * noise(s * 1000 + k))
                .collect();
            let f = fit_relaxation(&t, &y).expect("fit");
            if f.zeta_interval_s[0] <= truth && truth <= f.zeta_interval_s[1] {
                covered += 1;
            }
        }
        let rate = covered as f64 / trials as f64;
        assert!((0.85..=1.0).contains(&rate), "coverage {rate}");
    }

    #[test]
    fn no_decay_in_the_window_gives_no_zeta() {
        let t: Vec<f64> = (0..50).map(|k| k as f64 * 1e-3).collect();
        // A straight line: no relaxation resolved inside the window.
        let y: Vec<f64> = t.iter().map(|&v| 1.0 + 0.5 * v).collect();
        assert!(fit_relaxation(&t, &y).is_none());
        assert!(fit_relaxation(&t[..4], &y[..4]).is_none());
        let flat = vec![1.0; 50];
        assert!(fit_relaxation(&t, &flat).is_none());
        // Flat to rounding at a pore pressure's scale: still no ζ.
        let level: Vec<f64> = (0..50).map(|k| 2.0e4 + 1e-11 * noise(k)).collect();
        assert!(fit_relaxation(&t, &level).is_none());
    }
}
