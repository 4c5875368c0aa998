//! Rung 4: finite differences for `eq:diffusion_avg` under any boundary history.
//!
//! ∂P/∂t = ∂/∂x(α(x) ∂P/∂x) − σ(t) on 0 ≤ x ≤ L, P(0,t) = P(L,t) = P^b(t), with the dilative
//! sink σ = Ṗ^b/(Kβ) (`eq:Kdot`). Conservative second-order differences on `cells` equal cells
//! (face diffusivities, so a tabulated α(x) keeps mass balance), Crank–Nicolson in time with a
//! Rannacher start — four backward-Euler half steps at t = 0 and after every boundary jump —
//! which damps the stiff modes that plain Crank–Nicolson leaves ringing at large α Δt/Δx².
//! Each step is one tridiagonal (Thomas) solve: O(cells) per step, unconditionally stable.
//!
//! The error estimate is a posteriori: the same run on a grid twice as fine in space and time;
//! the fine run is reported with |coarse − fine| as its bound, which is 3× the asymptotic error
//! of a second-order method and still covers first order (an *estimate*, not a proof; the
//! analytic rungs give proofs; `bench speed-vs-error` counts how often it held).

use super::{FailureModel, FailurePrediction, ModelError, Problem, RungKind, finite};
use crate::protocol::{staircase_step_s, staircase_steps_taken};
use crate::scene::StaircaseSink;

/// Substeps per solver step used to re-integrate the approach to the failure threshold (the
/// re-integration now spans up to `jump_resolve_s` after a jump, not one step, so 32 instead of
/// the 64 it used for one step: the substep error is (1/32)² of the step's).
pub const CROSSING_SUBSTEPS: usize = 32;

/// How many base-grid steps after the latest boundary jump that re-integration takes in
/// substeps: the error of a step h at a time τ after a jump goes as (h/τ)², so it is the first
/// steps after the jump that need them.
pub const CROSSING_JUMP_STEPS: usize = 16;

/// Time stepping of a crossing search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stepping {
    /// The solver step (s).
    pub dt_s: f64,
    /// How long after the latest jump the crossing re-integration takes substeps (s). The same
    /// on a grid and its refinement, so refining the step refines every substep:
    /// [`CROSSING_JUMP_STEPS`] steps of the base grid.
    pub jump_resolve_s: f64,
}

/// Fewest time steps per staircase hold on the base grid (the fine grid takes twice as many).
pub const MIN_STEPS_PER_HOLD: usize = 8;

/// Time steps per diffusion time of the base grid: [`MIN_STEPS_PER_HOLD`] is counted on it, and
/// a grid of `steps_per_diffusion_time` steps takes that many times more between close jumps.
pub const BASE_STEPS: usize = 100;

/// Most steps between two close jumps, whatever the refinement: bounds the work of a schedule
/// with many jumps per step (2¹⁰ refinements of the base grid's [`MIN_STEPS_PER_HOLD`]).
pub const MAX_STEPS_PER_CLOSE_INTERVAL: usize = MIN_STEPS_PER_HOLD << 10;

/// Steps between two jumps closer than the close-interval window at step `dt_s` on a grid whose
/// base step is `base_step_s`: [`MIN_STEPS_PER_HOLD`] doubled for each whole halving of the
/// base step (see [`FiniteDifference::advance`]).
pub(crate) fn per_close_interval(base_step_s: f64, dt_s: f64) -> usize {
    let level = ((base_step_s / dt_s).log2() + 1e-9)
        .floor()
        .clamp(-30.0, 30.0);
    ((MIN_STEPS_PER_HOLD as f64 * level.exp2()) as usize).clamp(1, MAX_STEPS_PER_CLOSE_INTERVAL)
}

/// Grid settings; they trade speed for accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiniteDifference {
    /// Cells across the layer (even, so x = L/2 is a node).
    pub cells: usize,
    /// Time steps per diffusion time L²/α (the step is also cut to fit each hold exactly).
    pub steps_per_diffusion_time: usize,
}

impl Default for FiniteDifference {
    fn default() -> Self {
        FiniteDifference {
            cells: 128,
            steps_per_diffusion_time: 400,
        }
    }
}

/// A boundary history the solver can follow.
pub trait BoundaryHistory {
    /// P^b(t) (Pa), right-continuous.
    fn pressure_pa(&self, t_s: f64) -> f64;
    /// The left limit P^b(t⁻) (Pa): differs from `pressure_pa` only at a jump.
    fn pressure_left_pa(&self, t_s: f64) -> f64 {
        self.pressure_pa(t_s)
    }
    /// The dilative sink σ(t) = Ṗ^b/(Kβ) (Pa/s), averaged over [t0, t1].
    fn sink_pa_s(&self, t0_s: f64, t1_s: f64) -> f64;
    /// Times of jumps in P^b in (t0, t1], in order: the solver lands a step on each (and
    /// restarts damped where P^b is discontinuous). May include times where P^b is continuous
    /// but changes steeply, so that a step does not straddle them.
    fn jumps_s(&self, t0_s: f64, t1_s: f64) -> Vec<f64>;
    /// Instant interior drop at the jump at `t_s` (Pa): ΔP/(Kβ) for the impulsive sink, else 0.
    fn interior_drop_at_jump_pa(&self, _t_s: f64) -> f64 {
        0.0
    }
}

/// The scene's own protocol (ramp or staircase) as a boundary history.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProtocolHistory {
    pub initial_pressure_pa: f64,
    pub rate_pa_s: f64,
    pub step_pa: f64,
    pub hold_s: f64,
    pub k_beta: f64,
    /// None = ramp; Some(sink) = staircase with that sink model.
    pub staircase: Option<StaircaseSink>,
}

impl ProtocolHistory {
    pub fn from_problem(p: &Problem, staircase: bool) -> ProtocolHistory {
        ProtocolHistory {
            initial_pressure_pa: p.initial_pressure_pa,
            rate_pa_s: p.rate_pa_s,
            step_pa: p.step_pa,
            hold_s: p.hold_s,
            k_beta: p.k_beta,
            staircase: staircase.then_some(p.sink),
        }
    }
}

impl BoundaryHistory for ProtocolHistory {
    fn pressure_pa(&self, t_s: f64) -> f64 {
        match self.staircase {
            None => self.initial_pressure_pa + self.rate_pa_s * t_s,
            Some(_) => {
                let steps = staircase_steps_taken(t_s, 0.0, 0.0, self.hold_s, false).max(1);
                self.initial_pressure_pa + steps as f64 * self.step_pa
            }
        }
    }
    fn pressure_left_pa(&self, t_s: f64) -> f64 {
        match self.staircase {
            None => self.pressure_pa(t_s),
            Some(_) => {
                let steps = staircase_steps_taken(t_s, 0.0, 0.0, self.hold_s, true).max(1);
                self.initial_pressure_pa + steps as f64 * self.step_pa
            }
        }
    }
    fn sink_pa_s(&self, _t0: f64, _t1: f64) -> f64 {
        match self.staircase {
            Some(StaircaseSink::Impulsive) => 0.0,
            _ => self.rate_pa_s / self.k_beta,
        }
    }
    fn jumps_s(&self, t0: f64, t1: f64) -> Vec<f64> {
        if self.staircase.is_none() {
            return Vec::new();
        }
        let first = staircase_steps_taken(t0, 0.0, 0.0, self.hold_s, false).max(1);
        (first..)
            .map(|k| staircase_step_s(0.0, 0.0, self.hold_s, k))
            .take_while(|&t| t <= t1)
            .filter(|&t| t > t0)
            .collect()
    }
    fn interior_drop_at_jump_pa(&self, _t_s: f64) -> f64 {
        match self.staircase {
            Some(StaircaseSink::Impulsive) => self.step_pa / self.k_beta,
            _ => 0.0,
        }
    }
}

/// The solver's state: interior node pressures at time t.
#[derive(Debug, Clone, PartialEq)]
pub struct FdState {
    pub t_s: f64,
    /// Pressures at x_i = i L/cells, i = 1..cells−1 (Pa).
    pub interior_pa: Vec<f64>,
}

/// The grid: the layer length and the diffusivity α_{i+1/2} (m²/s) on each of the cells' faces
/// between nodes i and i+1, i = 0..cells−1 — so a tabulated α(x) enters as fluxes.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub length_m: f64,
    pub faces: Vec<f64>,
    /// The largest face diffusivity (m²/s): sets the base time step L²/α_max / BASE_STEPS.
    pub alpha_max_m2_s: f64,
}

impl Grid {
    /// `cells` equal cells with α(x) sampled at the cell centres.
    pub fn new(length_m: f64, cells: usize, alpha: impl Fn(f64) -> f64) -> Grid {
        let dx = length_m / cells as f64;
        let faces: Vec<f64> = (0..cells).map(|i| alpha((i as f64 + 0.5) * dx)).collect();
        Grid {
            length_m,
            alpha_max_m2_s: faces.iter().copied().fold(0.0, f64::max),
            faces,
        }
    }
}

/// One θ-step's parameters: step length, θ (1 = backward Euler, ½ = Crank–Nicolson), the
/// boundary pressure at both ends of the step and the mean sink over it.
#[derive(Debug, Clone, Copy)]
struct ThetaStep {
    dt: f64,
    theta: f64,
    b_old: f64,
    b_new: f64,
    sink: f64,
}

/// Work vectors of the Thomas solve, kept across steps so the time loop does not allocate, and
/// the forward sweep's coefficients of the last (Δt, θ): the matrix depends on nothing else on
/// one grid, and most steps repeat the previous step's Δt.
///
/// Both sweeps are recurrences, so their speed is the latency of one cell's multiply and
/// subtract times the cells (a divide in that chain made the forward sweep two thirds of the
/// planner's fd time, `perf` on the planner's re-check). They therefore keep the pivots as
/// reciprocals and go two cells per link: y_{i+1} = (a_{i+1} − b_{i+1} a_i) + b_{i+1} b_i
/// y_{i−1}, whose bracket does not depend on the chain (and likewise backwards with c_i); the
/// products b_{i+1} b_i and c_{i−1} c_i are factors of the matrix, cached here. A two-cell link
/// is two one-cell links regrouped, the same terms rounded a few ulps differently (|c| < 1 by
/// the rows' diagonal dominance; b = l/d is not bounded by 1 on a stiff, high-contrast grid,
/// where the test below checks the sweeps against a dense LU).
#[derive(Debug, Default)]
struct Scratch {
    rhs: Vec<f64>,
    c_prime: Vec<f64>,
    /// Sub-diagonal over the pivot, b_i = l_i / d_i.
    lower_over_pivot: Vec<f64>,
    /// 1 / d_i.
    inv_pivot: Vec<f64>,
    /// b_i b_{i−1} (0 at i = 0).
    lower_pair: Vec<f64>,
    /// c_i c_{i+1} (0 at the last cell).
    upper_pair: Vec<f64>,
    /// (Δt, θ) bits the coefficients were computed for.
    factored_for: Option<(u64, u64)>,
}

/// One θ-step: (I − θΔt A) u' = (I + (1−θ)Δt A) u + Δt σ + boundary terms, by the Thomas
/// algorithm. `scratch` must belong to one grid (`faces`, `dx`): its cached coefficients are
/// keyed by Δt and θ only.
fn theta_step(u: &mut [f64], faces: &[f64], dx: f64, step: ThetaStep, scratch: &mut Scratch) {
    let ThetaStep {
        dt,
        theta,
        b_old,
        b_new,
        sink,
    } = step;
    let n = u.len();
    let k = 1.0 / (dx * dx);
    let Scratch {
        rhs,
        c_prime,
        lower_over_pivot,
        inv_pivot,
        lower_pair,
        upper_pair,
        factored_for,
    } = scratch;
    // Right-hand side: the end cells (which see the boundary) apart, so the interior loop has
    // no branch and vectorises; every cell's arithmetic is the one written in `edge`.
    let explicit = (1.0 - theta) * dt;
    let sink_dt = dt * sink;
    let edge = |i: usize| {
        let left = if i == 0 { b_old } else { u[i - 1] };
        let right = if i + 1 == n { b_old } else { u[i + 1] };
        let au = k * (faces[i + 1] * (right - u[i]) - faces[i] * (u[i] - left));
        let mut r = u[i] + explicit * au - sink_dt;
        if i == 0 {
            r += theta * dt * k * faces[0] * b_new;
        }
        if i + 1 == n {
            r += theta * dt * k * faces[n] * b_new;
        }
        r
    };
    rhs.clear();
    rhs.resize(n, 0.0);
    rhs[0] = edge(0);
    if n > 1 {
        rhs[n - 1] = edge(n - 1);
    }
    if n > 2 {
        let interior = rhs[1..n - 1].iter_mut();
        let cells = u.windows(3).zip(faces[1..n].windows(2));
        for (r, (w, f)) in interior.zip(cells) {
            let au = k * (f[1] * (w[2] - w[1]) - f[0] * (w[1] - w[0]));
            *r = w[1] + explicit * au - sink_dt;
        }
    }
    // Forward sweep of the Thomas algorithm; the matrix is an M-matrix, diagonally dominant,
    // so no pivoting is needed.
    let key = (dt.to_bits(), theta.to_bits());
    if *factored_for != Some(key) || c_prime.len() != n {
        c_prime.clear();
        lower_over_pivot.clear();
        inv_pivot.clear();
        let mut prev_c = 0.0;
        for i in 0..n {
            let low = if i == 0 {
                0.0
            } else {
                -theta * dt * k * faces[i]
            };
            let upper = if i + 1 == n {
                0.0
            } else {
                -theta * dt * k * faces[i + 1]
            };
            let diag = 1.0 + theta * dt * k * (faces[i] + faces[i + 1]);
            // One divide per cell, as a step whose Δt changes (a measured history's uneven
            // samples) refactors every step.
            let inv_d = 1.0 / (diag - low * prev_c);
            prev_c = upper * inv_d;
            c_prime.push(prev_c);
            lower_over_pivot.push(low * inv_d);
            inv_pivot.push(inv_d);
        }
        lower_pair.clear();
        lower_pair.push(0.0);
        lower_pair.extend(lower_over_pivot.windows(2).map(|b| b[1] * b[0]));
        upper_pair.clear();
        upper_pair.extend(c_prime.windows(2).map(|c| c[0] * c[1]));
        upper_pair.push(0.0);
        *factored_for = Some(key);
    }
    let (b, inv, bb) = (&lower_over_pivot[..], &inv_pivot[..], &lower_pair[..]);
    // Forward: y_i = a_i − b_i y_{i−1}, a_i = r_i / d_i, two cells per link (b_0 = 0).
    let mut prev = 0.0;
    let mut i = 0;
    while i + 1 < n {
        let a0 = rhs[i] * inv[i];
        let a1 = rhs[i + 1] * inv[i + 1];
        rhs[i] = a0 - b[i] * prev;
        prev = (a1 - b[i + 1] * a0) + bb[i + 1] * prev;
        rhs[i + 1] = prev;
        i += 2;
    }
    if i < n {
        rhs[i] = rhs[i] * inv[i] - b[i] * prev;
    }
    // Backward: u_i = y_i − c_i u_{i+1}, two cells per link.
    let (c, cc) = (&c_prime[..], &upper_pair[..]);
    let mut next = rhs[n - 1];
    u[n - 1] = next;
    let mut j = n - 1;
    while j >= 2 {
        let (y0, y1) = (rhs[j - 2], rhs[j - 1]);
        u[j - 1] = y1 - c[j - 1] * next;
        next = (y0 - c[j - 2] * y1) + cc[j - 2] * next;
        u[j - 2] = next;
        j -= 2;
    }
    if j == 1 {
        u[0] = rhs[0] - c[0] * next;
    }
}

impl FiniteDifference {
    /// Advances `state` to `t_end`, calling `observe` after every step. Stops early when
    /// `observe` returns false. Starts damped, as from an unknown (possibly rough) state.
    pub fn run(
        &self,
        grid: &Grid,
        history: &dyn BoundaryHistory,
        dt_s: f64,
        state: &mut FdState,
        t_end_s: f64,
        observe: impl FnMut(&FdState, f64) -> bool,
    ) {
        self.advance(grid, history, dt_s, state, t_end_s, true, observe);
    }

    /// As [`FiniteDifference::run`]; `damped_start = false` continues a state that this solver
    /// produced, on a smooth boundary, with Crank–Nicolson from the first step (a damped start
    /// there would only add a first-order step).
    #[allow(clippy::too_many_arguments)]
    pub fn advance(
        &self,
        grid: &Grid,
        history: &dyn BoundaryHistory,
        dt_s: f64,
        state: &mut FdState,
        t_end_s: f64,
        damped_start: bool,
        mut observe: impl FnMut(&FdState, f64) -> bool,
    ) {
        let faces = grid.faces.as_slice();
        let dx = grid.length_m / faces.len() as f64;
        let mut scratch = Scratch::default();
        let mut rannacher_left = if damped_start { 4 } else { 0 };
        let mut b = history.pressure_pa(state.t_s);
        // Between two discontinuities closer than `per_interval` steps the step is cut to a
        // `per_interval`-th of the interval, `per_interval` being MIN_STEPS_PER_HOLD at the base
        // grid's step (L²/α_max / BASE_STEPS) and doubling each time dt halves. Landing alone would
        // take one step per interval whatever dt, so refining would not refine those steps and
        // the coarse–fine estimate would miss their error (a fast withdrawal in steps closer
        // than dt). Staircases with MIN_STEPS_PER_HOLD steps per hold are not affected. The
        // interval from the start of this call is judged by the same rule (counting only from
        // there, so refining the grid refines it the same way on every level).
        let base_step_s = grid.length_m * grid.length_m / grid.alpha_max_m2_s / BASE_STEPS as f64;
        // Whole refinements of the base step (floor: a step cut to fit a hold stays on its level),
        // so per_interval doubles exactly when dt halves.
        let per_interval = per_close_interval(base_step_s, dt_s);
        let discontinuous = |t: f64| {
            history.pressure_left_pa(t) != history.pressure_pa(t)
                || history.interior_drop_at_jump_pa(t) != 0.0
        };
        let window_s = per_interval as f64 * dt_s;
        let close_interval = |t: f64| -> Option<(f64, f64)> {
            let window_end = (t + window_s).min(t_end_s);
            history
                .jumps_s(t, window_end)
                .into_iter()
                .find(|&tj| tj > t && discontinuous(tj))
                .map(|tj| (tj, (tj - t) / per_interval as f64))
        };
        // (end of the close interval being stepped, its step).
        let mut close = close_interval(state.t_s);
        while state.t_s < t_end_s {
            let mut t_step = state.t_s + dt_s;
            if let Some((end, h)) = close {
                t_step = state.t_s + h;
                if end - t_step < 0.5 * h {
                    t_step = end;
                }
            }
            let t_step = t_step.min(t_end_s);
            let mut jumps = history.jumps_s(state.t_s, t_step);
            // Defensive: a jump at or before now (rounding in a history) would never advance.
            jumps.retain(|&t| t > state.t_s);
            // Land exactly on the next jump, if any, or on t_end.
            let t_next = jumps.first().copied().unwrap_or(t_step);
            let h = t_next - state.t_s;
            if h <= 0.0 && jumps.is_empty() {
                // dt below the resolution of t: no step can advance; stop rather than spin.
                return;
            }
            if h > 0.0 {
                let sink = history.sink_pa_s(state.t_s, t_next);
                // The boundary just before t_next: a jump there is applied after the step.
                let b_new = history.pressure_left_pa(t_next);
                if rannacher_left > 0 {
                    let half = 0.5 * h;
                    let b_mid = history.pressure_pa(state.t_s + half);
                    let be = |b_old, b_new| ThetaStep {
                        dt: half,
                        theta: 1.0,
                        b_old,
                        b_new,
                        sink,
                    };
                    theta_step(
                        &mut state.interior_pa,
                        faces,
                        dx,
                        be(b, b_mid),
                        &mut scratch,
                    );
                    theta_step(
                        &mut state.interior_pa,
                        faces,
                        dx,
                        be(b_mid, b_new),
                        &mut scratch,
                    );
                    rannacher_left -= 2;
                } else {
                    let cn = ThetaStep {
                        dt: h,
                        theta: 0.5,
                        b_old: b,
                        b_new,
                        sink,
                    };
                    theta_step(&mut state.interior_pa, faces, dx, cn, &mut scratch);
                }
                state.t_s = t_next;
                b = b_new;
            }
            if jumps.first() == Some(&t_next) {
                let b_after = history.pressure_pa(t_next);
                let drop = history.interior_drop_at_jump_pa(t_next);
                // The state just before a jump is a state of the layer too, and under a falling
                // P^b it is the binding one: the interior has been rising towards the higher
                // boundary of the hold that ends here, above the boundary after the jump, so
                // min_x P peaks at this left limit. Observers see it with the boundary it had.
                if (b_after != b || drop != 0.0) && !observe(state, b) {
                    return;
                }
                b = b_after;
                if drop != 0.0 {
                    state.interior_pa.iter_mut().for_each(|u| *u -= drop);
                }
                // A discontinuity excites stiff modes Crank–Nicolson would leave ringing: restart
                // damped. A landing where P^b is continuous (a steep measured rise) needs no
                // damping, and its backward-Euler steps would only add first-order error.
                if b != history.pressure_left_pa(t_next) {
                    rannacher_left = 4;
                }
                if discontinuous(t_next) {
                    close = close_interval(t_next);
                }
            }
            if !observe(state, b) {
                return;
            }
        }
    }

    /// The time step of the protocol run at `scale` × the set steps per diffusion time, and the
    /// steps `advance` takes between two jumps closer than its close-interval window (the
    /// work per hold of a staircase whose hold is short against the step).
    fn protocol_step_s(&self, p: &Problem, scale: usize) -> (f64, f64) {
        let diffusion_time = p.length_m * p.length_m / p.diffusivity_m2_s;
        let dt = diffusion_time / (self.steps_per_diffusion_time * scale) as f64;
        if !p.staircase {
            return (dt, 0.0);
        }
        // Each jump restarts with two backward-Euler steps (Rannacher); a hold needs several
        // more Crank–Nicolson steps or the scheme degrades to first order at fast rates. A whole
        // number of steps per hold keeps every step the same length, so refining the grid
        // refines every step (no remainder steps whose length depends on the phase).
        let per_hold = ((p.hold_s / dt).ceil() as usize).max(MIN_STEPS_PER_HOLD * scale);
        let dt = p.hold_s / per_hold as f64;
        (
            dt,
            per_close_interval(diffusion_time / BASE_STEPS as f64, dt) as f64,
        )
    }

    /// First time the least-pressurised node reaches `threshold_pa`, with the boundary pressure
    /// then; None if not before `t_end_s`.
    fn failure(
        &self,
        p: &Problem,
        history: &dyn BoundaryHistory,
        scale: usize,
        t_end_s: f64,
    ) -> Option<(f64, f64)> {
        let cells = self.cells * scale;
        let grid = Grid::new(p.length_m, cells, |x| p.diffusivity_at_m2_s(x));
        let stepping = Stepping {
            dt_s: self.protocol_step_s(p, scale).0,
            jump_resolve_s: CROSSING_JUMP_STEPS as f64 * self.protocol_step_s(p, 1).0,
        };
        let solver = FiniteDifference { cells, ..*self };
        let mut state = FdState {
            t_s: 0.0,
            interior_pa: vec![p.initial_pressure_pa; cells - 1],
        };
        let t = solver.first_crossing(
            &grid,
            history,
            stepping,
            &mut state,
            t_end_s,
            p.threshold_pa,
            |_, _| {},
        )?;
        Some((t, history.pressure_pa(t)))
    }

    /// Runs `state` to `t_end_s` and returns the first time the least-pressurised node reaches
    /// `threshold_pa` (None if it does not). `on_step` sees every step before the crossing.
    ///
    /// The approach to the crossing is integrated again: from the latest boundary jump (if
    /// there was one) with [`CROSSING_SUBSTEPS`] substeps per step for `jump_resolve_s`, then
    /// with whole steps, and the crossing step itself in substeps again. Under a staircase the threshold is usually crossed a fraction of a hold
    /// after a jump, while the centre still feels that jump's transient: there the error of the
    /// solver step h goes as (h/τ)², τ the time since the jump, which is far from its asymptotic
    /// regime at a few steps per hold and made the coarse–fine error estimate unreliable.
    /// Every substep is a fixed fraction of the step over a fixed span, so refining the step
    /// refines them all and the estimate still measures what is left.
    #[allow(clippy::too_many_arguments)]
    pub fn first_crossing(
        &self,
        grid: &Grid,
        history: &dyn BoundaryHistory,
        stepping: Stepping,
        state: &mut FdState,
        t_end_s: f64,
        threshold_pa: f64,
        mut on_step: impl FnMut(&FdState, f64),
    ) -> Option<f64> {
        let dt_s = stepping.dt_s;
        // The least-pressurised point, boundary included (it is the minimum while P^b falls).
        let min_of = |s: &FdState, b: f64| s.interior_pa.iter().copied().fold(b, f64::min);
        if min_of(state, history.pressure_pa(state.t_s)) >= threshold_pa {
            return Some(state.t_s);
        }
        let t_start = state.t_s;
        let mut before = state.clone();
        let mut at_jump: Option<FdState> = None;
        let mut crossed = false;
        self.run(grid, history, dt_s, state, t_end_s, |s, b| {
            if min_of(s, b) >= threshold_pa {
                crossed = true;
                return false;
            }
            on_step(s, b);
            before.t_s = s.t_s;
            before.interior_pa.copy_from_slice(&s.interior_pa);
            if history.pressure_left_pa(s.t_s) != b {
                match &mut at_jump {
                    Some(j) => {
                        j.t_s = s.t_s;
                        j.interior_pa.copy_from_slice(&s.interior_pa);
                    }
                    None => at_jump = Some(s.clone()),
                }
            }
            true
        });
        if !crossed {
            return None;
        }
        let t_hi = state.t_s;
        let sub_dt = dt_s / CROSSING_SUBSTEPS as f64;
        let mut det = CrossingDetector {
            threshold_pa,
            last: None,
            found: None,
        };
        let mut observe = |s: &FdState, b: f64| det.observe(s.t_s, min_of(s, b));
        let mut s = match at_jump {
            Some(j) => {
                // Damped from the jump, in substeps, through the span or the crossing step.
                let t_fine_end = (j.t_s + stepping.jump_resolve_s).min(t_hi);
                let mut s = j;
                observe(&s, history.pressure_pa(s.t_s));
                self.advance(
                    grid,
                    history,
                    sub_dt,
                    &mut s,
                    t_fine_end,
                    true,
                    &mut observe,
                );
                if s.t_s < before.t_s {
                    self.advance(grid, history, dt_s, &mut s, before.t_s, false, &mut observe);
                }
                s
            }
            None => {
                observe(&before, history.pressure_pa(before.t_s));
                before
            }
        };
        // The crossing step in substeps; damped if it is the run's first step (from a state
        // this run did not produce, possibly rough).
        let damped = s.t_s == t_start;
        self.advance(grid, history, sub_dt, &mut s, t_hi, damped, &mut observe);
        // The finer integration may cross a little later than the step did: follow it.
        self.advance(
            grid,
            history,
            sub_dt,
            &mut s,
            (t_hi + dt_s).min(t_end_s),
            false,
            &mut observe,
        );
        self.advance(grid, history, dt_s, &mut s, t_end_s, false, &mut observe);
        det.found
    }
}

/// The first time a sampled minimum pressure reaches the threshold, linearly interpolated
/// between the last two samples.
struct CrossingDetector {
    threshold_pa: f64,
    last: Option<(f64, f64)>,
    found: Option<f64>,
}

impl CrossingDetector {
    /// Takes one sample; false once the crossing is found (and for every sample after).
    fn observe(&mut self, t_s: f64, min_pa: f64) -> bool {
        if self.found.is_some() {
            return false;
        }
        let m = min_pa - self.threshold_pa;
        if m >= 0.0 {
            self.found = Some(match self.last {
                Some((t0, m0)) if m > m0 => t0 + (t_s - t0) * (-m0) / (m - m0),
                _ => t_s,
            });
            return false;
        }
        self.last = Some((t_s, m));
        true
    }
}

impl FailureModel for FiniteDifference {
    fn kind(&self) -> RungKind {
        RungKind::Fd
    }

    /// Failure under the scene's own protocol (`Problem::staircase`).
    fn predict(&self, p: &Problem) -> Result<FailurePrediction, ModelError> {
        let rung = "fd";
        if self.cells < 4 || !self.cells.is_multiple_of(2) {
            return Err(ModelError::NotApplicable {
                rung,
                reason: format!("cells = {} must be even and ≥ 4", self.cells),
            });
        }
        let history = ProtocolHistory::from_problem(p, p.staircase);
        // The ramp fails no later than the closed form's t_cf; the staircase within a step of it.
        let t_cf = (p.threshold_pa + p.steady_lag_pa() - p.initial_pressure_pa) / p.rate_pa_s;
        let horizon = 2.0 * t_cf + 2.0 * p.hold_s;
        let work = (1..=2)
            .map(|scale| {
                let (dt, per_jump) = self.protocol_step_s(p, scale);
                let steps = if p.staircase {
                    (horizon / p.hold_s) * per_jump.max(p.hold_s / dt)
                } else {
                    horizon / dt
                };
                (self.cells * scale) as f64 * steps
            })
            .sum::<f64>();
        // NaN work (an absurd scene) is refused too.
        if work.is_nan() || work > super::MAX_FD_CELL_STEPS {
            return Err(super::over_work_bound(
                rung,
                work,
                super::MAX_FD_CELL_STEPS,
                "cell-steps (the run and its 2× finer check)",
                "the analytic rungs answer the scene's own protocol exactly",
            ));
        }
        let coarse = self.failure(p, &history, 1, horizon);
        let fine = self.failure(p, &history, 2, horizon);
        match (coarse, fine) {
            (Some((t_c, p_c)), Some((t_f, p_f))) => {
                // The fine run is reported and |coarse − fine| bounds its error: that is three
                // times the asymptotic estimate at second order and still holds at first order,
                // which is what the failure time under a staircase shows (each jump restarts
                // the damped start).
                let t_est = (t_c - t_f).abs();
                let p_est = if p.staircase {
                    (p_c - p_f).abs()
                } else {
                    p.rate_pa_s * t_est
                };
                Ok(FailurePrediction {
                    p_fail_pa: finite(rung, "P^b_fail", p_f)?,
                    error_bound_pa: p_est,
                    t_fail_s: finite(rung, "t_s", t_f)?,
                    t_error_bound_s: t_est,
                    model: RungKind::Fd,
                    detail: format!(
                        "{} cells, {} steps per L²/α and a 2× finer run (reported), Crank–Nicolson \
                         with Rannacher start; error bound |coarse − fine| (t_s = {t_c:.9} s on the \
                         coarse grid)",
                        self.cells, self.steps_per_diffusion_time
                    ),
                })
            }
            _ => Err(ModelError::NoFailure {
                rung,
                horizon_s: horizon,
                reason: "the centre never reached P_c".into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// The θ-step of `theta_step` written out as a dense system and solved by LU.
    fn dense_step(u: &[f64], faces: &[f64], dx: f64, s: &ThetaStep) -> Vec<f64> {
        let n = u.len();
        let k = 1.0 / (dx * dx);
        // A u with the boundary value `b` on both sides.
        let apply = |v: &[f64], b: f64| -> Vec<f64> {
            (0..n)
                .map(|i| {
                    let left = if i == 0 { b } else { v[i - 1] };
                    let right = if i + 1 == n { b } else { v[i + 1] };
                    k * (faces[i + 1] * (right - v[i]) - faces[i] * (v[i] - left))
                })
                .collect()
        };
        let au = apply(u, s.b_old);
        // The implicit part's boundary terms: A applied to zero with boundary b_new.
        let boundary = apply(&vec![0.0; n], s.b_new);
        let rhs = DVector::from_fn(n, |i, _| {
            u[i] + (1.0 - s.theta) * s.dt * au[i] - s.dt * s.sink + s.theta * s.dt * boundary[i]
        });
        let mut m = DMatrix::<f64>::identity(n, n);
        for i in 0..n {
            m[(i, i)] += s.theta * s.dt * k * (faces[i] + faces[i + 1]);
            if i > 0 {
                m[(i, i - 1)] -= s.theta * s.dt * k * faces[i];
            }
            if i + 1 < n {
                m[(i, i + 1)] -= s.theta * s.dt * k * faces[i + 1];
            }
        }
        m.lu()
            .solve(&rhs)
            .expect("non-singular")
            .iter()
            .copied()
            .collect()
    }

    /// The two-cells-per-link sweeps solve the same system as a dense LU, for odd and even
    /// cell counts (their tails differ), both θ, mild and stiff steps (θΔt α/dx² up to 0.3 and
    /// 200) on faces varying 10× and 10⁴× between neighbours, and four steps on one scratch
    /// whose Δt changes and returns (the cached factors must follow it).
    #[test]
    fn theta_step_matches_a_dense_solve_for_every_small_cell_count() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let dx = 0.1;
        for n in 1..=9 {
            for theta in [0.5, 1.0] {
                for (dt, contrast_decades) in [(0.003, 1.0), (1.0, 4.0)] {
                    let faces: Vec<f64> = (0..=n)
                        .map(|_| 2.0 * 10f64.powf(-contrast_decades * next()))
                        .collect();
                    let mut u: Vec<f64> = (0..n).map(|_| 1e4 * (1.0 + next())).collect();
                    let mut scratch = Scratch::default();
                    for step_dt in [dt, dt, 0.37 * dt, dt] {
                        let step = ThetaStep {
                            dt: step_dt,
                            theta,
                            b_old: 2.0e4,
                            b_new: 2.1e4,
                            sink: 50.0,
                        };
                        let want = dense_step(&u, &faces, dx, &step);
                        theta_step(&mut u, &faces, dx, step, &mut scratch);
                        for (i, (got, want)) in u.iter().zip(&want).enumerate() {
                            assert!(
                                (got - want).abs() <= 1e-12 * want.abs(),
                                "n {n}, θ {theta}, Δt {step_dt}, cell {i}: {got} against {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
