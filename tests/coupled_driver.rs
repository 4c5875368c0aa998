//! The coupled surrogate on a small layer: the pore pressure lowers the top wall's load by
//! p L depth, a run is bitwise identical on 1 and 2 threads, the fits recover known values,
//! the compression is chosen as stated, a ramp rises at the mean rate, and a scene without
//! grains is refused.

use faultmargin::coupled::{self, Coupled, RunOptions, compression_for, eq_pfail_pa};
use faultmargin::model::{Problem, RungKind, rung};
use faultmargin::scene::Scene;

fn small(extra: &[&str]) -> Scene {
    let mut ov = vec![
        "fault.length_m=0.16",
        "fault.thickness_m=0.06",
        "coupled.equilibration_s=0.0005",
        "coupled.sample_every_steps=20",
    ];
    ov.extend_from_slice(extra);
    let ov: Vec<_> = ov.iter().map(|s| s.parse().unwrap()).collect();
    Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "small", &ov).unwrap()
}

fn opts(dir: &str) -> RunOptions {
    RunOptions {
        cache_dir: std::env::temp_dir().join(format!("faultmargin-coupled-test-{dir}")),
        compaction_steps: 40_000,
        ..RunOptions::default()
    }
}

/// A short run (3000 DEM steps, a 1 ms compressed hold, the fluid every 5 steps) on the small
/// layer, with its own packing cache: the set-up the driver tests share.
fn short_run(dir: &str, extra: &[&str]) -> (Scene, RunOptions) {
    let mut keys = vec!["coupled.fluid_every_steps=5"];
    keys.extend_from_slice(extra);
    let mut o = opts(dir);
    o.max_steps = Some(3000);
    o.compressed_hold_s = Some(0.001);
    (small(&keys), o)
}

#[test]
fn pore_pressure_unloads_the_top_wall() {
    let scene = small(&[]);
    let o = opts("unload");
    let p0 = 20_000.0;
    let c = Coupled::new(&scene, &o, 1.0, p0).unwrap().0;
    let w = c.sim.top.as_ref().unwrap();
    let fl = c.fluid.as_ref().unwrap();
    let expected = c.applied_normal_force_n - p0 * fl.length_m * fl.params.depth_m;
    println!(
        "applied {:.4} N, with p = {p0} Pa: {:.4} N (expected {:.4} N)",
        c.applied_normal_force_n, w.normal_force_n, expected
    );
    assert!((w.normal_force_n - expected).abs() < 1e-9 * expected);
    // A uniform pressure exerts no drag.
    let g = &c.sim.grains;
    assert!(g.ext_fx_n.iter().chain(&g.ext_fz_n).all(|f| f.abs() < 1e-9));
}

#[test]
fn a_run_is_identical_on_one_and_two_threads() {
    let (scene, o) = short_run("threads", &[]);
    let run = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| coupled::run(&scene, &o).unwrap())
    };
    let a = run(1);
    let b = run(2);
    assert_eq!(a.steps, 3000);
    let ha: Vec<f64> = a.steps_summary.iter().map(|s| s.h_eq_m).collect();
    let hb: Vec<f64> = b.steps_summary.iter().map(|s| s.h_eq_m).collect();
    assert_eq!(ha, hb);
    let pa: Vec<f64> = a.steps_summary.iter().map(|s| s.p_mean_eq_pa).collect();
    let pb: Vec<f64> = b.steps_summary.iter().map(|s| s.p_mean_eq_pa).collect();
    assert_eq!(pa, pb);
    // The pressure follows the boundary: the mean at the end of each complete injection hold is
    // within a few per cent of ΔP of P^b (a 16 d layer drains in ~1e-4 s). The pre-shear (step
    // 0, 0.5 ms here) is left out: the layer still dilates under the fresh τ there, and the dip
    // that sustains is the undrained response, not a lag of the drainage.
    for s in a.steps_summary.iter().filter(|s| s.complete && s.index > 0) {
        println!(
            "step {} P^b {:.0} Pa ⟨p⟩ {:.1} Pa h {:.7} m",
            s.index, s.boundary_pa, s.p_mean_eq_pa, s.h_eq_m
        );
        assert!((s.p_mean_eq_pa - s.boundary_pa).abs() < 100.0);
    }
}

#[test]
fn exponential_fit_recovers_the_time_scale() {
    let t: Vec<f64> = (0..200).map(|k| k as f64 * 1e-4).collect();
    let y: Vec<f64> = t.iter().map(|&t| 3.0 - 2.0 * (-t / 2.5e-3).exp()).collect();
    let z = coupled::fit::fit_relaxation(&t, &y).unwrap().zeta_s;
    println!("ζ fitted {z:.4e} s (true 2.5e-3 s)");
    assert!((z / 2.5e-3 - 1.0).abs() < 1e-6);
    // No decay in the window: no time scale.
    let flat: Vec<f64> = t.iter().map(|&t| 1.0 + t).collect();
    assert!(coupled::fit::fit_relaxation(&t, &flat).is_none());
}

#[test]
fn eq_pfail_matches_the_closed_form_rung() {
    let scene =
        Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "L72", &[]).unwrap();
    let p = Problem::from_scene(&scene);
    let closed = rung(RungKind::ClosedForm).predict(&p).unwrap();
    let ours = eq_pfail_pa(
        scene.threshold_pa(),
        p.length_m,
        p.rate_pa_s,
        p.diffusivity_m2_s,
        p.k_beta,
    );
    assert!((ours - closed.p_fail_pa).abs() < 1e-9 * ours);
}

#[test]
fn compression_is_chosen_as_stated() {
    let scene = small(&[]).with_rate(200.0 / 60.0 * 1e3).unwrap(); // hold 0.3 s
    let mut o = RunOptions::default();
    assert_eq!(compression_for(&scene, &o).0, 1.0);
    o.compressed_hold_s = Some(0.02);
    let (c, h) = compression_for(&scene, &o);
    assert!((c - 15.0).abs() < 1e-9 && (h - 0.02).abs() < 1e-12);
    o.time_compression = Some(3.0);
    assert_eq!(compression_for(&scene, &o).0, 3.0);
    let bad = Scene::from_toml_str(
        include_str!("../configs/paper_L72.toml"),
        "L72",
        &["coupled.time_compression=0.5".parse().unwrap()],
    );
    assert!(bad.is_err());
}

#[test]
fn a_scene_without_grains_is_refused() {
    let text = include_str!("../configs/paper_L72.toml");
    let cut = &text[..text.find("[grains]").unwrap()];
    let scene = Scene::from_toml_str(cut, "no grains", &[]).unwrap();
    let err = coupled::run(&scene, &RunOptions::default()).unwrap_err();
    assert!(err.is_input_error());
    assert!(err.to_string().contains("[grains]"), "{err}");
}

/// A drained step holds the pore pressure uniform at P^b whatever the skeleton does: no drag,
/// the top wall carries σn − P^b over its length.
#[test]
fn a_drained_step_holds_the_pressure_uniform_at_the_boundary_value() {
    let scene = small(&["coupled.fluid_every_steps=5"]);
    let mut o = opts("drained");
    o.drained = true;
    let mut c = Coupled::new(&scene, &o, 1.0, 20_000.0).unwrap().0;
    let pb = 27_000.0;
    for _ in 0..20 {
        c.step(pb).unwrap();
    }
    let fl = c.fluid.as_ref().unwrap();
    let w = c.sim.top.as_ref().unwrap();
    let expected = c.applied_normal_force_n - pb * fl.length_m * fl.params.depth_m;
    println!(
        "drained at P^b = {pb} Pa: mean pore pressure {:.6} Pa, wall load {:.6} N (expected \
         {expected:.6} N)",
        fl.mean_pressure_pa(),
        w.normal_force_n
    );
    assert_eq!(fl.mean_pressure_pa(), pb);
    assert!((w.normal_force_n - expected).abs() <= 1e-12 * expected.abs());
    let g = &c.sim.grains;
    assert!(g.ext_fx_n.iter().chain(&g.ext_fz_n).all(|&f| f == 0.0));
}

#[test]
fn a_run_drained_from_a_level_goes_on_with_the_pressure_uniform_from_that_level() {
    let (scene, mut o) = short_run("drain-from", &[]);
    o.drain_from_pa = Some(22_000.0);
    let r = coupled::run(&scene, &o).unwrap();
    assert!(!r.drained, "the run started wet");
    assert_eq!(r.drained_from_pa, Some(22_000.0));
    let after: Vec<_> = r
        .steps_summary
        .iter()
        .filter(|s| s.complete && s.boundary_pa >= 22_000.0)
        .collect();
    assert!(!after.is_empty(), "{:#?}", r.steps_summary);
    for s in after {
        println!(
            "step {} P^b {:.0} Pa ⟨p⟩ {:.6} Pa",
            s.index, s.boundary_pa, s.p_mean_eq_pa
        );
        assert!((s.p_mean_eq_pa - s.boundary_pa).abs() <= 1e-9 * s.boundary_pa);
    }
    // Not reached: the run stays wet and says so.
    o.drain_from_pa = Some(90_000.0);
    let r = coupled::run(&scene, &o).unwrap();
    assert_eq!(r.drained_from_pa, None);
}

/// `injection.protocol = "ramp"`: P^b rises continuously at the mean rate from the start of
/// injection (no ΔP at once), and a drained ramp holds the pore pressure at that P^b.
#[test]
fn a_drained_ramp_raises_the_boundary_pressure_continuously_at_the_mean_rate() {
    let (scene, mut o) = short_run("ramp", &["injection.protocol=\"ramp\""]);
    o.drained = true;
    let csv = std::env::temp_dir().join("faultmargin-coupled-test-ramp.csv");
    o.out_csv = Some(csv.clone());
    let r = coupled::run(&scene, &o).unwrap();
    assert_eq!(r.protocol, faultmargin::scene::ProtocolKind::Ramp);
    let (c, _) = compression_for(&scene, &o);
    let t_eq = 0.0005;
    let p0 = scene.file.injection.initial_pressure_pa;
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut rising = 0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let (t, pb, p_mean) = (v[0], v[4], v[6]);
        // Rows are written after the step that ends at t; the step ran at the P^b of its start.
        let dt = r.simulated_time_s / r.steps as f64;
        let expected = p0 + scene.rate_pa_s * (t - dt - t_eq).max(0.0) * c;
        assert!(
            (pb - expected).abs() <= 1e-6 * expected,
            "t {t} s: P^b {pb} Pa, the ramp gives {expected} Pa"
        );
        assert!(
            (p_mean - pb).abs() <= 1e-9 * pb,
            "drained: ⟨p⟩ {p_mean} Pa at P^b {pb} Pa"
        );
        rising += (pb > p0 + 1.0) as usize;
    }
    assert!(rising > 10, "the ramp rose over {rising} rows:\n{text}");
    // Not failed: P^b_fail is the P^b the ramp reached when the run stopped, not a level.
    assert!(!r.failed);
    let reached = p0 + scene.rate_pa_s * (r.simulated_time_s - t_eq) * c;
    assert!(
        (r.p_fail_pa - reached).abs() <= 1e-9 * reached,
        "P^b_fail {} Pa, the ramp reached {reached} Pa",
        r.p_fail_pa
    );
    assert_eq!(r.p_fail_pa, r.p_fail_ramp_pa);
    assert!(r.p_c_drained_range_pa.is_none());
}

/// `drain_ramp`: wet on the staircase below the drained level, then drained on the mean ramp,
/// which there passes the last wet level, so P^b goes on without a jump.
#[test]
fn a_drained_continuation_on_the_ramp_goes_on_from_the_last_wet_level_without_a_jump() {
    let (scene, mut o) = short_run("drain-ramp", &[]);
    o.drain_from_pa = Some(22_000.0);
    o.drain_ramp = true;
    let csv = std::env::temp_dir().join("faultmargin-coupled-test-drain-ramp.csv");
    o.out_csv = Some(csv.clone());
    let r = coupled::run(&scene, &o).unwrap();
    assert_eq!(r.drained_from_pa, Some(22_000.0));
    assert!(r.drain_ramp);
    let (c, _) = compression_for(&scene, &o);
    let inj = &scene.file.injection;
    let (t_eq, p0, dp) = (0.0005, inj.initial_pressure_pa, inj.step_pa);
    // 22 kPa is the second level above P0 on this scene's staircase.
    assert_eq!((p0, dp), (20_000.0, 1_000.0));
    let dt = r.simulated_time_s / r.steps as f64;
    let text = std::fs::read_to_string(&csv).unwrap();
    let (mut wet, mut ramped) = (0, 0);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let (t, level, pb, p_mean) = (v[0], v[3], v[4], v[6]);
        if level < 2.0 {
            assert_eq!(pb, p0 + level * dp, "t {t} s: a wet level");
            wet += 1;
        } else {
            let expected = p0 + scene.rate_pa_s * (t - dt - t_eq) * c;
            assert!(
                (pb - expected).abs() <= 1e-6 * expected,
                "t {t} s: {pb} vs {expected} Pa"
            );
            assert!(
                pb >= p0 + dp - 1e-6,
                "t {t} s: {pb} Pa, below the last wet level"
            );
            assert!(
                (p_mean - pb).abs() <= 1e-9 * pb,
                "drained: ⟨p⟩ {p_mean} at P^b {pb} Pa"
            );
            ramped += 1;
        }
    }
    assert!(
        wet > 10 && ramped > 10,
        "{wet} wet rows, {ramped} on the ramp:\n{text}"
    );
    assert!(r.p_c_drained_range_pa.is_none());
}

/// A packing that has not settled within its preparation budget is refused with the figures
/// of the criteria it fails, as bad input naming the key that fixes it; never run.
#[test]
fn an_unsettled_packing_is_refused_with_its_figures() {
    let (scene, o) = short_run("unsettled", &["grains.compaction_max_steps=2000"]);
    let err = coupled::run(&scene, &o).expect_err("an unsettled packing must be refused");
    let text = err.to_string();
    println!("{text}");
    assert!(err.is_input_error());
    assert!(text.contains("did not settle"), "{text}");
    assert!(text.contains("grains.compaction_max_steps"), "{text}");
    assert!(text.contains("m/s"), "the figures are named: {text}");
}

/// A scene whose linear model pulls the pore pressure below the vapour pressure (impulsive
/// steps of ΔP/Kβ = 1 MPa on the small layer) is flagged outside validity by `simulate` too, and a run's own
/// pressure range is recorded with it.
#[test]
fn a_scene_whose_linear_model_predicts_suction_is_flagged_by_the_coupled_run() {
    use faultmargin::validity::Validity;
    let (scene, o) = short_run(
        "suction",
        &[
            "packing.k_beta=0.001",
            "injection.staircase_sink=\"impulsive\"",
        ],
    );
    let r = coupled::run(&scene, &o).unwrap();
    assert!(
        r.linear_model_validity
            .iter()
            .any(|v| matches!(v, Validity::Suction { .. })),
        "{:?}",
        r.linear_model_validity
    );
    assert!(r.lowest_pressure_pa <= r.highest_pressure_pa);
    assert!(r.lowest_pressure_pa.is_finite());
    // The shipped L = 72 d scene's linear model stays inside validity.
    let (plain, o) = short_run("suction", &[]);
    assert!(
        coupled::run(&plain, &o)
            .unwrap()
            .linear_model_validity
            .is_empty()
    );
}
