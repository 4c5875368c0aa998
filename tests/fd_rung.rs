//! The finite-difference rung: convergence order in space and time against the exact series,
//! stability far beyond the explicit limit, and agreement with the exact staircase.

mod common;

use common::scene_with;
use faultmargin::model::fd::{FdState, FiniteDifference, Grid, ProtocolHistory, Stepping};
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::staircase::Staircase;
use faultmargin::model::{FailureModel, Problem};

fn ramp_problem() -> Problem {
    Problem::from_scene(&scene_with(&[("injection.protocol", "\"ramp\"".into())]).unwrap())
}

/// Centre pressure of the FD ramp at time t with `cells` cells and `steps` equal time steps.
fn fd_centre(p: &Problem, cells: usize, steps: usize, t: f64) -> f64 {
    let solver = FiniteDifference {
        cells,
        ..FiniteDifference::default()
    };
    let grid = Grid::new(p.length_m, cells, |_| p.diffusivity_m2_s);
    let history = ProtocolHistory::from_problem(p, false);
    let mut state = FdState {
        t_s: 0.0,
        interior_pa: vec![p.initial_pressure_pa; cells - 1],
    };
    solver.run(&grid, &history, t / steps as f64, &mut state, t, |_, _| {
        true
    });
    state.interior_pa[cells / 2 - 1]
}

fn order(errors: &[f64]) -> Vec<f64> {
    errors.windows(2).map(|w| (w[0] / w[1]).log2()).collect()
}

#[test]
fn second_order_in_space() {
    let p = ramp_problem();
    let t = 0.5 / p.lambda_1_s();
    let exact = ramp_pressure(&p, &SeriesRamp::default(), 0.5 * p.length_m, t)
        .unwrap()
        .value;
    let errors: Vec<f64> = [8, 16, 32]
        .iter()
        .map(|&c| (fd_centre(&p, c, 4000, t) - exact).abs())
        .collect();
    let orders = order(&errors);
    println!("space: errors {errors:?} orders {orders:?}");
    assert!(orders.iter().all(|&o| o >= 1.9), "{orders:?}");
}

#[test]
fn second_order_in_time() {
    let p = ramp_problem();
    let t = 0.5 / p.lambda_1_s();
    // Same grid, so the spatial error cancels: the reference is the same grid at tiny steps.
    let reference = fd_centre(&p, 64, 20_000, t);
    let errors: Vec<f64> = [10, 20, 40]
        .iter()
        .map(|&n| (fd_centre(&p, 64, n, t) - reference).abs())
        .collect();
    let orders = order(&errors);
    println!("time: errors {errors:?} orders {orders:?}");
    assert!(orders.iter().all(|&o| o >= 1.9), "{orders:?}");
}

#[test]
fn stable_and_accurate_at_huge_time_steps() {
    let p = ramp_problem();
    let cells = 64;
    let dx = p.length_m / cells as f64;
    let dt = 1e4 * dx * dx / p.diffusivity_m2_s; // α Δt/Δx² = 10⁴
    let solver = FiniteDifference {
        cells,
        ..FiniteDifference::default()
    };
    let grid = Grid::new(p.length_m, cells, |_| p.diffusivity_m2_s);
    let history = ProtocolHistory::from_problem(&p, false);
    let mut state = FdState {
        t_s: 0.0,
        interior_pa: vec![p.initial_pressure_pa; cells - 1],
    };
    let t_end = 40.0 * dt;
    let mut worst: f64 = 0.0;
    solver.run(&grid, &history, dt, &mut state, t_end, |s, b| {
        // Bounded: never above the boundary, never below the boundary minus the largest lag.
        for &u in &s.interior_pa {
            assert!(u.is_finite() && u <= b + 1e-6 * b.abs() && u >= b - 2.0 * p.steady_lag_pa());
        }
        let exact = ramp_pressure(&p, &SeriesRamp::default(), 0.5 * p.length_m, s.t_s)
            .unwrap()
            .value;
        worst = worst.max((s.interior_pa[cells / 2 - 1] - exact).abs());
        true
    });
    let exact = ramp_pressure(&p, &SeriesRamp::default(), 0.5 * p.length_m, t_end)
        .unwrap()
        .value;
    let rel = (state.interior_pa[cells / 2 - 1] - exact).abs() / exact.abs();
    println!("α Δt/Δx² = 1e4: worst centre error {worst:.3e} Pa, final relative error {rel:.3e}");
    assert!(rel < 1e-6, "final relative error {rel:e}");
    assert!(worst < 0.5 * p.steady_lag_pa(), "worst {worst}");
}

#[test]
fn reproduces_the_exact_staircase() {
    for sink in ["uniform", "impulsive"] {
        let s = scene_with(&[("injection.staircase_sink", format!("\"{sink}\""))]).unwrap();
        let p = Problem::from_scene(&s);
        let exact = Staircase::default().predict(&p).unwrap();
        let fd = FiniteDifference {
            cells: 256,
            steps_per_diffusion_time: 2000,
        }
        .predict(&p)
        .unwrap();
        println!(
            "{sink}: exact t_s {} P {} | fd t_s {} ± {:.2e} P {}",
            exact.t_fail_s, exact.p_fail_pa, fd.t_fail_s, fd.t_error_bound_s, fd.p_fail_pa
        );
        assert_eq!(fd.p_fail_pa, exact.p_fail_pa, "{sink}");
        assert!(
            (fd.t_fail_s - exact.t_fail_s).abs() < 1e-3 * exact.t_fail_s,
            "{sink}"
        );
        // The FD's own estimate covers its actual error (grid refinement, not a proof).
        assert!(
            (fd.t_fail_s - exact.t_fail_s).abs() <= fd.t_error_bound_s + 1e-9,
            "{sink}"
        );
    }
}

#[test]
fn ramp_failure_matches_the_series() {
    let p = ramp_problem();
    let exact = SeriesRamp::default().predict(&p).unwrap();
    let fd = FiniteDifference::default().predict(&p).unwrap();
    let rel = (fd.p_fail_pa - exact.p_fail_pa).abs() / exact.p_fail_pa;
    println!(
        "ramp: fd {} ± {:.2e}, series {}, rel {rel:.2e}",
        fd.p_fail_pa, fd.error_bound_pa, exact.p_fail_pa
    );
    assert!(rel < 1e-5);
}

/// The staircase's failure time at the paper's four rates on the default (L = 384 d) scene:
/// second order in the time step at a few steps per hold, where the threshold is crossed a
/// fraction of a hold after a jump (this failed before jumps were landed on exactly and the
/// crossing re-integrated from the latest jump).
#[test]
fn staircase_failure_time_is_second_order_in_time() {
    let cells = 512;
    for kpa_min in [20.0, 40.0, 100.0, 200.0] {
        let scene =
            scene_with(&[("injection.rate_pa_s", format!("{}", kpa_min * 1e3 / 60.0))]).unwrap();
        let p = Problem::from_scene(&scene);
        let exact = Staircase {
            tolerance_rel: 1e-15,
            ..Staircase::default()
        }
        .predict(&p)
        .unwrap();
        let history = ProtocolHistory::from_problem(&p, true);
        let grid = Grid::new(p.length_m, cells, |x| p.diffusivity_at_m2_s(x));
        let solver = FiniteDifference {
            cells,
            ..FiniteDifference::default()
        };
        let errors: Vec<f64> = [8usize, 16, 32, 64]
            .iter()
            .map(|&per_hold| {
                let mut state = FdState {
                    t_s: 0.0,
                    interior_pa: vec![p.initial_pressure_pa; cells - 1],
                };
                let stepping = Stepping {
                    dt_s: p.hold_s / per_hold as f64,
                    jump_resolve_s: 2.0 * p.hold_s,
                };
                let t = solver
                    .first_crossing(
                        &grid,
                        &history,
                        stepping,
                        &mut state,
                        1e3,
                        p.threshold_pa,
                        |_, _| {},
                    )
                    .unwrap();
                (t - exact.t_fail_s).abs()
            })
            .collect();
        let orders = order(&errors);
        println!(
            "{kpa_min} kPa/min: |Δt_s| at 8, 16, 32, 64 steps per hold {:?}, orders {orders:.2?}",
            errors
                .iter()
                .map(|e| format!("{e:.3e}"))
                .collect::<Vec<_>>()
        );
        assert!(
            orders.iter().all(|&q| q >= 1.9),
            "{kpa_min} kPa/min: orders {orders:?}"
        );
    }
}

/// The rung's coarse–fine estimate covers its error on the paper's scenes at coarse settings.
#[test]
fn staircase_error_estimate_holds_at_coarse_settings() {
    for config in ["paper_L72", "paper_L192", "paper_L384"] {
        for kpa_min in [20.0, 40.0, 100.0, 200.0] {
            let scene = common::config_with(
                config,
                &[("injection.rate_pa_s", format!("{}", kpa_min * 1e3 / 60.0))],
            )
            .unwrap();
            let p = Problem::from_scene(&scene);
            let exact = Staircase {
                tolerance_rel: 1e-15,
                ..Staircase::default()
            }
            .predict(&p)
            .unwrap();
            for (cells, steps) in [(16, 25), (32, 50), (64, 100)] {
                let fd = FiniteDifference {
                    cells,
                    steps_per_diffusion_time: steps,
                }
                .predict(&p)
                .unwrap();
                let err = (fd.t_fail_s - exact.t_fail_s).abs();
                assert!(
                    err <= fd.t_error_bound_s,
                    "{config} {kpa_min} kPa/min, {cells} cells: |Δt_s| {err:e} > bound {:e}",
                    fd.t_error_bound_s
                );
                // … and not by a bound so loose it says nothing.
                assert!(
                    fd.t_error_bound_s <= 30.0 * err + 1e-6 * exact.t_fail_s,
                    "{config} {kpa_min} kPa/min, {cells} cells: bound {:e} ≫ |Δt_s| {err:e}",
                    fd.t_error_bound_s
                );
            }
        }
    }
}
