//! The model's domain of validity. The linear pore-pressure model (`eq:diffusion_sink`) will
//! compute any pressure, but the physics it stands for has limits it does not know: a pore
//! fluid below its vapour pressure cavitates (the dilative sink cannot pull harder), a pore
//! pressure above the normal stress opens the layer (negative effective stress, hydrofracture),
//! and a failure pressure beyond σn is one the layer would never reach as a gouge. This module
//! owns those limits: every output that can cross one carries the [`Validity`] flags it
//! crossed, and the CLI and the node show them beside the numbers, never a plain "stable".
//! A scene outside the conditions its calibration covered (`crate::calibration`) is flagged
//! the same way.

use crate::model::Problem;
use serde::Serialize;
use std::fmt;

/// One limit of the model's validity that an answer crossed. Pressures are excess Pa above
/// the scene's reference, as everywhere in the models, with the absolute value alongside.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Validity {
    /// The least-pressurised point reaches below the fluid's vapour pressure.
    Suction {
        /// The lowest pressure reached (Pa, excess); a lower bound where `bound_only`.
        lowest_pressure_pa: f64,
        /// The same, absolute (Pa).
        lowest_absolute_pa: f64,
        /// The fluid's vapour pressure (Pa, absolute).
        vapour_pressure_pa: f64,
        /// Whether `lowest_pressure_pa` is a proven lower bound rather than a computed state
        /// (the analytic forecasts bound the dip; the fd rung computes it).
        bound_only: bool,
    },
    /// The pore pressure exceeds the normal stress: negative effective stress.
    NegativeEffectiveStress {
        /// The highest pressure reached (Pa, excess).
        highest_pressure_pa: f64,
        normal_stress_pa: f64,
    },
    /// The predicted boundary pressure at failure exceeds the normal stress.
    FailureBeyondNormalStress {
        p_fail_pa: f64,
        normal_stress_pa: f64,
    },
    /// The scene lies outside the range of conditions its calibration's runs covered.
    OutsideCalibration {
        /// The dimensionless group, e.g. "L²Ṗ/(8ασn)".
        group: String,
        value: f64,
        low: f64,
        high: f64,
        /// The factor the band's half-widths were widened by.
        band_widened_by: f64,
    },
}

impl fmt::Display for Validity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Validity::Suction {
                lowest_pressure_pa,
                lowest_absolute_pa,
                vapour_pressure_pa,
                bound_only,
            } => write!(
                f,
                "outside the model's validity: the pore pressure {} {:.0} Pa excess ({:.0} Pa \
                 absolute), below the fluid's vapour pressure {:.0} Pa: the fluid would \
                 cavitate, which the linear model does not represent",
                if *bound_only {
                    "may fall to"
                } else {
                    "falls to"
                },
                lowest_pressure_pa,
                lowest_absolute_pa,
                vapour_pressure_pa
            ),
            Validity::NegativeEffectiveStress {
                highest_pressure_pa,
                normal_stress_pa,
            } => write!(
                f,
                "outside the model's validity: the pore pressure reaches {highest_pressure_pa:.0} \
                 Pa, above the normal stress {normal_stress_pa:.0} Pa (negative effective \
                 stress: the layer would open)"
            ),
            Validity::FailureBeyondNormalStress {
                p_fail_pa,
                normal_stress_pa,
            } => write!(
                f,
                "outside the model's validity: failure predicted at P^b = {p_fail_pa:.0} Pa, \
                 beyond the normal stress {normal_stress_pa:.0} Pa"
            ),
            Validity::OutsideCalibration {
                group,
                value,
                low,
                high,
                band_widened_by,
            } => write!(
                f,
                "outside the calibration: {group} = {value:.3e}, its runs covered \
                 {low:.3e}–{high:.3e}; the parameter band is widened ×{band_widened_by:.2}"
            ),
        }
    }
}

impl Validity {
    /// Whether this flag is about the calibration's coverage (the answer stands, on a widened
    /// band) rather than the physics (the answer is outside the model).
    pub fn is_coverage(&self) -> bool {
        matches!(self, Validity::OutsideCalibration { .. })
    }
}

/// The limits crossed by an answer whose pressures range over [`lowest_pa`, `highest_pa`]
/// (excess Pa; `lowest_is_bound` when the lowest is a lower bound) and which predicts failure
/// at `p_fail_pa`, if it does.
pub fn check(
    p: &Problem,
    lowest_pa: f64,
    lowest_is_bound: bool,
    highest_pa: f64,
    p_fail_pa: Option<f64>,
) -> Vec<Validity> {
    let mut flags = Vec::new();
    if lowest_pa < p.suction_limit_pa() {
        flags.push(Validity::Suction {
            lowest_pressure_pa: lowest_pa,
            lowest_absolute_pa: lowest_pa + p.reference_pressure_pa,
            vapour_pressure_pa: p.vapour_pressure_pa,
            bound_only: lowest_is_bound,
        });
    }
    if highest_pa > p.normal_stress_pa {
        flags.push(Validity::NegativeEffectiveStress {
            highest_pressure_pa: highest_pa,
            normal_stress_pa: p.normal_stress_pa,
        });
    }
    if let Some(p_fail) = p_fail_pa.filter(|&v| v > p.normal_stress_pa) {
        flags.push(Validity::FailureBeyondNormalStress {
            p_fail_pa: p_fail,
            normal_stress_pa: p.normal_stress_pa,
        });
    }
    flags
}
