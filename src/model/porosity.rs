//! Rung 1b: `eq:pfail_phi`, the closed form with friction and packing rigidity that fall as the
//! layer dilates:
//!
//! P = σn − τ/μ(D) + L²Ṗ (1 + 1/(Kβ(D))) / (8α), with the dilation D = Δh/h0 at failure given by
//! the scene's `packing.dilation_law`, D = c ((P − P0)/σn)^e (`fig:dilation` B, e ≈ 3/2), and
//! μ(D), Kβ(D) from `packing.table` (piecewise linear, constant beyond the ends).
//!
//! The equation is implicit in P. Its first root above P0 — the first pressure at which the
//! dilated fault fails — is found by scanning g(P) = P − RHS(P) on `scan_cells` equal cells up to
//! an upper bound where g > 0 is guaranteed, then bisecting the first cell with a sign change.
//! A root pair closer together than one cell can be missed; the cell count is a setting.
//! The error bound adds the closed form's transient bound at the root.

use super::closed_form::{closed_form_pfail_pa, transient_bound_pa};
use super::root::bisect;
use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};
use crate::scene::PackingTable;

/// `eq:pfail_phi`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PorosityDependent {
    pub scan_cells: usize,
}

impl Default for PorosityDependent {
    fn default() -> Self {
        PorosityDependent { scan_cells: 4096 }
    }
}

/// Piecewise-linear interpolation, clamped at the ends. `xs` is strictly increasing.
pub fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    match xs.iter().position(|&xi| xi > x) {
        Some(0) => ys[0],
        None => ys[ys.len() - 1],
        Some(i) => {
            let w = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
            ys[i - 1] + w * (ys[i] - ys[i - 1])
        }
    }
}

impl PorosityDependent {
    fn rhs(p: &Problem, table: &PackingTable, dilation: f64) -> (f64, f64, f64) {
        let mu = interpolate(&table.dilation, &table.friction, dilation);
        let kb = interpolate(&table.dilation, &table.k_beta, dilation);
        let threshold = p.normal_stress_pa - p.shear_stress_pa / mu;
        (closed_form_pfail_pa(p, threshold, kb), threshold, kb)
    }
}

impl FailureModel for PorosityDependent {
    fn kind(&self) -> RungKind {
        RungKind::Porosity
    }

    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        p.require_uniform_diffusivity("porosity")?;
        let rung = "porosity";
        let (table, law) = match (&p.table, &p.dilation_law) {
            (Some(t), Some(l)) => (t, l),
            _ => {
                return Err(ModelError::NotApplicable {
                    rung,
                    reason: "needs [packing.table] (dilation, friction, k_beta) and \
                             [packing.dilation_law] (coefficient, exponent) in the scene"
                        .to_string(),
                });
            }
        };
        let dilation = |pressure: f64| {
            law.coefficient
                * ((pressure - p.initial_pressure_pa).max(0.0) / p.normal_stress_pa)
                    .powf(law.exponent)
        };
        let g = |pressure: f64| pressure - Self::rhs(p, table, dilation(pressure)).0;
        let err = |pressure: f64| 16.0 * f64::EPSILON * (pressure.abs() + p.pressure_scale_pa());
        let p0 = p.initial_pressure_pa;
        if g(p0) >= -err(p0) {
            return Err(ModelError::NotApplicable {
                rung,
                reason: format!(
                    "with the tabulated μ and Kβ at zero dilation the fault fails at the initial \
                     pressure {p0} Pa"
                ),
            });
        }
        // RHS is bounded by its largest tabulated value, so g > 0 beyond it.
        let p_hi = table
            .dilation
            .iter()
            .map(|&d| Self::rhs(p, table, d).0)
            .fold(f64::NEG_INFINITY, f64::max)
            .max(p0)
            * (1.0 + 1e-9)
            + 1.0;
        finite(rung, "upper pressure bound", p_hi)?;
        let n = self.scan_cells.max(1);
        let cell = (p_hi - p0) / n as f64;
        let first = (1..=n)
            .map(|i| p0 + cell * i as f64)
            .find(|&x| g(x) > err(x))
            .ok_or_else(|| ModelError::NoFailure {
                rung,
                horizon_s: (p_hi - p0) / p.rate_pa_s,
                reason: "no sign change of the implicit condition".to_string(),
            })?;
        let lo = (first - cell).max(p0);
        let lo = if g(lo) < -err(lo) { lo } else { p0 };
        let b = bisect(rung, |x| Ok((g(x), err(x))), lo, first, 1e-15, 0.0)?;
        let p_fail = b.mid();
        let (_, threshold, kb) = Self::rhs(p, table, dilation(p_fail));
        let bound = b.half_width() + transient_bound_pa(p, threshold, kb) + err(p_fail);
        let t = finite(rung, "t_s", (p_fail - p0) / p.rate_pa_s)?;
        Ok(FailurePrediction {
            p_fail_pa: finite(rung, "P^b_fail", p_fail)?,
            error_bound_pa: bound,
            t_fail_s: t,
            t_error_bound_s: bound / p.rate_pa_s,
            model: RungKind::Porosity,
            detail: format!(
                "dilation at failure Δh/h0 = {:.4e}, μ = {:.4}, Kβ = {:.4}",
                dilation(p_fail),
                p.shear_stress_pa / (p.normal_stress_pa - threshold),
                kb
            ),
        })
    }
}
