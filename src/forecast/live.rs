//! The live forecaster: the fd rung's states carried forward sample by sample, so a decision
//! costs the same after eight hours as after eight seconds.
//!
//! [`crate::forecast::forecast`] integrates the measured history from its start (or from a
//! stretch long enough that the start no longer matters) on every call: fine for a CSV, but in
//! a node deciding once a second on a 1 kHz sensor that work grows with the history until the
//! stretch is full. Here each grid of the refinement ladder keeps its layer state, advanced in
//! whole steps of its own time step as samples arrive (at most one boundary path of one sink
//! window per advance); a decision copies each state, takes the last partial step to the
//! newest sample, and runs the same future and shut-in scans and the same error budget as the
//! one-off forecast (`FdPlan`). Memory and work per sample are bounded: the samples
//! kept are the last `keep_s` (what a grid started late, the noise and gap estimates and the
//! sink need), and there is one state per grid.
//!
//! The grids the ladder started on (64 and 128 cells) start from the first sample, as the
//! one-off forecast does (the layer equilibrated there), so they carry no memory error. A finer
//! grid, started the first time a decision needs it, starts from the oldest kept sample with a
//! uniform state, and its memory error (the range of pressures seen so far times the slowest
//! mode's decay since then) is in the budget until it has decayed.

use super::{
    BASE_CELLS, BASE_STEPS, FdPlan, Forecast, ForecastError, ForecastRequest, GAP_FACTOR,
    HistoryStats, pressure_range_pa, time_step_s,
};
use crate::model::fd::{FdState, FiniteDifference, Grid};
use crate::model::{ModelError, Problem};
use crate::protocol::{BoundaryPath, MeasuredHistory, Schedule, gaps_longer_than};
use crate::scene::Scene;
use std::time::Instant;

/// One grid of the ladder and its layer state.
#[derive(Debug, Clone)]
struct Level {
    grid: Grid,
    solver: FiniteDifference,
    dt_s: f64,
    /// When the state started from a uniform state (s) and the whole steps taken since: the
    /// state's time is `start_s + steps_taken · dt_s`, never accumulated.
    start_s: f64,
    steps_taken: u64,
    /// Whether the first step (damped, from the uniform start) has been taken.
    started: bool,
    state: FdState,
    /// Whether it started from the first sample (no memory error) or later.
    from_first_sample: bool,
}

impl Level {
    /// Grid k of the ladder (64·2^k cells, BASE_STEPS·2^k steps per diffusion time), uniform
    /// at `pressure_pa` at `start_s`; `time_step_s` as the one-off forecast takes it.
    fn new(p: &Problem, k: usize, dt_s: f64, start_s: f64, pressure_pa: f64, first: bool) -> Level {
        let cells = BASE_CELLS << k;
        Level {
            grid: Grid::new(p.length_m, cells, |x| p.diffusivity_at_m2_s(x)),
            solver: FiniteDifference {
                cells,
                steps_per_diffusion_time: BASE_STEPS << k,
            },
            dt_s,
            start_s,
            steps_taken: 0,
            started: false,
            state: FdState {
                t_s: start_s,
                interior_pa: vec![pressure_pa; cells - 1],
            },
            from_first_sample: first,
        }
    }

    fn time_after(&self, steps: u64) -> f64 {
        self.start_s + steps as f64 * self.dt_s
    }

    /// Takes every whole step that ends by `now_s` along `path`.
    fn advance_whole_steps(&mut self, path: &BoundaryPath, now_s: f64) {
        while self.time_after(self.steps_taken + 1) <= now_s {
            let t_next = self.time_after(self.steps_taken + 1);
            let damped = !self.started;
            self.solver.advance(
                &self.grid,
                path,
                self.dt_s,
                &mut self.state,
                t_next,
                damped,
                |_, _| true,
            );
            // The step lands on t_next up to rounding; the grid time is the exact one.
            self.state.t_s = t_next;
            self.steps_taken += 1;
            self.started = true;
        }
    }
}

/// The kept samples from just before `from_s`, then `schedule`, as a boundary path that lands on
/// steep measured changes (threshold from the tolerance and `noise_sigma_pa`).
#[allow(clippy::too_many_arguments)]
fn path_over(
    times_s: &[f64],
    pressures_pa: &[f64],
    from_s: f64,
    schedule: &Schedule,
    k_beta: f64,
    window_s: f64,
    tolerance_pa: f64,
    noise_sigma_pa: f64,
) -> Result<BoundaryPath, ForecastError> {
    let history = stretch(times_s, pressures_pa, from_s)?;
    let sigma = noise_sigma_pa;
    Ok(
        BoundaryPath::new(&history, schedule.clone(), k_beta, window_s)
            .landing_on_changes_over(super::landing_threshold_pa(tolerance_pa, sigma)),
    )
}

/// The samples from just before `from_s` on, as a measured history.
fn stretch(
    times_s: &[f64],
    pressures_pa: &[f64],
    from_s: f64,
) -> Result<MeasuredHistory, ForecastError> {
    let i = times_s.partition_point(|&t| t < from_s).saturating_sub(1);
    MeasuredHistory::new(
        times_s[i..].to_vec(),
        pressures_pa[i..].to_vec(),
        "measured boundary pressure",
    )
    .map_err(|e| {
        ModelError::NotApplicable {
            rung: "fd",
            reason: e.to_string(),
        }
        .into()
    })
}

/// Samples the noise and sampling-interval estimates of a decision look at (the newest).
pub const NOISE_WINDOW_SAMPLES: usize = 4096;

/// The fd forecast of a live experiment, advanced sample by sample.
pub struct LiveForecast {
    scene: Scene,
    problem: Problem,
    /// What decisions forecast after the newest sample; the time steps are aligned to it.
    schedule: Schedule,
    horizon_s: f64,
    tolerance_pa: f64,
    /// The kept samples (s, excess Pa), the last `keep_s` (trimmed in chunks).
    times_s: Vec<f64>,
    pressures_pa: Vec<f64>,
    keep_s: f64,
    levels: Vec<Level>,
    diffusion_time_s: f64,
    staircase_hold_s: Option<f64>,
    /// Range and total variation of every sample since the first (Pa): bounds what a grid
    /// started late does not know about the layer.
    lowest_pa: f64,
    highest_pa: f64,
    total_variation_pa: f64,
    /// Whether samples have been dropped (a grid started now would not start at the first).
    trimmed: bool,
}

impl LiveForecast {
    /// A forecaster for `scene` that forecasts `schedule` after each newest sample.
    pub fn new(scene: &Scene, schedule: Schedule, horizon_s: f64, tolerance_pa: f64) -> Self {
        let problem = Problem::from_scene(scene);
        let (alpha_min, alpha_max) = super::diffusivity_range(&problem);
        let length = problem.length_m;
        let staircase_hold_s = super::aligned_hold_s(&schedule);
        LiveForecast {
            // Four slowest-mode diffusion times plus the sink window: what a grid started late
            // integrates (the one-off forecast asks for about two at the default tolerance).
            keep_s: 4.0 * length * length / alpha_min + scene.sink_smoothing_s,
            diffusion_time_s: length * length / alpha_max,
            staircase_hold_s,
            scene: scene.clone(),
            problem,
            schedule,
            horizon_s,
            tolerance_pa,
            times_s: Vec::new(),
            pressures_pa: Vec::new(),
            levels: Vec::new(),
            lowest_pa: f64::INFINITY,
            highest_pa: f64::NEG_INFINITY,
            total_variation_pa: 0.0,
            trimmed: false,
        }
    }

    /// How much measured history is kept (s).
    pub fn keep_s(&self) -> f64 {
        self.keep_s
    }

    /// The newest sample (s, excess Pa).
    pub fn newest(&self) -> Option<(f64, f64)> {
        Some((*self.times_s.last()?, *self.pressures_pa.last()?))
    }

    /// How many samples are kept now.
    pub fn kept_samples(&self) -> usize {
        self.times_s.len()
    }

    /// Adds a sample (finite, later than the newest: the advisor screens them; others are
    /// refused unchanged) and advances every grid through the whole steps that end by it.
    pub fn push(&mut self, t_s: f64, pressure_pa: f64) -> Result<(), ForecastError> {
        // Refuse before changing anything, so a bad sample cannot leave the state half updated.
        let after_last = self.times_s.last().is_none_or(|&last| t_s > last);
        if !(t_s.is_finite() && pressure_pa.is_finite() && after_last) {
            return Err(ModelError::NotApplicable {
                rung: "fd",
                reason: format!(
                    "sample (t = {t_s} s, P = {pressure_pa} Pa) is not finite or not after the \
                     newest sample"
                ),
            }
            .into());
        }
        if let Some(&last) = self.pressures_pa.last() {
            self.total_variation_pa += (pressure_pa - last).abs();
        }
        self.lowest_pa = self.lowest_pa.min(pressure_pa);
        self.highest_pa = self.highest_pa.max(pressure_pa);
        self.times_s.push(t_s);
        self.pressures_pa.push(pressure_pa);
        if self.levels.is_empty() {
            for k in 0..2 {
                let dt = self.time_step_s(k);
                let level = Level::new(&self.problem, k, dt, t_s, pressure_pa, true);
                self.levels.push(level);
            }
        }
        self.advance_levels()?;
        // Trim in chunks (a drain per sample would move the whole buffer every time), never
        // past what the grids still need for their next step.
        let oldest_needed = self.levels.iter().map(|l| l.state.t_s).fold(t_s, f64::min)
            - self.scene.sink_smoothing_s
            - self.diffusion_time_s;
        let cut_s = (t_s - self.keep_s).min(oldest_needed);
        if self.times_s[0] < cut_s - self.keep_s {
            let cut = self
                .times_s
                .partition_point(|&t| t < cut_s)
                .saturating_sub(1);
            self.times_s.drain(..cut);
            self.pressures_pa.drain(..cut);
            self.trimmed |= cut > 0;
        }
        Ok(())
    }

    /// The time step of grid k.
    fn time_step_s(&self, k: usize) -> f64 {
        time_step_s(
            self.diffusion_time_s,
            self.staircase_hold_s,
            BASE_STEPS << k,
        )
    }

    /// The kept samples from just before `from_s` as a boundary path.
    fn path_from(&self, from_s: f64) -> Result<BoundaryPath, ForecastError> {
        path_over(
            &self.times_s,
            &self.pressures_pa,
            from_s,
            &Schedule::Hold,
            self.problem.k_beta,
            self.scene.sink_smoothing_s,
            self.tolerance_pa,
            self.recent_noise_sigma_pa()?,
        )
    }

    /// σ of the newest [`NOISE_WINDOW_SAMPLES`] samples: the one noise estimate that sets the
    /// landing threshold, for the carried grids and for a decision alike.
    fn recent_noise_sigma_pa(&self) -> Result<f64, ForecastError> {
        let n = self.times_s.len();
        let from = n.saturating_sub(NOISE_WINDOW_SAMPLES);
        Ok(stretch(
            &self.times_s[from..],
            &self.pressures_pa[from..],
            f64::NEG_INFINITY,
        )?
        .noise_pa())
    }

    fn advance_levels(&mut self) -> Result<(), ForecastError> {
        let Some((now, _)) = self.newest() else {
            return Ok(());
        };
        let due = |l: &Level| l.time_after(l.steps_taken + 1) <= now;
        if !self.levels.iter().any(due) {
            return Ok(());
        }
        let from = self.levels.iter().map(|l| l.state.t_s).fold(now, f64::min)
            - self.scene.sink_smoothing_s;
        let path = self.path_from(from)?;
        for level in &mut self.levels {
            level.advance_whole_steps(&path, now);
        }
        Ok(())
    }

    /// The forecast now: what [`crate::forecast::forecast`] answers for the kept history and
    /// the schedule, from the carried states.
    pub fn forecast(&mut self) -> Result<Forecast, ForecastError> {
        let started = Instant::now();
        if self.times_s.is_empty() {
            return Err(ModelError::NotApplicable {
                rung: "fd",
                reason: "no sample yet".into(),
            }
            .into());
        }
        let request = ForecastRequest {
            history: None,
            schedule: None,
            horizon_s: self.horizon_s,
            tolerance_pa: self.tolerance_pa,
        };
        super::check_request(&request)?;
        let k_beta = self.problem.k_beta;
        // The error budget's view of the history: noise and sampling interval from the newest
        // samples, gaps and range over all kept ones (one pass each, no copies).
        let n = self.times_s.len();
        let recent = stretch(
            &self.times_s[n.saturating_sub(NOISE_WINDOW_SAMPLES)..],
            &self.pressures_pa[n.saturating_sub(NOISE_WINDOW_SAMPLES)..],
            f64::NEG_INFINITY,
        )?;
        let median_interval_s = recent.median_interval_s();
        let stats = HistoryStats {
            // The same window as `recent_noise_sigma_pa`, already built.
            noise_sigma_pa: recent.noise_pa(),
            median_interval_s,
            gaps: gaps_longer_than(
                &self.times_s,
                &self.pressures_pa,
                GAP_FACTOR * median_interval_s,
            ),
            range_pa: pressure_range_pa(&self.pressures_pa, k_beta),
        };
        // The plan's path: only what the carried states' last partial step and the sink need;
        // a grid started during this decision ends its whole steps within the coarsest step
        // (the longest) of now.
        let now_s = self.times_s[n - 1];
        let from_s = self
            .levels
            .iter()
            .map(|l| l.state.t_s)
            .fold(now_s - self.time_step_s(0), f64::min)
            - self.scene.sink_smoothing_s;
        let history = stretch(&self.times_s, &self.pressures_pa, from_s)?;
        let problem = self.problem.clone();
        let plan = FdPlan::new(
            &self.scene,
            &problem,
            &request,
            &history,
            &stats,
            self.schedule.clone(),
        );
        let range_pa = (self.highest_pa - self.lowest_pa) + self.total_variation_pa / k_beta;
        let (t_first, p_first) = (self.times_s[0], self.pressures_pa[0]);
        let from_first = !self.trimmed;
        let dts: Vec<f64> = (0..=super::MAX_REFINEMENTS + 1)
            .map(|k| self.time_step_s(k))
            .collect();
        let (times_s, pressures_pa) = (&self.times_s, &self.pressures_pa);
        let (window_s, tolerance_pa, sigma) = (
            self.scene.sink_smoothing_s,
            self.tolerance_pa,
            stats.noise_sigma_pa,
        );
        let mut failed: Option<ForecastError> = None;
        let levels = &mut self.levels;
        let mut state_at_now = |plan: &FdPlan<'_>, _: &Grid, solver: &FiniteDifference, _: f64| {
            let k = (solver.cells / BASE_CELLS).trailing_zeros() as usize;
            while levels.len() <= k {
                // A finer grid than any before: start it at the oldest kept sample and bring it
                // to the newest whole step along the kept history; it is carried from then on.
                let j = levels.len();
                let mut level = Level::new(&problem, j, dts[j], t_first, p_first, from_first);
                match path_over(
                    times_s,
                    pressures_pa,
                    t_first,
                    &Schedule::Hold,
                    k_beta,
                    window_s,
                    tolerance_pa,
                    sigma,
                ) {
                    Ok(full) => level.advance_whole_steps(&full, plan.now_s),
                    Err(e) => {
                        // Reported after the refinement; a level that was not brought to now
                        // is not kept.
                        failed = Some(e);
                        let state = level.state.clone();
                        return (state, f64::INFINITY);
                    }
                }
                levels.push(level);
            }
            let level = &levels[k];
            let mut state = level.state.clone();
            if state.t_s < plan.now_s {
                level.solver.advance(
                    &level.grid,
                    &plan.path,
                    level.dt_s,
                    &mut state,
                    plan.now_s,
                    !level.started,
                    |_, _| true,
                );
            }
            let memory_pa = if level.from_first_sample {
                0.0
            } else {
                plan.memory_error_with_range_pa(range_pa, plan.now_s - level.start_s)
            };
            (state, memory_pa)
        };
        let f = plan.refine(&mut state_at_now);
        if let Some(e) = failed {
            return Err(e);
        }
        let mut f = f?;
        f.reason = format!(
            "a measured history: the analytic rungs assume a constant-rate start from \
             equilibrium; fd (carried from sample to sample): {} cells, discretisation {:.3e} Pa",
            f.grid.map(|g| g.0).unwrap_or(0),
            f.error_budget.discretisation_pa
        );
        f.compute_time_s = started.elapsed().as_secs_f64();
        Ok(f)
    }
}
