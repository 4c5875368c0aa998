//! Calibrated scenes: the calibration loads (inline or from a file) and is validated; the
//! forecast is the worst of the band's corners, with the spread as its parameters term; a scene
//! outside the covered ranges is flagged and its band widened, or refused; and the planner's
//! schedule stays safe at every corner of the band (an independent fd run at each).

mod common;

use common::SplitMix;
use faultmargin::calibration::{Calibration, CalibrationError, banded_forecast, banded_plan};
use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::planner::verify::margin_curve;
use faultmargin::planner::{Constraints, Envelope, StepSizes};
use faultmargin::scene::{DEFAULT_SCENE_TOML, Scene};
use faultmargin::validity::Validity;

/// A calibration table around μ and Kβ, covering τ/σn 0.1–0.3 and loading numbers 10⁻⁴–10.
fn calibration_toml(mu: (f64, f64, f64), kb: (f64, f64, f64), outside: &str) -> String {
    format!(
        "[calibration]\nformat = 1\noutside = \"{outside}\"\n\
         friction = {{ value = {}, low = {}, high = {} }}\n\
         k_beta = {{ value = {}, low = {}, high = {} }}\n\
         [calibration.coverage]\n\
         shear_over_normal = {{ low = 0.1, high = 0.3 }}\n\
         loading_number = {{ low = 1e-4, high = 10.0 }}\n\
         [calibration.provenance]\ncampaign_hash = \"test\"\nengine_commit = \"test\"\ncases = 12\n",
        mu.1, mu.0, mu.2, kb.1, kb.0, kb.2
    )
}

fn calibrated(mu: (f64, f64, f64), kb: (f64, f64, f64), outside: &str) -> Scene {
    let text = format!(
        "{DEFAULT_SCENE_TOML}\n{}",
        calibration_toml(mu, kb, outside)
    );
    Scene::from_toml_str(&text, "calibrated test scene", &[]).expect("a valid calibrated scene")
}

fn request() -> ForecastRequest {
    ForecastRequest {
        history: None,
        schedule: None,
        horizon_s: 600.0,
        tolerance_pa: 10.0,
    }
}

#[test]
fn a_calibration_file_next_to_the_scene_is_loaded_and_a_bad_one_refused_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("fm-calibration-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let body = calibration_toml((0.25, 0.28, 0.31), (0.1, 0.3, 0.8), "widen");
    let body = body
        .replace("[calibration]\n", "")
        .replace("[calibration.", "[");
    std::fs::write(dir.join("cal.toml"), &body).unwrap();
    let scene_text = format!("calibration = \"cal.toml\"\n{DEFAULT_SCENE_TOML}");
    std::fs::write(dir.join("scene.toml"), &scene_text).unwrap();
    let scene = Scene::from_path(&dir.join("scene.toml"), &[]).expect("loads");
    let cal = scene
        .file
        .calibration
        .as_ref()
        .expect("the calibration is attached");
    assert_eq!(cal.friction.value, 0.28);
    // Re-derived scenes keep it (it is carried inline from then on).
    let again = scene.with_overrides(&["fault.friction=0.3"]).unwrap();
    assert_eq!(again.file.calibration.as_ref(), Some(cal));

    std::fs::write(
        dir.join("cal.toml"),
        body.replace("low = 0.25", "low = 0.35"),
    )
    .unwrap();
    let err = Scene::from_path(&dir.join("scene.toml"), &[]).unwrap_err();
    assert!(err.to_string().contains("friction"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_banded_forecast_is_the_worst_corner_and_reports_the_spread() {
    let (mu, kb) = ((0.27, 0.3, 0.33), (0.1, 0.3, 0.8));
    let scene = calibrated(mu, kb, "widen");
    let banded = banded_forecast(&scene, &request()).unwrap();
    // Each corner independently, as the plain forecast of the plain scene at that corner.
    let mut corner_margins = Vec::new();
    for m in [mu.0, mu.2] {
        for k in [kb.0, kb.2] {
            let corner = Scene::builtin_default()
                .with_overrides(&[
                    &format!("fault.friction={m}"),
                    &format!("packing.k_beta={k}"),
                ])
                .unwrap();
            corner_margins.push(forecast(&corner, &request()).unwrap().min_margin_pa);
        }
    }
    let least = corner_margins.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(banded.min_margin_pa, least, "corners {corner_margins:?}");
    let nominal = Scene::builtin_default()
        .with_overrides(&["fault.friction=0.3", "packing.k_beta=0.3"])
        .unwrap();
    let nominal = forecast(&nominal, &request()).unwrap();
    assert!(banded.min_margin_pa <= nominal.min_margin_pa);
    assert!(banded.error_budget.parameters_pa > 0.0);
    assert!(banded.validity.is_empty(), "{:?}", banded.validity);
    assert!(banded.reason.contains("worst of the calibration's band"));
}

#[test]
fn a_scene_outside_the_covered_loading_is_flagged_and_widened_or_refused() {
    let (mu, kb) = ((0.29, 0.3, 0.31), (0.1, 0.3, 0.8));
    // Twice the rate at the covered loading numbers' top (10): L = 3.84 m, α = 1.351 m²/s,
    // σn = 1e5 Pa.
    let covered_top_rate = 10.0 * 8.0 * 1.351 * 1e5 / (3.84 * 3.84);
    let fast = format!("injection.rate_pa_s={:e}", 2.0 * covered_top_rate);
    let scene = calibrated(mu, kb, "widen")
        .with_overrides(&[&fast])
        .unwrap();
    let (shear, loading) = Calibration::groups_of(&scene);
    assert!((0.1..=0.3).contains(&shear));
    assert!(loading > 19.9 && loading < 20.1, "{loading}");
    let f = banded_forecast(&scene, &request()).unwrap();
    let flag = f
        .validity
        .iter()
        .find_map(|v| match v {
            Validity::OutsideCalibration {
                band_widened_by, ..
            } => Some(*band_widened_by),
            _ => None,
        })
        .expect("flagged outside the calibration");
    assert!(flag > 1.99 && flag < 2.01, "{flag}");
    assert!(
        f.validity
            .iter()
            .any(|v| v.to_string().contains("outside the calibration"))
    );

    let refusing = calibrated(mu, kb, "refuse")
        .with_overrides(&[&fast])
        .unwrap();
    match banded_forecast(&refusing, &request()) {
        Err(e @ CalibrationError::Outside { .. }) => assert!(e.is_input_error()),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// How many random cases the corner property test runs (`FM_CALIBRATION_CASES`; default 300).
fn cases() -> u64 {
    std::env::var("FM_CALIBRATION_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300)
}

#[test]
fn the_plan_stays_safe_at_every_corner_of_the_band() {
    let (mut planned, mut safe_checked, mut below_outside) = (0, 0, 0);
    for case in 0..cases() {
        let mut rng = SplitMix(0xCA1B_0000 ^ case.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut u = |a: f64, b: f64| a + (b - a) * rng.unit();
        let mu = u(0.26, 0.5);
        let mu_band = (mu * u(0.85, 1.0), mu, mu * u(1.0, 1.15));
        let kb = u(0.05, 0.8);
        let kb_band = (kb * u(0.5, 1.0), kb, kb * u(1.0, 2.0));
        let ratio = u(0.3, 0.7);
        let base = calibrated(mu_band, kb_band, "widen");
        let sets = [
            format!("fault.friction={mu}"),
            format!("fault.shear_stress_pa={}", ratio * mu_band.0 * 1e5),
            format!("injection.rate_pa_s={}", u(100.0, 3000.0)),
        ];
        let refs: Vec<&str> = sets.iter().map(String::as_str).collect();
        let Ok(scene) = base.with_overrides(&refs) else {
            continue;
        };
        let sn = scene.normal_stress_pa();
        let mut c = Constraints::for_scene(&scene, u(0.2, 0.45) * sn);
        let max_step = u(300.0, 3000.0);
        c.envelope = Envelope {
            max_pressure_pa: c.target_pa,
            max_rate_pa_s: u(100.0, 5000.0),
            step_sizes: StepSizes::Range {
                min_pa: 0.1 * max_step,
                max_pa: max_step,
            },
            min_hold_s: 0.1,
            max_hold_s: 60.0,
        };
        c.min_margin_pa = u(0.0, 0.02) * sn;
        c.hold_safe_forever = true;
        let Ok(p) = banded_plan(&scene, None, &c) else {
            continue;
        };
        planned += 1;
        let cal = scene.file.calibration.as_ref().unwrap();
        let (_, corners) = cal.corner_scenes(&scene, 1.0).unwrap();
        for prop in p.proposals.iter().filter(|p| p.safe) {
            let t_end = prop.schedule.last_time_s()
                + 0.5 * scene.length_m().powi(2) / scene.diffusivity_m2_s;
            for (i, corner) in corners.iter().enumerate() {
                let curve = margin_curve(corner, None, &prop.schedule, t_end, 64, 100)
                    .expect("the planner's schedule is valid");
                let min = curve
                    .iter()
                    .map(|m| m.margin_pa)
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    min >= p.required_margin_pa - 1.0,
                    "case {case}, corner {i} (μ {}, Kβ {}): margin {min} Pa < required {} Pa",
                    corner.file.fault.friction,
                    corner.file.packing.k_beta,
                    p.required_margin_pa
                );
            }
            safe_checked += 1;
            // The same check has teeth: beyond the band's low friction the plan's margin goes.
            let weaker = corners[1]
                .with_overrides(&[&format!(
                    "fault.friction={}",
                    0.85 * corners[1].file.fault.friction
                )])
                .ok();
            if let Some(weaker) = weaker {
                let curve = margin_curve(&weaker, None, &prop.schedule, t_end, 64, 100)
                    .expect("the planner's schedule is valid");
                let min = curve
                    .iter()
                    .map(|m| m.margin_pa)
                    .fold(f64::INFINITY, f64::min);
                below_outside += (min < p.required_margin_pa - 1.0) as usize;
            }
        }
    }
    eprintln!(
        "calibration corners: {planned} plans, {safe_checked} safe proposals checked at 4 \
         corners each; {below_outside} lose their margin at 0.85 × the band's low μ"
    );
    assert!(safe_checked > 0, "no safe proposal was checked");
    assert!(
        below_outside > 0,
        "no proposal loses its margin outside the band: the check cannot fail"
    );
}

/// Runs of eq:pfail itself at known μ and Kβ, at four rates and two τ/σn, with Gaussian noise
/// of `noise` σn on P^b_fail.
fn synthetic_runs(
    mu: f64,
    k_beta: f64,
    noise: f64,
    rng: &mut SplitMix,
) -> Vec<faultmargin::calibration::CalibrationRun> {
    let mut runs = Vec::new();
    for shear in [0.2, 0.22, 0.25] {
        for rate in [333.0, 667.0, 1667.0, 3333.0] {
            let (sn, l, alpha) = (1e5, 0.72, 0.598);
            let g = l * l * rate / (8.0 * alpha);
            // Box–Muller.
            let z = (-2.0 * rng.unit().max(1e-300).ln()).sqrt()
                * (2.0 * std::f64::consts::PI * rng.unit()).cos();
            runs.push(faultmargin::calibration::CalibrationRun {
                p_fail_pa: sn - shear * sn / mu + g * (1.0 + 1.0 / k_beta) + noise * sn * z,
                rate_pa_s: rate,
                length_m: l,
                diffusivity_m2_s: alpha,
                normal_stress_pa: sn,
                shear_stress_pa: shear * sn,
            });
        }
    }
    runs
}

fn provenance() -> faultmargin::calibration::Provenance {
    faultmargin::calibration::Provenance {
        campaign_hash: "synthetic".into(),
        engine_commit: "test".into(),
        cases: 12,
    }
}

#[test]
fn the_fit_recovers_known_parameters_within_its_bands_and_holds_out_honestly() {
    use faultmargin::calibration::{OutsidePolicy, fit};
    let (mut mu_in, mut kb_in, mut held_in, mut held_total, trials) = (0, 0, 0, 0, 200);
    let mut rng = SplitMix(0xF17);
    for _ in 0..trials {
        let runs = synthetic_runs(0.3, 0.4, 0.002, &mut rng);
        let cal = fit(&runs, provenance(), OutsidePolicy::Widen).expect("a fit");
        mu_in += (cal.friction.low <= 0.3 && 0.3 <= cal.friction.high) as u32;
        kb_in += (cal.k_beta.low <= 0.4 && 0.4 <= cal.k_beta.high) as u32;
        let h = cal.held_out.expect("12 runs are held out one at a time");
        held_in += h.within_band;
        held_total += h.cases;
        assert_eq!(cal.coverage.shear_over_normal.low, 0.2);
        assert_eq!(cal.coverage.shear_over_normal.high, 0.25);
    }
    // 95 % bands: about 190 of 200 should contain the truth; a band that does not mean what
    // it says (too narrow, say 68 %) would contain it about 136 times.
    eprintln!(
        "fit: μ in band {mu_in}/{trials}, Kβ in band {kb_in}/{trials}, held out within \
         {held_in}/{held_total}"
    );
    for (what, inside) in [("μ", mu_in), ("Kβ", kb_in)] {
        assert!(
            (176..=200).contains(&inside),
            "{what}: {inside} of {trials} bands hold the truth"
        );
    }
    let held = held_in as f64 / held_total as f64;
    assert!((0.90..=0.99).contains(&held), "held-out coverage {held}");
}

#[test]
fn a_fit_that_cannot_bound_its_parameters_says_which_and_what_to_add() {
    use faultmargin::calibration::{OutsidePolicy, fit};
    let mut rng = SplitMix(3);
    let runs = synthetic_runs(0.3, 0.4, 0.002, &mut rng);
    // Two runs: no residual.
    let err = fit(&runs[..2], provenance(), OutsidePolicy::Widen).unwrap_err();
    assert!(err.to_string().contains("at least 3"), "{err}");
    // One rate only at one τ/σn: the loading number does not vary.
    let same: Vec<_> = runs
        .iter()
        .filter(|r| r.shear_stress_pa == 2e4 && r.rate_pa_s == 333.0)
        .copied()
        .collect();
    let mut three = same.clone();
    three.extend(same.iter().copied());
    three.extend(same.iter().copied());
    assert!(fit(&three, provenance(), OutsidePolicy::Widen).is_err());
    // Noise far larger than the rate effect: Kβ unbounded from above.
    let noisy = synthetic_runs(0.3, 50.0, 0.05, &mut rng);
    let err = fit(&noisy, provenance(), OutsidePolicy::Widen).unwrap_err();
    assert!(err.to_string().contains("k_beta"), "{err}");
}
