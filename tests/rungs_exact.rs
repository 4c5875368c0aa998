//! Every rung against exact results: hand values, limits, an independent finite-difference
//! solution, and error bounds that hold on 1,000 random scenes.

mod common;

use common::{
    SplitMix, fd_ramp_profile, fd_staircase_profile, random_scene, richardson, scene_with,
};
use faultmargin::model::closed_form::ClosedForm;
use faultmargin::model::full::FullCondition;
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::staircase::Staircase;
use faultmargin::model::{FailureModel, Problem, RungKind, rung};
use faultmargin::scene::{Scene, StaircaseSink};

fn default_problem(rate_kpa_min: f64) -> Problem {
    Problem::from_scene(
        &Scene::builtin_default()
            .with_rate(rate_kpa_min * 1e3 / 60.0)
            .unwrap(),
    )
}

#[test]
fn closed_form_matches_hand_values() {
    // L384 scene: σn = 1e5, τ = 2e4, μ = 0.28, α = 1.351, Kβ = 0.1, L = 3.84 m.
    // P_c = 1e5 − 2e4/0.28 = 28571.428571428572 Pa.
    // At 40 kPa/min: L²Ṗ(1+1/Kβ)/(8α) = 14.7456 × 666.666… × 11 / 10.808 = 10005.0333… Pa.
    let hand: [(f64, f64); 4] = [
        (
            20.0,
            28571.428571428572 + 14.7456 * (20e3 / 60.0) * 11.0 / 10.808,
        ),
        (
            40.0,
            28571.428571428572 + 14.7456 * (40e3 / 60.0) * 11.0 / 10.808,
        ),
        (
            100.0,
            28571.428571428572 + 14.7456 * (100e3 / 60.0) * 11.0 / 10.808,
        ),
        (
            200.0,
            28571.428571428572 + 14.7456 * (200e3 / 60.0) * 11.0 / 10.808,
        ),
    ];
    // Digits worked out separately (python, exact rational arithmetic, rounded):
    let literal = [33573.945, 38576.462, 53584.012, 78596.595];
    for ((rate, want), lit) in hand.iter().zip(literal) {
        let got = ClosedForm.predict(&default_problem(*rate)).unwrap();
        assert!(
            (got.p_fail_pa - want).abs() <= 1e-9 * want,
            "{rate}: {} vs {want}",
            got.p_fail_pa
        );
        assert!(
            (got.p_fail_pa - lit).abs() < 1e-3,
            "{rate}: {} vs {lit}",
            got.p_fail_pa
        );
        let t = (got.p_fail_pa - 2e4) / (rate * 1e3 / 60.0);
        assert!((got.t_fail_s - t).abs() <= 1e-12 * t);
    }
}

#[test]
fn full_condition_tends_to_closed_form_when_diffusion_is_fast() {
    // α(π/L)² t_s ≫ 1: shrink L at fixed everything else; the exponential term vanishes.
    let mut prev_gap = f64::INFINITY;
    for l in [3.84, 1.0, 0.3, 0.1] {
        let s = scene_with(&[("fault.length_m", format!("{l}"))]).unwrap();
        let p = Problem::from_scene(&s);
        let cf = ClosedForm.predict(&p).unwrap();
        let full = FullCondition::default().predict(&p).unwrap();
        let lambda_t = p.lambda_1_s() * full.t_fail_s;
        let gap = (cf.p_fail_pa - full.p_fail_pa).abs();
        // The first mode at t_s is A e^{−λ t_s}; the gap must be of that size and shrinking.
        let first_mode = p.mode_amplitude_pa() * (-lambda_t).exp();
        assert!(
            gap <= 1.0001 * first_mode + 1e-9 * cf.p_fail_pa,
            "L={l}: gap {gap} mode {first_mode}"
        );
        assert!(gap < prev_gap);
        prev_gap = gap;
        if lambda_t > 30.0 {
            assert!(
                gap <= 1e-9 * cf.p_fail_pa,
                "L={l}: λt={lambda_t}, gap {gap}"
            );
        }
    }
    assert!(prev_gap <= 1e-9 * 3e4);
}

/// The series and the independent FD reference agree to 1e-6 relative at points across the
/// layer and times from early (λt = 0.05) to late (λt = 5).
#[test]
fn series_matches_independent_finite_differences() {
    for (rate, kb) in [(20.0, 0.1), (200.0, 0.1), (40.0, 1.0), (100.0, 0.05)] {
        let s = Scene::builtin_default()
            .with_rate(rate * 1e3 / 60.0)
            .unwrap()
            .with_k_beta(kb)
            .unwrap();
        let p = Problem::from_scene(&s);
        for lambda_t in [0.05, 0.3, 1.0, 5.0] {
            let t = lambda_t / p.lambda_1_s();
            let coarse = fd_ramp_profile(&p, 64, t);
            let fine = fd_ramp_profile(&p, 128, t);
            for node in [4, 16, 32] {
                let x = p.length_m * node as f64 / 64.0;
                let fd = richardson(&coarse, &fine, node);
                let series = ramp_pressure(&p, &SeriesRamp::default(), x, t).unwrap();
                let rel = (series.value - fd).abs() / fd.abs();
                assert!(
                    rel < 1e-6,
                    "rate {rate} Kβ {kb} λt {lambda_t} x {x}: series {} fd {fd} rel {rel:e}",
                    series.value
                );
            }
        }
    }
}

#[test]
fn staircase_matches_independent_finite_differences() {
    for sink in ["uniform", "impulsive"] {
        for rate in [20.0, 200.0] {
            let s = scene_with(&[
                ("injection.staircase_sink", format!("\"{sink}\"")),
                ("injection.rate_pa_s", format!("{:e}", rate * 1e3 / 60.0)),
            ])
            .unwrap();
            let p = Problem::from_scene(&s);
            let st = Staircase::default();
            // Late in the 3rd and 12th holds, and early in the 7th (just after a step).
            for t in [2.9 * p.hold_s, 11.5 * p.hold_s, 6.02 * p.hold_s] {
                // Just after a step the front is only √(ατ) ≈ 0.1 m wide: the reference needs
                // finer cells there to reach 1e-6 (its Richardson error shrinks 16× per halving).
                let cells = if t < 7.0 * p.hold_s && t > 6.0 * p.hold_s {
                    256
                } else {
                    128
                };
                let coarse = fd_staircase_profile(&p, cells, t);
                let fine = fd_staircase_profile(&p, 2 * cells, t);
                for eighth in [1, 4] {
                    let node = cells * eighth / 8;
                    let x = p.length_m * eighth as f64 / 8.0;
                    let fd = richardson(&coarse, &fine, node);
                    let exact = st.pressure(&p, x, t).unwrap();
                    let rel = (exact.value - fd).abs() / fd.abs().max(p.step_pa);
                    assert!(
                        rel < 1e-6,
                        "{sink} {rate} t {t} x {x}: {} vs {fd} rel {rel:e}",
                        exact.value
                    );
                }
            }
        }
    }
}

#[test]
fn staircase_tends_to_the_ramp_as_the_step_shrinks() {
    let ramp = SeriesRamp::default()
        .predict(&default_problem(40.0))
        .unwrap();
    let mut gaps = Vec::new();
    for step in [1000.0, 100.0, 10.0] {
        let s = scene_with(&[("injection.step_pa", format!("{step:e}"))]).unwrap();
        let st = Staircase::default()
            .predict(&Problem::from_scene(&s))
            .unwrap();
        let gap = (st.p_fail_pa - ramp.p_fail_pa).abs();
        // The staircase leads the ramp by at most one step, so the gap is within ~ΔP.
        assert!(
            gap <= 1.5 * step,
            "ΔP {step}: staircase {} ramp {}",
            st.p_fail_pa,
            ramp.p_fail_pa
        );
        gaps.push(gap);
    }
    // First order in ΔP: each tenfold smaller step shrinks the gap at least fivefold.
    assert!(
        gaps[1] < gaps[0] / 5.0 && gaps[2] < gaps[1] / 5.0,
        "{gaps:?}"
    );
}

/// Error bounds never below the actual error. Reference: the series at its default tolerance
/// (bound ~1e-13 of the pressure scale), whose own bound is checked by a looser series.
#[test]
fn error_bounds_hold_on_1000_random_scenes() {
    let mut rng = SplitMix(0x5eed_fa17);
    let mut checked = [0usize; 5];
    for i in 0..1000 {
        let scene = random_scene(&mut rng);
        let p = Problem::from_scene(&scene);
        let reference = SeriesRamp::default()
            .predict(&p)
            .unwrap_or_else(|e| panic!("scene {i}: {e}"));
        let loose = SeriesRamp {
            tolerance_rel: 1e-6,
            ..SeriesRamp::default()
        };
        let tight = SeriesRamp {
            tolerance_rel: 1e-15,
            ..SeriesRamp::default()
        };
        // eq:pfail_phi with flat tables must land on the same exact answer.
        let mut flat = p.clone();
        let mu = p.shear_stress_pa / (p.normal_stress_pa - p.threshold_pa);
        flat.table = Some(faultmargin::scene::PackingTable {
            dilation: vec![0.0, 1.0],
            friction: vec![mu, mu],
            k_beta: vec![p.k_beta, p.k_beta],
        });
        flat.dilation_law = Some(faultmargin::scene::DilationLaw {
            coefficient: 1.0,
            exponent: 1.5,
        });
        let checks: [(&str, Result<_, _>); 4] = [
            ("closed-form", ClosedForm.predict(&p)),
            ("full", FullCondition::default().predict(&p)),
            ("series(1e-6)", loose.predict(&p)),
            ("porosity(flat)", rung(RungKind::Porosity).predict(&flat)),
        ];
        for (k, (name, got)) in checks.into_iter().enumerate() {
            if let Ok(got) = got {
                let err = (got.p_fail_pa - reference.p_fail_pa).abs();
                assert!(
                    err <= got.error_bound_pa + reference.error_bound_pa,
                    "scene {i} {name}: error {err:e} > bound {:e} (+ref {:e}); {scene:?}",
                    got.error_bound_pa,
                    reference.error_bound_pa
                );
                checked[k] += 1;
            }
        }
        // Pointwise pressures: the loose series' bound against the tight one.
        let t = reference.t_fail_s * rng.unit();
        let x = p.length_m * rng.unit();
        let a = ramp_pressure(&p, &loose, x, t).unwrap();
        let b = ramp_pressure(&p, &tight, x, t).unwrap();
        assert!(
            (a.value - b.value).abs() <= a.error_bound + b.error_bound,
            "scene {i} P({x},{t})"
        );
        // Staircase pointwise: loose against tight.
        let st_loose = Staircase {
            tolerance_rel: 1e-6,
            ..Staircase::default()
        };
        let st_tight = Staircase {
            tolerance_rel: 1e-15,
            ..Staircase::default()
        };
        let a = st_loose.pressure(&p, x, t).unwrap();
        let b = st_tight.pressure(&p, x, t).unwrap();
        assert!(
            (a.value - b.value).abs() <= a.error_bound + b.error_bound,
            "scene {i} staircase P({x},{t})"
        );
        checked[4] += 1;
    }
    println!(
        "answered of 1000: closed-form {}, full {}, loose series {}, porosity {}, pointwise {}",
        checked[0], checked[1], checked[2], checked[3], checked[4]
    );
    // The closed form and the loose series answer every scene; the full condition nearly all.
    assert_eq!(checked[0], 1000);
    assert_eq!(checked[2], 1000);
    assert_eq!(checked[3], 1000);
    assert_eq!(checked[4], 1000);
    assert_eq!(checked[1], 1000, "full answered {}", checked[1]);
}

#[test]
fn every_rung_reports_its_kind() {
    let p = default_problem(40.0);
    for k in [
        RungKind::ClosedForm,
        RungKind::Full,
        RungKind::Series,
        RungKind::Staircase,
    ] {
        assert_eq!(rung(k).predict(&p).unwrap().model, k);
    }
}

#[test]
fn impulsive_sink_fails_no_later_than_uniform() {
    // Both models remove the same ΔP/(Kβ) per hold, but the impulsive one removes it at the
    // start of the hold, on average t_h/2 earlier, so the centre has longer to recover.
    let uni = Staircase::default()
        .predict(&default_problem(40.0))
        .unwrap();
    let s = scene_with(&[("injection.staircase_sink", "\"impulsive\"".into())]).unwrap();
    let imp = Staircase::default()
        .predict(&Problem::from_scene(&s))
        .unwrap();
    assert_eq!(Problem::from_scene(&s).sink, StaircaseSink::Impulsive);
    assert!(
        imp.p_fail_pa <= uni.p_fail_pa,
        "impulsive {} uniform {}",
        imp.p_fail_pa,
        uni.p_fail_pa
    );
}

fn porosity_problem(friction: &str, k_beta: &str) -> Problem {
    let s = scene_with(&[
        ("packing.table.dilation", "[0.0, 0.01, 0.05]".into()),
        ("packing.table.friction", friction.into()),
        ("packing.table.k_beta", k_beta.into()),
        ("packing.dilation_law.coefficient", "0.2".into()),
    ])
    .unwrap();
    Problem::from_scene(&s)
}

#[test]
fn porosity_rung_with_constant_tables_is_the_closed_form() {
    let p = porosity_problem("[0.28, 0.28, 0.28]", "[0.1, 0.1, 0.1]");
    let phi = rung(RungKind::Porosity).predict(&p).unwrap();
    let cf = ClosedForm.predict(&p).unwrap();
    assert!(
        (phi.p_fail_pa - cf.p_fail_pa).abs() <= 1e-12 * cf.p_fail_pa,
        "{} vs {}",
        phi.p_fail_pa,
        cf.p_fail_pa
    );
}

#[test]
fn porosity_rung_solves_its_implicit_condition() {
    // μ falls and Kβ falls with dilation (paper fig:Kbeta B and §4).
    let p = porosity_problem("[0.28, 0.27, 0.25]", "[0.5, 0.2, 0.05]");
    let r = rung(RungKind::Porosity).predict(&p).unwrap();
    // Re-evaluate eq:pfail_phi by hand at the returned pressure.
    let dilation = 0.2 * ((r.p_fail_pa - 2e4) / 1e5f64).powf(1.5);
    let lerp = |xs: [f64; 3], ys: [f64; 3], x: f64| {
        if x >= xs[2] {
            ys[2]
        } else if x >= xs[1] {
            ys[1] + (x - xs[1]) / (xs[2] - xs[1]) * (ys[2] - ys[1])
        } else {
            ys[0] + x / xs[1] * (ys[1] - ys[0])
        }
    };
    let mu = lerp([0.0, 0.01, 0.05], [0.28, 0.27, 0.25], dilation);
    let kb = lerp([0.0, 0.01, 0.05], [0.5, 0.2, 0.05], dilation);
    let rhs = 1e5 - 2e4 / mu + 3.84f64.powi(2) * (40e3 / 60.0) * (1.0 + 1.0 / kb) / (8.0 * 1.351);
    assert!(
        (r.p_fail_pa - rhs).abs() <= 1e-9 * rhs,
        "{} vs {rhs}",
        r.p_fail_pa
    );
    // The failure sits inside the table, where both μ and Kβ have moved off their rest values.
    assert!(
        dilation > 0.0 && dilation < 0.05 && mu < 0.28 && kb < 0.5,
        "D = {dilation}"
    );
}

#[test]
fn porosity_rung_without_tables_says_what_it_needs() {
    let err = rung(RungKind::Porosity)
        .predict(&default_problem(40.0))
        .unwrap_err();
    assert!(err.to_string().contains("packing.table"), "{err}");
}
