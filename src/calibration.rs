//! A calibration of the fast model on the coupled surrogate, and what a scene that references
//! one does with it. The analytic rungs answer in microseconds but take μ and Kβ from the scene
//! as if known exactly; a campaign of coupled runs knows better. A calibration carries the
//! parameters `eq:pfail` needs, each with its band, the range of conditions its runs covered
//! (in the paper's dimensionless groups, so a lab or field scene with other units can use it),
//! its error on held-out runs, and its provenance.
//!
//! A scene references one with `calibration = "FILE"` (TOML, relative to the scene file) or
//! carries it inline as a `[calibration]` table. [`banded_forecast`] then forecasts at every
//! corner of the band and answers with the worst: the margin an operator sees is the least
//! over the parameters the runs allow, with the spread as its `parameters_pa` term, and a
//! scene or schedule outside the covered ranges is flagged (and the band widened by
//! [`Calibration::outside`]'s rule, or refused).

use crate::forecast::{Forecast, ForecastError, ForecastRequest, forecast};
use crate::planner::{Constraints, Plan, PlanError, plan};
use crate::protocol::MeasuredHistory;
use crate::scene::{Scene, SceneError};
use crate::validity::Validity;
use serde::{Deserialize, Serialize};

/// The most a band is widened for a scene outside the covered ranges: a scene more than this
/// many times beyond them is refused, whatever `outside` says.
pub const MAX_WIDENING: f64 = 10.0;

/// The calibration file format this engine reads.
pub const CALIBRATION_FORMAT: u32 = 1;

/// One fitted parameter: its value and the band the runs allow.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Band {
    pub value: f64,
    pub low: f64,
    pub high: f64,
}

/// A closed range [low, high] of one dimensionless group.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Covered {
    pub low: f64,
    pub high: f64,
}

impl Covered {
    fn contains(&self, v: f64) -> bool {
        v >= self.low && v <= self.high
    }
}

/// The conditions the calibrating runs spanned, in the paper's dimensionless groups.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Coverage {
    /// τ/σn (–).
    pub shear_over_normal: Covered,
    /// The loading number L²Ṗ/(8ασn) (–): the steady lag per unit (1 + 1/Kβ), in σn.
    pub loading_number: Covered,
}

/// How the calibration did on runs it was not fitted on.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HeldOut {
    pub cases: u32,
    /// Cases whose coupled P^b_fail fell inside the band's prediction.
    pub within_band: u32,
    /// The largest |predicted − coupled| P^b_fail over them, in σn (–).
    pub max_error_over_normal: f64,
}

/// Where the calibration came from.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub campaign_hash: String,
    pub engine_commit: String,
    pub cases: u32,
}

/// What to do with a scene outside the covered ranges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum OutsidePolicy {
    /// Answer, flagged, with every band widened by the factor by which the scene lies outside
    /// (a loading number twice the highest covered doubles each band's half-widths), up to
    /// [`MAX_WIDENING`]; μ and Kβ stay above half their fitted low ends.
    Widen,
    /// Refuse with the range and the value.
    Refuse,
}

/// A calibration of `eq:pfail`'s parameters on the coupled surrogate.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub format: u32,
    /// The macroscopic friction μ (–).
    pub friction: Band,
    /// Kβ (–).
    pub k_beta: Band,
    pub coverage: Coverage,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out: Option<HeldOut>,
    pub provenance: Provenance,
    pub outside: OutsidePolicy,
}

/// A calibration that cannot be used, or a scene outside it that the calibration refuses.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration: {field} = {value}: {allowed}")]
    Invalid {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("calibration format {found}: this engine reads format {CALIBRATION_FORMAT}")]
    Format { found: u32 },
    #[error(
        "the scene's {group} = {value:.4e} is outside the calibration's covered range \
         [{low:.4e}, {high:.4e}] (and the calibration says `outside = \"refuse\"`, or the \
         scene is more than {MAX_WIDENING}× beyond it): calibrate on runs that cover it, or \
         remove the scene's calibration"
    )]
    Outside {
        group: &'static str,
        value: f64,
        low: f64,
        high: f64,
    },
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Forecast(#[from] ForecastError),
    #[error(transparent)]
    Plan(#[from] PlanError),
}

impl CalibrationError {
    /// A bad calibration or a scene it refuses is bad input; a forecast that could not be made
    /// is what the forecast says it is.
    pub fn is_input_error(&self) -> bool {
        match self {
            CalibrationError::Forecast(e) => e.is_input_error(),
            CalibrationError::Plan(e) => e.is_input_error(),
            _ => true,
        }
    }
}

impl Calibration {
    /// Checks that every band is ordered, finite and physical and the format is this engine's.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        if self.format != CALIBRATION_FORMAT {
            return Err(CalibrationError::Format { found: self.format });
        }
        let band = |field: &'static str, b: &Band, positive_only: bool| {
            let ordered = b.low <= b.value && b.value <= b.high;
            let finite = b.low.is_finite() && b.high.is_finite();
            if !(ordered && finite && (!positive_only || b.low > 0.0)) {
                return Err(CalibrationError::Invalid {
                    field,
                    value: b.value,
                    allowed: "finite low ≤ value ≤ high, low > 0",
                });
            }
            Ok(())
        };
        band("friction", &self.friction, true)?;
        band("k_beta", &self.k_beta, true)?;
        for (field, c) in [
            (
                "coverage.shear_over_normal",
                self.coverage.shear_over_normal,
            ),
            ("coverage.loading_number", self.coverage.loading_number),
        ] {
            if !(c.low.is_finite() && c.high.is_finite() && 0.0 <= c.low && c.low <= c.high) {
                return Err(CalibrationError::Invalid {
                    field,
                    value: c.low,
                    allowed: "finite 0 ≤ low ≤ high",
                });
            }
        }
        Ok(())
    }

    /// The scene's position in the dimensionless groups the coverage is stated in:
    /// (τ/σn, L²Ṗ/(8ασn)).
    pub fn groups_of(scene: &Scene) -> (f64, f64) {
        let f = &scene.file.fault;
        let l = f.length_m;
        (
            f.shear_stress_pa / f.normal_stress_pa,
            l * l * scene.rate_pa_s / (8.0 * scene.diffusivity_m2_s * f.normal_stress_pa),
        )
    }

    /// Where the scene lies outside the covered ranges: one flag per group, and the factor the
    /// bands widen by (1 inside). Refused instead where the calibration says so.
    pub fn coverage_of(&self, scene: &Scene) -> Result<(Vec<Validity>, f64), CalibrationError> {
        let (shear, loading) = Self::groups_of(scene);
        let mut flags = Vec::new();
        let mut widen: f64 = 1.0;
        for (group, value, range) in [
            ("τ/σn", shear, self.coverage.shear_over_normal),
            ("L²Ṗ/(8ασn)", loading, self.coverage.loading_number),
        ] {
            if range.contains(value) {
                continue;
            }
            if self.outside == OutsidePolicy::Refuse {
                return Err(CalibrationError::Outside {
                    group,
                    value,
                    low: range.low,
                    high: range.high,
                });
            }
            // By how many times the value lies beyond the nearest end (≥ 1). Past
            // MAX_WIDENING the band says nothing: refused whatever the policy.
            let factor = if value > range.high {
                value / range.high.max(f64::MIN_POSITIVE)
            } else {
                range.low / value.max(f64::MIN_POSITIVE)
            };
            if factor.is_nan() || factor > MAX_WIDENING {
                return Err(CalibrationError::Outside {
                    group,
                    value,
                    low: range.low,
                    high: range.high,
                });
            }
            widen = widen.max(factor.max(1.0));
            flags.push(Validity::OutsideCalibration {
                group: group.to_string(),
                value,
                low: range.low,
                high: range.high,
                band_widened_by: factor.max(1.0),
            });
        }
        Ok((flags, widen))
    }

    /// The band widened about its value by `factor` (half-widths × factor), kept positive.
    fn widened(b: Band, factor: f64) -> Band {
        Band {
            value: b.value,
            low: (b.value - factor * (b.value - b.low)).max(0.5 * b.low.min(b.value)),
            high: b.value + factor * (b.high - b.value),
        }
    }

    /// The scenes at the band's value and its four corners (μ low/high × Kβ low/high, in
    /// that order: [μ low Kβ low, μ low Kβ high, μ high Kβ low, μ high Kβ high]), the bands
    /// widened by `widen`.
    pub fn corner_scenes(
        &self,
        scene: &Scene,
        widen: f64,
    ) -> Result<(Scene, Vec<Scene>), CalibrationError> {
        let (mu, kb) = (
            Self::widened(self.friction, widen),
            Self::widened(self.k_beta, widen),
        );
        let at = |mu: f64, kb: f64| -> Result<Scene, SceneError> {
            let mut file = scene.file.clone();
            file.fault.friction = mu;
            file.packing.k_beta = kb;
            Scene::validate(file)
        };
        let nominal = at(mu.value, kb.value)?;
        let mut corners = Vec::with_capacity(4);
        for m in [mu.low, mu.high] {
            for k in [kb.low, kb.high] {
                corners.push(at(m, k)?);
            }
        }
        Ok((nominal, corners))
    }
}

/// The forecast of a calibrated scene: every corner of the band forecast, the worst answering
/// (the least smallest margin, the earliest failure), with `error_budget.parameters_pa` the
/// spread between it and the band's value and the coverage flags in `validity`. A scene
/// without a calibration is forecast as it is.
pub fn banded_forecast(
    scene: &Scene,
    request: &ForecastRequest,
) -> Result<Forecast, CalibrationError> {
    let Some(cal) = &scene.file.calibration else {
        return Ok(forecast(scene, request)?);
    };
    cal.validate()?;
    let (flags, widen) = cal.coverage_of(scene)?;
    let (nominal_scene, corners) = cal.corner_scenes(scene, widen)?;
    let nominal = forecast(&nominal_scene, request)?;
    let mut worst: Option<Forecast> = None;
    let mut corner_flags: Vec<Validity> = nominal.validity.clone();
    for corner in &corners {
        let f = forecast(corner, request)?;
        corner_flags.extend(f.validity.iter().cloned());
        let worse = match &worst {
            None => true,
            Some(w) => worse_than(&f, w),
        };
        if worse {
            worst = Some(f);
        }
    }
    let mut worst = worst.unwrap_or_else(|| nominal.clone());
    if worse_than(&nominal, &worst) {
        worst = nominal.clone();
    }
    // A limit any corner crosses is reported, whichever corner answers: the deepest suction
    // comes with the strongest sink (the lowest Kβ), the earliest failure with the weakest.
    for flag in corner_flags {
        if !worst
            .validity
            .iter()
            .any(|v| std::mem::discriminant(v) == std::mem::discriminant(&flag))
        {
            worst.validity.push(flag);
        }
    }
    worst.error_budget.parameters_pa = (nominal.min_margin_pa - worst.min_margin_pa)
        .abs()
        .max((nominal.margin_pa - worst.margin_pa).abs());
    worst.validity.extend(flags);
    worst.reason = format!(
        "worst of the calibration's band (μ {:.4}–{:.4}, Kβ {:.4}–{:.4}{}); {}",
        cal.friction.low,
        cal.friction.high,
        cal.k_beta.low,
        cal.k_beta.high,
        if widen > 1.0 {
            format!(", widened ×{widen:.2} outside the covered range")
        } else {
            String::new()
        },
        worst.reason
    );
    Ok(worst)
}

/// Whether forecast `a` is worse for the operator than `b`: fails where `b` does not, fails
/// earlier, or keeps a smaller margin.
fn worse_than(a: &Forecast, b: &Forecast) -> bool {
    match (a.t_fail_s, b.t_fail_s) {
        (Some(ta), Some(tb)) => ta < tb,
        (Some(_), None) => true,
        (None, Some(_)) => false,
        (None, None) => a.min_margin_pa < b.min_margin_pa,
    }
}

/// A plan for a calibrated scene: made at the band's worst corner, the least friction (the
/// lowest P_c = σn − τ/μ, so the lowest level safe to hold) and the largest Kβ (the weakest
/// dilative sink, so the least protective lag). A scene without a calibration is planned as it
/// is. The coverage flags go into the plan's `validity`.
pub fn banded_plan(
    scene: &Scene,
    history: Option<&MeasuredHistory>,
    constraints: &Constraints,
) -> Result<Plan, CalibrationError> {
    let Some(cal) = &scene.file.calibration else {
        return Ok(plan(scene, history, constraints)?);
    };
    let (flags, widen) = cal.coverage_of(scene)?;
    let (_, corners) = cal.corner_scenes(scene, widen)?;
    let worst = &corners[1];
    let mut planned = plan(worst, history, constraints)?;
    planned.reason = format!(
        "planned at the calibration band's worst corner (μ = {:.4}, Kβ = {:.4}); {}",
        worst.file.fault.friction, worst.file.packing.k_beta, planned.reason
    );
    planned.validity.extend(flags);
    Ok(planned)
}

/// One coupled run a calibration is fitted on: where it failed and the conditions it ran at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationRun {
    /// P^b at failure on the mean ramp (Pa, excess).
    pub p_fail_pa: f64,
    pub rate_pa_s: f64,
    pub length_m: f64,
    pub diffusivity_m2_s: f64,
    pub normal_stress_pa: f64,
    pub shear_stress_pa: f64,
}

impl CalibrationRun {
    /// (τ/σn, L²Ṗ/(8ασn), P^b_fail/σn).
    fn groups(&self) -> (f64, f64, f64) {
        let sn = self.normal_stress_pa;
        (
            self.shear_stress_pa / sn,
            self.length_m * self.length_m * self.rate_pa_s / (8.0 * self.diffusivity_m2_s * sn),
            self.p_fail_pa / sn,
        )
    }
}

/// Confidence of each band a fit states (two-sided, marginal: μ and Kβ each hold their true
/// value at this rate; the box of their corners, which forecasts and plans take the worst of,
/// holds both at once at least 1 − 2 × (1 − this), 90 %).
pub const BAND_CONFIDENCE: f64 = 0.95;

/// The least-squares line of `eq:pfail` through runs, in σn:
/// P^b_fail/σn − 1 = −(τ/σn)·(1/μ) + (1 + 1/Kβ)·L²Ṗ/(8ασn), linear in 1/μ and s = 1 + 1/Kβ.
struct LineFit {
    /// (1/μ, s).
    coefficients: nalgebra::Vector2<f64>,
    /// (XᵀX)⁻¹.
    inverse_normal: nalgebra::Matrix2<f64>,
    /// Residual variance (σn²-normalised).
    residual_variance: f64,
    /// Student-t quantile of [`BAND_CONFIDENCE`] at the fit's degrees of freedom.
    t_quantile: f64,
}

fn design_row(shear_over_normal: f64, loading: f64) -> nalgebra::RowVector2<f64> {
    nalgebra::RowVector2::new(-shear_over_normal, loading)
}

fn fit_line(runs: &[(f64, f64, f64)]) -> Result<LineFit, CalibrationError> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let n = runs.len();
    if n < 3 {
        return Err(CalibrationError::Invalid {
            field: "runs",
            value: n as f64,
            allowed: "at least 3 failed runs (two parameters and a residual)",
        });
    }
    let x = nalgebra::DMatrix::from_fn(n, 2, |i, j| design_row(runs[i].0, runs[i].1)[j]);
    let y = nalgebra::DVector::from_fn(n, |i, _| runs[i].2 - 1.0);
    let normal = (x.transpose() * &x).fixed_view::<2, 2>(0, 0).into_owned();
    let inverse_normal = normal.try_inverse().ok_or(CalibrationError::Invalid {
        field: "runs",
        value: n as f64,
        allowed: "runs at two or more loading numbers (rates, lengths or α)",
    })?;
    let coefficients: nalgebra::Vector2<f64> =
        inverse_normal * (x.transpose() * &y).fixed_view::<2, 1>(0, 0).into_owned();
    let residuals = &y - &x * nalgebra::DVector::from_column_slice(coefficients.as_slice());
    let dof = (n - 2) as f64;
    let residual_variance = residuals.norm_squared() / dof;
    let t = StudentsT::new(0.0, 1.0, dof).map_err(|_| CalibrationError::Invalid {
        field: "runs",
        value: n as f64,
        allowed: "at least 3 failed runs",
    })?;
    Ok(LineFit {
        coefficients,
        inverse_normal,
        residual_variance,
        t_quantile: t.inverse_cdf(0.5 + 0.5 * BAND_CONFIDENCE),
    })
}

impl LineFit {
    /// The half-width of the confidence band of coefficient `k`.
    fn half_width(&self, k: usize) -> f64 {
        self.t_quantile * (self.residual_variance * self.inverse_normal[(k, k)]).sqrt()
    }

    /// The prediction and the half-width of its prediction interval at a new run's groups.
    fn predict(&self, shear_over_normal: f64, loading: f64) -> (f64, f64) {
        let row = design_row(shear_over_normal, loading);
        let value = (row * self.coefficients)[0] + 1.0;
        let leverage = (row * self.inverse_normal * row.transpose())[0];
        (
            value,
            self.t_quantile * (self.residual_variance * (1.0 + leverage)).sqrt(),
        )
    }
}

/// Fits a calibration to coupled runs by least squares (nalgebra), with [`BAND_CONFIDENCE`]
/// bands from the fit's covariance and Student's t, the covered ranges the runs span, and each
/// run held out once (leave-one-out: fitted on the others, is its P^b_fail inside their
/// prediction interval?).
pub fn fit(
    runs: &[CalibrationRun],
    provenance: Provenance,
    outside: OutsidePolicy,
) -> Result<Calibration, CalibrationError> {
    let groups: Vec<(f64, f64, f64)> = runs.iter().map(CalibrationRun::groups).collect();
    if let Some((i, _)) = groups
        .iter()
        .enumerate()
        .find(|(_, g)| !(g.0.is_finite() && g.1.is_finite() && g.2.is_finite()))
    {
        return Err(CalibrationError::Invalid {
            field: "runs",
            value: i as f64,
            allowed: "finite pressures, rates, lengths, α and stresses in every run",
        });
    }
    let line = fit_line(&groups)?;
    let (m, s) = (line.coefficients[0], line.coefficients[1]);
    let (dm, ds) = (line.half_width(0), line.half_width(1));
    if m - dm <= 0.0 {
        return Err(CalibrationError::Invalid {
            field: "friction",
            value: 1.0 / m,
            allowed: "a fit whose 1/μ band stays above 0: the runs do not bound μ; add runs at \
                      other τ/σn or more seeds",
        });
    }
    if s - ds <= 1.0 {
        return Err(CalibrationError::Invalid {
            field: "k_beta",
            value: 1.0 / (s - 1.0),
            allowed: "a slope 1 + 1/Kβ whose band stays above 1: the runs do not bound Kβ from \
                      above; add faster rates",
        });
    }
    let friction = Band {
        value: 1.0 / m,
        low: 1.0 / (m + dm),
        high: 1.0 / (m - dm),
    };
    let k_beta = Band {
        value: 1.0 / (s - 1.0),
        low: 1.0 / (s + ds - 1.0),
        high: 1.0 / (s - ds - 1.0),
    };
    let span = |k: fn(&(f64, f64, f64)) -> f64| Covered {
        low: groups.iter().map(k).fold(f64::INFINITY, f64::min),
        high: groups.iter().map(k).fold(f64::NEG_INFINITY, f64::max),
    };
    let held_out = (groups.len() >= 4).then(|| {
        let (mut within, mut max_error) = (0u32, 0.0f64);
        for i in 0..groups.len() {
            let others: Vec<_> = groups
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, g)| *g)
                .collect();
            if let Ok(line) = fit_line(&others) {
                let (predicted, half) = line.predict(groups[i].0, groups[i].1);
                let error = (predicted - groups[i].2).abs();
                within += (error <= half) as u32;
                max_error = max_error.max(error);
            }
        }
        HeldOut {
            cases: groups.len() as u32,
            within_band: within,
            max_error_over_normal: max_error,
        }
    });
    let calibration = Calibration {
        format: CALIBRATION_FORMAT,
        friction,
        k_beta,
        coverage: Coverage {
            shear_over_normal: span(|g| g.0),
            loading_number: span(|g| g.1),
        },
        held_out,
        provenance,
        outside,
    };
    calibration.validate()?;
    Ok(calibration)
}
