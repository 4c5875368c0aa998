//! The fluid solver against exact results: a rigid skeleton reproduces `eq:P_series`, a uniform
//! pressure exerts no drag, a uniform gradient gives Darcy's total drag, and a compacting
//! undrained cell raises the pressure as `eq:pressure` predicts. Run with `--nocapture` for the
//! figures.

use faultmargin::dem::GrainKind;
use faultmargin::fluid::{Fluid, FluidParams, SolidView, XBoundary, kozeny_prefactor_for};
use faultmargin::model::Problem;
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::scene::Scene;

const L: f64 = 0.72;
const H: f64 = 0.2;
const BETA_F: f64 = 1e-7;
const ETA: f64 = 1e-3;
const DEPTH: f64 = 0.01;

fn params(kappa_m2: f64, phi: f64) -> FluidParams {
    FluidParams {
        kozeny_prefactor_m2: kozeny_prefactor_for(kappa_m2, phi),
        viscosity_pa_s: ETA,
        compressibility_1_pa: BETA_F,
        depth_m: DEPTH,
    }
}

/// A square lattice of free grains, `per` grains per 0.02 m cell side, radius `r`.
struct Lattice {
    x: Vec<f64>,
    z: Vec<f64>,
    r: Vec<f64>,
    kind: Vec<GrainKind>,
    vx: Vec<f64>,
    vz: Vec<f64>,
}

impl Lattice {
    fn new(spacing: f64, r: f64, h: f64) -> Lattice {
        let nx = (L / spacing).round() as usize;
        let nz = (h / spacing).round() as usize;
        let mut lat = Lattice {
            x: vec![],
            z: vec![],
            r: vec![],
            kind: vec![],
            vx: vec![],
            vz: vec![],
        };
        for i in 0..nx {
            for k in 0..nz {
                lat.x.push((i as f64 + 0.5) * spacing);
                lat.z.push((k as f64 + 0.5) * spacing);
                lat.r.push(r);
                lat.kind.push(GrainKind::Free);
                lat.vx.push(0.0);
                lat.vz.push(0.0);
            }
        }
        lat
    }
    fn view(&self) -> SolidView<'_> {
        SolidView {
            x_m: &self.x,
            z_m: &self.z,
            radius_m: &self.r,
            kind: &self.kind,
            vx_m_s: &self.vx,
            vz_m_s: &self.vz,
        }
    }
}

/// The largest drag component on any grain of the lattice (N).
fn max_drag_n(f: &Fluid, lat: &Lattice) -> f64 {
    let n = lat.x.len();
    let (mut fx, mut fz) = (vec![1.0; n], vec![1.0; n]);
    f.drag(&lat.view(), &mut fx, &mut fz);
    fx.iter().chain(&fz).fold(0.0f64, |a, v| a.max(v.abs()))
}

#[test]
fn rigid_skeleton_reproduces_p_series() {
    // The paper's L = 72 d layer at 200 kPa/min with K beta = 0.1; alpha from the scene.
    let scene = Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "paper_L72", &[])
        .unwrap()
        .with_overrides(&[
            "injection.protocol=\"ramp\"",
            "injection.rate_pa_s=3333.3333333333335",
        ])
        .unwrap();
    let problem = Problem::from_scene(&scene);
    let alpha = problem.diffusivity_m2_s;
    let rate = problem.rate_pa_s;
    let kb = problem.k_beta;
    let p0 = problem.initial_pressure_pa;
    let phi = 0.2;
    let kappa = alpha * ETA * BETA_F * phi;
    let (nx, nz) = (36, 10); // grid spacing 2 d
    let mut f = Fluid::new(params(kappa, phi), nx, nz, L, 0.0, H, p0).unwrap();
    f.set_uniform_solid(1.0 - phi);
    // The dilative sink of eq:diffusion_sink, ∇·u_s = ḣ/h = Ṗ/K = Ṗ β_f φ/(Kβ).
    let div = rate * BETA_F * phi / kb;
    f.divergence_1_s.iter_mut().for_each(|d| *d = div);
    assert!((f.diffusivity_m2_s(0) - alpha).abs() < 1e-12 * alpha);
    let dt = 2e-5;
    let settings = SeriesRamp::default();
    let mut worst: f64 = 0.0;
    let mut t = 0.0;
    for &t_check in &[0.02, 0.05, 0.1, 0.2] {
        while t < t_check - 1e-12 {
            t += dt;
            let pb = p0 + rate * t;
            f.boundary = XBoundary::Pressure {
                left_pa: pb,
                right_pa: pb,
            };
            f.step(dt).unwrap();
        }
        let pb = p0 + rate * t;
        let lag_mid = pb
            - ramp_pressure(&problem, &settings, 0.5 * L, t)
                .unwrap()
                .value;
        let mut err_max: f64 = 0.0;
        for j in 0..=36 {
            let x = L * j as f64 / 36.0;
            let exact = ramp_pressure(&problem, &settings, x, t).unwrap().value;
            err_max = err_max.max((f.depth_averaged_pa(x) - exact).abs());
        }
        let rel = err_max / lag_mid;
        println!(
            "eq:P_series, rigid skeleton, 36×10 cells, dt {dt:e} s: t = {t:.3} s, lag at L/2 \
             {lag_mid:.2} Pa, max |error| {err_max:.3e} Pa = {:.4} % of the lag",
            100.0 * rel
        );
        worst = worst.max(rel);
    }
    assert!(worst < 0.01, "worst relative error {worst}");
}

#[test]
fn uniform_pressure_gives_zero_drag() {
    let lat = Lattice::new(0.01, 0.004, H);
    let p = 12_345.0;
    let mut f = Fluid::new(params(1e-11, 0.5), 36, 10, L, 0.0, H, p).unwrap();
    f.deposit(&lat.view(), 0.0, H, 0.0);
    f.boundary = XBoundary::Pressure {
        left_pa: p,
        right_pa: p,
    };
    for _ in 0..10 {
        f.step(1e-4).unwrap();
    }
    let worst = max_drag_n(&f, &lat);
    let top = f.top_wall_force_n();
    println!(
        "uniform pressure {p} Pa: max |drag| on a grain {worst:.3e} N; top-wall force {top:.6} N \
         (p L depth = {:.6} N)",
        p * L * DEPTH
    );
    // Scale: the drag of a gradient of p per grid cell on one grain.
    let scale = p / 0.02 * std::f64::consts::PI * 0.004 * 0.004 * DEPTH / 0.5;
    println!(
        "  relative to the drag of a gradient p/dx: {:.2e}",
        worst / scale
    );
    assert!(worst < 1e-12 * scale);
    assert!((top - p * L * DEPTH).abs() < 1e-9 * p * L * DEPTH);
}

#[test]
fn uniform_gradient_gives_darcy_total_drag() {
    let lat = Lattice::new(0.01, 0.004, H);
    let (p1, p2) = (0.0, 1000.0);
    let mut f = Fluid::new(params(1e-11, 0.5), 36, 10, L, 0.0, H, 0.0).unwrap();
    f.deposit(&lat.view(), 0.0, H, 0.0);
    f.boundary = XBoundary::Pressure {
        left_pa: p1,
        right_pa: p2,
    };
    for _ in 0..20 {
        f.step(10.0).unwrap();
    }
    let g = (p2 - p1) / L;
    let n = lat.x.len();
    let (mut fx, mut fz) = (vec![0.0; n], vec![0.0; n]);
    f.drag(&lat.view(), &mut fx, &mut fz);
    // Grains with 0.1 ≤ x ≤ 0.62: 52 whole lattice columns, a slab 0.52 m long.
    let (a, b) = (0.1, 0.62);
    let total: f64 = (0..n)
        .filter(|&i| lat.x[i] >= a && lat.x[i] <= b)
        .map(|i| fx[i])
        .sum();
    let total_z: f64 = (0..n)
        .filter(|&i| lat.x[i] >= a && lat.x[i] <= b)
        .map(|i| fz[i])
        .sum();
    let darcy = -g * (b - a) * H * DEPTH;
    let rel = (total - darcy).abs() / darcy.abs();
    println!(
        "uniform gradient {g:.3} Pa/m: total drag on the slab {total:.6e} N, Darcy ΔP·h·depth \
         {darcy:.6e} N, relative error {rel:.3e}; z drag {total_z:.3e} N"
    );
    assert!(rel < 1e-9, "relative error {rel}");
    assert!(total_z.abs() < 1e-9 * darcy.abs());
}

#[test]
fn undrained_compaction_raises_pressure_as_eq_pressure_predicts() {
    // A closed cell (no flux anywhere) compacted in z, affinely, by 1e-5 of its thickness in
    // 100 steps: eq:pressure gives dp = −dh/(h β_f φ) step by step.
    let mut lat = Lattice::new(0.01, 0.004, H);
    let phi0 = 1.0 - 0.25 * std::f64::consts::PI * 0.8 * 0.8; // lattice solid fraction
    let mut f = Fluid::new(params(1e-11, phi0), 36, 10, L, 0.0, H, 0.0).unwrap();
    f.boundary = XBoundary::Closed;
    f.deposit(&lat.view(), 0.0, H, 0.0);
    let s0 = f.solid_fraction[0];
    assert!((s0 - (1.0 - phi0)).abs() < 1e-12, "{s0} vs {}", 1.0 - phi0);
    let steps = 100;
    let dt = 1e-4;
    let strain_total = 1e-5;
    let mut h = H;
    let mut predicted = 0.0;
    let mut continuum = 0.0;
    for _ in 0..steps {
        let h_new = h * (1.0 - strain_total / steps as f64);
        let scale = h_new / h;
        for i in 0..lat.z.len() {
            let z_new = lat.z[i] * scale;
            lat.vz[i] = (z_new - lat.z[i]) / dt;
            lat.z[i] = z_new;
        }
        let v_top = (h_new - h) / dt;
        f.deposit(&lat.view(), 0.0, h_new, v_top);
        let phi = 1.0 - s0 * H / h_new;
        predicted += -(h_new - h) / (h_new * BETA_F * phi);
        // Continuum: dp = −dh/(h β_f φ(h)) with φ(h) = 1 − s0 H/h, integrated exactly:
        // ∫ −dh/(β_f (h − s0 H)) = ln((h − s0 H)/(h_new − s0 H))/β_f.
        continuum += ((h - s0 * H) / (h_new - s0 * H)).ln() / BETA_F;
        f.step(dt).unwrap();
        h = h_new;
    }
    let mean = f.mean_pressure_pa();
    let rel = (mean - predicted).abs() / predicted;
    let rel_c = (mean - continuum).abs() / continuum;
    let spread = f
        .pressure_pa
        .iter()
        .fold(0.0f64, |a, p| a.max((p - mean).abs()));
    println!(
        "undrained compaction Δh/h = {strain_total:e}: mean pressure rise {mean:.6} Pa, \
         eq:pressure (discrete) {predicted:.6} Pa (rel. error {rel:.2e}), continuum \
         −∫dh/(h β_f φ) {continuum:.6} Pa (rel. error {rel_c:.2e}); max |p − ⟨p⟩| {spread:.2e} Pa"
    );
    assert!(rel < 1e-9);
    assert!(rel_c < 1e-3);
}

/// The drained limit (`coupled.drained`): whatever the field was, holding it at P^b leaves no
/// drag and a top wall carrying exactly P^b over its length, even on a compacting skeleton.
#[test]
fn drained_hold_is_uniform_with_zero_drag_and_full_wall_force() {
    let mut lat = Lattice::new(0.01, 0.004, H);
    let mut f = Fluid::new(params(1e-11, 0.5), 36, 10, L, 0.0, H, 20_000.0).unwrap();
    f.deposit(&lat.view(), 0.0, H, 0.0);
    // A rough field first: a boundary step and a compacting skeleton.
    f.boundary = XBoundary::Pressure {
        left_pa: 30_000.0,
        right_pa: 30_000.0,
    };
    for v in lat.vz.iter_mut() {
        *v = -1e-3;
    }
    f.deposit(&lat.view(), 0.0, H, -1e-3);
    f.step(1e-4).unwrap();
    let spread = |f: &Fluid| {
        let (lo, hi) = (0..f.nx * f.nz).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
            let p = f.column_pressure_pa((c / f.nz) as f64 * f.dx_m() + 0.5 * f.dx_m());
            (a.min(p), b.max(p))
        });
        hi - lo
    };
    assert!(spread(&f) > 1.0, "the rough field is rough");
    let pb = 31_000.0;
    f.hold_uniform(pb);
    let worst = max_drag_n(&f, &lat);
    let top = f.top_wall_force_n();
    println!(
        "drained hold at {pb} Pa: max |drag| {worst:.3e} N, top-wall force {top:.6} N (P^b L depth \
         {:.6} N), column spread {:.3e} Pa",
        pb * L * DEPTH,
        spread(&f)
    );
    assert_eq!(worst, 0.0);
    assert!((top - pb * L * DEPTH).abs() <= 1e-12 * pb * L * DEPTH);
    assert_eq!(spread(&f), 0.0);
    assert!((f.mean_pressure_pa() - pb).abs() <= 1e-12 * pb);
}
