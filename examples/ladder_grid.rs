//! The ladder over a lab-to-field grid of scenes: `pfail`, `forecast` and `plan` on the paper's
//! scene with L 0.1–1000 m, α 10⁻⁶–10 m²/s and σn 10⁴–10⁸ Pa (τ, P0 and ΔP scaled with σn, the
//! hold kept at 1.5 s), each timed to its answer with its error bound. Prints CSV on stdout.
//!
//! `cargo run --release --example ladder_grid > grid.csv`
//!
//! error_bound_pa is the answer's bound (pfail: on P^b_fail; forecast: on every pressure);
//! guaranteed_margin_pa is the smallest margin over the horizon (forecast) or the margin the
//! planner's judge proves for the chosen schedule (plan).
//!
//! pfail is the rung exact for the scene's protocol, the staircase (p_fail_pa its P^b_fail: a
//! hold-by-hold search where its modes are affordable, else the window that the ramp proxy's
//! crossings bracket, with half its width as the bound); forecast is the fidelity ladder at a
//! 600 s horizon and 10 Pa tolerance from the scene's start; plan is a plan to 0.3 σn.

use faultmargin::forecast::{ForecastRequest, forecast};
use faultmargin::model::{Problem, RungKind, rung};
use faultmargin::planner::{Constraints, plan};
use faultmargin::scene::Scene;
use std::time::Instant;

/// Timing repeats per cell: the fastest is reported (the others include cache warm-up).
const REPEATS: usize = 3;

fn best_of<T>(mut f: impl FnMut() -> T) -> (T, f64) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..REPEATS {
        let started = Instant::now();
        let r = f();
        best = best.min(started.elapsed().as_secs_f64());
        last = Some(r);
    }
    (last.expect("REPEATS > 0"), best)
}

fn csv_text(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "'"))
}

fn main() {
    println!(
        "length_m,diffusivity_m2_s,normal_stress_pa,command,answered_by,p_fail_pa,error_bound_pa,\
         guaranteed_margin_pa,time_ms,outcome"
    );
    let base = Scene::builtin_default();
    for &l in &[0.1, 1.0, 10.0, 100.0, 1000.0] {
        for &alpha in &[1e-6, 1e-4, 1e-2, 1.0, 10.0] {
            for &sn in &[1e4, 1e6, 1e8] {
                let sets = [
                    format!("fault.length_m={l:e}"),
                    format!("fluid.diffusivity_m2_s={alpha:e}"),
                    format!("fault.normal_stress_pa={sn:e}"),
                    format!("fault.shear_stress_pa={:e}", 0.2 * sn),
                    format!("injection.initial_pressure_pa={:e}", 0.2 * sn),
                    format!("injection.step_pa={:e}", 0.01 * sn),
                    format!("injection.rate_pa_s={:e}", 0.01 * sn / 1.5),
                ];
                let refs: Vec<&str> = sets.iter().map(String::as_str).collect();
                let row = |command: &str,
                           by: &str,
                           p_fail: f64,
                           bound: f64,
                           margin: f64,
                           s: f64,
                           outcome: &str| {
                    println!(
                        "{l:e},{alpha:e},{sn:e},{command},{by},{p_fail:e},{bound:e},{margin:e},{:.4},{}",
                        s * 1e3,
                        csv_text(outcome)
                    )
                };
                let scene = match base.with_overrides(&refs) {
                    Ok(s) => s,
                    Err(e) => {
                        row(
                            "scene",
                            "-",
                            f64::NAN,
                            f64::NAN,
                            f64::NAN,
                            0.0,
                            &e.to_string(),
                        );
                        continue;
                    }
                };
                let problem = Problem::from_scene(&scene);
                let (r, s) = best_of(|| rung(RungKind::Staircase).predict(&problem));
                match r {
                    Ok(p) => row(
                        "pfail",
                        p.model.name(),
                        p.p_fail_pa,
                        p.error_bound_pa,
                        f64::NAN,
                        s,
                        "ok",
                    ),
                    Err(e) => row(
                        "pfail",
                        "-",
                        f64::NAN,
                        f64::NAN,
                        f64::NAN,
                        s,
                        &e.to_string(),
                    ),
                }
                let request = ForecastRequest {
                    history: None,
                    schedule: None,
                    horizon_s: 600.0,
                    tolerance_pa: 10.0,
                };
                let (r, s) = best_of(|| forecast(&scene, &request));
                match r {
                    Ok(f) => row(
                        "forecast",
                        f.model.name(),
                        f64::NAN,
                        f.error_bound_pa,
                        f.min_margin_pa,
                        s,
                        "ok",
                    ),
                    Err(e) => row(
                        "forecast",
                        "-",
                        f64::NAN,
                        f64::NAN,
                        f64::NAN,
                        s,
                        &e.to_string(),
                    ),
                }
                let constraints = Constraints::for_scene(&scene, 0.3 * sn);
                let (r, s) = best_of(|| plan(&scene, None, &constraints));
                match r {
                    // The planner's judge proves a margin (it carries its bound inside).
                    Ok(p) => row(
                        "plan",
                        &p.judged_by,
                        f64::NAN,
                        f64::NAN,
                        p.min_margin_pa,
                        s,
                        "ok",
                    ),
                    Err(e) => row("plan", "-", f64::NAN, f64::NAN, f64::NAN, s, &e.to_string()),
                }
            }
        }
    }
}
