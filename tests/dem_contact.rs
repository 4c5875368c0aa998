//! The contact law and the integrator against exact results: two-grain normal collision
//! (restitution and duration), a block on a slope (sticks below, slides above tan θ = μ_g, at
//! the exact acceleration), the tangential spring reaching the Coulomb cap, momentum
//! conservation, and energy conservation without damping or friction; each scenario on every
//! schedule and thread count, with the same bits on each.

mod dem_common;
use dem_common::every_schedule;

use faultmargin::dem::packing::Rng;
use faultmargin::dem::{
    ContactLaw, GrainKind, Grains, Simulation, SimulationOptions, TopWall, XDrive,
};

const RHO: f64 = 2640.0;
const R: f64 = 0.005;

fn paper_law() -> ContactLaw {
    ContactLaw {
        normal_stiffness_n_m: 1e8,
        tangential_stiffness_n_m: 5e7,
        normal_damping_1_s: 1.35e5,
        friction: 0.5,
    }
}

/// Two free grains approaching head-on; returns (measured e, measured duration, exact e,
/// exact duration).
fn collide(law: ContactLaw, r1: f64, r2: f64, steps_per_collision: f64) -> (f64, f64, f64, f64) {
    let mut g = Grains::new();
    let gap = 1e-5;
    g.push(GrainKind::Free, 0.0, 0.0, r1, RHO);
    g.push(GrainKind::Free, r1 + r2 + gap, 0.0, r2, RHO);
    let v = 0.5;
    g.vx_m_s[0] = v;
    g.vx_m_s[1] = -v;
    let m_eff = g.mass_kg[0] * g.mass_kg[1] / (g.mass_kg[0] + g.mass_kg[1]);
    let t_exact = law.contact_duration_s(m_eff);
    let e_exact = law.restitution(m_eff);
    let dt = t_exact / steps_per_collision;
    let start = Simulation::new(g, law, None, SimulationOptions::new(dt, 0.1 * r1)).unwrap();
    let (e, duration) = every_schedule(&start, |sim| {
        let (a, b) = (
            sim.grains.index_of(0).unwrap(),
            sim.grains.index_of(1).unwrap(),
        );
        let v_before = sim.grains.vx_m_s[b] - sim.grains.vx_m_s[a];
        // Contact start and end: the zero crossings of the overlap, linearly interpolated.
        let overlap = |sim: &Simulation| sim.list().pairs.first().map_or(-1.0, |p| p.overlap_m);
        let (mut start, mut end) = (None, None);
        let mut prev = overlap(sim);
        for _ in 0..(20.0 * steps_per_collision) as u64 {
            sim.step().unwrap();
            let now = overlap(sim);
            let crossing = sim.time_s() - dt * now / (now - prev);
            if now > 0.0 && prev <= 0.0 {
                start = Some(crossing);
            }
            if now <= 0.0 && prev > 0.0 {
                end = Some(crossing);
                break;
            }
            prev = now;
        }
        let (start, end) = (start.unwrap(), end.expect("the grains separate"));
        let v_after = sim.grains.vx_m_s[b] - sim.grains.vx_m_s[a];
        (-v_after / v_before, end - start)
    })
    .0;
    (e, duration, e_exact, t_exact)
}

#[test]
fn two_grain_collision_restitution_and_duration_within_1_percent() {
    // The paper's law (ζ ≈ 0.18 for two mean grains), other damping ratios, unequal grains.
    let mut cases = vec![(paper_law(), R, R)];
    for damping in [0.0, 5e4, 2.5e5, 4e5] {
        let mut law = paper_law();
        law.normal_damping_1_s = damping;
        cases.push((law, R, R));
    }
    cases.push((paper_law(), 0.8 * R, 1.2 * R));
    for (law, r1, r2) in cases {
        let (e, t, e_exact, t_exact) = collide(law, r1, r2, 1000.0);
        let m1 = RHO * 4.0 / 3.0 * std::f64::consts::PI * r1.powi(3);
        let m2 = RHO * 4.0 / 3.0 * std::f64::consts::PI * r2.powi(3);
        let zeta = law.damping_ratio(m1 * m2 / (m1 + m2));
        println!(
            "ζ = {zeta:.4}: e = {e:.6} (exact {e_exact:.6}, error {:.2e}), duration = {t:.6e} s \
             (exact {t_exact:.6e} s, error {:.2e})",
            (e - e_exact) / e_exact,
            (t - t_exact) / t_exact
        );
        assert!(
            ((e - e_exact) / e_exact).abs() < 0.01,
            "restitution {e} vs {e_exact}"
        );
        assert!(
            ((t - t_exact) / t_exact).abs() < 0.01,
            "duration {t} vs {t_exact}"
        );
    }
    // At the paper's coarse time step the same collision is resolved by ≈ 3 steps: report it.
    let (e, _, e_exact, t_exact) = collide(paper_law(), R, R, 8.36e-6 / 2.66e-6);
    println!(
        "paper dt (collision {t_exact:.3e} s / 2.66e-6 s): e = {e:.4} vs exact {e_exact:.4} \
         ({:+.1} %)",
        100.0 * (e - e_exact) / e_exact
    );
}

/// A one-grain block (the top wall: it does not rotate) on a fixed grain of radius 1 m (a
/// nearly flat slope), under gravity tilted by θ. Returns the block's x displacement after
/// `time_s`, its x velocities at `time_s`/2 and `time_s`, and the exact sliding acceleration.
fn block_on_slope(tan_theta: f64, time_s: f64) -> (f64, f64, f64, f64) {
    let law = paper_law();
    let big = 1.0;
    let g0 = 9.81;
    let theta = tan_theta.atan();
    let gravity = [g0 * theta.sin(), -g0 * theta.cos()];
    let mut g = Grains::new();
    g.push(GrainKind::BottomWall, 0.0, 0.0, big, RHO);
    let m = RHO * 4.0 / 3.0 * std::f64::consts::PI * R.powi(3);
    let overlap = m * g0 * theta.cos() / law.normal_stiffness_n_m;
    g.push(GrainKind::TopWall, 0.0, big + R - overlap, R, RHO);
    let mut opts = SimulationOptions::new(2e-7, 0.1 * R);
    opts.gravity_m_s2 = gravity;
    let top = TopWall::new(0.0, XDrive::Force { force_n: 0.0 });
    let start = Simulation::new(g, law, Some(top), opts).unwrap();
    let half = (0.5 * time_s / start.opts.dt_s).round() as u64;
    let (v_half, sim) = every_schedule(&start, |sim| {
        sim.run(half).unwrap();
        let v_half = sim.top.as_ref().unwrap().v_m_s[0];
        sim.run(half).unwrap();
        v_half
    });
    let w = sim.top.as_ref().unwrap();
    let a_exact = g0 * (theta.sin() - law.friction * theta.cos());
    (w.displacement_m[0], v_half, w.v_m_s[0], a_exact)
}

#[test]
fn block_sticks_below_and_slides_above_tan_theta_mu() {
    let mu = paper_law().friction;
    let t = 0.02;
    for f in [0.5, 0.9, 0.98] {
        let (x, _, v, _) = block_on_slope(f * mu, t);
        println!("tan θ = {f} μ_g: displacement {x:.3e} m, velocity {v:.3e} m/s after {t} s");
        assert!(x.abs() < 1e-8, "tan θ = {f} μ_g must stick: moved {x} m");
    }
    for f in [1.02, 1.1, 1.5] {
        let (x, v_half, v, a) = block_on_slope(f * mu, t);
        // From the velocity gained over the second half, past the start-up transient.
        let a_measured = (v - v_half) / (0.5 * t);
        println!(
            "tan θ = {f} μ_g: displacement {x:.3e} m, a = {a_measured:.6} m/s² (exact \
             g (sin θ − μ_g cos θ) = {a:.6}, error {:.2e})",
            (a_measured - a) / a
        );
        assert!(
            x > 0.4 * a * t * t,
            "tan θ = {f} μ_g must slide: moved {x} m"
        );
        assert!(
            ((a_measured - a) / a).abs() < 0.01,
            "acceleration {a_measured} vs {a}"
        );
    }
}

#[test]
fn tangential_spring_grows_as_kt_u_then_holds_at_the_coulomb_cap() {
    let law = paper_law();
    let big = 1.0;
    let normal_force = 10.0;
    let mut g = Grains::new();
    g.push(GrainKind::BottomWall, 0.0, 0.0, big, RHO);
    g.push(
        GrainKind::TopWall,
        0.0,
        big + R - normal_force / law.normal_stiffness_n_m,
        R,
        RHO,
    );
    let v = 1e-4;
    let dt = 1e-7;
    let top = TopWall::new(normal_force, XDrive::Velocity { v_m_s: v });
    let start = Simulation::new(g, law, Some(top), SimulationOptions::new(dt, 0.1 * R)).unwrap();
    let u_cap = law.friction * normal_force / law.tangential_stiffness_n_m;
    let steps_to_cap = (u_cap / (v * dt)) as u64;
    let ((max_rel_elastic, max_rel_cap), _) = every_schedule(&start, |sim| {
        let mut max_rel_elastic: f64 = 0.0;
        let mut max_rel_cap: f64 = 0.0;
        for _ in 0..3 * steps_to_cap {
            sim.step().unwrap();
            let w = sim.top.as_ref().unwrap();
            let u = w.displacement_m[0];
            let [fx, fz] = w.contact_force_n;
            let ft = -fx; // the layer resists the wall's motion
            if u < 0.9 * u_cap {
                let expected = law.tangential_stiffness_n_m * u;
                if u > 0.05 * u_cap {
                    max_rel_elastic = max_rel_elastic.max(((ft - expected) / expected).abs());
                }
            } else if u > 1.1 * u_cap {
                let cap = law.friction * fz.abs();
                max_rel_cap = max_rel_cap.max(((ft.hypot(0.0) - cap) / cap).abs());
            }
        }
        (max_rel_elastic, max_rel_cap)
    });
    println!(
        "tangential force: elastic branch k_t u within {max_rel_elastic:.2e}, sliding branch \
         μ_g |F_n| within {max_rel_cap:.2e} (cap reached at u = {u_cap:.3e} m)"
    );
    assert!(max_rel_elastic < 0.01);
    assert!(max_rel_cap < 1e-3);
}

/// A dense cluster of free grains with random velocities, periodic in x, no walls.
fn cluster(n_side: usize, law: ContactLaw) -> Simulation {
    let mut rng = Rng::new(7);
    let mut g = Grains::new();
    let s = 2.0 * R * 1.3;
    for a in 0..n_side {
        for b in 0..n_side {
            let r = R * (1.0 + 0.2 * (rng.uniform() - 0.5));
            let id = g.push(GrainKind::Free, (a as f64 + 0.5) * s, b as f64 * s, r, RHO) as usize;
            g.vx_m_s[id] = rng.normal();
            g.vz_m_s[id] = rng.normal();
            g.omega_rad_s[id] = 100.0 * rng.normal();
        }
    }
    let mut opts = SimulationOptions::new(2e-7, 0.25 * 2.0 * R);
    opts.period_m = Some(n_side as f64 * s);
    Simulation::new(g, law, None, opts).unwrap()
}

#[test]
fn linear_momentum_is_conserved_to_round_off() {
    let start = cluster(12, paper_law());
    let p0 = start.grains.momentum_kg_m_s();
    let scale: f64 = (0..start.grains.len())
        .map(|i| start.grains.mass_kg[i] * start.grains.vx_m_s[i].hypot(start.grains.vz_m_s[i]))
        .sum();
    let (done, sim) = every_schedule(&start, |sim| sim.run(20_000));
    done.unwrap();
    let p = sim.grains.momentum_kg_m_s();
    let err = (p[0] - p0[0]).hypot(p[1] - p0[1]) / scale;
    println!(
        "momentum drift over 20000 steps ({} list builds): {err:.2e} of Σ m|v|",
        sim.list().builds
    );
    assert!(sim.list().builds > 2, "the test must cross list rebuilds");
    assert!(err < 1e-12, "momentum drift {err}");
}

#[test]
fn energy_is_conserved_without_damping_or_friction() {
    let law = ContactLaw {
        normal_stiffness_n_m: 1e8,
        tangential_stiffness_n_m: 0.0,
        normal_damping_1_s: 0.0,
        friction: 0.0,
    };
    // dt: 1/40 and 1/8 of the collision, and the paper's (≈ 1/3).
    for (dt, bound) in [(2e-7, 5e-4), (1e-6, 1e-2), (2.66e-6, 5e-2)] {
        let mut start = cluster(12, law);
        start.opts.dt_s = dt;
        let e0 = start.kinetic_energy_j() + start.elastic_energy_j();
        let steps = (0.004 / dt) as u64;
        let (worst, sim) = every_schedule(&start, |sim| {
            let mut worst: f64 = 0.0;
            for _ in 0..steps {
                sim.step().unwrap();
                let e = sim.kinetic_energy_j() + sim.elastic_energy_j();
                worst = worst.max(((e - e0) / e0).abs());
            }
            worst
        });
        let e = sim.kinetic_energy_j() + sim.elastic_energy_j();
        println!(
            "dt = {dt:.1e} s (collision {:.2e} s): max relative energy drift {worst:.2e}, final \
             {:.2e}, over {steps} steps",
            paper_law().contact_duration_s(0.5 * sim.grains.mass_kg[0]),
            (e - e0) / e0
        );
        assert!(worst < bound, "energy drift {worst} at dt = {dt}");
    }
}
