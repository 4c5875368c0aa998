//! The live forecaster (`forecast::live`): carried fd states give the one-off forecast's
//! answer within the two stated bounds, and what it keeps stays bounded over a long run.

mod common;

use common::SplitMix;
use faultmargin::forecast::live::LiveForecast;
use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::protocol::{MeasuredHistory, Schedule};
use faultmargin::scene::Scene;

/// The default scene's staircase (step 1 kPa every hold) from 20 kPa, sampled at `rate_hz`
/// with Gaussian noise `sigma_pa`.
fn signal(scene: &Scene, rate_hz: f64, sigma_pa: f64, seed: u64) -> impl FnMut(u64) -> (f64, f64) {
    let mut rng = SplitMix(seed);
    let hold = scene.hold_s;
    let step = scene.step_pa();
    move |i| {
        let t = i as f64 / rate_hz;
        let (a, b) = (rng.unit().max(1e-300), rng.unit());
        let g = (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos();
        (
            t,
            20_000.0 + ((t / hold).floor() + 1.0) * step + sigma_pa * g,
        )
    }
}

fn schedule(scene: &Scene) -> Schedule {
    Schedule::Staircase {
        step_pa: scene.step_pa(),
        hold_s: scene.hold_s,
        first_step_s: scene.hold_s,
    }
}

/// Clean and noisy, over 90 s: long enough that the one-off forecast integrates only the last
/// stretch of the history (with a memory term) while the carried states span all of it.
#[test]
fn carried_states_agree_with_the_one_off_forecast_within_the_bounds() {
    for (sigma_pa, rate_hz) in [(0.0, 20.0), (0.0, 7.0), (30.0, 20.0)] {
        agree_within_bounds(sigma_pa, rate_hz);
    }
}

fn agree_within_bounds(sigma_pa: f64, rate_hz: f64) {
    let scene = Scene::builtin_default();
    let (horizon_s, tolerance_pa) = (120.0, 10.0);
    let mut live = LiveForecast::new(&scene, schedule(&scene), horizon_s, tolerance_pa);
    let mut next = signal(&scene, rate_hz, sigma_pa, 7);
    let (mut times, mut pressures) = (Vec::new(), Vec::new());
    let mut checked = 0;
    let samples = (90.0 * rate_hz) as u64;
    for i in 0..samples {
        let (t, p) = next(i);
        live.push(t, p).unwrap();
        times.push(t);
        pressures.push(p);
        if (i + 1) % (samples / 9) != 0 {
            continue;
        }
        let carried = live.forecast().unwrap();
        let history = MeasuredHistory::new(times.clone(), pressures.clone(), "test").unwrap();
        let one_off = forecast(
            &scene,
            &ForecastRequest {
                history: Some(history),
                schedule: Some(schedule(&scene)),
                horizon_s,
                tolerance_pa,
            },
        )
        .unwrap();
        // Both see the same samples, so noise and gaps cannot part them: only discretisation
        // and the one-off run's memory term (it integrates only the last stretch).
        let numerical = |f: &faultmargin::forecast::Forecast| {
            f.error_budget.discretisation_pa + f.error_budget.memory_pa
        };
        let bound = numerical(&carried) + numerical(&one_off);
        if t > 40.0 {
            assert!(
                one_off.error_budget.memory_pa > 0.0,
                "t = {t}: the one-off run trims"
            );
        }
        // Each against a converged reference, by its own bound (the clean case, where the
        // bound is the discretisation estimate; with noise the bound is the noise band).
        if sigma_pa == 0.0 {
            let history = MeasuredHistory::new(times.clone(), pressures.clone(), "test").unwrap();
            let reference = forecast(
                &scene,
                &ForecastRequest {
                    history: Some(history),
                    schedule: Some(schedule(&scene)),
                    horizon_s,
                    tolerance_pa: 0.05,
                },
            )
            .unwrap();
            for (who, f) in [("carried", &carried), ("one-off", &one_off)] {
                let err = (f.margin_pa - reference.margin_pa).abs();
                let allowed = f.error_bound_pa + reference.error_bound_pa;
                println!("t = {t:.2} s: {who} margin error {err:.3} Pa, bound {allowed:.3} Pa");
                assert!(
                    err <= allowed,
                    "t = {t}: {who} error {err} > bound {allowed}"
                );
            }
        }
        for (what, a, b) in [
            ("margin", carried.margin_pa, one_off.margin_pa),
            ("min margin", carried.min_margin_pa, one_off.min_margin_pa),
            (
                "shut-in margin",
                carried.shut_in_min_margin_pa,
                one_off.shut_in_min_margin_pa,
            ),
        ] {
            println!(
                "σ = {sigma_pa} Pa, t = {t:.2} s: {what} carried {a:.3} one-off {b:.3} Pa, \
                 bound {bound:.3} Pa"
            );
            assert!(
                (a - b).abs() <= bound,
                "t = {t}: {what}: |{a} − {b}| > {bound}"
            );
        }
        assert_eq!(
            carried.fails_within_horizon, one_off.fails_within_horizon,
            "t = {t}"
        );
        if let (Some(a), Some(b)) = (carried.p_fail_pa, one_off.p_fail_pa) {
            assert!((a - b).abs() <= bound, "t = {t}: p_fail {a} vs {b}");
        }
        checked += 1;
    }
    assert_eq!(checked, 9);
}

#[test]
fn what_it_keeps_stays_bounded_over_a_long_run() {
    let scene = Scene::builtin_default();
    let mut live = LiveForecast::new(&scene, schedule(&scene), 60.0, 10.0);
    let rate_hz = 200.0;
    let mut next = signal(&scene, rate_hz, 30.0, 3);
    // Twenty times what it keeps, so trimming has run many times.
    let samples = (20.0 * live.keep_s() * rate_hz) as u64;
    let mut most = 0;
    for i in 0..samples {
        let (t, p) = next(i);
        live.push(t, p).unwrap();
        most = most.max(live.kept_samples());
    }
    // Trimming runs in chunks of keep_s, past what the grids still need.
    let limit = (3.0 * live.keep_s() * rate_hz) as usize;
    println!("{samples} samples pushed, at most {most} kept (limit {limit})");
    assert!(most <= limit, "{most} > {limit}");
    let f = live.forecast().unwrap();
    assert!(f.margin_pa.is_finite() && f.error_bound_pa.is_finite());
}
