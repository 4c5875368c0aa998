//! Hard cases, each with a stated expectation: a correct number or a clear error.

mod common;

use common::scene_with;
use faultmargin::model::closed_form::ClosedForm;
use faultmargin::model::full::FullCondition;
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::staircase::Staircase;
use faultmargin::model::{FailureModel, ModelError, Problem};
use faultmargin::scene::SceneError;

fn problem(sets: &[(&str, String)]) -> Problem {
    Problem::from_scene(&scene_with(sets).unwrap())
}

/// Rate → 0: the layer stays equilibrated, so P^b_fail → P_c = σn − τ/μ.
#[test]
fn vanishing_rate_fails_at_the_uniform_threshold() {
    for rate in [1e-2, 1e-5, 1e-9] {
        let p = problem(&[("injection.rate_pa_s", format!("{rate:e}"))]);
        let pc = p.threshold_pa;
        for r in [
            ClosedForm.predict(&p).unwrap(),
            SeriesRamp::default().predict(&p).unwrap(),
        ] {
            // The lag L²Ṗ(1+1/Kβ)/(8α) is the only excess, and it is linear in the rate.
            let lag = 3.84f64.powi(2) * rate * 11.0 / (8.0 * 1.351);
            assert!(
                (r.p_fail_pa - pc - lag).abs() <= 1e-9 * pc,
                "{rate}: {} vs {pc}",
                r.p_fail_pa
            );
        }
    }
}

/// Very high rates: the lag dominates; the series and full rungs agree with the closed form's
/// value once the transient has decayed, and every number stays finite.
#[test]
fn very_high_rates_stay_finite_and_consistent() {
    for rate in [1e5, 1e7, 1e9] {
        let p = problem(&[("injection.rate_pa_s", format!("{rate:e}"))]);
        let cf = ClosedForm.predict(&p).unwrap();
        let series = SeriesRamp::default().predict(&p).unwrap();
        assert!(series.p_fail_pa.is_finite() && series.t_fail_s > 0.0);
        assert!(
            (cf.p_fail_pa - series.p_fail_pa).abs() <= cf.error_bound_pa + series.error_bound_pa
        );
        // The lag grows linearly with the rate.
        assert!((series.p_fail_pa - p.threshold_pa) / p.steady_lag_pa() > 0.99);
    }
}

/// Kβ → 0: an infinitely soft packing needs an unbounded pressure; small Kβ gives a large but
/// finite number scaling as 1/Kβ, and Kβ = 0 is a clear scene error.
#[test]
fn vanishing_k_beta() {
    let mut prev = 0.0;
    for kb in [1e-2, 1e-4, 1e-6] {
        let p = problem(&[("packing.k_beta", format!("{kb:e}"))]);
        let r = SeriesRamp::default().predict(&p).unwrap();
        let lag = r.p_fail_pa - p.threshold_pa;
        let expected = 3.84f64.powi(2) * (40e3 / 60.0) * (1.0 + 1.0 / kb) / (8.0 * 1.351);
        assert!((lag - expected).abs() <= 1e-9 * expected + r.error_bound_pa);
        assert!(r.p_fail_pa > prev);
        prev = r.p_fail_pa;
    }
    let err = scene_with(&[("packing.k_beta", "0.0".into())]).unwrap_err();
    assert!(err.to_string().contains("packing.k_beta"), "{err}");
}

/// t → 0: the profile equals P0 everywhere (the series converges slowly, 1/n³, with no
/// exponential help); at tiny t it is P0 + Ṗt − O(S t) with the bound honoured.
#[test]
fn series_at_vanishing_time() {
    let p = problem(&[]);
    let settings = SeriesRamp {
        tolerance_rel: 1e-10,
        ..SeriesRamp::default()
    };
    for x in [0.1, 1.0, 1.92, 3.0] {
        let s = ramp_pressure(&p, &settings, x, 0.0).unwrap();
        assert!(
            (s.value - p.initial_pressure_pa).abs() <= s.error_bound,
            "x={x}: {} ± {}",
            s.value,
            s.error_bound
        );
        assert!(s.error_bound < 1e-5 * p.initial_pressure_pa);
        assert!(s.terms > 1000, "t = 0 needs many terms, used {}", s.terms);
        // At t = 1e-9 s, far from the boundary, the interior has only felt the sink: P0 − Ṗt/Kβ.
        let t = 1e-9;
        let s = ramp_pressure(&p, &settings, x, t).unwrap();
        let want = p.initial_pressure_pa - p.rate_pa_s / p.k_beta * t;
        assert!(
            (s.value - want).abs() <= s.error_bound + 1e-12 * want,
            "x={x}"
        );
    }
    // A tolerance that needs more terms than allowed is a clear error, not a silent number.
    let stingy = SeriesRamp {
        tolerance_rel: 1e-16,
        max_terms: 100,
    };
    match ramp_pressure(&p, &stingy, 1.0, 0.0) {
        Err(ModelError::SeriesDidNotConverge { .. }) => {}
        other => panic!("expected SeriesDidNotConverge, got {other:?}"),
    }
}

/// L = 10⁴ d = 100 m: slow diffusion, failure deep in the transient; the exact rungs agree and
/// the closed form's bound covers its (large) error.
#[test]
fn very_long_fault() {
    let p = problem(&[("fault.length_m", "100.0".into())]);
    let series = SeriesRamp::default().predict(&p).unwrap();
    let cf = ClosedForm.predict(&p).unwrap();
    assert!(cf.p_fail_pa >= series.p_fail_pa - series.error_bound_pa);
    assert!((cf.p_fail_pa - series.p_fail_pa).abs() <= cf.error_bound_pa + series.error_bound_pa);
    assert!(series.p_fail_pa.is_finite() && series.p_fail_pa > p.threshold_pa);
    let st = Staircase::default().predict(&p).unwrap();
    assert!((st.p_fail_pa - series.p_fail_pa).abs() < 5.0 * p.step_pa + 0.01 * series.p_fail_pa);
}

/// α from 1e-6 to 1e6 m²/s: from diffusion-starved to instantly equilibrated.
#[test]
fn diffusivity_over_twelve_decades() {
    for alpha in [1e-6, 1e-3, 1.0, 1e3, 1e6] {
        let p = problem(&[("fluid.diffusivity_m2_s", format!("{alpha:e}"))]);
        let series = SeriesRamp::default()
            .predict(&p)
            .unwrap_or_else(|e| panic!("α={alpha}: {e}"));
        let cf = ClosedForm.predict(&p).unwrap();
        assert!(series.p_fail_pa.is_finite());
        assert!(
            (cf.p_fail_pa - series.p_fail_pa).abs() <= cf.error_bound_pa + series.error_bound_pa,
            "α={alpha}"
        );
        if alpha >= 1e3 {
            // Fast diffusion: the uniform-pressure limit, P_c + a negligible lag.
            assert!((series.p_fail_pa - p.threshold_pa) < 1e-2 * p.threshold_pa);
        }
        if let Ok(full) = FullCondition::default().predict(&p) {
            assert!(
                (full.p_fail_pa - series.p_fail_pa).abs()
                    <= full.error_bound_pa + series.error_bound_pa,
                "α={alpha}"
            );
        }
    }
}

/// NaN and infinite inputs are scene errors that name the field.
#[test]
fn nan_and_infinite_inputs_are_rejected() {
    for key in [
        "fault.length_m",
        "fault.normal_stress_pa",
        "fault.shear_stress_pa",
        "fault.friction",
        "fluid.diffusivity_m2_s",
        "packing.k_beta",
        "injection.initial_pressure_pa",
        "injection.step_pa",
        "injection.rate_pa_s",
    ] {
        for bad in ["nan", "inf", "-inf"] {
            let err = scene_with(&[(key, bad.into())]).unwrap_err();
            let msg = err.to_string();
            assert!(msg.contains(key), "{key}={bad}: {msg}");
        }
    }
}

/// A scene that has already failed is an error that says why and what to change.
#[test]
fn already_failed_scene() {
    let err = scene_with(&[("fault.shear_stress_pa", "3.0e4".into())]).unwrap_err();
    assert!(matches!(err, SceneError::AlreadyFailed { .. }), "{err}");
    assert!(err.to_string().contains("τ"), "{err}");
    let err = scene_with(&[("injection.initial_pressure_pa", "3.0e4".into())]).unwrap_err();
    assert!(
        matches!(err, SceneError::FailsAtInitialPressure { .. }),
        "{err}"
    );
}

/// P0 just below P_c and a stiff packing: the first mode's overshoot of the centre pressure
/// (≈ 3 % of C) exceeds its sag, so the n = 1 condition has no root; it says so instead of
/// answering. (With P0 = P_c − 71 Pa and Kβ = 0.1 the sag wins and the rung answers.)
#[test]
fn full_condition_declines_when_the_first_mode_is_not_enough() {
    let p = problem(&[("injection.initial_pressure_pa", "28500.0".into())]);
    let full = FullCondition::default().predict(&p).unwrap();
    let exact = SeriesRamp::default().predict(&p).unwrap();
    assert!((full.p_fail_pa - exact.p_fail_pa).abs() <= full.error_bound_pa + exact.error_bound_pa);
    let p = problem(&[
        ("injection.initial_pressure_pa", "28571.0".into()),
        ("packing.k_beta", "1000.0".into()),
    ]);
    match FullCondition::default().predict(&p) {
        Err(ModelError::NotApplicable { rung: "full", .. }) => {}
        other => panic!("expected NotApplicable, got {other:?}"),
    }
    // The exact rung still answers.
    let s = SeriesRamp::default().predict(&p).unwrap();
    assert!(s.p_fail_pa > p.threshold_pa);
}

/// A scene whose linear model pulls the pore pressure below the fluid's vapour pressure:
/// impulsive steps of ΔP/Kβ = 100 kPa each into a layer at one atmosphere. Both the analytic
/// forecast (a proven lower bound on the dip) and the fd forecast from a measured history (the
/// computed state) report it as outside the model's validity, never as a plain margin.
#[test]
fn a_forecast_of_suction_is_flagged_outside_validity() {
    use faultmargin::forecast::{ForecastRequest, forecast};
    use faultmargin::protocol::MeasuredHistory;
    use faultmargin::validity::Validity;
    let scene = scene_with(&[
        ("packing.k_beta", "0.01".into()),
        ("injection.staircase_sink", "\"impulsive\"".into()),
    ])
    .unwrap();
    let suction = |flags: &[Validity]| {
        flags.iter().find_map(|v| match v {
            Validity::Suction {
                lowest_absolute_pa, ..
            } => Some(*lowest_absolute_pa),
            _ => None,
        })
    };
    let analytic = forecast(&scene, &protocol_request(300.0)).unwrap();
    let lowest = suction(&analytic.validity).expect("the analytic forecast flags suction");
    assert!(lowest < scene.file.fluid.vapour_pressure_pa, "{lowest}");
    assert!(
        analytic.validity[0]
            .to_string()
            .starts_with("outside the model's validity")
    );

    // Two samples of the scene's own staircase: the fd rung computes the dip itself.
    let p0 = scene.file.injection.initial_pressure_pa;
    let step = scene.file.injection.step_pa;
    let history =
        MeasuredHistory::new(vec![0.0, 1.0], vec![p0 + step, p0 + step], "two steps").unwrap();
    let fd = forecast(
        &scene,
        &ForecastRequest {
            history: Some(history),
            schedule: None,
            horizon_s: 30.0,
            tolerance_pa: 100.0,
        },
    )
    .unwrap();
    let lowest = suction(&fd.validity).expect("the fd forecast flags suction");
    assert!(lowest < scene.file.fluid.vapour_pressure_pa, "{lowest}");
}

/// The shipped scenes stay inside the model's validity.
#[test]
fn the_shipped_scenes_forecast_inside_validity() {
    use faultmargin::forecast::forecast;
    for name in ["paper_L72", "paper_L192", "paper_L384"] {
        let path = format!("{}/configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let scene = faultmargin::scene::Scene::from_path(std::path::Path::new(&path), &[]).unwrap();
        let f = forecast(&scene, &protocol_request(600.0)).unwrap();
        assert!(f.validity.is_empty(), "{name}: {:?}", f.validity);
    }
}

/// A failure pressure beyond σn (a tiny Kβ makes the lag exceed the normal stress) is flagged.
#[test]
fn a_failure_beyond_the_normal_stress_is_flagged() {
    use faultmargin::forecast::forecast;
    use faultmargin::validity::Validity;
    let scene = scene_with(&[("packing.k_beta", "0.01".into())]).unwrap();
    let f = forecast(&scene, &protocol_request(600.0)).unwrap();
    assert!(f.fails_within_horizon);
    assert!(
        f.validity
            .iter()
            .any(|v| matches!(v, Validity::FailureBeyondNormalStress { .. })),
        "{:?}",
        f.validity
    );
}

/// The scene's own protocol from its start over `horizon_s`, to 10 Pa.
fn protocol_request(horizon_s: f64) -> faultmargin::forecast::ForecastRequest {
    faultmargin::forecast::ForecastRequest {
        history: None,
        schedule: None,
        horizon_s,
        tolerance_pa: 10.0,
    }
}
