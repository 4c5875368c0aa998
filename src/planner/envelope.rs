//! The envelope: the absolute limits of the pump and of the operator, and the one check that
//! every schedule the planner emits passes through ([`Envelope::check`]).
//!
//! A schedule is a list of steps `(t_k, P_k)`: P^b = P_k from t_k (s after now) on, the last
//! level held. With P_{−1} = P^b now and t_{−1} = 0:
//! - every level P_k ≤ `max_pressure_pa`, except while descending from a present pressure
//!   already above it (each such step must then go down);
//! - every step size |P_k − P_{k−1}| is one the pump can make (a list, or a min–max range);
//! - consecutive steps are at least `min_hold_s` and at most `max_hold_s` apart (the first step
//!   may come at once, or after any delay);
//! - every raise respects the rate: (P_k − P_{k−1}) / (t_k − t_{k−1}) ≤ `max_rate_pa_s`, the
//!   first one measured from now. Withdrawals are not rate-limited (but they are step-limited).

use serde::Serialize;
use thiserror::Error;

/// Relative slack for comparisons against limits (rounding of sums of steps).
const SLACK: f64 = 1e-9;

/// Most steps one schedule may have: a schedule is a list the operator reads and the pump runs,
/// and every forecast that judges it lands a solver step on each of its jumps, so its length
/// bounds the planner's memory and work (a step size far below the distance would otherwise ask
/// for an arbitrarily large allocation).
pub const MAX_SCHEDULE_STEPS: usize = 50_000;

/// A schedule or an envelope the planner refuses.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum EnvelopeError {
    #[error("envelope: {field} = {value}: {allowed}")]
    Setting {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    #[error("schedule step {index}: {message}")]
    Violation { index: usize, message: String },
    #[error(
        "going {distance_pa:.6e} Pa in steps of at most {step_pa:.6e} Pa needs about {steps:.3e} \
         steps, more than the {max_steps} a schedule may have; allow larger steps (--max-step) or \
         a nearer target"
    )]
    TooManySteps {
        distance_pa: f64,
        step_pa: f64,
        steps: f64,
        max_steps: usize,
    },
}

impl EnvelopeError {
    /// An envelope setting or a schedule that breaks the envelope: both are what the user gave.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// The pump's step sizes.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepSizes {
    /// Exactly these sizes (Pa), up or down.
    List(Vec<f64>),
    /// Any size in [min, max] (Pa).
    Range { min_pa: f64, max_pa: f64 },
}

impl StepSizes {
    pub fn allows(&self, size_pa: f64) -> bool {
        let tol = |x: f64| SLACK * x.abs().max(1.0);
        match self {
            StepSizes::List(sizes) => sizes.iter().any(|&s| (s - size_pa).abs() <= tol(s)),
            StepSizes::Range { min_pa, max_pa } => {
                size_pa >= min_pa - tol(*min_pa) && size_pa <= max_pa + tol(*max_pa)
            }
        }
    }

    /// The largest size (Pa).
    pub fn largest_pa(&self) -> f64 {
        match self {
            StepSizes::List(sizes) => sizes.iter().copied().fold(0.0, f64::max),
            StepSizes::Range { max_pa, .. } => *max_pa,
        }
    }

    /// The smallest size (Pa).
    pub fn smallest_pa(&self) -> f64 {
        match self {
            StepSizes::List(sizes) => sizes.iter().copied().fold(f64::INFINITY, f64::min),
            StepSizes::Range { min_pa, .. } => *min_pa,
        }
    }

    /// The largest allowed size ≤ `limit_pa`, if any.
    pub fn largest_within(&self, limit_pa: f64) -> Option<f64> {
        let limit = limit_pa * (1.0 + SLACK);
        match self {
            StepSizes::List(sizes) => sizes
                .iter()
                .copied()
                .filter(|&s| s <= limit)
                .fold(None, |a: Option<f64>, s| Some(a.map_or(s, |a| a.max(s)))),
            StepSizes::Range { min_pa, max_pa } => (limit >= *min_pa).then(|| max_pa.min(limit_pa)),
        }
    }

    /// Sizes summing to the largest total ≤ `distance_pa` that the pump can make with steps no
    /// larger than `cap_pa`, largest first (greedy for a list; exact for a range). Refused when
    /// that takes more than [`MAX_SCHEDULE_STEPS`] steps, before anything is allocated.
    pub fn decompose(&self, distance_pa: f64, cap_pa: f64) -> Result<Vec<f64>, EnvelopeError> {
        if distance_pa.is_nan() || distance_pa <= 0.0 {
            return Ok(Vec::new());
        }
        match self {
            StepSizes::Range { min_pa, max_pa } => {
                let max = max_pa.min(cap_pa);
                if max < *min_pa || distance_pa < *min_pa * (1.0 - SLACK) {
                    return Ok(Vec::new());
                }
                let n = (distance_pa / max * (1.0 - SLACK)).ceil().max(1.0);
                check_steps(distance_pa, max, n)?;
                if n * min_pa <= distance_pa * (1.0 + SLACK) {
                    let size = (distance_pa / n).clamp(*min_pa, max);
                    Ok(vec![size; n as usize])
                } else {
                    Ok(vec![max; (n - 1.0) as usize])
                }
            }
            StepSizes::List(_) => {
                if let Some(largest) = self.largest_within(distance_pa.min(cap_pa)) {
                    check_steps(distance_pa, largest, (distance_pa / largest).floor())?;
                }
                let mut left = distance_pa;
                let mut out = Vec::new();
                while let Some(s) = self.largest_within(left.min(cap_pa)) {
                    if s <= 0.0 {
                        break;
                    }
                    if out.len() >= MAX_SCHEDULE_STEPS {
                        return Err(too_many_steps(distance_pa, s, out.len() as f64 + 1.0));
                    }
                    out.push(s);
                    left -= s;
                }
                Ok(out)
            }
        }
    }
}

fn too_many_steps(distance_pa: f64, step_pa: f64, steps: f64) -> EnvelopeError {
    EnvelopeError::TooManySteps {
        distance_pa,
        step_pa,
        steps,
        max_steps: MAX_SCHEDULE_STEPS,
    }
}

/// Refuses `steps` steps of `step_pa` over `distance_pa` beyond [`MAX_SCHEDULE_STEPS`] (NaN and
/// infinite counts included).
pub(crate) fn check_steps(distance_pa: f64, step_pa: f64, steps: f64) -> Result<(), EnvelopeError> {
    if steps.is_finite() && steps <= MAX_SCHEDULE_STEPS as f64 {
        Ok(())
    } else {
        Err(too_many_steps(distance_pa, step_pa, steps))
    }
}

/// The absolute limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Envelope {
    /// No level above this (Pa, excess).
    pub max_pressure_pa: f64,
    /// No raise faster than this, step size over the time since the previous step (Pa/s).
    pub max_rate_pa_s: f64,
    pub step_sizes: StepSizes,
    /// Shortest time between steps (s).
    pub min_hold_s: f64,
    /// Longest time between steps inside a schedule (s); the last level is held indefinitely.
    pub max_hold_s: f64,
}

impl Envelope {
    /// Checks the envelope itself: finite, positive, consistent.
    pub fn validate(&self) -> Result<(), EnvelopeError> {
        let bad = |field, value, allowed: &str| EnvelopeError::Setting {
            field,
            value,
            allowed: allowed.to_string(),
        };
        if !self.max_pressure_pa.is_finite() {
            return Err(bad(
                "max_pressure_pa",
                self.max_pressure_pa,
                "a finite pressure",
            ));
        }
        if !(self.max_rate_pa_s.is_finite() && self.max_rate_pa_s > 0.0) {
            return Err(bad(
                "max_rate_pa_s",
                self.max_rate_pa_s,
                "a positive rate in Pa/s",
            ));
        }
        if !(self.min_hold_s.is_finite() && self.min_hold_s >= 0.0) {
            return Err(bad("min_hold_s", self.min_hold_s, "≥ 0 s"));
        }
        if !(self.max_hold_s.is_finite()
            && self.max_hold_s > 0.0
            && self.max_hold_s >= self.min_hold_s)
        {
            return Err(bad(
                "max_hold_s",
                self.max_hold_s,
                "a positive time ≥ min_hold_s",
            ));
        }
        match &self.step_sizes {
            StepSizes::List(sizes) => {
                if sizes.is_empty() {
                    return Err(bad("step_sizes", 0.0, "at least one allowed step size"));
                }
                for &s in sizes {
                    if !(s.is_finite() && s > 0.0) {
                        return Err(bad("step_sizes", s, "positive step sizes in Pa"));
                    }
                }
            }
            StepSizes::Range { min_pa, max_pa } => {
                if !(min_pa.is_finite() && *min_pa > 0.0) {
                    return Err(bad("min_step_pa", *min_pa, "a positive step in Pa"));
                }
                if !(max_pa.is_finite() && max_pa >= min_pa) {
                    return Err(bad("max_step_pa", *max_pa, "a finite step ≥ min_step_pa"));
                }
            }
        }
        // The smallest step at the largest rate must fit in the longest hold.
        let t_min = self.step_sizes.smallest_pa() / self.max_rate_pa_s;
        if t_min > self.max_hold_s * (1.0 + SLACK) {
            return Err(bad(
                "max_hold_s",
                self.max_hold_s,
                &format!(
                    "the smallest step at max_rate_pa_s takes {t_min:.3} s, longer than the \
                     longest hold; raise max_hold_s or max_rate_pa_s, or allow smaller steps"
                ),
            ));
        }
        Ok(())
    }

    /// The shortest time a raise of `size_pa` may follow the previous step (s).
    pub fn raise_spacing_s(&self, size_pa: f64) -> f64 {
        (size_pa / self.max_rate_pa_s).max(self.min_hold_s)
    }

    /// The absolute check of a schedule (times s after now, levels Pa) from `now_pa`.
    pub fn check(
        &self,
        now_pa: f64,
        times_s: &[f64],
        pressures_pa: &[f64],
    ) -> Result<(), EnvelopeError> {
        let violation = |index: usize, message: String| EnvelopeError::Violation { index, message };
        if times_s.len() != pressures_pa.len() {
            return Err(violation(
                0,
                format!(
                    "{} times but {} pressures",
                    times_s.len(),
                    pressures_pa.len()
                ),
            ));
        }
        let tol_p = |x: f64| SLACK * x.abs().max(1.0);
        let (mut t_prev, mut p_prev) = (0.0, now_pa);
        for (k, (&t, &p)) in times_s.iter().zip(pressures_pa).enumerate() {
            if !(t.is_finite() && p.is_finite()) {
                return Err(violation(k, format!("({t} s, {p} Pa) is not finite")));
            }
            if t < 0.0 || (k > 0 && t <= t_prev) {
                return Err(violation(
                    k,
                    format!("time {t} s is not after the previous step's {t_prev} s"),
                ));
            }
            let dp = p - p_prev;
            if p > self.max_pressure_pa + tol_p(self.max_pressure_pa) && dp >= 0.0 {
                return Err(violation(
                    k,
                    format!(
                        "level {p:.1} Pa exceeds the maximum pressure {:.1} Pa",
                        self.max_pressure_pa
                    ),
                ));
            }
            if !self.step_sizes.allows(dp.abs()) {
                return Err(violation(
                    k,
                    format!("a step of {dp:.3} Pa is not one the pump makes"),
                ));
            }
            let gap = t - t_prev;
            if k > 0 && gap < self.min_hold_s * (1.0 - SLACK) {
                return Err(violation(
                    k,
                    format!(
                        "{gap:.4} s after the previous step, under min_hold_s = {} s",
                        self.min_hold_s
                    ),
                ));
            }
            if k > 0 && gap > self.max_hold_s * (1.0 + SLACK) {
                return Err(violation(
                    k,
                    format!(
                        "{gap:.4} s after the previous step, over max_hold_s = {} s",
                        self.max_hold_s
                    ),
                ));
            }
            if dp > 0.0 && dp > self.max_rate_pa_s * gap * (1.0 + SLACK) {
                return Err(violation(
                    k,
                    format!(
                        "a raise of {dp:.1} Pa in {gap:.4} s is {:.1} Pa/s, over max_rate_pa_s = \
                         {:.1} Pa/s",
                        dp / gap.max(f64::MIN_POSITIVE),
                        self.max_rate_pa_s
                    ),
                ));
            }
            t_prev = t;
            p_prev = p;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env() -> Envelope {
        Envelope {
            max_pressure_pa: 30_000.0,
            max_rate_pa_s: 1000.0,
            step_sizes: StepSizes::Range {
                min_pa: 100.0,
                max_pa: 1000.0,
            },
            min_hold_s: 0.5,
            max_hold_s: 60.0,
        }
    }

    #[test]
    fn check_catches_each_limit() {
        let e = env();
        assert!(
            e.check(20_000.0, &[1.0, 2.0], &[21_000.0, 22_000.0])
                .is_ok()
        );
        assert!(e.check(20_000.0, &[0.5], &[21_000.0]).is_err(), "rate");
        assert!(e.check(20_000.0, &[2.0], &[22_000.0]).is_err(), "step size");
        assert!(
            e.check(29_500.0, &[1.0], &[30_500.0]).is_err(),
            "max pressure"
        );
        assert!(
            e.check(20_000.0, &[1.0, 1.2], &[21_000.0, 21_100.0])
                .is_err(),
            "min hold"
        );
        assert!(
            e.check(20_000.0, &[1.0, 100.0], &[21_000.0, 21_100.0])
                .is_err(),
            "max hold"
        );
        assert!(
            e.check(20_000.0, &[0.0], &[19_000.0]).is_ok(),
            "withdrawal at once"
        );
        assert!(
            e.check(31_500.0, &[0.0, 0.5], &[30_500.0, 29_500.0])
                .is_ok(),
            "descending"
        );
        assert!(e.check(20_000.0, &[f64::NAN], &[21_000.0]).is_err());
    }

    #[test]
    fn decompose_reaches_the_largest_total() {
        let r = StepSizes::Range {
            min_pa: 900.0,
            max_pa: 1000.0,
        };
        assert_eq!(r.decompose(1100.0, f64::INFINITY), Ok(vec![1000.0]));
        assert_eq!(r.decompose(1900.0, f64::INFINITY), Ok(vec![950.0, 950.0]));
        assert_eq!(r.decompose(800.0, f64::INFINITY), Ok(vec![]));
        let l = StepSizes::List(vec![1000.0, 250.0]);
        assert_eq!(
            l.decompose(2600.0, f64::INFINITY),
            Ok(vec![1000.0, 1000.0, 250.0, 250.0])
        );
    }

    #[test]
    fn decompose_refuses_a_schedule_too_long_to_allocate() {
        let tiny = StepSizes::Range {
            min_pa: 1e-12,
            max_pa: 1e-12,
        };
        let e = tiny.decompose(1e4, f64::INFINITY).unwrap_err();
        assert!(matches!(e, EnvelopeError::TooManySteps { .. }), "{e}");
        assert!(e.to_string().contains("--max-step"), "{e}");
        let list = StepSizes::List(vec![1000.0]);
        assert!(list.decompose(1e25, f64::INFINITY).is_err());
        assert!(list.decompose(f64::INFINITY, f64::INFINITY).is_err());
        // At the ceiling itself it still answers.
        let at = list.decompose(1000.0 * MAX_SCHEDULE_STEPS as f64, f64::INFINITY);
        assert_eq!(at.map(|v| v.len()), Ok(MAX_SCHEDULE_STEPS));
    }
}
