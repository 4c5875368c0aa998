//! Boundary-pressure histories and schedules: what P^b has done (a measured series) and what it
//! will do (a proposed schedule), joined into one [`BoundaryPath`] that the finite-difference
//! rung follows.
//!
//! Conventions, stated once:
//! - pressures are excess over the scene's hydrostatic reference (Pa); a measured series is
//!   converted at the edge ([`MeasuredHistory::from_csv_str`]);
//! - between samples P^b is linear; before the first sample the layer is taken as equilibrated
//!   at the first sample's pressure;
//! - the dilative sink is Ṡ/(Kβ), where S is the trailing moving average of P^b over the
//!   scene's `injection.sink_smoothing_s` (w). Measured Ṗ^b is noisy, and Kβ ≈ 0.1 would
//!   amplify that noise tenfold into the layer; the average keeps the sink's total (S reaches
//!   P^b) and, with w = t_h, turns a staircase into exactly the mean-rate (`uniform`) sink.
//!   With w = 0 the sink is Ṗ^b itself and a jump drops the interior by ΔP/(Kβ) at once
//!   (the `impulsive` model).

use crate::model::fd::BoundaryHistory;
use crate::scene::MeasuredPressure;
use thiserror::Error;

/// A history or schedule that cannot be used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProtocolError {
    #[error("{origin} line {line}: {message}")]
    Csv {
        origin: String,
        line: usize,
        message: String,
    },
    #[error("{origin}: no samples; a history needs at least one row under its header")]
    Empty { origin: String },
    #[error(
        "{origin} line {line}: time_s = {t_s} is not after the previous sample's {prev_s} s; \
         sort the samples by time and drop repeated stamps"
    )]
    NotIncreasing {
        origin: String,
        line: usize,
        t_s: f64,
        prev_s: f64,
    },
    #[error("schedule: {0}")]
    Schedule(String),
}

impl ProtocolError {
    /// A history or schedule the user gave that cannot be used.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// The two headers a history or schedule CSV may have, as error messages quote them.
pub const ACCEPTED_HEADERS: &str =
    "`time_s,absolute_pressure_pa` (absolute) or `time_s,excess_pressure_pa` (excess)";

/// How far (Pa) a measured sample may sit from the scene's initial pressure P0 before the
/// reader warns: well beyond any excess a lab gouge sees, and about one atmosphere, the size of
/// an absolute/excess mix-up.
pub const IMPLAUSIBLE_DISTANCE_PA: f64 = 100e3;

/// A measured boundary-pressure series: strictly increasing times (s), excess pressures (Pa).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MeasuredHistory {
    times_s: Vec<f64>,
    pressures_pa: Vec<f64>,
}

impl MeasuredHistory {
    /// From parallel arrays of excess pressures; `origin` names the source in errors.
    pub fn new(
        times_s: Vec<f64>,
        pressures_pa: Vec<f64>,
        origin: &str,
    ) -> Result<MeasuredHistory, ProtocolError> {
        let mut h = MeasuredHistory::default();
        for (i, (&t, &p)) in times_s.iter().zip(&pressures_pa).enumerate() {
            h.push(t, p).map_err(|e| relabel(e, origin, i + 1))?;
        }
        if h.is_empty() {
            return Err(ProtocolError::Empty {
                origin: origin.to_string(),
            });
        }
        Ok(h)
    }

    /// Reads CSV whose header names the pressure's kind: `time_s,absolute_pressure_pa`
    /// (converted with `reference_pressure_pa`) or `time_s,excess_pressure_pa`. A bare
    /// `pressure_pa` is refused: the same numbers read as absolute or as excess differ by the
    /// reference pressure, and nothing in the file says which was meant. Blank lines and `#`
    /// comments are skipped.
    pub fn from_csv_str(
        text: &str,
        origin: &str,
        reference_pressure_pa: f64,
    ) -> Result<MeasuredHistory, ProtocolError> {
        let csv_err = |line: usize, message: String| ProtocolError::Csv {
            origin: origin.to_string(),
            line,
            message,
        };
        let mut rows = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (header_line, header) = rows.next().ok_or_else(|| ProtocolError::Empty {
            origin: origin.to_string(),
        })?;
        let columns: Vec<&str> = header.split(',').map(str::trim).collect();
        let kind = match columns.as_slice() {
            ["time_s", "absolute_pressure_pa"] => MeasuredPressure::Absolute,
            ["time_s", "excess_pressure_pa"] => MeasuredPressure::Excess,
            ["time_s", "pressure_pa"] => {
                return Err(csv_err(
                    header_line,
                    format!(
                        "header `{header}` does not say whether the pressures are absolute or \
                         excess over the reference {reference_pressure_pa} Pa; name the column: \
                         {ACCEPTED_HEADERS}"
                    ),
                ));
            }
            _ => {
                return Err(csv_err(
                    header_line,
                    format!("header `{header}`: expected {ACCEPTED_HEADERS}"),
                ));
            }
        };
        let mut h = MeasuredHistory::default();
        for (line, row) in rows {
            let fields: Vec<&str> = row.split(',').map(str::trim).collect();
            if fields.len() != 2 {
                return Err(csv_err(
                    line,
                    format!("`{row}`: expected 2 fields, time_s and pressure"),
                ));
            }
            let number = |name: &str, s: &str| -> Result<f64, ProtocolError> {
                let v: f64 = s
                    .parse()
                    .map_err(|_| csv_err(line, format!("{name} `{s}` is not a number")))?;
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(csv_err(line, format!("{name} = {v} is not finite")))
                }
            };
            let t = number("time_s", fields[0])?;
            let p = number("pressure", fields[1])?;
            let excess = match kind {
                MeasuredPressure::Absolute => {
                    if p < 0.0 {
                        return Err(csv_err(
                            line,
                            format!("absolute pressure {p} Pa is negative"),
                        ));
                    }
                    p - reference_pressure_pa
                }
                MeasuredPressure::Excess if p < -reference_pressure_pa => {
                    return Err(csv_err(
                        line,
                        format!(
                            "excess pressure {p} Pa is below −{reference_pressure_pa} Pa, a \
                             negative absolute pressure; if these are absolute pressures name \
                             the column `absolute_pressure_pa`"
                        ),
                    ));
                }
                MeasuredPressure::Excess => p,
            };
            h.push(t, excess).map_err(|e| relabel(e, origin, line))?;
        }
        if h.is_empty() {
            return Err(ProtocolError::Empty {
                origin: origin.to_string(),
            });
        }
        Ok(h)
    }

    /// A warning when a sample sits more than [`IMPLAUSIBLE_DISTANCE_PA`] from the scene's
    /// initial excess pressure `p0_pa`: the likely cause is absolute values under an excess
    /// header or the reverse, and the message says so (the farthest sample is named).
    pub fn distance_warning(&self, p0_pa: f64, reference_pressure_pa: f64) -> Option<String> {
        let (t_s, p_pa) = self
            .times_s
            .iter()
            .zip(&self.pressures_pa)
            .map(|(&t, &p)| (t, p))
            .max_by(|a, b| (a.1 - p0_pa).abs().total_cmp(&(b.1 - p0_pa).abs()))?;
        let off_pa = p_pa - p0_pa;
        if off_pa.abs() <= IMPLAUSIBLE_DISTANCE_PA {
            return None;
        }
        let likely = if off_pa < 0.0 {
            "excess values under an `absolute_pressure_pa` header"
        } else {
            "absolute values under an `excess_pressure_pa` header"
        };
        Some(format!(
            "the sample at t = {t_s} s is {p_pa:.1} Pa excess, {:.1} kPa from the scene's \
             P0 = {p0_pa:.1} Pa excess; this looks like {likely} (absolute = excess + the \
             reference {reference_pressure_pa} Pa): check the header",
            off_pa.abs() / 1e3
        ))
    }

    /// Appends a sample; times must increase strictly.
    pub fn push(&mut self, t_s: f64, pressure_pa: f64) -> Result<(), ProtocolError> {
        if !t_s.is_finite() || !pressure_pa.is_finite() {
            return Err(ProtocolError::Csv {
                origin: String::new(),
                line: 0,
                message: format!("sample ({t_s} s, {pressure_pa} Pa) is not finite"),
            });
        }
        if let Some(&prev_s) = self.times_s.last()
            && t_s <= prev_s
        {
            return Err(ProtocolError::NotIncreasing {
                origin: String::new(),
                line: 0,
                t_s,
                prev_s,
            });
        }
        self.times_s.push(t_s);
        self.pressures_pa.push(pressure_pa);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.times_s.len()
    }
    pub fn is_empty(&self) -> bool {
        self.times_s.is_empty()
    }
    pub fn times_s(&self) -> &[f64] {
        &self.times_s
    }
    pub fn pressures_pa(&self) -> &[f64] {
        &self.pressures_pa
    }
    /// The last sample (s, Pa).
    pub fn last(&self) -> Option<(f64, f64)> {
        Some((*self.times_s.last()?, *self.pressures_pa.last()?))
    }

    /// Robust estimate of the sample noise σ (Pa): the median absolute residual of each sample
    /// against the line through its two neighbours (zero for any piecewise-linear trend, however
    /// unevenly sampled), scaled to σ of independent Gaussian noise (the residual's variance is
    /// 1.5–2 σ²; 1.5 is used, so σ is if anything overestimated). Steps, being rare, barely move
    /// a median.
    pub fn noise_pa(&self) -> f64 {
        if self.len() < 3 {
            return 0.0;
        }
        let (t, p) = (&self.times_s, &self.pressures_pa);
        let mut r: Vec<f64> = (1..self.len() - 1)
            .map(|i| {
                let w = (t[i] - t[i - 1]) / (t[i + 1] - t[i - 1]);
                (p[i] - (p[i - 1] + w * (p[i + 1] - p[i - 1]))).abs()
            })
            .collect();
        1.4826 * median(&mut r) / 1.5f64.sqrt()
    }

    /// Median sampling interval (s); 0 for fewer than two samples.
    pub fn median_interval_s(&self) -> f64 {
        if self.len() < 2 {
            return 0.0;
        }
        let mut d: Vec<f64> = self.times_s.windows(2).map(|w| w[1] - w[0]).collect();
        median(&mut d)
    }

    /// Gaps: intervals longer than `factor` × the median interval, as (start s, end s, |ΔP| Pa).
    pub fn gaps(&self, factor: f64) -> Vec<(f64, f64, f64)> {
        gaps_longer_than(
            &self.times_s,
            &self.pressures_pa,
            factor * self.median_interval_s(),
        )
    }
}

fn relabel(e: ProtocolError, origin: &str, line: usize) -> ProtocolError {
    match e {
        ProtocolError::Csv { message, .. } => ProtocolError::Csv {
            origin: origin.to_string(),
            line,
            message,
        },
        ProtocolError::NotIncreasing { t_s, prev_s, .. } => ProtocolError::NotIncreasing {
            origin: origin.to_string(),
            line,
            t_s,
            prev_s,
        },
        other => other,
    }
}

/// Intervals of a series longer than `limit_s`, as (start s, end s, |ΔP| Pa).
pub fn gaps_longer_than(
    times_s: &[f64],
    pressures_pa: &[f64],
    limit_s: f64,
) -> Vec<(f64, f64, f64)> {
    (1..times_s.len().min(pressures_pa.len()))
        .filter(|&i| times_s[i] - times_s[i - 1] > limit_s)
        .map(|i| {
            (
                times_s[i - 1],
                times_s[i],
                (pressures_pa[i] - pressures_pa[i - 1]).abs(),
            )
        })
        .collect()
}

/// Median by selection, O(n): a forecast on a long history must not sort it.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let n = v.len();
    let (_, &mut upper, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        upper
    } else {
        let lower = v[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// What the boundary pressure does after "now" (the last measured sample).
#[derive(Debug, Clone, PartialEq)]
pub enum Schedule {
    /// Hold P^b at its present value (shut-in: injection stops, the boundary stays pressurised).
    Hold,
    /// A constant-rate ramp from the present pressure (Pa/s).
    Ramp { rate_pa_s: f64 },
    /// Steps of `step_pa` every `hold_s`, the first one `first_step_s` after now.
    Staircase {
        step_pa: f64,
        hold_s: f64,
        first_step_s: f64,
    },
    /// Explicit steps: P^b = `pressures_pa[k]` from `times_s[k]` (s after now) on.
    Steps {
        times_s: Vec<f64>,
        pressures_pa: Vec<f64>,
    },
}

impl Schedule {
    /// Reads a schedule CSV: time in s after now (increasing, ≥ 0) and the pressure held from
    /// that time on, under the same headers as a history ([`ACCEPTED_HEADERS`]; absolute
    /// pressures are converted with `reference_pressure_pa`).
    pub fn from_csv_str(
        text: &str,
        origin: &str,
        reference_pressure_pa: f64,
    ) -> Result<Schedule, ProtocolError> {
        let h = MeasuredHistory::from_csv_str(text, origin, reference_pressure_pa)?;
        if h.times_s()[0] < 0.0 {
            return Err(ProtocolError::Schedule(format!(
                "{origin}: the first step is at {} s; schedule times are seconds after now, ≥ 0",
                h.times_s()[0]
            )));
        }
        Ok(Schedule::Steps {
            times_s: h.times_s,
            pressures_pa: h.pressures_pa,
        })
    }

    /// The mean rate of the schedule (Pa/s), for reports.
    pub fn equivalent_rate_pa_s(&self, now_pa: f64) -> f64 {
        match self {
            Schedule::Hold => 0.0,
            Schedule::Ramp { rate_pa_s } => *rate_pa_s,
            Schedule::Staircase {
                step_pa, hold_s, ..
            } => step_pa / hold_s,
            Schedule::Steps {
                times_s,
                pressures_pa,
            } => match (times_s.last(), pressures_pa.last()) {
                (Some(&t), Some(&p)) if t > 0.0 => (p - now_pa) / t,
                _ => 0.0,
            },
        }
    }
}

/// Absolute time of step k of a staircase whose first step is `first_s` after `origin_s`.
/// Every place that names a step's time goes through this one expression, so a time the solver
/// lands on (a value returned here) counts that step exactly: `floor((t − t0)/t_h)` on such a
/// time can come out one short and move the jump to the end of the next solver step.
pub fn staircase_step_s(origin_s: f64, first_s: f64, hold_s: f64, k: u64) -> f64 {
    origin_s + (first_s + k as f64 * hold_s)
}

/// Steps k ≥ 0 of that staircase taken by t: those at or before t, or strictly before it for
/// the left limit.
pub fn staircase_steps_taken(
    t_s: f64,
    origin_s: f64,
    first_s: f64,
    hold_s: f64,
    left: bool,
) -> u64 {
    if !(hold_s > 0.0 && hold_s.is_finite()) {
        // No staircase to count (scenes and schedules refuse such a hold): one step at most.
        return (staircase_step_s(origin_s, first_s, 0.0, 0) <= t_s) as u64;
    }
    let x = ((t_s - origin_s) - first_s) / hold_s;
    // NaN (an unusable time) counts no steps, like a time before the first.
    if x.is_nan() || x <= -1.0 {
        return 0;
    }
    let taken = |k: u64| {
        let t_k = staircase_step_s(origin_s, first_s, hold_s, k);
        if left { t_k < t_s } else { t_k <= t_s }
    };
    // The estimate is off by at most one either way; settle it on the exact step times.
    let mut n = x.floor().max(0.0) as u64;
    while n < u64::MAX && taken(n) {
        n += 1;
    }
    while n > 0 && !taken(n - 1) {
        n -= 1;
    }
    n
}

/// P^b(t) over all time: the measured part up to now, then the schedule, with the moving-average
/// sink of the module doc. Times are absolute (the history's clock).
#[derive(Debug, Clone, PartialEq)]
pub struct BoundaryPath {
    times_s: Vec<f64>,
    pressures_pa: Vec<f64>,
    /// ∫_{t0}^{t_i} P^b ds at each sample (Pa·s), trapezoidal (exact for linear segments).
    integral_pa_s: Vec<f64>,
    schedule: Schedule,
    k_beta: f64,
    window_s: f64,
    /// Sample times in the measured part the solver lands a step on (and restarts damped
    /// after): both ends of every interval over which P^b changes by more than a threshold.
    landings_s: Vec<f64>,
    /// For a `Steps` schedule, Σ_{j<k} (P_j − P_{j−1}) t_j before each step k (Pa·s, P_{−1} =
    /// the pressure now): the integral over the schedule is then one search and a few terms,
    /// not a pass over every step (a long schedule is integrated at every solver step).
    step_moments_pa_s: Vec<f64>,
}

/// [`BoundaryPath::step_moments_pa_s`] of `schedule` from the pressure `now_pa`.
fn step_moments_pa_s(schedule: &Schedule, now_pa: f64) -> Vec<f64> {
    let Schedule::Steps {
        times_s,
        pressures_pa,
    } = schedule
    else {
        return Vec::new();
    };
    let mut moments = Vec::with_capacity(times_s.len() + 1);
    let (mut acc, mut prev) = (0.0, now_pa);
    moments.push(0.0);
    for (&t, &p) in times_s.iter().zip(pressures_pa) {
        acc += (p - prev) * t;
        prev = p;
        moments.push(acc);
    }
    moments
}

impl BoundaryPath {
    /// A path from a non-empty history, a schedule after its last sample, the scene's Kβ and
    /// sink smoothing window.
    pub fn new(
        history: &MeasuredHistory,
        schedule: Schedule,
        k_beta: f64,
        window_s: f64,
    ) -> BoundaryPath {
        let (times_s, pressures_pa) = (history.times_s.clone(), history.pressures_pa.clone());
        let mut integral_pa_s = Vec::with_capacity(times_s.len());
        let mut acc = 0.0;
        for i in 0..times_s.len() {
            if i > 0 {
                acc +=
                    0.5 * (times_s[i] - times_s[i - 1]) * (pressures_pa[i] + pressures_pa[i - 1]);
            }
            integral_pa_s.push(acc);
        }
        let step_moments_pa_s = step_moments_pa_s(&schedule, pressures_pa[pressures_pa.len() - 1]);
        BoundaryPath {
            times_s,
            pressures_pa,
            integral_pa_s,
            step_moments_pa_s,
            schedule,
            k_beta,
            window_s,
            landings_s: Vec::new(),
        }
    }

    /// The same path, with the solver landing on every measured sample where P^b kinks by more
    /// than `threshold_pa`: the slope change times the shorter adjacent interval (the second
    /// difference, for even sampling). A measured staircase rises by a whole step between two
    /// samples: inside a solver step that rise is a jump the step does not see (its boundary is
    /// linear between the step's ends), so Crank–Nicolson misplaces it and the coarse–fine
    /// estimate misses the error. Landing on both kinks of the rise resolves it. A straight
    /// stretch, however sparsely sampled, has no kinks; the threshold keeps noise out.
    pub fn landing_on_changes_over(mut self, threshold_pa: f64) -> BoundaryPath {
        let (t, p) = (&self.times_s, &self.pressures_pa);
        let mut landings = Vec::new();
        for i in 1..t.len().saturating_sub(1) {
            let (dt0, dt1) = (t[i] - t[i - 1], t[i + 1] - t[i]);
            let kink = ((p[i + 1] - p[i]) / dt1 - (p[i] - p[i - 1]) / dt0) * dt0.min(dt1);
            if kink.abs() > threshold_pa {
                landings.push(t[i]);
            }
        }
        self.landings_s = landings;
        self
    }

    /// The same measured part with another schedule.
    pub fn with_schedule(&self, schedule: Schedule) -> BoundaryPath {
        BoundaryPath {
            step_moments_pa_s: step_moments_pa_s(&schedule, self.now_pa()),
            schedule,
            ..self.clone()
        }
    }

    pub fn start_s(&self) -> f64 {
        self.times_s[0]
    }
    pub fn now_s(&self) -> f64 {
        self.times_s[self.times_s.len() - 1]
    }
    pub fn now_pa(&self) -> f64 {
        self.pressures_pa[self.pressures_pa.len() - 1]
    }
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The measured part at t ≤ now: linear between samples, constant before the first.
    fn measured_pa(&self, t_s: f64) -> f64 {
        let (ts, ps) = (&self.times_s, &self.pressures_pa);
        let i = ts.partition_point(|&x| x <= t_s);
        if i == 0 {
            ps[0]
        } else if i == ts.len() {
            ps[ts.len() - 1]
        } else {
            let w = (t_s - ts[i - 1]) / (ts[i] - ts[i - 1]);
            ps[i - 1] + w * (ps[i] - ps[i - 1])
        }
    }

    fn measured_integral_pa_s(&self, t_s: f64) -> f64 {
        let (ts, ps) = (&self.times_s, &self.pressures_pa);
        let i = ts.partition_point(|&x| x <= t_s);
        if i == 0 {
            (t_s - ts[0]) * ps[0]
        } else {
            let p = self.measured_pa(t_s);
            self.integral_pa_s[i - 1] + 0.5 * (t_s - ts[i - 1]) * (ps[i - 1] + p)
        }
    }

    /// The schedule's pressure at absolute t ≥ now; `left` takes the limit from below. Jumps
    /// are compared in absolute time, as `jumps_s` reports them.
    fn future_pa(&self, t_s: f64, left: bool) -> f64 {
        let (now, p0) = (self.now_s(), self.now_pa());
        match &self.schedule {
            Schedule::Hold => p0,
            Schedule::Ramp { rate_pa_s } => p0 + rate_pa_s * (t_s - now),
            Schedule::Staircase {
                step_pa,
                hold_s,
                first_step_s,
            } => {
                p0 + step_pa * staircase_steps_taken(t_s, now, *first_step_s, *hold_s, left) as f64
            }
            Schedule::Steps {
                times_s,
                pressures_pa,
            } => {
                let n = if left {
                    times_s.partition_point(|&t| now + t < t_s)
                } else {
                    times_s.partition_point(|&t| now + t <= t_s)
                };
                if n == 0 { p0 } else { pressures_pa[n - 1] }
            }
        }
    }

    /// ∫_{now}^{now+τ} P^b ds under the schedule (Pa·s).
    fn future_integral_pa_s(&self, tau_s: f64) -> f64 {
        let p0 = self.now_pa();
        match &self.schedule {
            Schedule::Hold => p0 * tau_s,
            Schedule::Ramp { rate_pa_s } => p0 * tau_s + 0.5 * rate_pa_s * tau_s * tau_s,
            Schedule::Staircase {
                step_pa,
                hold_s,
                first_step_s,
            } => {
                let n = staircase_steps_taken(tau_s, 0.0, *first_step_s, *hold_s, false) as f64;
                p0 * tau_s + step_pa * (n * (tau_s - first_step_s) - hold_s * n * (n - 1.0) / 2.0)
            }
            Schedule::Steps {
                times_s,
                pressures_pa,
            } => {
                // p0 τ + Σ_{t_k ≤ τ} (P_k − P_{k−1})(τ − t_k), with the t_k-weighted part summed
                // once in `step_moments_pa_s`.
                let n = times_s.partition_point(|&t| t <= tau_s);
                let level = if n == 0 { p0 } else { pressures_pa[n - 1] };
                p0 * tau_s + (level - p0) * tau_s - self.step_moments_pa_s[n]
            }
        }
    }

    fn integral_pa_s(&self, t_s: f64) -> f64 {
        let now = self.now_s();
        if t_s <= now {
            self.measured_integral_pa_s(t_s)
        } else {
            self.measured_integral_pa_s(now) + self.future_integral_pa_s(t_s - now)
        }
    }

    /// The moving average S(t) that drives the sink (Pa); `left` for the left limit (only
    /// differs from S(t) at a jump when the window is 0).
    pub fn smoothed_pa(&self, t_s: f64, left: bool) -> f64 {
        if self.window_s > 0.0 {
            (self.integral_pa_s(t_s) - self.integral_pa_s(t_s - self.window_s)) / self.window_s
        } else if left {
            self.pressure_left_pa(t_s)
        } else {
            self.pressure_pa(t_s)
        }
    }
}

impl BoundaryHistory for BoundaryPath {
    fn pressure_pa(&self, t_s: f64) -> f64 {
        let now = self.now_s();
        if t_s < now {
            self.measured_pa(t_s)
        } else {
            self.future_pa(t_s, false)
        }
    }
    fn pressure_left_pa(&self, t_s: f64) -> f64 {
        let now = self.now_s();
        if t_s <= now {
            self.measured_pa(t_s)
        } else {
            self.future_pa(t_s, true)
        }
    }
    fn sink_pa_s(&self, t0_s: f64, t1_s: f64) -> f64 {
        let dt = t1_s - t0_s;
        if dt <= 0.0 {
            return 0.0;
        }
        (self.smoothed_pa(t1_s, true) - self.smoothed_pa(t0_s, false)) / (dt * self.k_beta)
    }
    fn jumps_s(&self, t0_s: f64, t1_s: f64) -> Vec<f64> {
        let now = self.now_s();
        let first = self.landings_s.partition_point(|&t| t <= t0_s);
        let mut landed: Vec<f64> = self.landings_s[first..]
            .iter()
            .copied()
            .take_while(|&t| t <= t1_s)
            .collect();
        if t1_s <= now {
            return landed;
        }
        // Candidates come from the same expressions `future_pa` compares against, and are
        // filtered in absolute time: a jump the solver has just landed on must not come back.
        let candidates: Vec<f64> = match &self.schedule {
            Schedule::Hold | Schedule::Ramp { .. } => Vec::new(),
            Schedule::Staircase {
                hold_s,
                first_step_s,
                ..
            } => {
                let k0 = staircase_steps_taken(t0_s.max(now), now, *first_step_s, *hold_s, false)
                    .saturating_sub(1);
                (k0..)
                    .map(|k| staircase_step_s(now, *first_step_s, *hold_s, k))
                    .take_while(|&t| t <= t1_s + hold_s)
                    .collect()
            }
            Schedule::Steps { times_s, .. } => {
                // Only the steps in (t0, t1]: a long schedule is asked at every solver step.
                let from = times_s.partition_point(|&t| now + t <= t0_s);
                let to = times_s.partition_point(|&t| now + t <= t1_s);
                times_s[from..to].iter().map(|&t| now + t).collect()
            }
        };
        landed.extend(candidates.into_iter().filter(|&t| t > t0_s && t <= t1_s));
        landed
    }
    fn interior_drop_at_jump_pa(&self, t_s: f64) -> f64 {
        if self.window_s > 0.0 {
            0.0
        } else {
            (self.pressure_pa(t_s) - self.pressure_left_pa(t_s)) / self.k_beta
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_history(n: usize, dt: f64, rate: f64) -> MeasuredHistory {
        let t: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
        let p: Vec<f64> = t.iter().map(|t| 1000.0 + rate * t).collect();
        MeasuredHistory::new(t, p, "test").unwrap()
    }

    /// Every jump the solver is told about is a jump at exactly that time: the post-jump level
    /// at t, the pre-jump level just before. (Counting steps as ⌊(t − now)/t_h⌋ on the reported
    /// times came out one short at some holds and moved those jumps a solver step late.)
    #[test]
    fn reported_jumps_are_jumps_at_exactly_those_times() {
        let now = 17.3;
        let h = ramp_history(174, 0.1, 3.0);
        let schedules = [
            Schedule::Staircase {
                step_pa: 1000.0,
                hold_s: 0.3,
                first_step_s: 0.3,
            },
            Schedule::Steps {
                times_s: (1..200).map(|k| k as f64 * 0.1).collect(),
                pressures_pa: (1..200).map(|k| 1100.0 + 100.0 * k as f64).collect(),
            },
        ];
        for schedule in schedules {
            let path = BoundaryPath::new(&h, schedule.clone(), 0.1, 0.0);
            let jumps = path.jumps_s(now, now + 19.0);
            assert!(jumps.len() > 50, "{schedule:?}");
            for t in jumps {
                let dp = path.pressure_pa(t) - path.pressure_left_pa(t);
                assert!(
                    dp > 50.0,
                    "{schedule:?}: no jump at t = {t:.17} (ΔP = {dp})"
                );
            }
        }
        let fd = crate::model::fd::ProtocolHistory {
            initial_pressure_pa: 0.0,
            rate_pa_s: 1000.0 / 0.3,
            step_pa: 1000.0,
            hold_s: 0.3,
            k_beta: 0.1,
            staircase: Some(crate::scene::StaircaseSink::Uniform),
        };
        for t in fd.jumps_s(0.0, 100.0) {
            assert_eq!(
                fd.pressure_pa(t) - fd.pressure_left_pa(t),
                1000.0,
                "t = {t:.17}"
            );
        }
    }

    #[test]
    fn integrals_are_exact_for_piecewise_linear_and_steps() {
        let h = ramp_history(11, 0.5, 10.0);
        let path = BoundaryPath::new(
            &h,
            Schedule::Staircase {
                step_pa: 7.0,
                hold_s: 2.0,
                first_step_s: 2.0,
            },
            0.1,
            1.0,
        );
        // Measured part: ∫0^t (1000 + 10 s) ds.
        let exact = |t: f64| 1000.0 * t + 5.0 * t * t;
        for t in [0.0, 0.3, 2.7, 5.0] {
            assert!((path.integral_pa_s(t) - exact(t)).abs() < 1e-9);
        }
        // Future: P = 1050 + 7 k for now + 2k ≤ t.
        let tau = 5.0;
        let brute: f64 = (0..500000)
            .map(|i| {
                let s = (i as f64 + 0.5) * tau / 500000.0;
                path.pressure_pa(5.0 + s) * tau / 500000.0
            })
            .sum();
        assert!((path.integral_pa_s(10.0) - exact(5.0) - brute).abs() < 1e-3);
    }

    #[test]
    fn staircase_with_window_hold_gives_the_uniform_sink() {
        let h = MeasuredHistory::new(vec![0.0], vec![100.0], "t").unwrap();
        let path = BoundaryPath::new(
            &h,
            Schedule::Staircase {
                step_pa: 10.0,
                hold_s: 2.0,
                first_step_s: 2.0,
            },
            0.5,
            2.0,
        );
        // After the first full hold the smoothed rate is exactly ΔP/t_h everywhere.
        for (t0, t1) in [(2.0, 2.3), (3.1, 3.9), (10.0, 17.0)] {
            let s = path.sink_pa_s(t0, t1);
            assert!((s - 10.0 / 2.0 / 0.5).abs() < 1e-9, "{s}");
        }
    }

    #[test]
    fn csv_errors_name_the_line() {
        let bad = "time_s,absolute_pressure_pa\n0,1e5\n1,abc\n";
        let e = MeasuredHistory::from_csv_str(bad, "h.csv", 1e5).unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        let unsorted = "time_s,excess_pressure_pa\n0,1\n2,1\n1,1\n";
        let e = MeasuredHistory::from_csv_str(unsorted, "h.csv", 1e5).unwrap_err();
        assert!(e.to_string().contains("line 4"), "{e}");
        let header = "t,p\n0,1\n";
        assert!(MeasuredHistory::from_csv_str(header, "h.csv", 0.0).is_err());
        let nan = "time_s,excess_pressure_pa\n0,NaN\n";
        assert!(MeasuredHistory::from_csv_str(nan, "h.csv", 0.0).is_err());
        let ok = "# lab run 7\ntime_s,absolute_pressure_pa\n0,101325\n\n1,101425\n";
        let h = MeasuredHistory::from_csv_str(ok, "h.csv", 101325.0).unwrap();
        assert_eq!(h.pressures_pa(), &[0.0, 100.0]);
    }

    #[test]
    fn a_bare_pressure_column_is_refused_naming_both_headers() {
        // Excess values a user might write under the bare header: read as absolute they would
        // be 80 kPa below the reference.
        let text = "time_s,pressure_pa\n0,20000\n1,21000\n2,22000\n";
        for e in [
            MeasuredHistory::from_csv_str(text, "h.csv", 101325.0).unwrap_err(),
            Schedule::from_csv_str(text, "s.csv", 101325.0).unwrap_err(),
        ] {
            let m = e.to_string();
            assert!(m.contains("line 1"), "{m}");
            assert!(m.contains("`time_s,absolute_pressure_pa`"), "{m}");
            assert!(m.contains("`time_s,excess_pressure_pa`"), "{m}");
        }
    }

    #[test]
    fn an_excess_below_minus_the_reference_is_refused() {
        let text = "time_s,excess_pressure_pa\n0,0\n1,-101326\n";
        let m = MeasuredHistory::from_csv_str(text, "h.csv", 101325.0)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("line 3") && m.contains("absolute_pressure_pa"),
            "{m}"
        );
    }

    #[test]
    fn a_history_100_kpa_from_p0_is_warned_about() {
        let reference = 101325.0;
        // Excess readings given as absolute: 20 kPa excess read as 20 kPa absolute.
        let text = "time_s,absolute_pressure_pa\n0,20000\n1,21000\n";
        let h = MeasuredHistory::from_csv_str(text, "h.csv", reference).unwrap();
        let w = h.distance_warning(20000.0, reference).unwrap();
        assert!(
            w.contains("excess values under an `absolute_pressure_pa`"),
            "{w}"
        );
        // Absolute readings under the excess header.
        let text = "time_s,excess_pressure_pa\n0,121325\n";
        let h = MeasuredHistory::from_csv_str(text, "h.csv", reference).unwrap();
        let w = h.distance_warning(0.0, reference).unwrap();
        assert!(
            w.contains("absolute values under an `excess_pressure_pa`"),
            "{w}"
        );
        // 99 kPa is inside the band.
        let text = "time_s,excess_pressure_pa\n0,0\n1,99000\n";
        let h = MeasuredHistory::from_csv_str(text, "h.csv", reference).unwrap();
        assert_eq!(h.distance_warning(0.0, reference), None);
    }

    #[test]
    fn noise_estimate_sees_noise_not_trend() {
        let h = ramp_history(1000, 0.1, 500.0);
        assert!(h.noise_pa() < 1e-6);
        // Uneven sampling of a trend is not noise.
        let t: Vec<f64> = (0..500).map(|i| (i as f64).powf(1.3) * 0.1).collect();
        let p: Vec<f64> = t.iter().map(|t| 20.0 + 300.0 * t).collect();
        assert!(MeasuredHistory::new(t, p, "uneven").unwrap().noise_pa() < 1e-6);
        let mut rng = 12345u64;
        let mut gauss = || {
            // Box–Muller on a tiny LCG: enough for a test of the estimator.
            let mut u = || {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
        };
        let t: Vec<f64> = (0..4000).map(|i| i as f64 * 0.1).collect();
        let p: Vec<f64> = t.iter().map(|t| 500.0 * t + 50.0 * gauss()).collect();
        let noisy = MeasuredHistory::new(t, p, "n").unwrap();
        let sigma = noisy.noise_pa();
        assert!((sigma - 50.0).abs() < 5.0, "σ = {sigma}");
    }
}
