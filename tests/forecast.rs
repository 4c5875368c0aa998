//! The forecast engine: fidelity selection, and error bounds against exact answers on random
//! scenes and measured histories.

mod common;

use common::{SplitMix, random_scene, scene_with};
use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::{FailureModel, Problem, RungKind};
use faultmargin::protocol::{MeasuredHistory, Schedule};
use faultmargin::scene::Scene;

fn request(history: Option<MeasuredHistory>, horizon_s: f64, tolerance_pa: f64) -> ForecastRequest {
    ForecastRequest {
        history,
        schedule: None,
        horizon_s,
        tolerance_pa,
    }
}

#[test]
fn constant_rate_scenes_are_answered_analytically() {
    let ramp = scene_with(&[("injection.protocol", "\"ramp\"".into())]).unwrap();
    let f = forecast(&ramp, &request(None, 600.0, 10.0)).unwrap();
    assert!(
        matches!(f.model, RungKind::ClosedForm | RungKind::Series),
        "{:?}: {}",
        f.model,
        f.reason
    );
    let stair = Scene::builtin_default();
    let f = forecast(&stair, &request(None, 600.0, 10.0)).unwrap();
    assert_eq!(f.model, RungKind::Staircase, "{}", f.reason);
    // A loose tolerance lets the closed form answer the staircase as its ramp proxy.
    let f = forecast(&stair, &request(None, 600.0, 5_000.0)).unwrap();
    assert_eq!(f.model, RungKind::ClosedForm, "{}", f.reason);
}

#[test]
fn measured_irregular_histories_and_tabulated_alpha_need_finite_differences() {
    let scene = Scene::builtin_default();
    let t: Vec<f64> = vec![0.0, 0.4, 1.7, 1.9, 3.3, 5.0];
    let p: Vec<f64> = t.iter().map(|t| 20_000.0 + 600.0 * t).collect();
    let history = MeasuredHistory::new(t, p, "irregular").unwrap();
    let f = forecast(&scene, &request(Some(history), 120.0, 10.0)).unwrap();
    assert_eq!(f.model, RungKind::Fd);
    assert!(f.reason.contains("measured history"), "{}", f.reason);

    let table = scene_with(&[
        ("fluid.diffusivity_table.x_m", "[0.0, 1.92, 3.84]".into()),
        (
            "fluid.diffusivity_table.diffusivity_m2_s",
            "[2.0, 0.5, 2.0]".into(),
        ),
    ])
    .unwrap();
    let f = forecast(&table, &request(None, 120.0, 10.0)).unwrap();
    assert_eq!(f.model, RungKind::Fd);
    assert!(f.reason.contains("α varies"), "{}", f.reason);
    // The analytic rungs refuse such a scene rather than answer for a uniform α.
    assert!(
        faultmargin::model::rung(RungKind::ClosedForm)
            .predict(&Problem::from_scene(&table))
            .is_err()
    );
}

/// The paper's staircase (40 kPa/min) sampled at 10 Hz up to `now_s`, optionally with Gaussian
/// noise of `sigma_pa` and a gap.
fn staircase_history(
    now_s: f64,
    sigma_pa: f64,
    gap: Option<(f64, f64)>,
    seed: u64,
) -> MeasuredHistory {
    let mut rng = SplitMix(seed);
    let mut gauss = || {
        let (a, b) = (rng.unit().max(1e-300), rng.unit());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    };
    let (mut t, mut p) = (vec![-5.0], vec![20_000.0]);
    let n = (now_s / 0.1).round() as usize;
    for i in 0..=n {
        let ti = i as f64 * 0.1;
        if let Some((a, b)) = gap
            && ti > a
            && ti < b
        {
            continue;
        }
        let level = 20_000.0 + ((ti / 1.5 + 1e-9).floor() + 1.0) * 1_000.0;
        t.push(ti);
        p.push(level + sigma_pa * gauss());
    }
    MeasuredHistory::new(t, p, "staircase").unwrap()
}

#[test]
fn a_noisy_gappy_history_stays_within_the_stated_bound_of_the_clean_answer() {
    let scene = Scene::builtin_default();
    let clean = forecast(
        &scene,
        &request(Some(staircase_history(15.0, 0.0, None, 1)), 300.0, 5.0),
    )
    .unwrap();
    for seed in 1..=5 {
        let noisy_history = staircase_history(15.0, 50.0, Some((7.0, 8.2)), seed);
        let noisy = forecast(&scene, &request(Some(noisy_history), 300.0, 5.0)).unwrap();
        let bound = noisy.error_bound_pa + clean.error_bound_pa;
        assert!(noisy.error_budget.noise_pa > 0.0 && noisy.error_budget.gaps_pa > 0.0);
        for (what, a, b) in [
            ("margin", noisy.margin_pa, clean.margin_pa),
            ("p_fail", noisy.p_fail_pa.unwrap(), clean.p_fail_pa.unwrap()),
            (
                "shut-in margin",
                noisy.shut_in_min_margin_pa,
                clean.shut_in_min_margin_pa,
            ),
        ] {
            println!("seed {seed}: {what} noisy {a:.1} clean {b:.1} Pa, bound {bound:.1} Pa");
            assert!((a - b).abs() <= bound, "{what}: |{a} − {b}| > {bound}");
        }
        assert_eq!(noisy.shut_in_fails, clean.shut_in_fails);
    }
}

#[test]
fn shut_in_fails_exactly_when_the_boundary_is_above_threshold() {
    let scene = Scene::builtin_default();
    // 15 s into the staircase P^b = 30 kPa > P_c = 28.57 kPa: holding it fails the fault.
    let f = forecast(
        &scene,
        &request(Some(staircase_history(15.0, 0.0, None, 1)), 300.0, 5.0),
    )
    .unwrap();
    assert!(f.shut_in_fails && f.shut_in_t_fail_s.unwrap() > 0.0);
    // At 6 s P^b = 25 kPa: shut-in holds with the limit P_c − P^b.
    let f = forecast(
        &scene,
        &request(Some(staircase_history(6.0, 0.0, None, 1)), 300.0, 5.0),
    )
    .unwrap();
    assert!(!f.shut_in_fails);
    assert!((f.shut_in_min_margin_pa - (f.threshold_pa - f.boundary_pressure_pa)).abs() < 1e-6);
}

#[test]
fn bad_requests_are_errors_not_numbers() {
    let scene = Scene::builtin_default();
    for (h, tol) in [
        (f64::NAN, 1.0),
        (-1.0, 1.0),
        (10.0, 0.0),
        (10.0, f64::INFINITY),
    ] {
        let e = forecast(&scene, &request(None, h, tol)).unwrap_err();
        assert!(
            e.to_string().contains("_s =") || e.to_string().contains("_pa ="),
            "{e}"
        );
    }
}

/// ≥ 1000 random scenes and histories: every bound the forecast reports covers its actual error.
///
/// Half are analytic (no history: the ramp or staircase from rest) checked against the exact
/// rungs at 1e-15; half are measured ramps — sampled at random uneven times, with gaps, up to a
/// random "now" before failure — forecast by the fd rung, checked against the exact ramp series
/// (with `sink_smoothing_s = 0` the fd sink is the series' Ṗ/(Kβ) exactly, and linear
/// interpolation of a ramp is exact, so any difference is the forecast's own error).
#[test]
fn every_reported_bound_holds_on_1000_random_scenes_and_histories() {
    let mut rng = SplitMix(0x5eed_f00d);
    let exact = SeriesRamp {
        tolerance_rel: 1e-15,
        ..SeriesRamp::default()
    };
    let (mut analytic, mut measured, mut worst) = (0, 0, 0.0f64);
    while analytic + measured < 1000 {
        let base = random_scene(&mut rng);
        let ramp = base
            .with_overrides(&[
                "injection.protocol=\"ramp\"",
                "injection.sink_smoothing_s=0",
            ])
            .unwrap();
        let p = Problem::from_scene(&ramp);
        let reference = exact.predict(&p).unwrap();
        let tol = 1e-4 * p.pressure_scale_pa();
        if rng.unit() < 0.5 {
            // Analytic: the forecast from rest.
            let horizon = reference.t_fail_s * (0.5 + rng.unit());
            let f = forecast(&ramp, &request(None, horizon, tol)).unwrap();
            assert_ne!(f.model, RungKind::Fd);
            if let Some(pf) = f.p_fail_pa {
                let err = (pf - reference.p_fail_pa).abs();
                assert!(
                    err <= f.error_bound_pa * (1.0 + 1e-9) + 1e-9 * pf.abs(),
                    "p_fail {err} > {}",
                    f.error_bound_pa
                );
            } else {
                let centre = ramp_pressure(&p, &exact, 0.5 * p.length_m, horizon).unwrap();
                // The centre first dips (the sink acts at once) and then rises, so the smallest
                // margin is at the start or at the horizon.
                let exact_min =
                    (p.threshold_pa - centre.value).min(p.threshold_pa - p.initial_pressure_pa);
                let err = (f.min_margin_pa - exact_min).abs();
                assert!(
                    err <= f.error_bound_pa + 1e-9 * p.pressure_scale_pa(),
                    "min margin {err} > {}",
                    f.error_bound_pa
                );
            }
            analytic += 1;
        } else {
            // Measured: a sampled ramp up to a random fraction of the failure time.
            let now = reference.t_fail_s * (0.2 + 0.7 * rng.unit());
            let n = 5 + (rng.unit() * 60.0) as usize;
            let mut times: Vec<f64> = (0..n).map(|_| rng.unit() * now).collect();
            times.push(0.0);
            times.push(now);
            times.sort_by(f64::total_cmp);
            times.dedup_by(|a, b| (*a - *b).abs() <= 1e-9 * now);
            let pressures: Vec<f64> = times
                .iter()
                .map(|t| p.initial_pressure_pa + p.rate_pa_s * t)
                .collect();
            let history = MeasuredHistory::new(times, pressures, "random ramp").unwrap();
            let mut req = request(Some(history), 2.0 * reference.t_fail_s, tol);
            req.schedule = Some(Schedule::Ramp {
                rate_pa_s: p.rate_pa_s,
            });
            let f = match forecast(&ramp, &req) {
                Ok(f) => f,
                // Not converging within the refinement cap is an honest refusal, not a wrong number.
                Err(faultmargin::forecast::ForecastError::NotConverged { .. }) => continue,
                Err(e) => panic!("{e}"),
            };
            assert_eq!(f.model, RungKind::Fd);
            let centre_now = ramp_pressure(&p, &exact, 0.5 * p.length_m, now).unwrap();
            let margin_err = (f.margin_pa - (p.threshold_pa - centre_now.value)).abs();
            assert!(
                margin_err <= f.error_bound_pa + centre_now.error_bound,
                "margin now: {margin_err} > {}",
                f.error_bound_pa
            );
            let pf = f
                .p_fail_pa
                .expect("the ramp fails within twice its failure time");
            let p_err = (pf - reference.p_fail_pa).abs();
            assert!(
                p_err <= f.error_bound_pa + reference.error_bound_pa + 1e-9 * pf.abs(),
                "p_fail: {p_err} > {}",
                f.error_bound_pa
            );
            worst = worst.max(margin_err.max(p_err) / f.error_bound_pa.max(1e-300));
            measured += 1;
        }
    }
    println!(
        "{analytic} analytic + {measured} measured forecasts; worst error / bound = {worst:.3}"
    );
    assert!(measured >= 300 && analytic >= 300);
}
