//! The planner: the envelope is absolute (10⁵ random scenes, histories and constraints), every
//! plan it calls safe keeps its margin when recomputed independently by finite differences on a
//! finer grid, and the paper scenes order as eq:pfail says.

use faultmargin::planner::verify::margin_curve;
use faultmargin::planner::{Action, Constraints, Envelope, Plan, StepSizes, Strategy, plan};
use faultmargin::protocol::MeasuredHistory;
use faultmargin::scene::{DEFAULT_SCENE_TOML, Scene};

/// splitmix64: deterministic, no dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
    fn log_uniform(&mut self, a: f64, b: f64) -> f64 {
        self.uniform(a.ln(), b.ln()).exp()
    }
    fn chance(&mut self, p: f64) -> bool {
        self.uniform(0.0, 1.0) < p
    }
}

fn random_scene(rng: &mut Rng, length: (f64, f64)) -> Scene {
    let mu = rng.uniform(0.28, 0.6);
    let ratio = rng.uniform(0.3, 0.78); // (τ/σn)/μ: P_c = σn (1 − ratio) > P0 = 0.2 σn
    let sets = [
        format!("fault.length_m={}", rng.uniform(length.0, length.1)),
        format!("fault.friction={mu}"),
        format!("fault.shear_stress_pa={}", ratio * mu * 1e5),
        format!("fluid.diffusivity_m2_s={}", rng.log_uniform(0.3, 3.0)),
        format!("packing.k_beta={}", rng.log_uniform(0.05, 1.0)),
        format!("injection.rate_pa_s={}", rng.log_uniform(100.0, 5000.0)),
    ];
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    Scene::builtin_default()
        .with_overrides(&sets)
        .expect("random scene is valid")
}

fn random_constraints(rng: &mut Rng, scene: &Scene) -> Constraints {
    let sn = scene.normal_stress_pa();
    let target = rng.uniform(0.15, 0.4) * sn;
    let mut c = Constraints::for_scene(scene, target);
    let rate = rng.log_uniform(50.0, 1e4);
    let max_step = rng.log_uniform(200.0, 3000.0);
    let min_hold = if rng.chance(0.2) {
        0.0
    } else {
        rng.log_uniform(0.01, 2.0)
    };
    c.envelope = Envelope {
        max_pressure_pa: if rng.chance(0.5) {
            target
        } else {
            rng.uniform(0.2, 0.45) * sn
        },
        max_rate_pa_s: rate,
        step_sizes: if rng.chance(0.5) {
            StepSizes::Range {
                min_pa: max_step * rng.uniform(0.01, 1.0),
                max_pa: max_step,
            }
        } else {
            let n = 1 + (rng.next() % 3) as usize;
            StepSizes::List((0..n).map(|i| max_step / (1 << i) as f64).collect())
        },
        min_hold_s: min_hold,
        max_hold_s: (min_hold + max_step / rate) * rng.uniform(1.0, 50.0),
    };
    c.min_margin_pa = rng.uniform(0.0, 0.02) * sn;
    c.min_margin_bounds = rng.uniform(0.0, 5.0);
    c.hold_safe_forever = rng.chance(0.7);
    c
}

/// A measured staircase or ramp from P0, a few samples, optional noise; ends near or above P_c.
fn random_history(rng: &mut Rng, scene: &Scene) -> MeasuredHistory {
    let p0 = scene.initial_pressure_pa();
    let end = p0 + rng.uniform(0.0, 1.1) * (scene.threshold_pa() - p0);
    let duration = rng.uniform(0.2, 3.0) * scene.length_m().powi(2) / scene.diffusivity_m2_s;
    let n = 5 + (rng.next() % 40) as usize;
    let noise = if rng.chance(0.3) {
        rng.uniform(0.0, 50.0)
    } else {
        0.0
    };
    let staircase = rng.chance(0.5);
    let (mut t, mut p) = (Vec::new(), Vec::new());
    for i in 0..n {
        let f = i as f64 / (n - 1) as f64;
        let f = if staircase {
            (f * 8.0).floor() / 8.0
        } else {
            f
        };
        t.push(duration * i as f64 / (n - 1) as f64);
        p.push(p0 + f * (end - p0) + noise * rng.uniform(-1.0, 1.0));
    }
    MeasuredHistory::new(t, p, "random").expect("increasing times")
}

/// The envelope, checked here without the planner's code.
fn assert_within_envelope(c: &Constraints, now_pa: f64, plan: &Plan, case: usize) {
    let e = &c.envelope;
    let allowed = |dp: f64| match &e.step_sizes {
        StepSizes::List(l) => l.iter().any(|s| (s - dp).abs() <= 1e-6 * s),
        StepSizes::Range { min_pa, max_pa } => {
            dp >= min_pa * (1.0 - 1e-6) && dp <= max_pa * (1.0 + 1e-6)
        }
    };
    let mut schedules = vec![&plan.schedule];
    schedules.extend(plan.proposals.iter().map(|p| &p.schedule));
    for s in schedules {
        let (ts, ps) = (&s.step_times_s, &s.step_pressures_pa);
        assert_eq!(ts.len(), ps.len(), "case {case}");
        let (mut t0, mut p0) = (0.0, now_pa);
        for (k, (&t, &p)) in ts.iter().zip(ps).enumerate() {
            let dp = p - p0;
            let ok = t.is_finite()
                && p.is_finite()
                && t >= 0.0
                && (k == 0 || t > t0)
                && (p <= e.max_pressure_pa * (1.0 + 1e-9) + 1e-9 || dp < 0.0)
                && allowed(dp.abs())
                && (k == 0 || t - t0 >= e.min_hold_s * (1.0 - 1e-6))
                && (k == 0 || t - t0 <= e.max_hold_s * (1.0 + 1e-6))
                && (dp <= 0.0 || dp <= e.max_rate_pa_s * (t - t0) * (1.0 + 1e-6));
            assert!(
                ok,
                "case {case} step {k}: ({t} s, {p} Pa) after ({t0} s, {p0} Pa) leaves the \
                 envelope {e:?}"
            );
            (t0, p0) = (t, p);
        }
    }
}

#[test]
fn no_proposal_leaves_the_envelope_on_100k_random_cases() {
    let mut rng = Rng(7);
    let mut cases = 0;
    let mut proposals = 0;
    let mut infeasible = 0;
    let mut plan_s = 0.0;
    for _ in 0..100 {
        let scene = random_scene(&mut rng, (0.5, 5.0));
        for _ in 0..1000 {
            let mut c = random_constraints(&mut rng, &scene);
            // The cheap analytic path: from rest, final hold safe (the fd path is tested below).
            c.hold_safe_forever = true;
            let t0 = std::time::Instant::now();
            let r = plan(&scene, None, &c);
            plan_s += t0.elapsed().as_secs_f64();
            let p = match r {
                Ok(p) => p,
                Err(e) => {
                    // Only a contradictory envelope may be refused.
                    assert!(e.to_string().contains("envelope"), "case {cases}: {e}");
                    cases += 1;
                    continue;
                }
            };
            assert_within_envelope(&c, scene.initial_pressure_pa(), &p, cases);
            // The level bound: every safe level plan stays at or below P_c − required margin.
            for prop in p.proposals.iter().filter(|p| p.safe) {
                assert!(
                    prop.peak_pa <= p.threshold_pa - p.required_margin_pa + 1e-6,
                    "case {cases}: {prop:?}"
                );
            }
            if !p.feasible {
                infeasible += 1;
                assert!(p.reason.contains("not reachable safely") || !p.reason.is_empty());
            }
            proposals += p.proposals.len();
            cases += 1;
        }
    }
    assert!(cases >= 100_000, "{cases}");
    eprintln!(
        "{cases} cases, {proposals} proposals, {infeasible} infeasible targets; {plan_s:.2} s \
         planning"
    );
}

/// What the fd re-check saw, summed over cases (in case order, so the figures do not depend on
/// the thread count).
#[derive(Default)]
struct Recheck {
    cases: usize,
    plans_refused: usize,
    transient_cases: usize,
    with_history: usize,
    /// Safe proposals re-checked (every safe proposal of a case, not only the chosen one).
    checked: usize,
    fd_judged: usize,
    cyclic: usize,
    /// min over checked proposals of (fd margin − required margin) (Pa).
    worst_pa: f64,
    plan_s: f64,
    check_s: f64,
}

impl Recheck {
    fn add(mut self, o: Recheck) -> Recheck {
        self.cases += o.cases;
        self.plans_refused += o.plans_refused;
        self.transient_cases += o.transient_cases;
        self.with_history += o.with_history;
        self.checked += o.checked;
        self.fd_judged += o.fd_judged;
        self.cyclic += o.cyclic;
        self.worst_pa = self.worst_pa.min(o.worst_pa);
        self.plan_s += o.plan_s;
        self.check_s += o.check_s;
        self
    }
}

/// One random case: a scene, constraints and, half the time, a measured history; one case in
/// ten asks for a target of 0.9–1.2 P_c that only a transient visit (cyclic injection–withdrawal)
/// can reach. Every proposal the planner calls safe is re-run by the finite-difference rung
/// (`margin_curve`, its own grid) and must keep the required margin over the schedule and half a
/// diffusion time after it; where the final hold must be safe, the final level must keep it for
/// ever (the exact level bound: the centre tends to the final level).
fn recheck_case(index: u64) -> Recheck {
    let mut rng = Rng(0x5EED_0000 ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut r = Recheck {
        cases: 1,
        worst_pa: f64::INFINITY,
        ..Recheck::default()
    };
    let scene = random_scene(&mut rng, (1.0, 4.0));
    let mut c = random_constraints(&mut rng, &scene);
    let history = rng.chance(0.5).then(|| random_history(&mut rng, &scene));
    let now_pa = history
        .as_ref()
        .and_then(|h| h.last())
        .map_or(scene.initial_pressure_pa(), |l| l.1);
    if rng.chance(0.1) {
        r.transient_cases = 1;
        c.target_pa = scene.threshold_pa() * rng.uniform(0.9, 1.2);
        c.hold_safe_forever = false;
        c.envelope.max_pressure_pa = c.target_pa;
    } else if !c.hold_safe_forever {
        c.envelope.max_pressure_pa = c.envelope.max_pressure_pa.max(c.target_pa);
    }
    r.with_history = history.is_some() as usize;
    let clock = std::time::Instant::now();
    let planned = plan(&scene, history.as_ref(), &c);
    r.plan_s = clock.elapsed().as_secs_f64();
    let Ok(p) = planned else {
        r.plans_refused = 1;
        return r;
    };
    assert_within_envelope(&c, now_pa, &p, index as usize);
    let diffusion_s = scene.length_m().powi(2) / scene.diffusivity_m2_s;
    let history_s = history.as_ref().map_or(0.0, |h| h.times_s()[h.len() - 1]);
    let clock = std::time::Instant::now();
    for prop in p.proposals.iter().filter(|p| p.safe) {
        let t_end = prop.schedule.last_time_s() + 0.5 * diffusion_s;
        let total = (t_end + history_s) / diffusion_s;
        let level = prop.judged_by == "level-bound";
        // A level-judged plan claims only min_x P ≤ max P^b, which holds on any grid, so a
        // coarse re-check tests the same claim; a forecast-judged plan may sit exactly on its
        // required margin, so it is re-run fine: 256 cells and ≥ 200 steps per L²/α, whose
        // own error on these scenes is a few tenths of a Pa (the 1 Pa slack below).
        let (cells, steps) = if level {
            (64, ((8_000.0 / total) as usize).clamp(50, 400))
        } else {
            (256, ((40_000.0 / total) as usize).clamp(200, 800))
        };
        let curve = margin_curve(
            &scene,
            history.as_ref(),
            &prop.schedule,
            t_end,
            cells,
            steps,
        )
        .expect("the planner's own schedule is valid");
        let min = curve
            .iter()
            .map(|m| m.margin_pa)
            .fold(f64::INFINITY, f64::min);
        let slack = 1.0;
        assert!(
            min >= p.required_margin_pa - slack,
            "case {index}: fd margin {min} Pa < required {} Pa; {} judged by {}: margin ≥ {} Pa, \
             bound {} Pa, {} steps to {} Pa (peak {} Pa), P_c {} Pa, history {}; {}",
            p.required_margin_pa,
            prop.strategy.name(),
            prop.judged_by,
            prop.min_margin_pa,
            prop.error_bound_pa,
            prop.schedule.step_times_s.len(),
            prop.final_pa,
            prop.peak_pa,
            p.threshold_pa,
            history.is_some(),
            prop.note
        );
        if c.hold_safe_forever {
            assert!(
                p.threshold_pa - prop.final_pa >= p.required_margin_pa - 1e-6,
                "case {index}: final level {} Pa not safe for ever",
                prop.final_pa
            );
        }
        r.worst_pa = r.worst_pa.min(min - p.required_margin_pa);
        r.checked += 1;
        r.fd_judged += !level as usize;
        r.cyclic += (prop.strategy == Strategy::Cyclic) as usize;
    }
    r.check_s = clock.elapsed().as_secs_f64();
    r
}

/// The number of random cases of the fd re-check: 10⁴ by default (a minute of CPU), any number
/// with `FM_PLANNER_RECHECK=N` (the long run is 10⁵).
fn recheck_cases() -> u64 {
    std::env::var("FM_PLANNER_RECHECK")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000)
}

#[test]
fn every_safe_proposal_keeps_its_margin_under_an_independent_fd_run() {
    use rayon::prelude::*;
    let clock = std::time::Instant::now();
    let cases = recheck_cases();
    let parts: Vec<Recheck> = (0..cases).into_par_iter().map(recheck_case).collect();
    let r = parts.into_iter().fold(
        Recheck {
            worst_pa: f64::INFINITY,
            ..Recheck::default()
        },
        Recheck::add,
    );
    eprintln!(
        "{} cases ({} with a history, {} transient-visit targets, {} refused as contradictory): \
         {} safe proposals re-checked by fd ({} judged by the fd forecast, {} cyclic); worst fd \
         margin − required = {:.4} Pa; planning {:.1} s, re-check {:.1} s of CPU, {:.1} s wall",
        r.cases,
        r.with_history,
        r.transient_cases,
        r.plans_refused,
        r.checked,
        r.fd_judged,
        r.cyclic,
        r.worst_pa,
        r.plan_s,
        r.check_s,
        clock.elapsed().as_secs_f64()
    );
    assert_eq!(r.cases as u64, cases);
    // The mix is what makes the test: many safe plans, and the hard ones among them (1 % of the
    // cases judged by the fd forecast, 0.3 % cyclic).
    assert!(r.checked >= cases as usize / 2, "{}", r.checked);
    assert!(
        r.fd_judged as u64 >= cases / 100 && r.cyclic as u64 >= cases * 3 / 1000,
        "{} {}",
        r.fd_judged,
        r.cyclic
    );
}

fn paper(l: usize) -> Scene {
    let text = std::fs::read_to_string(format!("configs/paper_L{l}.toml")).unwrap();
    Scene::from_toml_str(&text, "paper", &[]).unwrap()
}

#[test]
fn default_scene_target_is_not_holdable_and_the_highest_safe_level_is_proposed() {
    let scene = Scene::builtin_default();
    let c = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
    let p = plan(&scene, None, &c).unwrap();
    assert!(!p.feasible);
    assert_eq!(p.action, Action::Raise);
    assert!((p.threshold_pa - 28_571.43).abs() < 0.1);
    assert!((p.highest_safe_pa - (p.threshold_pa - 500.0)).abs() < 1e-6);
    assert!((p.final_pa - p.highest_safe_pa).abs() < 1e-6);
    assert!(p.reason.contains("not reachable safely"), "{}", p.reason);
    assert_eq!(p.judged_by, "level-bound");
    // A holdable target is reached at the rate limit.
    let c = Constraints::for_scene(&scene, 0.25 * scene.normal_stress_pa());
    let p = plan(&scene, None, &c).unwrap();
    assert!(p.feasible && p.strategy == Strategy::ConstantRate, "{p:#?}");
    assert!((p.equivalent_rate_pa_s - scene.rate_pa_s).abs() < 1e-6 * scene.rate_pa_s);
    assert!((p.time_to_target_s.unwrap() - 5000.0 / scene.rate_pa_s).abs() < 1e-6);
}

#[test]
fn paper_scenes_order_as_eq_pfail_says() {
    let plans: Vec<Plan> = [72, 192, 384]
        .iter()
        .map(|&l| {
            let scene = paper(l);
            let mut c = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
            c.hold_safe_forever = false;
            c.envelope.max_rate_pa_s = 200e3 / 60.0;
            plan(&scene, None, &c).unwrap()
        })
        .collect();
    // The tolerated overshoot at a rate (the lag C) rises with L; the rate needed to visit the
    // target falls with L.
    assert!(plans[0].lag_at_max_rate_pa < plans[1].lag_at_max_rate_pa);
    assert!(plans[1].lag_at_max_rate_pa < plans[2].lag_at_max_rate_pa);
    let r: Vec<f64> = plans
        .iter()
        .map(|p| p.min_rate_to_target_pa_s.unwrap())
        .collect();
    assert!(r[0] > r[1] && r[1] > r[2], "{r:?}");
    assert!(
        !plans[0].feasible,
        "L = 72 d cannot visit 0.3 σn at 200 kPa/min"
    );
    assert!(plans[2].feasible && plans[2].strategy == Strategy::Cyclic);
    // Pre-stress: a higher τ/σn lowers P_c and raises the rate needed.
    let rates: Vec<f64> = [0.20, 0.21, 0.22]
        .iter()
        .map(|tau| {
            let scene = paper(384)
                .with_overrides(&[&format!("fault.shear_stress_pa={}", tau * 1e5)])
                .unwrap();
            let c = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
            let p = plan(&scene, None, &c).unwrap();
            assert!(p.highest_safe_pa < p.threshold_pa);
            p.min_rate_to_target_pa_s.unwrap()
        })
        .collect();
    assert!(rates[0] < rates[1] && rates[1] < rates[2], "{rates:?}");
}

#[test]
fn unsafe_present_levels_are_reduced_and_bad_inputs_refused() {
    let scene = Scene::builtin_default();
    let p_c = scene.threshold_pa();
    let t: Vec<f64> = (0..30).map(|i| i as f64 * 0.5).collect();
    let p: Vec<f64> = t.iter().map(|t| 20_000.0 + 666.7 * t).collect();
    let h = MeasuredHistory::new(t, p, "ramp").unwrap();
    let now = h.last().unwrap().1;
    assert!(now > p_c - 500.0);
    let c = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
    let plan_h = plan(&scene, Some(&h), &c).unwrap();
    assert!(
        matches!(plan_h.action, Action::Reduce | Action::Stop),
        "{plan_h:#?}"
    );
    assert!(plan_h.final_pa <= p_c - plan_h.required_margin_pa);
    assert!(plan_h.judged_by.contains("fd"), "{}", plan_h.judged_by);
    for bad in [f64::NAN, f64::INFINITY] {
        let mut c = Constraints::for_scene(&scene, 25_000.0);
        c.target_pa = bad;
        assert!(plan(&scene, None, &c).is_err());
        let mut c = Constraints::for_scene(&scene, 25_000.0);
        c.envelope.max_rate_pa_s = bad;
        assert!(plan(&scene, None, &c).is_err());
    }
    let mut c = Constraints::for_scene(&scene, 25_000.0);
    c.envelope.max_hold_s = 1e-3; // the smallest step at the largest rate does not fit
    assert!(
        plan(&scene, None, &c)
            .unwrap_err()
            .to_string()
            .contains("max_hold_s")
    );
    // A target below the present level: down to it.
    let c = Constraints::for_scene(&scene, 15_000.0);
    let p = plan(&scene, None, &c).unwrap();
    assert_eq!(p.action, Action::Reduce);
    assert!(p.final_pa <= 15_000.0 + 1e-6 && p.feasible, "{p:#?}");
    let _ = DEFAULT_SCENE_TOML;
}
