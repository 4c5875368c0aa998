//! The strategies: each builds a schedule inside the envelope and judges it, the level bound
//! where it applies (exact, microseconds), else the forecast's finite-difference rung.

use super::envelope::{EnvelopeError, MAX_SCHEDULE_STEPS, check_steps};
use super::{Action, Constraints, PlanError, PlanSchedule, Proposal, Strategy};
use crate::forecast::{ForecastRequest, forecast};
use crate::model::Problem;
use crate::protocol::MeasuredHistory;
use crate::scene::Scene;
use std::cmp::Ordering;

/// Roache's safety factor for a two-grid discretisation estimate (–).
const GCI_SAFETY_FACTOR: f64 = 3.0;

/// What every strategy needs to know.
pub struct Context<'a> {
    pub scene: &'a Scene,
    pub history: Option<&'a MeasuredHistory>,
    pub constraints: &'a Constraints,
    pub now_pa: f64,
    pub threshold_pa: f64,
    pub required_margin_pa: f64,
    pub level_error_pa: f64,
    /// min(P_c − required margin, max pressure) (Pa).
    pub safe_level_pa: f64,
    /// min_hold_s, but at least 10⁻⁶ L²/α (s).
    pub min_spacing_s: f64,
    /// C per unit rate, L² (1 + 1/Kβ)/(8α) (s).
    pub lag_per_rate_s: f64,
}

impl Context<'_> {
    fn env(&self) -> &super::Envelope {
        &self.constraints.envelope
    }

    /// The largest step that keeps every raise within the rate and the longest hold (Pa).
    fn raise_cap_pa(&self) -> f64 {
        self.env().max_rate_pa_s * self.env().max_hold_s
    }

    /// The shortest spacing between steps: min_hold_s, and never zero (times must increase).
    fn min_spacing_s(&self) -> f64 {
        self.min_spacing_s
    }

    /// The level the staircase reaches going up to the safe level, or the level a reduction
    /// reaches going down to it (Pa); refused where that takes more steps than a schedule may
    /// have.
    pub fn highest_safe_reachable_pa(&self) -> Result<f64, EnvelopeError> {
        Ok(if self.now_pa <= self.safe_level_pa {
            let sizes = self
                .env()
                .step_sizes
                .decompose(self.safe_level_pa - self.now_pa, self.raise_cap_pa())?;
            self.now_pa + sizes.iter().sum::<f64>()
        } else {
            self.now_pa
                - cover(&self.env().step_sizes, self.now_pa - self.safe_level_pa)?
                    .iter()
                    .sum::<f64>()
        })
    }

    fn smallest_step_pa(&self) -> f64 {
        self.env().step_sizes.smallest_pa()
    }
}

/// Step sizes summing to at least `distance_pa` (for a reduction, which may go lower); refused
/// beyond [`MAX_SCHEDULE_STEPS`] steps, before anything is allocated.
fn cover(sizes: &super::StepSizes, distance_pa: f64) -> Result<Vec<f64>, EnvelopeError> {
    use super::StepSizes;
    if distance_pa.is_nan() || distance_pa <= 0.0 {
        return Ok(Vec::new());
    }
    let largest = sizes.largest_pa();
    check_steps(distance_pa, largest, (distance_pa / largest).ceil())?;
    Ok(match sizes {
        StepSizes::Range { min_pa, max_pa } => {
            let n = (distance_pa / max_pa).ceil().max(1.0);
            vec![(distance_pa / n).clamp(*min_pa, *max_pa); n as usize]
        }
        StepSizes::List(_) => {
            let mut left = distance_pa;
            let mut out = Vec::new();
            while left > 0.0 {
                let s = sizes
                    .largest_within(left)
                    .unwrap_or_else(|| sizes.smallest_pa());
                if out.len() >= MAX_SCHEDULE_STEPS {
                    return Err(EnvelopeError::TooManySteps {
                        distance_pa,
                        step_pa: s,
                        steps: out.len() as f64 + 1.0,
                        max_steps: MAX_SCHEDULE_STEPS,
                    });
                }
                out.push(s);
                left -= s;
            }
            out
        }
    })
}

/// A staircase up from now by `sizes`, step k at the rate `max_rate × rate_factor(level)`.
fn rise(ctx: &Context, sizes: &[f64], rate_factor: impl Fn(f64) -> f64) -> PlanSchedule {
    let env = ctx.env();
    let mut s = PlanSchedule::default();
    let (mut t, mut b) = (0.0, ctx.now_pa);
    for (k, &size) in sizes.iter().enumerate() {
        let rate = env.max_rate_pa_s * rate_factor(b).clamp(0.0, 1.0);
        let mut gap = (size / rate).max(ctx.min_spacing_s());
        if k > 0 {
            gap = gap.min(env.max_hold_s);
        }
        t += gap;
        b += size;
        s.step_times_s.push(t);
        s.step_pressures_pa.push(b);
    }
    s
}

/// Steps down from `from_pa` by `sizes`, `spacing_s` apart, the first `first_s` after `t0_s`.
fn descend(
    s: &mut PlanSchedule,
    from_pa: f64,
    sizes: &[f64],
    t0_s: f64,
    first_s: f64,
    spacing_s: f64,
) {
    let (mut t, mut b) = (t0_s + first_s, from_pa);
    for &size in sizes {
        b -= size;
        s.step_times_s.push(t);
        s.step_pressures_pa.push(b);
        t += spacing_s;
    }
}

/// Time the schedule first reaches `level_pa` (from below), s after now.
fn time_reaching(s: &PlanSchedule, level_pa: f64, slack_pa: f64) -> Option<f64> {
    s.step_times_s
        .iter()
        .zip(&s.step_pressures_pa)
        .find(|(_, p)| **p >= level_pa - slack_pa)
        .map(|(t, _)| *t)
}

fn rise_rate(ctx: &Context, s: &PlanSchedule, until_s: f64) -> f64 {
    let peak = s
        .step_times_s
        .iter()
        .zip(&s.step_pressures_pa)
        .take_while(|(t, _)| **t <= until_s)
        .map(|(_, p)| *p)
        .fold(ctx.now_pa, f64::max);
    if until_s > 0.0 {
        (peak - ctx.now_pa) / until_s
    } else {
        0.0
    }
}

/// A proposal judged by the level bound.
fn level_judged(
    ctx: &Context,
    strategy: Strategy,
    schedule: PlanSchedule,
    note: String,
) -> Proposal {
    let peak = schedule.peak_pa(ctx.now_pa);
    let final_pa = schedule.final_pa(ctx.now_pa);
    let min_margin = ctx.threshold_pa - peak - ctx.level_error_pa;
    let slack = ctx.smallest_step_pa() * (1.0 + 1e-9);
    let target = ctx.constraints.target_pa;
    let reaches = (final_pa - target).abs() < slack
        && target <= ctx.safe_level_pa + 1e-9 * ctx.safe_level_pa.abs().max(1.0);
    let time = if final_pa >= ctx.now_pa {
        time_reaching(&schedule, final_pa, 1e-9 * final_pa.abs().max(1.0))
    } else {
        Some(schedule.last_time_s())
    };
    let rate = time
        .map(|t| rise_rate(ctx, &schedule, t))
        .unwrap_or(0.0)
        .max(0.0);
    Proposal {
        strategy,
        safe: min_margin >= ctx.required_margin_pa * (1.0 - 1e-9) - 1e-9,
        reaches_target: reaches,
        time_to_target_s: time,
        final_pa,
        peak_pa: peak,
        equivalent_rate_pa_s: rate,
        min_margin_pa: min_margin,
        margin_now_pa: ctx.threshold_pa - ctx.now_pa - ctx.level_error_pa,
        judged_by: "level-bound".into(),
        error_bound_pa: ctx.level_error_pa,
        note,
        schedule,
    }
}

/// A proposal judged by a forecast (the finite-difference rung, for an explicit schedule).
fn forecast_judged(
    ctx: &Context,
    strategy: Strategy,
    schedule: PlanSchedule,
    note: String,
) -> Result<Proposal, PlanError> {
    let p = Problem::from_scene(ctx.scene);
    let diffusion_s = p.length_m * p.length_m / p.diffusivity_m2_s;
    let final_pa = schedule.final_pa(ctx.now_pa);
    // After the last step the level bound holds: the forecast must cover the steps, and a
    // little more so that the last step's transient is seen.
    let horizon = (schedule.last_time_s() + 0.25 * diffusion_s).max(1e-3 * diffusion_s);
    let request = ForecastRequest {
        history: ctx.history.cloned(),
        schedule: Some(schedule.as_schedule()),
        horizon_s: horizon,
        tolerance_pa: ctx.constraints.tolerance_pa,
    };
    let f = forecast(ctx.scene, &request)?;
    // The forecast's discretisation term is the plain two-grid difference, exact for a
    // second-order run in its asymptotic range; a plan is a safety decision on a schedule the
    // forecast has not seen converge (a fast withdrawal restarts damped at every step, first
    // order there), so it takes Roache's grid-convergence-index factor Fs = 3 for a two-grid
    // estimate whose order is not verified.
    let bound = f.error_bound_pa + (GCI_SAFETY_FACTOR - 1.0) * f.error_budget.discretisation_pa;
    // A second opinion on a fixed grid (128 cells, 400 steps per L²/α): the forecast's own
    // estimate compares two of its grids, which agree exactly where the smallest margin sits on
    // the boundary; their disagreement with this run is added to the bound.
    let curve = super::verify::margin_curve(ctx.scene, ctx.history, &schedule, horizon, 128, 400)?;
    let curve_min = curve
        .iter()
        .map(|m| m.margin_pa)
        .fold(f64::INFINITY, f64::min);
    let bound = bound + (f.min_margin_pa - curve_min).abs();
    let required = ctx
        .required_margin_pa
        .max(ctx.constraints.min_margin_bounds * bound);
    let over_horizon = if f.fails_within_horizon || curve_min <= 0.0 {
        0.0
    } else {
        f.min_margin_pa.min(curve_min) - bound
    };
    let after = ctx.threshold_pa - final_pa - ctx.level_error_pa;
    let min_margin = over_horizon.min(after);
    let peak = schedule.peak_pa(ctx.now_pa);
    let target = ctx.constraints.target_pa;
    let slack = ctx.smallest_step_pa() * (1.0 + 1e-9);
    let time = if peak > ctx.now_pa {
        time_reaching(&schedule, peak.min(target), slack)
    } else {
        Some(schedule.last_time_s())
    };
    let reaches = match strategy {
        Strategy::Cyclic => peak >= target - slack,
        _ => (final_pa - target).abs() < slack,
    };
    let rate = time
        .map(|t| rise_rate(ctx, &schedule, t))
        .unwrap_or(0.0)
        .max(0.0);
    Ok(Proposal {
        strategy,
        safe: !f.fails_within_horizon && min_margin >= required,
        reaches_target: reaches,
        time_to_target_s: time,
        final_pa,
        peak_pa: peak,
        equivalent_rate_pa_s: rate,
        min_margin_pa: min_margin,
        margin_now_pa: f.margin_pa - bound,
        judged_by: format!("{} (forecast)", f.model.name()),
        error_bound_pa: bound,
        note: if f.fails_within_horizon {
            format!(
                "{note}; the centre reaches P_c {:.2} s after now at P^b = {:.0} Pa",
                f.t_fail_s.unwrap_or(f64::NAN),
                f.p_fail_pa.unwrap_or(f64::NAN)
            )
        } else {
            note
        },
        schedule,
    })
}

/// Staying at the present level.
pub fn hold(ctx: &Context) -> Proposal {
    level_judged(
        ctx,
        Strategy::Hold,
        PlanSchedule::default(),
        "no step within the envelope moves toward the target".into(),
    )
}

/// Builds and judges every candidate.
pub fn propose(ctx: &Context) -> Result<Vec<Proposal>, PlanError> {
    let env = ctx.env();
    let target = ctx.constraints.target_pa;
    let mut out = Vec::new();
    let spacing = ctx.min_spacing_s();
    if ctx.now_pa > ctx.safe_level_pa + 1e-9 * ctx.safe_level_pa.abs().max(1.0) {
        // The present level is not safe to hold: down to the safe level (or the target, if
        // lower), as fast as the pump allows and at the rate limit, judged by the forecast.
        let goal = ctx.safe_level_pa.min(target);
        let sizes = cover(&env.step_sizes, ctx.now_pa - goal)?;
        let mut fast = PlanSchedule::default();
        descend(&mut fast, ctx.now_pa, &sizes, 0.0, 0.0, spacing);
        if ctx.now_pa <= ctx.threshold_pa - ctx.required_margin_pa {
            // Above the maximum pressure but below P_c − margin: every level of the descent is
            // below the present one, so the level bound judges it.
            out.push(level_judged(
                ctx,
                Strategy::Reduce,
                fast,
                format!("down to {goal:.0} Pa, under the maximum pressure"),
            ));
            return Ok(out);
        }
        out.push(forecast_judged(
            ctx,
            Strategy::Reduce,
            fast,
            format!("withdraw to {goal:.0} Pa at once, steps {spacing:.3} s apart"),
        )?);
        let slow_gap =
            (env.step_sizes.largest_pa() / env.max_rate_pa_s).clamp(spacing, env.max_hold_s);
        if slow_gap > spacing * (1.0 + 1e-9) {
            let mut slow = PlanSchedule::default();
            descend(&mut slow, ctx.now_pa, &sizes, 0.0, 0.0, slow_gap);
            out.push(forecast_judged(
                ctx,
                Strategy::Reduce,
                slow,
                format!("withdraw to {goal:.0} Pa at the rate limit, steps {slow_gap:.3} s apart"),
            )?);
        }
        return Ok(out);
    }
    if target < ctx.now_pa - ctx.smallest_step_pa() {
        let sizes = cover(&env.step_sizes, ctx.now_pa - target)?;
        // Do not go below the target by more than a step's rounding.
        let mut s = PlanSchedule::default();
        descend(&mut s, ctx.now_pa, &sizes, 0.0, 0.0, spacing);
        out.push(level_judged(
            ctx,
            Strategy::Reduce,
            s,
            format!("down to the target {target:.0} Pa"),
        ));
        return Ok(out);
    }
    let goal = target.min(ctx.safe_level_pa);
    let sizes = env
        .step_sizes
        .decompose(goal - ctx.now_pa, ctx.raise_cap_pa())?;
    if sizes.is_empty() {
        out.push(hold(ctx));
    } else {
        let constant = rise(ctx, &sizes, |_| 1.0);
        out.push(level_judged(
            ctx,
            Strategy::ConstantRate,
            constant,
            format!("{} steps at the rate limit", sizes.len()),
        ));
        // Slowing down as the level margin shrinks: full rate while the margin to the goal is
        // more than half of the way, down to a quarter of it at the goal.
        let span = (goal - ctx.now_pa).max(f64::MIN_POSITIVE);
        let tapered = rise(ctx, &sizes, |b| (0.25 + 1.5 * (goal - b) / span).min(1.0));
        out.push(level_judged(
            ctx,
            Strategy::Tapered,
            tapered,
            "the rate falls to a quarter as the level nears the goal".into(),
        ));
    }
    // Above the safe level only a transient visit: rise fast, withdraw before the centre
    // catches up.
    let above = target > ctx.safe_level_pa + ctx.smallest_step_pa() * 1e-6;
    if above && !ctx.constraints.hold_safe_forever && target <= env.max_pressure_pa {
        out.extend(cyclic(ctx, spacing)?);
    }
    Ok(out)
}

fn cyclic(ctx: &Context, spacing: f64) -> Result<Vec<Proposal>, PlanError> {
    let env = ctx.env();
    let target = ctx.constraints.target_pa;
    let up = env
        .step_sizes
        .decompose(target - ctx.now_pa, ctx.raise_cap_pa())?;
    if up.is_empty() {
        return Ok(Vec::new());
    }
    let schedule = rise(ctx, &up, |_| 1.0);
    let peak = schedule.final_pa(ctx.now_pa);
    let t_peak = schedule.last_time_s();
    let lag = ctx.lag_per_rate_s * env.max_rate_pa_s;
    let step_max = env.step_sizes.largest_pa();
    if ctx.history.is_none() && peak - lag - step_max >= ctx.threshold_pa - ctx.required_margin_pa {
        // From an equilibrated start the centre lags by at most C (+ one step for a
        // staircase): it is within the margin of P_c before the boundary gets there.
        let mut prop = level_judged(
            ctx,
            Strategy::Cyclic,
            schedule,
            format!(
                "at the largest rate the centre lags by at most C = {lag:.0} Pa (+ one step of \
                 {step_max:.0} Pa), so it is within the margin of P_c before P^b reaches \
                 {peak:.0} Pa"
            ),
        );
        prop.safe = false;
        prop.judged_by = "closed-form".into();
        prop.min_margin_pa = (ctx.threshold_pa - (peak - lag - step_max)).min(prop.min_margin_pa);
        return Ok(vec![prop]);
    }
    let down = cover(&env.step_sizes, peak - ctx.safe_level_pa)?;
    let mut out = Vec::new();
    let gaps = [
        spacing,
        (step_max / env.max_rate_pa_s).clamp(spacing, env.max_hold_s),
    ];
    for (i, &gap) in gaps.iter().enumerate() {
        if i == 1 && gap <= gaps[0] * (1.0 + 1e-9) {
            break;
        }
        let mut s = schedule.clone();
        descend(&mut s, peak, &down, t_peak, gap, gap);
        out.push(forecast_judged(
            ctx,
            Strategy::Cyclic,
            s,
            format!(
                "up to {peak:.0} Pa at the rate limit, then down to {:.0} Pa in steps {gap:.3} s \
                 apart",
                peak - down.iter().sum::<f64>()
            ),
        )?);
    }
    Ok(out)
}

/// Orders proposals best first: safe before unsafe; among safe, reaching the target, then the
/// final level nearest the target, then the sooner; among unsafe, the larger margin.
pub fn rank(proposals: &mut [Proposal]) {
    proposals.sort_by(|a, b| {
        b.safe.cmp(&a.safe).then_with(|| {
            if a.safe {
                b.reaches_target
                    .cmp(&a.reaches_target)
                    .then_with(|| b.final_pa.total_cmp(&a.final_pa))
                    .then_with(|| {
                        let t = |p: &Proposal| p.time_to_target_s.unwrap_or(f64::INFINITY);
                        t(a).total_cmp(&t(b))
                    })
            } else {
                b.min_margin_pa
                    .partial_cmp(&a.min_margin_pa)
                    .unwrap_or(Ordering::Equal)
            }
        })
    });
}

/// The action of the chosen proposal.
pub fn action(ctx: &Context, chosen: &Proposal) -> Action {
    match chosen.schedule.step_pressures_pa.first() {
        None => {
            if chosen.margin_now_pa <= ctx.required_margin_pa.min(0.0) {
                Action::Stop
            } else {
                Action::Hold
            }
        }
        Some(&p) if p > ctx.now_pa => Action::Raise,
        Some(_) => {
            if chosen.margin_now_pa <= ctx.required_margin_pa && chosen.strategy == Strategy::Reduce
            {
                Action::Stop
            } else {
                Action::Reduce
            }
        }
    }
}

/// The plain-language reason.
pub fn explain(
    ctx: &Context,
    chosen: &Proposal,
    action: Action,
    feasible: bool,
    min_rate: Option<f64>,
) -> String {
    let c = ctx.constraints;
    let kpa = |p: f64| format!("{:.3} kPa", p / 1e3);
    let mut parts = Vec::new();
    let steps = chosen.schedule.step_times_s.len();
    let head = match action {
        Action::Raise => format!(
            "raise: {} to {} in {} steps over {:.2} s ({:.1} kPa/min, {})",
            chosen.strategy.name(),
            kpa(chosen.peak_pa),
            steps,
            chosen.schedule.last_time_s(),
            chosen.equivalent_rate_pa_s * 0.06,
            chosen.note
        ),
        Action::Hold => format!("hold at {}: {}", kpa(ctx.now_pa), chosen.note),
        Action::Reduce => format!(
            "reduce: lower P^b from {} to {} in {} steps over {:.2} s ({})",
            kpa(ctx.now_pa),
            kpa(chosen.final_pa),
            steps,
            chosen.schedule.last_time_s(),
            chosen.note
        ),
        Action::Stop => format!(
            "stop: the margin now is {} or less, under the required {}; lower P^b to {} ({})",
            kpa(chosen.margin_now_pa.max(0.0)),
            kpa(ctx.required_margin_pa),
            kpa(chosen.final_pa),
            chosen.note
        ),
    };
    parts.push(head);
    if !feasible {
        let why = if c.target_pa > c.envelope.max_pressure_pa {
            format!(
                "the target {} is above the maximum pressure {}",
                kpa(c.target_pa),
                kpa(c.envelope.max_pressure_pa)
            )
        } else if c.target_pa > ctx.threshold_pa - ctx.required_margin_pa {
            let mut s = format!(
                "the target {} is not safe to hold: after a shut-in the layer tends to P^b, so \
                 the centre of the fault would pass P_c − margin = {} (P_c = {})",
                kpa(c.target_pa),
                kpa(ctx.threshold_pa - ctx.required_margin_pa),
                kpa(ctx.threshold_pa)
            );
            if c.hold_safe_forever {
                s.push_str(
                    "; a transient visit (cyclic injection–withdrawal) is compared only when the \
                     final level need not be held (plan --allow-transient)",
                );
            }
            if let Some(r) = min_rate {
                s.push_str(&format!(
                    "; reaching it at all needs a rate of at least {:.1} kPa/min (eq:pfail, \
                     centre lag ≥ target − P_c + margin)",
                    r * 0.06
                ));
            }
            s
        } else if chosen.safe {
            format!(
                "the pump's steps cannot reach {} exactly from {}",
                kpa(c.target_pa),
                kpa(ctx.now_pa)
            )
        } else {
            "no candidate keeps the required margin".into()
        };
        parts.push(format!(
            "target not reachable safely: {why}; the highest safe level is {}",
            ctx.highest_safe_reachable_pa()
                .map(kpa)
                .unwrap_or_else(|e| e.to_string())
        ));
    }
    parts.push(format!(
        "margin ≥ {} throughout (required {}; judged by {}{})",
        kpa(chosen.min_margin_pa),
        kpa(ctx.required_margin_pa),
        chosen.judged_by,
        if chosen.judged_by == "level-bound" {
            ": every level stays below P_c − margin, and min_x P ≤ P^b always, so this holds \
             over any horizon and after a shut-in"
        } else {
            ""
        }
    ));
    parts.join("; ")
}
