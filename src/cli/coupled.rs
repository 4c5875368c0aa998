//! `faultmargin simulate`, `faultmargin sweep` and `faultmargin bench coupled`: front ends of
//! the coupled DEM–fluid surrogate (`faultmargin::coupled`).

use faultmargin::Error;
use faultmargin::coupled::{self, RunOptions, RunResult, eq_pfail_pa};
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

fn print_result(r: &RunResult) {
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
    println!(
        "  failure threshold: top-wall slip > {:.4e} m; P_c = σn − τ/μ = {:.2} kPa; eq:pfail \
         Kβ=0.05 {:.2} kPa, Kβ=1 {:.2} kPa, fitted {}",
        r.failure_slip_m,
        kpa(r.p_c_pa),
        kpa(r.eq_pfail_kbeta_0_05_pa),
        kpa(r.eq_pfail_kbeta_1_pa),
        r.eq_pfail_fit_pa
            .map_or("–".to_string(), |p| format!("{:.2} kPa", kpa(p)))
    );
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
    println!(
        "  step  P^b kPa   h_eq m        ⟨p⟩ kPa   ζ_h s      ζ_p s      K Pa        Kβ      Δh/h0"
    );
    for s in &r.steps_summary {
        let o = |v: Option<f64>, p: usize| v.map_or("–".to_string(), |x| format!("{x:.p$e}"));
        println!(
            "  {:4}  {:7.2}  {:.7}  {:8.3}  {:>9}  {:>9}  {:>10}  {:>7}  {:.3e}{}",
            s.index,
            kpa(s.boundary_pa),
            s.h_eq_m,
            kpa(s.p_mean_eq_pa),
            o(s.zeta_h_s, 2),
            o(s.zeta_p_s, 2),
            o(s.k_pa, 3),
            s.k_beta.map_or("–".to_string(), |x| format!("{x:.3}")),
            s.dilation,
            if s.complete { "" } else { "  (incomplete)" }
        );
    }
}

/// Writes fig:dilation B and fig:Kbeta for a set of runs.
fn dilation_svgs(dir: &Path, sigma_n_pa: f64, runs: &[RunResult]) -> Result<(), Error> {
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
fn theory_svg(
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

/// `faultmargin simulate`'s options (the scene comes separately).
#[derive(clap::Args, Clone)]
pub struct SimulateArgs {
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
    #[arg(long, value_name = "P", conflicts_with = "drained")]
    pub drain_from: Option<String>,
    /// With --drain-from: from that level's hold on, P^b rises on the mean ramp from the
    /// last wet level instead of by ΔP at once (a sudden drained ΔP can start the runaway
    /// by itself), so every pressure from the last wet level up to the failure was held
    /// drained and P^b at failure is the P_c of the layer as the wet steps left it.
    #[arg(long, requires = "drain_from")]
    pub drain_ramp: bool,
    /// No progress line on stderr (for logs and CI).
    #[arg(long)]
    pub no_progress: bool,
    /// Where prepared packings are cached (shared with bench dem).
    #[arg(long, default_value = "target/faultmargin-bench")]
    pub cache_dir: PathBuf,
}

pub fn simulate(scene: &Scene, a: &SimulateArgs) -> Result<(), Error> {
    let opts = RunOptions {
        out_csv: a.out.clone(),
        progress: !a.no_progress,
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
        ..RunOptions::default()
    };
    // Compact (or load) the packing on every core first; only the run itself is serial.
    coupled::prepare_packing(scene, &opts)?;
    let r = run_on_one_thread(scene, &opts)?;
    if let Some(dir) = &a.svg {
        dilation_svgs(dir, scene.normal_stress_pa(), std::slice::from_ref(&r))?;
        theory_svg(dir, scene, std::slice::from_ref(&r), None)?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&r).expect("plain data serialises")
        );
    } else {
        print_result(&r);
    }
    Ok(())
}

pub struct SweepArgs {
    pub rates_pa_s: Vec<f64>,
    pub seeds: u64,
    pub json: bool,
    pub svg: Option<PathBuf>,
    pub out_dir: Option<PathBuf>,
    pub compression: Option<f64>,
    pub hold_s: Option<f64>,
    pub cache_dir: PathBuf,
    /// Also run each packing drained (the same staircase at the slowest rate) to measure its
    /// P_c = σn − τ/μ, and bound the wet runs by eq:pfail with that μ.
    pub calibrate_mu: bool,
}

/// A coupled run on a pool of one thread. The driver steps the DEM one step at a time
/// between fluid updates, and a step of these layers is tens of µs: split over rayon's
/// threads it only adds synchronisation (L = 72 d, 200 kPa/min: 43.1 s on two threads against
/// 24.6 s on one, same bits), and a sweep's runs fill the cores themselves.
fn run_on_one_thread(scene: &Scene, opts: &RunOptions) -> Result<RunResult, Error> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::Output {
            path: "thread pool".into(),
            message: e.to_string(),
        })?;
    Ok(pool.install(|| coupled::run(scene, opts))?)
}

/// `run(job)` for every job, at most as many at once as the global pool has threads (the
/// cores, or `RAYON_NUM_THREADS`), each on its own thread; results in job order. Not
/// `par_iter`: a rayon worker blocked in another pool's `install` goes on taking jobs, so
/// every run of a sweep would start at once and each run's wall time would mean nothing.
fn run_jobs<J: Sync, R: Send>(jobs: &[J], run: impl Fn(&J) -> R + Sync) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = rayon::current_num_threads().clamp(1, jobs.len().max(1));
    let mut done: Vec<(usize, R)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(job) = jobs.get(k) else { break };
                        mine.push((k, run(job)));
                    }
                    mine
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    done.sort_by_key(|(k, _)| *k);
    done.into_iter().map(|(_, r)| r).collect()
}

pub fn sweep(scene: &Scene, a: &SweepArgs) -> Result<(), Error> {
    let stop = stop_flag()?;
    let base_seed = scene.file.grains.as_ref().map_or(1, |g| g.seed);
    let mut jobs = Vec::new();
    let slowest = a.rates_pa_s.iter().copied().fold(f64::INFINITY, f64::min);
    for s in 0..a.seeds.max(1) {
        if a.calibrate_mu {
            jobs.push((slowest, base_seed + s, true));
        }
        for &rate in &a.rates_pa_s {
            jobs.push((rate, base_seed + s, false));
        }
    }
    // Prepare each seed's packing once, before the parallel runs race to compact it.
    for s in 0..a.seeds.max(1) {
        let sc = scene.with_overrides(&[&format!("grains.seed={}", base_seed + s)])?;
        let opts = RunOptions {
            cache_dir: a.cache_dir.clone(),
            ..RunOptions::default()
        };
        coupled::prepare_packing(&sc, &opts)?;
    }
    if let Some(d) = &a.out_dir {
        std::fs::create_dir_all(d).map_err(|e| Error::Output {
            path: d.display().to_string(),
            message: e.to_string(),
        })?;
    }
    let results: Vec<Result<RunResult, Error>> = run_jobs(&jobs, |&(rate, seed, drained)| {
        let sc = scene
            .with_overrides(&[&format!("grains.seed={seed}")])?
            .with_rate(rate)?;
        let kind = if drained { "drained_" } else { "" };
        let opts = RunOptions {
            out_csv: a.out_dir.as_ref().map(|d| {
                d.join(format!(
                    "run_{kind}{:.0}kPa_min_seed{seed}.csv",
                    rate * 0.06
                ))
            }),
            drained,
            progress: false,
            stop: Some(stop.clone()),
            cache_dir: a.cache_dir.clone(),
            time_compression: a.compression,
            compressed_hold_s: a.hold_s,
            ..RunOptions::default()
        };
        let r = run_on_one_thread(&sc, &opts)?;
        eprintln!(
            "[sweep] {}{:.0} kPa/min seed {seed}: {} at {:.2} kPa in {:.1} s wall",
            if drained { "drained " } else { "" },
            rate * 0.06,
            if r.failed { "failed" } else { "no failure" },
            r.p_fail_pa / 1e3,
            r.wall_time_s
        );
        Ok(r)
    });
    let mut runs = Vec::new();
    for r in results {
        runs.push(r?);
    }
    let (drained, runs): (Vec<RunResult>, Vec<RunResult>) =
        runs.into_iter().partition(|r| r.drained);
    // The widest bracket over the packings (for the figure), and each packing's own (for the
    // table: a wet run is judged against the drained run on its packing).
    let calibration = MuCalibration::from_drained(scene, &drained);
    let own_calibration = |seed: u64| {
        let mine: Vec<RunResult> = drained
            .iter()
            .filter(|r| r.packing_seed == seed)
            .cloned()
            .collect();
        MuCalibration::from_drained(scene, &mine)
    };
    if let Some(dir) = &a.svg {
        dilation_svgs(dir, scene.normal_stress_pa(), &runs)?;
        theory_svg(dir, scene, &runs, calibration.as_ref())?;
    }
    if a.json {
        for r in drained.iter().chain(&runs) {
            println!(
                "{}",
                serde_json::to_string(r).expect("plain data serialises")
            );
        }
        return Ok(());
    }
    if let Some(c) = &calibration {
        println!(
            "drained (P_c of the packing{}): P_c in ({:.2}, {:.2}] kPa, μ in ({:.4}, {:.4}]; the \
             scene's μ = {:.3} gives P_c = {:.2} kPa",
            if drained.len() > 1 {
                "s, widest bracket"
            } else {
                ""
            },
            c.p_c_pa[0] / 1e3,
            c.p_c_pa[1] / 1e3,
            c.friction[0],
            c.friction[1],
            scene.file.fault.friction,
            scene.threshold_pa() / 1e3
        );
        if drained.len() > 1 {
            for r in &drained {
                if let Some([lo, hi]) = r.p_c_drained_range_pa {
                    println!(
                        "  packing seed {}: P_c in ({:.2}, {:.2}] kPa",
                        r.packing_seed,
                        lo / 1e3,
                        hi / 1e3
                    );
                }
            }
        }
    } else if a.calibrate_mu {
        println!("drained run did not fail: no calibrated μ");
    }
    println!(
        "rate kPa/min  seeds  P^b_fail kPa (mean ± sd)  ramp-eq kPa  wall s (sum)  Kβ fit  K fit Pa    dil. exp.  failed{}",
        if calibration.is_some() {
            "  eq:pfail band (μ cal.) kPa  inside own packing's band"
        } else {
            ""
        }
    );
    for &rate in &a.rates_pa_s {
        let rs: Vec<&RunResult> = runs.iter().filter(|r| r.rate_pa_s == rate).collect();
        let n = rs.len() as f64;
        let mean = rs.iter().map(|r| r.p_fail_pa).sum::<f64>() / n;
        let sd = (rs.iter().map(|r| (r.p_fail_pa - mean).powi(2)).sum::<f64>()
            / (n - 1.0).max(1.0))
        .sqrt();
        let ramp = rs.iter().map(|r| r.p_fail_ramp_pa).sum::<f64>() / n;
        let wall: f64 = rs.iter().map(|r| r.wall_time_s).sum();
        let kb: Vec<f64> = rs.iter().filter_map(|r| r.k_beta_fit).collect();
        let band = calibration.as_ref().and_then(|c| {
            let r0 = rs.first()?;
            let l = scene.file.fault.length_m;
            let [lo, hi] = c.band_pa(l, rate, r0.diffusivity_m2_s);
            // A wet run failing at level L failed somewhere in (L − ΔP, L]: inside its packing's
            // band if that interval meets it.
            let step = scene.step_pa();
            let inside = rs
                .iter()
                .filter(|r| {
                    own_calibration(r.packing_seed).is_some_and(|own| {
                        let [lo, hi] = own.band_pa(l, rate, r.diffusivity_m2_s);
                        r.failed && r.p_fail_pa >= lo && r.p_fail_pa - step <= hi
                    })
                })
                .count();
            Some(format!(
                "  {:8.2} – {:8.2}          {inside}/{}",
                lo / 1e3,
                hi / 1e3,
                rs.len()
            ))
        });
        let mean_of = |v: Vec<f64>, fmt: &dyn Fn(f64) -> String| {
            if v.is_empty() {
                "–".to_string()
            } else {
                fmt(v.iter().sum::<f64>() / v.len() as f64)
            }
        };
        let k_fit = rs.iter().filter_map(|r| r.k_fit_pa).collect();
        let dil = rs.iter().filter_map(|r| r.dilation_exponent).collect();
        println!(
            "{:12.0}  {:5}  {:8.2} ± {:5.2}           {:8.2}     {:8.1}  {:>6}  {:>10}  {:>9}  {}/{}{}",
            rate * 0.06,
            rs.len(),
            mean / 1e3,
            sd / 1e3,
            ramp / 1e3,
            wall,
            mean_of(kb, &|x| format!("{x:.3}")),
            mean_of(k_fit, &|x| format!("{x:.3e}")),
            mean_of(dil, &|x| format!("{x:.2}")),
            rs.iter().filter(|r| r.failed).count(),
            rs.len(),
            band.unwrap_or_default()
        );
    }
    Ok(())
}

/// The packing's P_c from drained runs: every failed drained run brackets it between the
/// level below its failure and that level; with several packings, the widest bracket.
pub struct MuCalibration {
    /// (lowest, highest) P_c consistent with the drained runs (Pa).
    pub p_c_pa: [f64; 2],
    /// μ = τ/(σn − P_c) at those two ends (–).
    pub friction: [f64; 2],
}

impl MuCalibration {
    fn from_drained(scene: &Scene, drained: &[RunResult]) -> Option<MuCalibration> {
        let ranges: Vec<[f64; 2]> = drained
            .iter()
            .filter_map(|r| r.p_c_drained_range_pa)
            .collect();
        if ranges.is_empty() {
            return None;
        }
        let lo = ranges.iter().map(|r| r[0]).fold(f64::INFINITY, f64::min);
        let hi = ranges
            .iter()
            .map(|r| r[1])
            .fold(f64::NEG_INFINITY, f64::max);
        let f = &scene.file.fault;
        let mu = |p: f64| f.shear_stress_pa / (f.normal_stress_pa - p);
        Some(MuCalibration {
            p_c_pa: [lo, hi],
            friction: [mu(lo), mu(hi)],
        })
    }

    /// The eq:pfail band at a rate: from the Kβ = 1 line on the lowest P_c the drained runs allow
    /// to the Kβ = 0.05 line on the highest (the paper's bounding Kβ; Pa).
    pub fn band_pa(&self, length_m: f64, rate_pa_s: f64, alpha_m2_s: f64) -> [f64; 2] {
        [
            eq_pfail_pa(self.p_c_pa[0], length_m, rate_pa_s, alpha_m2_s, 1.0),
            eq_pfail_pa(self.p_c_pa[1], length_m, rate_pa_s, alpha_m2_s, 0.05),
        ]
    }
}

/// `bench coupled`: the pre-stressed layer, fluid on against dry, particle-steps per second.
pub fn bench(scene: &Scene, steps: u64, cache_dir: &Path, json: bool) -> Result<(), Error> {
    let mut rows = Vec::new();
    for fluid in [false, true] {
        let opts = RunOptions {
            cache_dir: cache_dir.to_path_buf(),
            fluid,
            max_steps: Some(steps),
            ..RunOptions::default()
        };
        let r = run_on_one_thread(scene, &opts)?;
        let per_cpu = r
            .cpu_time_s
            .filter(|&c| c > 0.0)
            .map(|c| r.steps as f64 * r.grains as f64 / c);
        rows.push(serde_json::json!({
            "case": if fluid { "coupled (fluid on)" } else { "dry DEM" },
            "threads": 1,
            "grains": r.grains,
            "steps": r.steps,
            "fluid_every_steps": r.fluid_every_steps,
            "fluid_cells": r.fluid_cells,
            "wall_s": r.wall_time_s,
            "particle_steps_per_s_per_core": r.particle_steps_per_s,
            "particle_steps_per_cpu_s": per_cpu,
        }));
    }
    if json {
        for r in &rows {
            println!("{r}");
        }
    } else {
        println!("case                  grains   steps   wall s   p-steps/s/core   p-steps/CPU-s");
        for r in &rows {
            println!(
                "{:20}  {:6}  {:6}  {:7.2}   {:.4e}       {}",
                r["case"].as_str().unwrap_or(""),
                r["grains"],
                r["steps"],
                r["wall_s"].as_f64().unwrap_or(0.0),
                r["particle_steps_per_s_per_core"].as_f64().unwrap_or(0.0),
                r["particle_steps_per_cpu_s"]
                    .as_f64()
                    .map_or("–".to_string(), |v| format!("{v:.4e}"))
            );
        }
        println!(
            "(lineage Fortran code, fluid on: ~8e6 particle-steps per CPU-second, as stated in issue 5)"
        );
    }
    Ok(())
}
