//! `faultmargin simulate`: one coupled DEM–fluid run (`faultmargin::coupled`) to failure, and
//! what `sweep` and `bench coupled` share with it: the stop flag, the run on one thread, the
//! summary and the fig:dilation, fig:Kbeta and fig:theory charts.

use super::SceneArgs;
use super::output::{self, Align, Table};
use super::sweep::MuCalibration;
use faultmargin::Error;
use faultmargin::coupled::{self, CheckpointOptions, RunOptions, RunResult, eq_pfail_pa};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::{ProtocolKind, Scene};
use faultmargin::units::parse_pressure;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Ctrl-C / SIGTERM set the flag; the run stops cleanly at the next step.
pub fn stop_flag() -> Result<Arc<AtomicBool>, Error> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, Ordering::Relaxed)).map_err(|e| Error::Output {
        path: "signal handler".into(),
        message: e.to_string(),
    })?;
    Ok(flag)
}

pub(crate) fn print_result(r: &RunResult) {
    let kpa = |p: f64| p / 1e3;
    println!(
        "coupled run {}: {} at P^b = {:.2} kPa (ramp-equivalent {:.2} kPa), rate {:.1} kPa/min",
        r.scene,
        if r.failed {
            "FAILED"
        } else if r.interrupted {
            "interrupted"
        } else {
            "did not fail"
        },
        kpa(r.p_fail_pa),
        kpa(r.p_fail_ramp_pa),
        r.rate_pa_s * 60.0 / 1e3
    );
    let detector = match r.failure_detector {
        coupled::detector::FailureDetector::Runaway => format!(
            "failure: the top wall runs away (leaves the quasi-static creep band and is not \
             arrested; {} excursion{} out of the band in the run)",
            r.slip_event_count,
            if r.slip_event_count == 1 { "" } else { "s" }
        ),
        coupled::detector::FailureDetector::Slip => {
            format!("failure: top-wall slip > {:.4e} m", r.failure_slip_m)
        }
    };
    println!(
        "  {detector}; P_c = σn − τ/μ = {:.2} kPa; eq:pfail Kβ=0.05 {:.2} kPa, Kβ=1 {:.2} kPa, \
         fitted {}",
        kpa(r.p_c_pa),
        kpa(r.eq_pfail_kbeta_0_05_pa),
        kpa(r.eq_pfail_kbeta_1_pa),
        r.eq_pfail_fit_pa
            .map_or("–".to_string(), |p| format!("{:.2} kPa", kpa(p)))
    );
    println!(
        "  packing: settled after {} steps, porosity {:.4}, {:.2} contacts per grain; pore \
         pressure ranged {:.2} … {:.2} kPa (excess)",
        r.packing_compaction_steps,
        r.packing_porosity,
        r.packing_coordination,
        kpa(r.lowest_pressure_pa),
        kpa(r.highest_pressure_pa)
    );
    if !r.preshear_settled {
        println!(
            "  WARNING the layer was still moving under τ when injection started (inertial \
             number {:.1e}, above the creep band): lengthen coupled.equilibration_s",
            r.preshear_end_inertial_number
        );
    }
    for flag in &r.validity {
        println!("  WARNING this run: {flag}");
    }
    for flag in &r.linear_model_validity {
        println!("  WARNING the linear model of this scene: {flag}");
    }
    print_detector_sensitivity(r);
    if let (Some([lo, hi]), Some([p_lo, p_hi])) = (r.friction_drained_range, r.p_c_drained_range_pa)
    {
        let whose = match r.drained_from_pa {
            Some(from) => format!(
                "drained from {:.2} kPa on: the P_c of the layer as the wet steps left it",
                kpa(from)
            ),
            None => "drained: the packing's P_c".to_string(),
        };
        println!(
            "  {whose} is in ({:.2}, {:.2}] kPa, so its μ = τ/(σn − P_c) is in \
             ({lo:.4}, {hi:.4}]",
            kpa(p_lo),
            kpa(p_hi)
        );
    } else if let (Some(from), true) = (r.drained_from_pa, r.drain_ramp && r.failed) {
        println!(
            "  drained from the start of the {:.2} kPa hold on, on the mean ramp from the last \
             wet level: the layer as the wet steps left it has P_c ≈ {:.2} kPa (P^b when the \
             slip passed the threshold; every pressure from the last wet level on was held \
             drained)",
            kpa(from),
            kpa(r.p_fail_pa)
        );
    } else if r.drained && r.failed && r.protocol == ProtocolKind::Ramp {
        println!(
            "  drained ramp: P_c = σn − τ/μ ≈ {:.2} kPa (P^b when the slip passed the threshold; \
             every lower pressure was held)",
            kpa(r.p_fail_pa)
        );
    } else if let (Some(from), Some(at_most)) = (r.drained_from_pa, r.p_c_drained_at_most_pa) {
        println!(
            "  drained from {:.2} kPa on, it failed in its first drained hold: the layer as the \
             wet steps left it has P_c ≤ {:.2} kPa (an upper bound only: the level below was \
             held wet, not drained)",
            kpa(from),
            kpa(at_most)
        );
    }
    println!(
        "  compression c = {:.2} (hold {:.4} s → {:.4} s), fluid every {} steps on {}×{} cells, \
         α = {:.4} m²/s (uncompressed), φ = {:.4}, h0 = {:.4} m",
        r.time_compression,
        r.hold_s,
        r.compressed_hold_s,
        r.fluid_every_steps,
        r.fluid_cells[0],
        r.fluid_cells[1],
        r.diffusivity_m2_s,
        r.porosity,
        r.h0_m
    );
    println!(
        "  K fit {} , Kβ fit {}, dilation exponent {}",
        r.k_fit_pa
            .map_or("–".to_string(), |k| format!("{:.4e} Pa", k)),
        r.k_beta_fit.map_or("–".to_string(), |k| format!("{k:.4}")),
        r.dilation_exponent
            .map_or("–".to_string(), |k| format!("{k:.3}"))
    );
    println!(
        "  {} grains, {} steps, {:.4} s simulated, wall {:.1} s, {:.3e} particle-steps/s",
        r.grains, r.steps, r.simulated_time_s, r.wall_time_s, r.particle_steps_per_s
    );
    let mut table = Table::new(&[
        ("step", Align::Right),
        ("P^b (kPa)", Align::Right),
        ("h_eq (m)", Align::Right),
        ("⟨p⟩ (kPa)", Align::Right),
        ("ζ_h (s)", Align::Right),
        ("ζ_p (s)", Align::Right),
        ("K (Pa)", Align::Right),
        ("Kβ", Align::Right),
        ("Δh/h0", Align::Right),
        ("", Align::Left),
    ])
    .indent(2);
    for s in &r.steps_summary {
        table.row(vec![
            s.index.to_string(),
            format!("{:.2}", kpa(s.boundary_pa)),
            format!("{:.7}", s.h_eq_m),
            format!("{:.3}", kpa(s.p_mean_eq_pa)),
            output::opt(s.zeta_h_s, |x| format!("{x:.2e}")),
            output::opt(s.zeta_p_s, |x| format!("{x:.2e}")),
            output::opt(s.k_pa, |x| format!("{x:.3e}")),
            output::opt(s.k_beta, |x| format!("{x:.3}")),
            format!("{:.3e}", s.dilation),
            if s.complete { "" } else { "(incomplete)" }.to_string(),
        ]);
    }
    table.print();
}

/// The P^b_fail other detector settings find in the run, beside the run's own.
fn print_detector_sensitivity(r: &RunResult) {
    use coupled::detector::FailureDetector;
    println!("  P^b_fail by failure detector (the run's own marked *):");
    let mut table = Table::new(&[
        ("detector", Align::Left),
        ("P^b_fail (kPa)", Align::Right),
        ("t_fail (s)", Align::Right),
        ("", Align::Left),
    ])
    .indent(4);
    let d = r.failure_slip_m / r.failure_slip_diameters.max(f64::MIN_POSITIVE);
    for row in &r.detector_sensitivity {
        let s = row.settings;
        let name = match s.kind {
            FailureDetector::Runaway => format!(
                "runaway: I > {:.0e} for {:.0} ms",
                s.inertial_number,
                s.arrest_s * 1e3
            ),
            FailureDetector::Slip => format!("slip > {:.2} d", s.slip_m / d),
        };
        table.row(vec![
            name,
            output::opt(row.p_fail_pa, |p| format!("{:.2}", p / 1e3)),
            output::opt(row.t_fail_physical_s, |t| format!("{t:.3}")),
            if r.is_own_detector(&s) { "*" } else { "" }.to_string(),
        ]);
    }
    table.print();
}

/// Writes fig:dilation B and fig:Kbeta for a set of runs.
pub(crate) fn dilation_svgs(dir: &Path, sigma_n_pa: f64, runs: &[RunResult]) -> Result<(), Error> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Output {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    let label = |r: &RunResult| format!("{:.0} kPa/min", r.rate_pa_s * 0.06);
    let mut dil = Vec::new();
    let mut kb_p = Vec::new();
    let mut kb_d = Vec::new();
    for r in runs {
        let p0 = r.steps_summary.first().map_or(0.0, |s| s.boundary_pa);
        let pts: Vec<(f64, f64)> = r
            .steps_summary
            .iter()
            .filter(|s| s.complete && s.index > 0 && s.dilation > 0.0)
            .map(|s| {
                (
                    ((s.boundary_pa - p0) / sigma_n_pa).log10(),
                    s.dilation.log10(),
                )
            })
            .collect();
        dil.push(Curve {
            label: label(r),
            points: pts.clone(),
            markers: pts,
            markers_only: true,
        });
        let kp: Vec<(f64, f64)> = r
            .steps_summary
            .iter()
            .filter_map(|s| s.k_beta.map(|k| (s.boundary_pa / 1e3, k.log10())))
            .collect();
        kb_p.push(Curve {
            label: label(r),
            points: kp.clone(),
            markers: kp,
            markers_only: true,
        });
        let kd: Vec<(f64, f64)> = r
            .steps_summary
            .iter()
            .filter_map(|s| s.k_beta.map(|k| (s.dilation, k.log10())))
            .collect();
        kb_d.push(Curve {
            label: label(r),
            points: kd.clone(),
            markers: kd,
            markers_only: true,
        });
    }
    // The 3/2 power law for reference.
    dil.push(Curve {
        label: "slope 3/2".into(),
        points: vec![(-2.0, -5.0), (-0.5, -2.75)],
        markers: vec![],
        markers_only: false,
    });
    let out = |name: &str| dir.join(name);
    write_svg(
        &out("fig_dilation.svg"),
        &Chart {
            title: "fig:dilation B (coupled surrogate)".into(),
            x_label: "log10 ΔP^b/σn".into(),
            y_label: "log10 Δh/h0".into(),
            curves: dil,
            hlines: vec![],
        },
    )?;
    write_svg(
        &out("fig_Kbeta_A.svg"),
        &Chart {
            title: "fig:Kbeta A: Kβ per step".into(),
            x_label: "P^b (kPa)".into(),
            y_label: "log10 Kβ".into(),
            curves: kb_p,
            hlines: vec![],
        },
    )?;
    write_svg(
        &out("fig_Kbeta_B.svg"),
        &Chart {
            title: "fig:Kbeta B: Kβ against dilation".into(),
            x_label: "Δh/h0".into(),
            y_label: "log10 Kβ".into(),
            curves: kb_d,
            hlines: vec![],
        },
    )?;
    Ok(())
}

/// An `eq:pfail` line over `rates_pa_s` (x in kPa/min, y in kPa) for [P_c (Pa), L (m),
/// α (m²/s), Kβ].
pub fn eq_pfail_curve(label: String, rates_pa_s: &[f64], [p_c, l, alpha, kb]: [f64; 4]) -> Curve {
    Curve {
        label,
        points: rates_pa_s
            .iter()
            .map(|&r| (r * 0.06, eq_pfail_pa(p_c, l, r, alpha, kb) / 1e3))
            .collect(),
        markers: vec![],
        markers_only: false,
    }
}

/// fig:theory: simulations as symbols, eq:pfail lines for the fitted and bounding Kβ.
pub(crate) fn theory_svg(
    dir: &Path,
    scene: &Scene,
    runs: &[RunResult],
    calibration: Option<&MuCalibration>,
) -> Result<(), Error> {
    let Some(first) = runs.first() else {
        return Ok(());
    };
    let l = scene.file.fault.length_m;
    let alpha = first.diffusivity_m2_s;
    // With a drained calibration the lines start from the packing's own P_c: the Kβ = 1 line
    // from the lowest P_c the drained runs allow, the Kβ = 0.05 line from the highest.
    let (p_c_lo, p_c_hi, p_c_label) = match calibration {
        Some(c) => (c.p_c_pa[0], c.p_c_pa[1], "drained"),
        None => (first.p_c_pa, first.p_c_pa, "scene μ"),
    };
    let rates: Vec<f64> = (1..=50).map(|k| k as f64 * 4.0 / 60.0 * 1e3).collect();
    let mut lines = vec![(0.05, p_c_hi), (1.0, p_c_lo)];
    let fits: Vec<f64> = runs.iter().filter_map(|r| r.k_beta_fit).collect();
    if !fits.is_empty() {
        lines.push((
            fits.iter().sum::<f64>() / fits.len() as f64,
            0.5 * (p_c_lo + p_c_hi),
        ));
    }
    let mut curves: Vec<Curve> = lines
        .iter()
        .map(|&(kb, p_c)| {
            eq_pfail_curve(
                format!(
                    "eq:pfail Kβ = {kb:.3}, P_c {:.2} kPa ({p_c_label})",
                    p_c / 1e3
                ),
                &rates,
                [p_c, l, alpha, kb],
            )
        })
        .collect();
    curves.push(Curve {
        label: "coupled surrogate P^b_fail".into(),
        points: vec![],
        markers: runs
            .iter()
            .filter(|r| r.failed)
            .map(|r| (r.rate_pa_s * 0.06, r.p_fail_pa / 1e3))
            .collect(),
        markers_only: true,
    });
    write_svg(
        &dir.join("fig_theory.svg"),
        &Chart {
            title: format!("fig:theory, L = {:.0} d", l / 0.01),
            x_label: "rate (kPa/min)".into(),
            y_label: "P^b_fail (kPa)".into(),
            curves,
            hlines: vec![HLine {
                label: format!("P_c = σn − τ/μ, scene μ = {:.3}", scene.file.fault.friction),
                y: first.p_c_pa / 1e3,
            }],
        },
    )
}

/// The coupled DEM–fluid surrogate: injection to failure on the scene's layer (needs
/// [grains]; [coupled] optional). Progress on stderr; Ctrl-C or SIGTERM stops cleanly keeping
/// what was written (and with --checkpoint writes a checkpoint that --resume continues). The
/// model, failure detector and compression: docs/guide/physics.md, "The coupled surrogate".
#[derive(clap::Args, Clone)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Time series CSV (time, P^b, h, ⟨p⟩, P(L/2), slip), written as the run goes.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// One JSON object on stdout (p_fail_pa, failed, simulated_time_s, wall_time_s, steps,
    /// grains, k_beta_fit, …) instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Write fig:dilation, fig:Kbeta and fig:theory SVGs into this folder.
    #[arg(long, value_name = "DIR")]
    pub svg: Option<PathBuf>,
    /// Time-scale compression c ≥ 1 (hold / c, κ × c); overrides [coupled].
    #[arg(long, value_name = "C")]
    pub compression: Option<f64>,
    /// Compressed hold per step (s): c = max(1, t_h / HOLD); overrides [coupled].
    #[arg(long, value_name = "S")]
    pub hold_s: Option<f64>,
    /// The drained limit: pore pressure held uniform at P^b (no drag, the wall carries
    /// σn − P^b). It fails at the packing's own P_c = σn − τ/μ, bracketed by the staircase
    /// (finer: --set injection.step_pa=100), and reports that μ. Each step's ΔP then hits
    /// the whole layer at once; --set injection.protocol=ramp raises P^b continuously at the
    /// mean rate instead, and the P^b at failure is P_c at that loading rate.
    #[arg(long)]
    pub drained: bool,
    /// Wet until the staircase reaches this level, drained from it on (Pa, kPa, or a
    /// fraction of σn: 45kPa, 0.45sn): the P_c of the layer as the wet steps left it, to set
    /// against the fresh packing's (--drained). The JSON's drained_from_pa and
    /// p_c_drained_at_most_pa report it, and p_c_drained_range_pa if a level was held
    /// drained before the failure (else the lower bound is unknown).
    #[arg(
        long,
        value_name = "P",
        conflicts_with = "drained",
        allow_hyphen_values = true
    )]
    pub drain_from: Option<String>,
    /// With --drain-from: from that level's hold on, P^b rises on the mean ramp from the
    /// last wet level instead of by ΔP at once (a sudden drained ΔP can start the runaway
    /// by itself), so every pressure from the last wet level up to the failure was held
    /// drained and P^b at failure is the P_c of the layer as the wet steps left it.
    #[arg(long, requires = "drain_from")]
    pub drain_ramp: bool,
    /// Where prepared packings are cached (shared with bench dem).
    #[arg(long, default_value = "target/faultmargin-bench")]
    pub cache_dir: PathBuf,
    /// Write a checkpoint of the run to FILE when stopped (SIGTERM, SIGINT) and every
    /// --checkpoint-every-s wall seconds; --resume FILE continues it.
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// Wall seconds between checkpoints (with --checkpoint, or --resume).
    #[arg(long, value_name = "S")]
    pub checkpoint_every_s: Option<f64>,
    /// Continue the run checkpointed in FILE, bit for bit as if it had never stopped. Give the
    /// same scene, --set, --rate and run options: a checkpoint of another scene, other options
    /// or another engine build is refused, naming what differs. It checkpoints on to FILE
    /// unless --checkpoint names another.
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
    /// Threads of the run's pool (the same bits on any count; one is fastest on layers of a few
    /// thousand grains, where a step is too short to share).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub threads: usize,
}

pub fn run(a: &SimulateArgs) -> Result<(), Error> {
    let scene = &a.scene.load()?;
    let opts = RunOptions {
        out_csv: a.out.clone(),
        progress: super::progress::enabled(),
        stop: Some(stop_flag()?),
        cache_dir: a.cache_dir.clone(),
        time_compression: a.compression,
        compressed_hold_s: a.hold_s,
        drained: a.drained,
        drain_from_pa: a
            .drain_from
            .as_deref()
            .map(|p| parse_pressure(p).map(|p| p.to_pa(scene.normal_stress_pa())))
            .transpose()?,
        drain_ramp: a.drain_ramp,
        checkpoint: checkpoint_options(a)?,
        resume_from: a.resume.clone(),
        ..RunOptions::default()
    };
    // Compact (or load) the packing on every core first; only the run itself is serial. A
    // resumed run has its packing in the checkpoint.
    if opts.resume_from.is_none() {
        prepare_packing(scene, &opts)?;
    }
    let r = run_on_threads(scene, &opts, a.threads)?;
    if let (true, Some(ck)) = (r.interrupted, &opts.checkpoint) {
        eprintln!(
            "stopped at step {}; resume with --resume {}",
            r.steps,
            ck.path.display()
        );
    }
    if let Some(dir) = &a.svg {
        dilation_svgs(dir, scene.normal_stress_pa(), std::slice::from_ref(&r))?;
        theory_svg(dir, scene, std::slice::from_ref(&r), None)?;
    }
    if a.json {
        output::json_line(&r)?;
    } else {
        print_result(&r);
    }
    Ok(())
}

/// Compacts (or loads from the cache) the scene's packing under the progress line: the first
/// run of a layer spends tens of seconds here before its first step.
pub(crate) fn prepare_packing(scene: &Scene, opts: &RunOptions) -> Result<(), Error> {
    let f = &scene.file.fault;
    let d_m = scene
        .file
        .grains
        .as_ref()
        .map_or(f64::NAN, |g| g.diameter_m);
    let label = format!(
        "preparing the packing of the {:.0} d × {:.0} d layer (cached for the next run)",
        f.length_m / d_m,
        f.thickness_m / d_m
    );
    super::progress::run(&label, || coupled::prepare_packing(scene, opts))?;
    Ok(())
}

/// The checkpoint `simulate` writes: --checkpoint, else the file it resumes from.
fn checkpoint_options(a: &SimulateArgs) -> Result<Option<CheckpointOptions>, Error> {
    if let Some(s) = a.checkpoint_every_s
        && !(s.is_finite() && s > 0.0)
    {
        return Err(Error::Input {
            path: "--checkpoint-every-s".into(),
            message: format!("{s}: must be a number of seconds > 0"),
        });
    }
    let path = a.checkpoint.clone().or_else(|| a.resume.clone());
    if path.is_none() && a.checkpoint_every_s.is_some() {
        return Err(Error::Input {
            path: "--checkpoint-every-s".into(),
            message: "needs --checkpoint FILE (or --resume FILE)".into(),
        });
    }
    Ok(path.map(|path| CheckpointOptions {
        path,
        every_wall_s: a.checkpoint_every_s,
        announce: true,
    }))
}

/// A coupled run on a pool of one thread. The driver steps the DEM one step at a time
/// between fluid updates, and a step of these layers is tens of µs: split over rayon's
/// threads it only adds synchronisation (L = 72 d, 200 kPa/min: 43.1 s on two threads against
/// 24.6 s on one, same bits), and a sweep's runs fill the cores themselves.
pub(crate) fn run_on_one_thread(scene: &Scene, opts: &RunOptions) -> Result<RunResult, Error> {
    run_on_threads(scene, opts, 1)
}

/// A coupled run on a pool of `threads` threads (the same bits on any count).
pub(crate) fn run_on_threads(
    scene: &Scene,
    opts: &RunOptions,
    threads: usize,
) -> Result<RunResult, Error> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Output {
            path: "thread pool".into(),
            message: e.to_string(),
        })?;
    Ok(pool.install(|| coupled::run(scene, opts))?)
}
