//! Fuzzed measured histories, seeded and reproducible: the paper's staircase sampled with
//! random intervals, gaps from seconds to a week, samples 10⁶ s apart, spikes and absurd
//! values. Each is screened as the advisor screens live samples, then forecast: the answer is
//! finite and sane (or a clear error), in under a second of CPU, without a panic.
//!
//! CI runs `FUZZ_HISTORIES` histories (default 300); the long run is
//! `FUZZ_HISTORIES=10000 cargo test --release --test fuzz_histories -- --nocapture`.

mod common;

use common::SplitMix;
use faultmargin::advisor::{AdvisorSettings, screen_history};
use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::protocol::MeasuredHistory;
use faultmargin::scene::Scene;
use std::panic::{AssertUnwindSafe, catch_unwind};

const ANSWER_BOUND_S: f64 = 1.0;
const WEEK_S: f64 = 7.0 * 86_400.0;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn staircase_pa(t_s: f64) -> f64 {
    20_000.0 + ((t_s / 1.5).floor() + 1.0) * 1_000.0
}

/// One fuzzed history (times strictly increasing; pressures excess Pa).
fn history(rng: &mut SplitMix) -> (Vec<f64>, Vec<f64>) {
    let n = 2 + (rng.next_u64() % 300) as usize;
    let (mut times, mut pressures) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut t = 0.0;
    // Elapsed injection time: a gap is a pause, after which the staircase goes on.
    let mut injected = 0.0;
    for _ in 0..n {
        let r = rng.unit();
        let dt = if r < 0.85 {
            0.01 + 0.2 * rng.unit()
        } else if r < 0.93 {
            rng.log_uniform(10.0, 1e4)
        } else if r < 0.97 {
            WEEK_S
        } else {
            1e6
        };
        t += dt;
        if dt < 1.0 {
            injected += dt;
        }
        let r = rng.unit();
        let p = if r < 0.9 {
            staircase_pa(injected.min(12.0)) + 5.0 * (rng.unit() - 0.5)
        } else if r < 0.94 {
            staircase_pa(injected.min(12.0)) + 1e6
        } else if r < 0.97 {
            -1e5 * rng.unit()
        } else {
            [1e300, -1e300, 1e30, 0.0][(rng.next_u64() % 4) as usize]
        };
        times.push(t);
        pressures.push(p);
    }
    (times, pressures)
}

#[test]
fn fuzzed_histories_are_screened_and_answered_sanely_and_quickly() {
    let n = env_usize("FUZZ_HISTORIES", 300);
    let mut rng = SplitMix(env_usize("FUZZ_SEED", 31) as u64);
    let scene = Scene::builtin_default();
    let settings = AdvisorSettings::default();
    let (lo, hi) = faultmargin::advisor::plausible_band_pa(&scene);
    let (mut answered, mut refused, mut dropped) = (0usize, 0usize, 0usize);
    let mut slowest_s: f64 = 0.0;
    let mut failures = Vec::new();
    for i in 0..n {
        let (times, pressures) = history(&mut rng);
        let raw = match MeasuredHistory::new(times, pressures, "fuzz") {
            Ok(h) => h,
            Err(e) => {
                failures.push(format!("#{i}: a valid series refused: {e}"));
                continue;
            }
        };
        let started_cpu_s = common::process_cpu_s();
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let (kept, why) = screen_history(&scene, &settings, &raw).map_err(|e| e.to_string())?;
            let request = ForecastRequest {
                history: Some(kept.clone()),
                schedule: None,
                horizon_s: 600.0,
                tolerance_pa: 10.0,
            };
            Ok::<_, String>((kept, why, forecast(&scene, &request)))
        }));
        let took = common::process_cpu_s() - started_cpu_s;
        slowest_s = slowest_s.max(took);
        if took > ANSWER_BOUND_S {
            failures.push(format!(
                "#{i}: took {took:.2} s of CPU ({} samples)",
                raw.len()
            ));
        }
        match outcome {
            Err(_) => failures.push(format!("#{i}: panicked")),
            Ok(Err(_)) => refused += 1,
            Ok(Ok((kept, why, f))) => {
                dropped += why.len();
                if kept.pressures_pa().iter().any(|p| !(lo..=hi).contains(p)) {
                    failures.push(format!("#{i}: an implausible sample was kept"));
                }
                match f {
                    Ok(f) => {
                        answered += 1;
                        let sane = f.margin_pa.is_finite()
                            && f.min_margin_pa.is_finite()
                            && f.error_bound_pa.is_finite()
                            && f.error_bound_pa >= 0.0
                            && (0.0..=1.0).contains(&f.fraction_above_threshold)
                            && f.t_fail_s.is_none_or(|t| t.is_finite() && t >= 0.0)
                            && f.shut_in_t_fail_s.is_none_or(|t| t.is_finite() && t >= 0.0);
                        if !sane {
                            failures.push(format!("#{i}: absurd forecast accepted: {f:?}"));
                        }
                    }
                    Err(_) => refused += 1,
                }
            }
        }
    }
    eprintln!(
        "fuzz_histories: {n} histories, {answered} forecast, {refused} refused with a reason, \
         {dropped} samples screened out, slowest {slowest_s:.3} s, {} failures",
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The case: one 1 MPa spike must not turn a forecast into "FAILED".
#[test]
fn one_spike_is_screened_out() {
    let scene = Scene::builtin_default();
    let times: Vec<f64> = (0..=100).map(|i| i as f64 * 0.1).collect();
    let mut pressures: Vec<f64> = times.iter().map(|&t| staircase_pa(t)).collect();
    let clean = MeasuredHistory::new(times.clone(), pressures.clone(), "clean").unwrap();
    pressures[60] += 1e6;
    let spiked = MeasuredHistory::new(times, pressures, "spiked").unwrap();
    let (kept, why) = screen_history(&scene, &AdvisorSettings::default(), &spiked).unwrap();
    assert_eq!(why.len(), 1, "{why:?}");
    assert_eq!(kept.len(), clean.len() - 1);
    let request = |h: MeasuredHistory| ForecastRequest {
        history: Some(h),
        schedule: None,
        horizon_s: 60.0,
        tolerance_pa: 10.0,
    };
    let a = forecast(&scene, &request(clean)).unwrap();
    let b = forecast(&scene, &request(kept)).unwrap();
    assert_eq!(a.fails_within_horizon, b.fails_within_horizon);
    assert!(b.margin_pa > 0.0, "{b:?}");
}

/// A first sample far from the rest is the glitch, not every sample after it.
#[test]
fn a_glitched_first_sample_does_not_lock_the_history_out() {
    let scene = Scene::builtin_default();
    let times: Vec<f64> = (0..=20).map(|i| i as f64 * 0.1).collect();
    let mut pressures: Vec<f64> = times.iter().map(|&t| staircase_pa(t)).collect();
    pressures[0] = 150_000.0;
    let h = MeasuredHistory::new(times, pressures, "glitch first").unwrap();
    let (kept, why) = screen_history(&scene, &AdvisorSettings::default(), &h).unwrap();
    assert_eq!(why.len(), 1, "{why:?}");
    assert_eq!(kept.len(), 20);
}
