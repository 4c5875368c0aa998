//! The pressure profile along the fault at one instant, and the two numbers an operator reads
//! off it: the failure margin P_c − min_x P (Pa; positive = stable) and the fraction of the layer
//! already above the Mohr–Coulomb threshold P_c.
//!
//! For symmetric injection every rung's profile is symmetric and falls monotonically from the
//! boundary to the centre, so min_x P = P(L/2) and the part above P_c is [0, x_c] ∪ [L − x_c, L],
//! with x_c found by certified bisection on [0, L/2].

use super::root::bisect_bracketed;
use super::series::Summed;
use super::{ModelError, Problem};
use serde::Serialize;

/// A profile and its summary figures, each with an error bound.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Profile {
    /// Time since the start of injection (s).
    pub t_s: f64,
    pub boundary_pressure_pa: f64,
    pub threshold_pa: f64,
    pub x_m: Vec<f64>,
    pub pressure_pa: Vec<f64>,
    pub pressure_error_bound_pa: Vec<f64>,
    /// P_c − P(L/2) (Pa).
    pub margin_pa: f64,
    pub margin_error_bound_pa: f64,
    /// Fraction of the layer length with P ≥ P_c (–).
    pub fraction_above_threshold: f64,
    pub fraction_error_bound: f64,
}

/// Samples `pressure(x)` at `points` equally spaced points on [0, L] and summarises it.
pub fn profile(
    p: &Problem,
    t_s: f64,
    boundary_pressure_pa: f64,
    points: usize,
    pressure: impl Fn(f64) -> Result<Summed, ModelError>,
) -> Result<Profile, ModelError> {
    let l = p.length_m;
    let points = points.max(2);
    let mut x_m = Vec::with_capacity(points);
    let mut pressure_pa = Vec::with_capacity(points);
    let mut bounds = Vec::with_capacity(points);
    for i in 0..points {
        let x = l * i as f64 / (points - 1) as f64;
        // The boundary value is imposed, not summed.
        let s = if i == 0 || i == points - 1 {
            Summed {
                value: boundary_pressure_pa,
                error_bound: 0.0,
                terms: 0,
            }
        } else {
            pressure(x)?
        };
        x_m.push(x);
        pressure_pa.push(s.value);
        bounds.push(s.error_bound);
    }
    let centre = pressure(0.5 * l)?;
    let excess = |x: f64| -> Result<(f64, f64), ModelError> {
        let s = pressure(x)?;
        Ok((s.value - p.threshold_pa, s.error_bound))
    };
    let (fraction, fraction_err) = if boundary_pressure_pa < p.threshold_pa {
        (0.0, 0.0)
    } else if centre.value - centre.error_bound >= p.threshold_pa {
        (1.0, 0.0)
    } else {
        // Certified negative at the centre, non-negative at the boundary: bisect for x_c,
        // phrased as an increasing function of the distance from the boundary.
        let b = bisect_bracketed(
            |d| excess(d).map(|(v, e)| (-v, e)),
            0.0,
            0.5 * l,
            1e-12,
            0.0,
        )?;
        (2.0 * b.mid() / l, 2.0 * b.half_width() / l)
    };
    Ok(Profile {
        t_s,
        boundary_pressure_pa,
        threshold_pa: p.threshold_pa,
        x_m,
        pressure_pa,
        pressure_error_bound_pa: bounds,
        margin_pa: p.threshold_pa - centre.value,
        margin_error_bound_pa: centre.error_bound,
        fraction_above_threshold: fraction,
        fraction_error_bound: fraction_err,
    })
}
