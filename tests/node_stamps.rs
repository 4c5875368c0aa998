//! The node's core driven directly (no DDS) with hostile stamps and values: a zero stamp
//! first, a 1e300 Pa first sample, a stamp of 2³¹−1 s mid-run and one with nanosec = 2·10⁹.
//! It must keep deciding at its cadence, report each on `/diagnostics`, and no sample may cost
//! more than a bound. A sensor that never stamps (every stamp zero) gets the receive time, with
//! one WARN naming the topic, and keeps the node advising; a single zero stamp does not.
#![cfg(feature = "ros")]

use faultmargin::advisor::{Advisor, AdvisorSettings};
use faultmargin::msgs::{DiagnosticStatus, FluidPressure, Header, Time};
use faultmargin::ros::core::{CoreTiming, NodeCore, Output};
use faultmargin::ros::stamps::ReceiveTimeFallback;
use faultmargin::scene::Scene;
use std::time::Instant;

const P_REF: f64 = 101_325.0;
/// The wall clock at the start of the run (s): a 2023 epoch time.
const WALL0_S: f64 = 1.7e9;
/// Longest stretch of sample time between decisions (s): the decision period (1 s) plus one
/// sampling interval (0.1 s), since a decision waits for the first sample a period on.
const CADENCE_BOUND_S: f64 = 1.15;
/// Most wall time one sample may take, forecast included (s).
const SAMPLE_COST_BOUND_S: f64 = 0.25;

fn core(window_s: f64) -> NodeCore {
    let settings = AdvisorSettings {
        horizon_s: 5.0,
        ..AdvisorSettings::default()
    };
    NodeCore::new(
        Advisor::new(Scene::builtin_default(), settings),
        CoreTiming {
            staleness_s: 2.0,
            diagnostics_period_s: 1.0,
            warn_min_interval_s: 0.1,
            forecast_deadline_s: 1.0,
        },
        0.0,
    )
    .with_stamp_window(window_s)
}

fn stamp(t_s: f64) -> Time {
    Time::from_secs_f64(WALL0_S + t_s).unwrap()
}

fn sample_at(stamp: Time, absolute_pa: f64) -> FluidPressure {
    FluidPressure {
        header: Header {
            stamp,
            frame_id: "inlet".into(),
        },
        fluid_pressure: absolute_pa,
        variance: 0.0,
    }
}

/// The paper's staircase (excess Pa) at t.
fn staircase_pa(t_s: f64) -> f64 {
    20_000.0 + ((t_s / 1.5 + 1e-9).floor() + 1.0) * 1_000.0
}

/// What the run saw: decision times (sim s), diagnostics (level, message), the slowest sample.
#[derive(Default)]
struct Seen {
    decisions_s: Vec<f64>,
    /// The margin of each sample-triggered decision's forecast (Pa).
    margins_pa: Vec<f64>,
    diagnostics: Vec<(u8, String)>,
    slowest_s: f64,
}

impl Seen {
    fn take(&mut self, t_s: f64, out: Vec<Output>) {
        for o in out {
            match o {
                Output::Decision {
                    decision, forecast, ..
                } => {
                    self.decisions_s.push(t_s);
                    if forecast.is_some() {
                        self.margins_pa.push(decision.forecast.margin_pa);
                    }
                }
                Output::Diagnostics(d) => self
                    .diagnostics
                    .push((d.status[0].level, d.status[0].message.clone())),
                _ => {}
            }
        }
    }

    fn reported(&self, level: u8, needle: &str) -> bool {
        self.diagnostics
            .iter()
            .any(|(l, m)| *l == level && m.contains(needle))
    }
}

/// Feeds one sample through the receive-time fallback, the door and the core, as the node
/// does, timing it.
fn feed(
    c: &mut NodeCore,
    stamps: &mut ReceiveTimeFallback,
    seen: &mut Seen,
    t_s: f64,
    sample: &FluidPressure,
) {
    let wall = stamp(t_s);
    let started = Instant::now();
    let (sample, notice) = stamps.apply(sample.clone(), wall);
    if let Some(n) = notice {
        c.report_notice(n);
    }
    let out = match c.admit(&sample, t_s, wall) {
        Ok(()) => c.on_sample(&sample, t_s, wall),
        Err(out) => out,
    };
    seen.slowest_s = seen.slowest_s.max(started.elapsed().as_secs_f64());
    seen.take(t_s, out);
}

/// 30 s at 10 Hz with the four hostile samples in it; ticks every 0.1 s.
fn hostile_run(window_s: f64) -> (Seen, NodeCore) {
    let mut c = core(window_s);
    let mut stamps = ReceiveTimeFallback::new("/faultmargin/boundary_pressure");
    let mut seen = Seen::default();
    // First: a zero stamp, then a 1e300 Pa sample at a good stamp.
    feed(
        &mut c,
        &mut stamps,
        &mut seen,
        0.0,
        &sample_at(Time::default(), P_REF + 20_000.0),
    );
    feed(
        &mut c,
        &mut stamps,
        &mut seen,
        0.05,
        &sample_at(stamp(0.05), 1e300),
    );
    for i in 1..=300 {
        let t = i as f64 * 0.1;
        if i == 100 {
            let far = Time {
                sec: i32::MAX,
                nanosec: 0,
            };
            feed(
                &mut c,
                &mut stamps,
                &mut seen,
                t,
                &sample_at(far, P_REF + staircase_pa(t)),
            );
        }
        if i == 200 {
            let s = stamp(t - 0.05);
            let bad = Time {
                sec: s.sec,
                nanosec: 2_000_000_000,
            };
            feed(
                &mut c,
                &mut stamps,
                &mut seen,
                t,
                &sample_at(bad, P_REF + staircase_pa(t)),
            );
        }
        feed(
            &mut c,
            &mut stamps,
            &mut seen,
            t,
            &sample_at(stamp(t), P_REF + staircase_pa(t)),
        );
        let out = c.on_tick(t + 0.05, stamp(t + 0.05));
        seen.take(t + 0.05, out);
    }
    (seen, c)
}

/// The longest stretch of sim time without a decision, from the first decision on (s).
fn longest_decision_gap_s(decisions_s: &[f64]) -> f64 {
    decisions_s
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(0.0, f64::max)
}

#[test]
fn hostile_stamps_and_values_are_reported_and_the_cadence_holds() {
    let (seen, c) = hostile_run(3600.0);
    let counters = c.counters();
    assert_eq!(counters.stamp_window, 1, "the 2³¹−1 stamp");
    // The zero stamp first set the sensor clock's offset; the next sample re-learned it, and
    // the advisor restarted its forecaster across the 1.7·10⁹ s gap instead of stepping it. One
    // zero stamp is a glitch, not a sensor that does not stamp: no receive-time fallback.
    assert!(counters.restarts >= 1, "restarts {}", counters.restarts);
    assert!(seen.reported(DiagnosticStatus::LEVEL_WARN, "forecast restarted"));
    assert!(!seen.reported(DiagnosticStatus::LEVEL_WARN, "does not stamp"));
    assert_eq!(counters.bad_stamp, 1, "nanosec = 2·10⁹");
    assert_eq!(counters.implausible, 1, "the 1e300 Pa sample");
    assert!(seen.reported(DiagnosticStatus::LEVEL_WARN, "StampWindow"));
    assert!(seen.reported(DiagnosticStatus::LEVEL_WARN, "BadStamp"));
    assert!(seen.reported(DiagnosticStatus::LEVEL_WARN, "Implausible"));
    // One decision per second of samples (decision_period_s = 1), never a stretch without.
    assert!(seen.decisions_s.len() >= 29, "{:?}", seen.decisions_s);
    let gap = longest_decision_gap_s(&seen.decisions_s);
    assert!(
        gap <= CADENCE_BOUND_S,
        "longest stretch without a decision {gap} s"
    );
    assert!(
        seen.slowest_s < SAMPLE_COST_BOUND_S,
        "slowest sample {} s",
        seen.slowest_s
    );
    // Every forecast is of genuine samples: a finite margin no larger than P_c − P0 allows
    // (the 1e300 first sample would have given −1e300).
    let p_c = c.advisor().scene().threshold_pa();
    for &m in &seen.margins_pa {
        assert!(m.is_finite() && m.abs() <= p_c, "margin {m} Pa");
    }
}

/// Without the stamp window (as in a replay, which has no receive times), the 2³¹−1 stamp is
/// accepted; the forecaster restarts at it instead of stepping through 68 years, and the next
/// genuine sample, far older than that provisional one, replaces it.
#[test]
fn without_the_window_a_far_stamp_restarts_and_is_replaced() {
    let (seen, c) = hostile_run(f64::INFINITY);
    let counters = c.counters();
    assert_eq!(counters.stamp_window, 0);
    assert!(
        counters.restarts >= 2,
        "restarts {} (zero stamp first, 2³¹−1 mid-run, then back)",
        counters.restarts
    );
    assert!(seen.reported(DiagnosticStatus::LEVEL_WARN, "forecast restarted"));
    assert!(
        seen.slowest_s < SAMPLE_COST_BOUND_S,
        "slowest sample {} s",
        seen.slowest_s
    );
    let after_glitch: Vec<f64> = seen
        .decisions_s
        .iter()
        .copied()
        .filter(|&t| t > 10.5)
        .collect();
    assert!(
        after_glitch.len() >= 18,
        "decisions after the glitch: {after_glitch:?}"
    );
    let gap = longest_decision_gap_s(&after_glitch);
    assert!(
        gap <= CADENCE_BOUND_S,
        "longest stretch without a decision {gap} s"
    );
}

/// A sensor whose every sample is refused for the staleness limit is an ERROR naming why.
#[test]
fn a_locked_out_sensor_is_an_error_with_the_reason() {
    let mut c = core(3600.0);
    let mut stamps = ReceiveTimeFallback::new("/p");
    let mut seen = Seen::default();
    for i in 0..50 {
        let t = i as f64 * 0.1;
        // A sensor clock on its own time base (from 1 s: a stamp of zero would mean "not
        // stamped"), which jumps by 10⁶ s after 1 s and stays there: every later stamp is far
        // off the offset its first ten samples set.
        let sensor_s = if i < 10 { t + 1.0 } else { t + 1e6 };
        feed(
            &mut c,
            &mut stamps,
            &mut seen,
            t,
            &sample_at(Time::from_secs_f64(sensor_s).unwrap(), P_REF + 20_000.0),
        );
        let out = c.on_tick(t + 0.05, stamp(t + 0.05));
        seen.take(t + 0.05, out);
    }
    assert_eq!(c.counters().accepted, 10);
    assert_eq!(c.counters().stamp_window, 40);
    assert!(
        seen.reported(DiagnosticStatus::LEVEL_ERROR, "locked out"),
        "{:?}",
        seen.diagnostics
    );
    assert!(seen.reported(DiagnosticStatus::LEVEL_ERROR, "StampWindow"));
}

/// Samples 10⁶ s apart: each restarts the forecaster, none costs more than the bound.
#[test]
fn samples_a_million_seconds_apart_answer_quickly() {
    let mut c = core(f64::INFINITY);
    let mut stamps = ReceiveTimeFallback::new("/p");
    let mut seen = Seen::default();
    for i in 0..10 {
        let t = i as f64 * 1e6;
        feed(
            &mut c,
            &mut stamps,
            &mut seen,
            t,
            &sample_at(stamp(t), P_REF + 20_000.0 + i as f64),
        );
    }
    assert_eq!(c.counters().accepted, 10);
    assert_eq!(c.counters().restarts, 9);
    assert_eq!(seen.decisions_s.len(), 10, "each restart decides at once");
    assert!(
        seen.slowest_s < SAMPLE_COST_BOUND_S,
        "slowest sample {} s",
        seen.slowest_s
    );
}

/// A sensor that never stamps (every `header.stamp` zero, 10 Hz for 30 s): from the second
/// zero stamp on the receive time stands in, so the node accepts every sample, decides at its cadence, never goes STALE, and
/// says so in exactly one WARN naming the topic.
#[test]
fn a_sensor_stamped_zero_keeps_the_node_advising_with_one_warn() {
    let mut c = core(3600.0);
    let mut stamps = ReceiveTimeFallback::new("/rig2/boundary_pressure");
    let mut seen = Seen::default();
    for i in 0..300 {
        let t = i as f64 * 0.1;
        feed(
            &mut c,
            &mut stamps,
            &mut seen,
            t,
            &sample_at(Time::default(), P_REF + staircase_pa(t)),
        );
        let out = c.on_tick(t + 0.05, stamp(t + 0.05));
        seen.take(t + 0.05, out);
    }
    assert_eq!(c.counters().accepted, 300, "{:?}", seen.diagnostics);
    assert_eq!(c.counters().rejected(), 0);
    assert_eq!(
        stamps.restamped, 299,
        "the first zero stamp alone is a glitch"
    );
    assert!(seen.decisions_s.len() >= 29, "{:?}", seen.decisions_s);
    assert!(!seen.reported(DiagnosticStatus::LEVEL_STALE, ""));
    let warns: Vec<_> = seen
        .diagnostics
        .iter()
        .filter(|(l, m)| *l == DiagnosticStatus::LEVEL_WARN && m.contains("does not stamp"))
        .collect();
    assert_eq!(warns.len(), 1, "{:?}", seen.diagnostics);
    assert!(
        warns[0].1.contains("/rig2/boundary_pressure"),
        "{}",
        warns[0].1
    );
}
