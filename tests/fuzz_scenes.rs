//! Fuzzed scenes, seeded and reproducible: the paper's scene with one to three keys set to a
//! value from 10⁻¹² to 10¹² times the shipped one, or to a hostile special (0, negative, 10³⁰⁰,
//! NaN, inf). Every scene is refused naming a field, or accepted and then answered by every
//! rung, the forecast and the planner with finite values (or a clear error), each in under a
//! second of CPU, without a panic; a value far outside physics is never accepted silently.
//!
//! CI runs `FUZZ_SCENES` scenes (default 300); the long run is
//! `FUZZ_SCENES=10000 cargo test --release --test fuzz_scenes -- --nocapture`. `FUZZ_SEED`
//! picks another sequence.

mod common;

use common::SplitMix;
use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::model::{Problem, RungKind, rung};
use faultmargin::planner::{Constraints, plan};
use faultmargin::scene::Scene;
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Most CPU time any one answer may take (s).
const ANSWER_BOUND_S: f64 = 1.0;

/// The keys fuzzed, with physical sanity limits the test holds independently of the scene
/// validator: a value outside them must be refused or warned about.
const KEYS: [(&str, f64, f64); 11] = [
    ("fault.length_m", 1e-6, 1e5),
    ("fault.thickness_m", 1e-9, 1e5),
    ("fault.normal_stress_pa", 1.0, 1e10),
    ("fault.shear_stress_pa", 0.0, f64::INFINITY),
    ("fault.friction", 0.0, f64::INFINITY),
    ("fluid.diffusivity_m2_s", 1e-15, 1e6),
    ("fluid.reference_pressure_pa", 0.0, 1e10),
    ("packing.k_beta", 1e-6, 1e6),
    ("injection.initial_pressure_pa", 0.0, f64::INFINITY),
    ("injection.step_pa", 1e-9, 1e10),
    ("injection.rate_pa_s", 0.0, f64::INFINITY),
];

const SPECIALS: [&str; 9] = [
    "0.0", "-1.0", "1e300", "-1e300", "1e-300", "nan", "inf", "1e105", "5e-324",
];

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn shipped(scene: &Scene, key: &str) -> f64 {
    let f = &scene.file;
    match key {
        "fault.length_m" => f.fault.length_m,
        "fault.thickness_m" => f.fault.thickness_m,
        "fault.normal_stress_pa" => f.fault.normal_stress_pa,
        "fault.shear_stress_pa" => f.fault.shear_stress_pa,
        "fault.friction" => f.fault.friction,
        "fluid.diffusivity_m2_s" => scene.diffusivity_m2_s,
        "fluid.reference_pressure_pa" => f.fluid.reference_pressure_pa,
        "packing.k_beta" => f.packing.k_beta,
        "injection.initial_pressure_pa" => f.injection.initial_pressure_pa,
        "injection.step_pa" => f.injection.step_pa,
        _ => scene.rate_pa_s,
    }
}

/// One fuzzed set of overrides: (key, TOML value, the value as a number).
fn mutation(rng: &mut SplitMix, base: &Scene) -> Vec<(&'static str, String, f64)> {
    let n = 1 + (rng.next_u64() % 3) as usize;
    let mut keys: Vec<&'static str> = Vec::new();
    while keys.len() < n {
        // Distinct keys: a repeated one would only keep its last value.
        let (key, _, _) = KEYS[(rng.next_u64() % KEYS.len() as u64) as usize];
        if !keys.contains(&key) {
            keys.push(key);
        }
    }
    keys.into_iter()
        .map(|key| {
            if rng.unit() < 0.8 {
                let v = shipped(base, key) * 10f64.powf(-12.0 + 24.0 * rng.unit());
                (key, format!("{v:e}"), v)
            } else {
                let s = SPECIALS[(rng.next_u64() % SPECIALS.len() as u64) as usize];
                (key, s.to_string(), s.parse::<f64>().unwrap_or(f64::NAN))
            }
        })
        .collect()
}

/// What went wrong with one scene, if anything.
fn check_scene(scene: &Scene) -> Vec<String> {
    let mut problems = Vec::new();
    let mut timed = |what: &str, f: &mut dyn FnMut() -> Result<(), String>| {
        let started_cpu_s = common::process_cpu_s();
        match catch_unwind(AssertUnwindSafe(&mut *f)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => problems.push(format!("{what}: {e}")),
            Err(_) => problems.push(format!("{what}: panicked")),
        }
        let took = common::process_cpu_s() - started_cpu_s;
        if took > ANSWER_BOUND_S {
            problems.push(format!("{what}: took {took:.2} s of CPU"));
        }
    };
    let problem = Problem::from_scene(scene);
    for kind in [
        RungKind::ClosedForm,
        RungKind::Full,
        RungKind::Series,
        RungKind::Staircase,
        RungKind::Fd,
    ] {
        timed(kind.name(), &mut || {
            if let Ok(f) = rung(kind).predict(&problem) {
                let ok = f.p_fail_pa.is_finite()
                    && f.t_fail_s.is_finite()
                    && f.t_fail_s >= 0.0
                    && f.error_bound_pa.is_finite()
                    && f.error_bound_pa >= 0.0;
                if !ok {
                    return Err(format!("absurd prediction accepted: {f:?}"));
                }
            }
            Ok(())
        });
    }
    timed("forecast", &mut || {
        let request = ForecastRequest {
            history: None,
            schedule: None,
            horizon_s: 600.0,
            tolerance_pa: 10.0,
        };
        if let Ok(f) = forecast(scene, &request) {
            let ok = f.margin_pa.is_finite()
                && f.min_margin_pa.is_finite()
                && f.error_bound_pa.is_finite()
                && (0.0..=1.0).contains(&f.fraction_above_threshold)
                && f.t_fail_s.is_none_or(|t| t.is_finite() && t >= 0.0);
            if !ok {
                return Err(format!("absurd forecast accepted: {f:?}"));
            }
        }
        Ok(())
    });
    timed("plan", &mut || {
        let target = 0.3 * scene.normal_stress_pa();
        if let Ok(p) = plan(scene, None, &Constraints::for_scene(scene, target)) {
            let ok = p.min_margin_pa.is_finite()
                && p.final_pa.is_finite()
                && p.schedule.step_pressures_pa.iter().all(|x| x.is_finite());
            if !ok {
                return Err("absurd plan accepted".into());
            }
        }
        Ok(())
    });
    problems
}

#[test]
fn fuzzed_scenes_are_refused_or_answered_sanely_and_quickly() {
    let n = env_usize("FUZZ_SCENES", 300);
    let mut rng = SplitMix(env_usize("FUZZ_SEED", 31) as u64);
    let base = Scene::builtin_default();
    let (mut accepted, mut refused, mut warned) = (0usize, 0usize, 0usize);
    let mut failures = Vec::new();
    for i in 0..n {
        let sets = mutation(&mut rng, &base);
        let args: Vec<String> = sets.iter().map(|(k, v, _)| format!("{k}={v}")).collect();
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let built = catch_unwind(AssertUnwindSafe(|| base.with_overrides(&refs)));
        let scene = match built {
            Err(_) => {
                failures.push(format!("#{i} {args:?}: the validator panicked"));
                continue;
            }
            Ok(Err(e)) => {
                refused += 1;
                let named = KEYS.iter().any(|(k, _, _)| e.to_string().contains(k))
                    || e.to_string().contains('=');
                if !named {
                    failures.push(format!("#{i} {args:?}: refused without naming why: {e}"));
                }
                continue;
            }
            Ok(Ok(scene)) => scene,
        };
        accepted += 1;
        if !scene.warnings.is_empty() {
            warned += 1;
        }
        for (key, _, v) in &sets {
            let (_, lo, hi) = KEYS.iter().find(|(k, _, _)| k == key).unwrap();
            let absurd = !(*lo..=*hi).contains(v);
            if absurd && scene.warnings.is_empty() {
                failures.push(format!("#{i} {args:?}: {key} = {v:e} accepted silently"));
            }
        }
        for p in check_scene(&scene) {
            failures.push(format!("#{i} {args:?}: {p}"));
        }
    }
    eprintln!(
        "fuzz_scenes: {n} scenes, {accepted} accepted ({warned} with warnings), {refused} refused, \
         {} failures",
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
