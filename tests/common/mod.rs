//! Shared test helpers: an independent finite-difference reference solver and a scene builder.
//!
//! The reference discretises ∂P/∂t = α ∂²P/∂x² − s(t) on N+1 equal cells (second-order central
//! differences) and integrates the semi-discrete linear system *exactly in time* with nalgebra's
//! matrix exponential, so its only error is spatial, O(h²); two grids and Richardson
//! extrapolation give O(h⁴). It shares no code and no formula with the Fourier rungs.
#![allow(dead_code)]

use faultmargin::model::Problem;
use faultmargin::scene::{Scene, StaircaseSink};
use nalgebra::DMatrix;

/// The semi-discrete generator for z = [P_1..P_N, P^b, 1]: P' = α D2 P + α/h² P^b (ends) − s.
fn generator(p: &Problem, cells: usize, sink_rate: f64) -> DMatrix<f64> {
    let n = cells - 1;
    let h = p.length_m / cells as f64;
    let k = p.diffusivity_m2_s / (h * h);
    let mut m = DMatrix::<f64>::zeros(n + 2, n + 2);
    for i in 0..n {
        m[(i, i)] = -2.0 * k;
        if i > 0 {
            m[(i, i - 1)] = k;
        }
        if i + 1 < n {
            m[(i, i + 1)] = k;
        }
    }
    m[(0, n)] = k;
    m[(n - 1, n)] = k;
    for i in 0..n {
        m[(i, n + 1)] = -sink_rate;
    }
    m
}

/// Centre-node pressure and full interior profile on `cells` cells at the listed times, for the
/// ramp (boundary P0 + Ṗt, sink Ṗ/(Kβ)).
pub fn fd_ramp_profile(p: &Problem, cells: usize, t: f64) -> Vec<f64> {
    let n = cells - 1;
    // Ramp: let the boundary be a state that grows at Ṗ: z = [P, P^b, 1], (P^b)' = Ṗ.
    let mut m = generator(p, cells, p.rate_pa_s / p.k_beta);
    m[(n, n + 1)] = p.rate_pa_s;
    let e = (m * t).exp();
    let mut z0 = nalgebra::DVector::<f64>::from_element(n + 2, p.initial_pressure_pa);
    z0[n + 1] = 1.0;
    let z = e * z0;
    z.rows(0, n).iter().copied().collect()
}

/// The staircase (steps at k t_h, the first at 0) under either sink model, at time t.
pub fn fd_staircase_profile(p: &Problem, cells: usize, t: f64) -> Vec<f64> {
    let n = cells - 1;
    let sink_rate = match p.sink {
        StaircaseSink::Uniform => p.rate_pa_s / p.k_beta,
        StaircaseSink::Impulsive => 0.0,
    };
    let m = generator(p, cells, sink_rate);
    let full_hold = (m.clone() * p.hold_s).exp();
    let completed = (t / p.hold_s).floor() as usize;
    let tau = t - completed as f64 * p.hold_s;
    let mut z = nalgebra::DVector::<f64>::from_element(n + 2, p.initial_pressure_pa);
    z[n + 1] = 1.0;
    for k in 0..=completed {
        z[n] = p.initial_pressure_pa + (k as f64 + 1.0) * p.step_pa;
        if p.sink == StaircaseSink::Impulsive {
            for i in 0..n {
                z[i] -= p.step_pa / p.k_beta;
            }
        }
        z = if k < completed {
            &full_hold * &z
        } else {
            (m.clone() * tau).exp() * &z
        };
    }
    z.rows(0, n).iter().copied().collect()
}

/// Richardson-extrapolated value at x = i/cells_coarse · L from two grids (cells, 2·cells).
pub fn richardson(coarse: &[f64], fine: &[f64], node_coarse: usize) -> f64 {
    let c = coarse[node_coarse - 1];
    let f = fine[2 * node_coarse - 1];
    (4.0 * f - c) / 3.0
}

/// A scene from the default file with overrides given as (key, TOML literal).
pub fn scene_with(sets: &[(&str, String)]) -> Result<Scene, faultmargin::scene::SceneError> {
    let overrides: Vec<_> = sets
        .iter()
        .map(|(k, v)| format!("{k}={v}").parse().expect("override syntax"))
        .collect();
    Scene::from_toml_str(faultmargin::scene::DEFAULT_SCENE_TOML, "test", &overrides)
}

/// One of the scenes in `configs/` (by file stem) with overrides.
pub fn config_with(
    stem: &str,
    sets: &[(&str, String)],
) -> Result<Scene, faultmargin::scene::SceneError> {
    let path = format!("{}/configs/{stem}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("config file");
    let overrides: Vec<_> = sets
        .iter()
        .map(|(k, v)| format!("{k}={v}").parse().expect("override syntax"))
        .collect();
    Scene::from_toml_str(&text, &path, &overrides)
}

/// A small deterministic generator (SplitMix64), so the random sweeps are reproducible.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Log-uniform in [lo, hi].
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }
}

/// A random valid scene: lengths 0.1–100 m, α 1e-3–1e3 m²/s, Kβ 0.01–10, σn 1e4–1e8 Pa,
/// τ/σn 0.05–0.5, P0 0–0.5 σn, μ such that P_c sits 2–60 % of σn above P0, rates such that
/// the failure time spans short to long against L²/α.
pub fn random_scene(rng: &mut SplitMix) -> Scene {
    let l = rng.log_uniform(0.1, 100.0);
    let alpha = rng.log_uniform(1e-3, 1e3);
    let kb = rng.log_uniform(0.01, 10.0);
    let sn = rng.log_uniform(1e4, 1e8);
    let tau_frac = 0.05 + 0.45 * rng.unit();
    let p0_frac = 0.5 * rng.unit();
    let gap = 0.02 + 0.58 * rng.unit() * (1.0 - p0_frac);
    let pc_frac = (p0_frac + gap).min(0.99);
    let mu = tau_frac / (1.0 - pc_frac);
    // Failure time t ≈ (P_c − P0 + C)/Ṗ; choose the diffusion number λ t ≈ 10^[-1.5, 2.5].
    let lambda = alpha * (std::f64::consts::PI / l).powi(2);
    let target = rng.log_uniform(10f64.powf(-1.5), 10f64.powf(2.5)) / lambda;
    let rate = (pc_frac - p0_frac) * sn / target;
    let step = sn * rng.log_uniform(1e-3, 3e-2);
    scene_with(&[
        ("fault.length_m", format!("{l:e}")),
        ("fault.normal_stress_pa", format!("{sn:e}")),
        ("fault.shear_stress_pa", format!("{:e}", tau_frac * sn)),
        ("fault.friction", format!("{mu:e}")),
        ("fluid.diffusivity_m2_s", format!("{alpha:e}")),
        ("packing.k_beta", format!("{kb:e}")),
        (
            "injection.initial_pressure_pa",
            format!("{:e}", p0_frac * sn),
        ),
        ("injection.step_pa", format!("{step:e}")),
        ("injection.rate_pa_s", format!("{rate:e}")),
    ])
    .expect("random scene is valid")
}

/// The python of the independent interop peers' venv (created on first use by
/// `scripts/interop-venv.sh`: mcap, mcap-ros2-support, rosbags, cyclonedds). Panics with the
/// script's output if it cannot be created: the interop tests must not pass silently without
/// their peers.
#[allow(dead_code)]
pub fn interop_python() -> std::path::PathBuf {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/interop-venv.sh");
    let out = std::process::Command::new("bash")
        .arg(script)
        .output()
        .expect("run scripts/interop-venv.sh");
    assert!(
        out.status.success(),
        "scripts/interop-venv.sh failed (needs python3 with venv and pip, and PyPI):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::path::PathBuf::from(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// CPU seconds this process has used. The fuzzers bound an answer's cost by it rather than by
/// wall time, which other work on a shared machine stretches.
pub fn process_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID)");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
