//! The margin over time of a planned schedule, by the finite-difference rung on a stated grid:
//! for the plan's table and plot, and for the tests' independent recomputation.

use super::PlanSchedule;
use crate::model::Problem;
use crate::model::fd::{BoundaryHistory, FdState, FiniteDifference, Grid};
use crate::protocol::{BoundaryPath, MeasuredHistory, ProtocolError, Schedule};
use crate::scene::Scene;
use serde::Serialize;

/// Most solver steps between two boundary jumps' landings that one curve takes over its whole
/// span: past it the step grows to span / this, so a schedule hours long on a layer that
/// diffuses in seconds costs a bounded run (the curve is for reading and for a second opinion
/// whose disagreement is added to a bound, so a coarser step only widens that bound).
pub const MAX_CURVE_STEPS: f64 = 20_000.0;

/// One sample of the curve: time after now (s), P^b, the least pressure in the layer (the
/// centre under a raise) and the margin P_c − min_x P (Pa).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarginPoint {
    pub t_s: f64,
    pub boundary_pa: f64,
    pub min_pressure_pa: f64,
    pub margin_pa: f64,
}

/// The curve from `history` (None: the scene's equilibrated start) along `schedule` to
/// `t_end_s` after now, on `cells` cells and `steps_per_diffusion_time` steps per L²/α, every
/// solver step recorded (the whole history before now is integrated from equilibrium at its
/// first sample). The step is capped at [`MAX_CURVE_STEPS`] over the span.
pub fn margin_curve(
    scene: &Scene,
    history: Option<&MeasuredHistory>,
    schedule: &PlanSchedule,
    t_end_s: f64,
    cells: usize,
    steps_per_diffusion_time: usize,
) -> Result<Vec<MarginPoint>, ProtocolError> {
    margin_curve_along(
        scene,
        history,
        schedule.as_schedule(),
        t_end_s,
        cells,
        steps_per_diffusion_time,
    )
}

/// [`margin_curve`] along any schedule (a forecast's ramp or staircase as well as a plan's steps).
pub fn margin_curve_along(
    scene: &Scene,
    history: Option<&MeasuredHistory>,
    schedule: Schedule,
    t_end_s: f64,
    cells: usize,
    steps_per_diffusion_time: usize,
) -> Result<Vec<MarginPoint>, ProtocolError> {
    let p = Problem::from_scene(scene);
    let start;
    let history = match history {
        Some(h) => h,
        None => {
            start = MeasuredHistory::new(vec![0.0], vec![p.initial_pressure_pa], "scene start")?;
            &start
        }
    };
    let path = BoundaryPath::new(history, schedule, p.k_beta, scene.sink_smoothing_s);
    let now = path.now_s();
    let cells = cells.max(4) & !1;
    let grid = Grid::new(p.length_m, cells, |x| p.diffusivity_at_m2_s(x));
    let solver = FiniteDifference {
        cells,
        steps_per_diffusion_time,
    };
    let alpha_max = (0..=64)
        .map(|i| p.diffusivity_at_m2_s(p.length_m * i as f64 / 64.0))
        .fold(0.0, f64::max);
    let t0 = path.start_s();
    let span_s = (now - t0).max(0.0) + t_end_s.max(0.0);
    let dt = (p.length_m * p.length_m / alpha_max / steps_per_diffusion_time as f64)
        .max(span_s / MAX_CURVE_STEPS);
    let mut state = FdState {
        t_s: t0,
        interior_pa: vec![path.pressure_pa(t0); cells - 1],
    };
    if now > t0 {
        solver.run(&grid, &path, dt, &mut state, now, |_, _| true);
    }
    let threshold = p.threshold_pa;
    let point = |s: &FdState, b: f64| {
        let min = s.interior_pa.iter().copied().fold(b, f64::min);
        MarginPoint {
            t_s: s.t_s - now,
            boundary_pa: b,
            min_pressure_pa: min,
            margin_pa: threshold - min,
        }
    };
    let mut out = vec![point(&state, path.now_pa())];
    solver.run(&grid, &path, dt, &mut state, now + t_end_s, |s, b| {
        out.push(point(s, b));
        true
    });
    Ok(out)
}
