//! `faultmargin sweep`: coupled runs at several rates (and packings per rate) in parallel, the
//! spread of P^b_fail per rate, and with `--calibrate-mu` the packing's drained P_c.
//!
//! A sweep is the quick comparison of rates held in memory: its table and figures in one
//! command, nothing kept but what it prints. Runs to keep, resume, extend or send to a cluster
//! are a campaign (`faultmargin campaign`), which shares its job runner
//! (`faultmargin::campaign::run_jobs`).

use super::SceneArgs;
use super::output::{self, Align, Table};
use super::simulate::{dilation_svgs, prepare_packing, run_on_one_thread, stop_flag, theory_svg};
use faultmargin::Error;
use faultmargin::campaign::run_jobs;
use faultmargin::coupled::{RunOptions, RunResult, eq_pfail_pa};
use faultmargin::scene::Scene;
use faultmargin::units::parse_rate_list_pa_s;
use std::path::PathBuf;

/// Coupled runs at several rates (and --seeds packings per rate), in parallel; with the
/// spread of P^b_fail per rate and the fig:dilation, fig:Kbeta, fig:theory SVGs.
#[derive(clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Rates, e.g. 20,40,100,200kPa/min.
    #[arg(long, default_value = "20,40,100,200kPa/min")]
    rates: String,
    /// Packings per rate: seeds grains.seed, grains.seed + 1, …, so each P^b_fail comes
    /// with its spread over packings.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// One JSON object on stdout (the rows and every run) instead of the table.
    #[arg(long)]
    json: bool,
    /// Write fig:dilation, fig:Kbeta and fig:theory SVGs (all runs) into this folder.
    #[arg(long, value_name = "DIR")]
    svg: Option<PathBuf>,
    /// Write each run's time series CSV into this folder.
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,
    /// Time-scale compression c ≥ 1 for every rate (hold / c, κ × c); overrides [coupled].
    #[arg(long, value_name = "C")]
    compression: Option<f64>,
    /// Compressed hold per step (s) for every rate: c = max(1, t_h / HOLD), so slower rates
    /// are compressed more, and more compression lowers P^b_fail (one L = 72 d packing at
    /// 20 kPa/min: 43 against 46 kPa, ramp equivalent 2.4 kPa lower, at c = 150 than at
    /// 15). To compare rates use --compression, one c for all; overrides [coupled].
    #[arg(long, value_name = "S")]
    hold_s: Option<f64>,
    /// Also run each packing drained (pore pressure uniform at P^b; the same staircase at the
    /// slowest rate): it fails at the packing's P_c = σn − τ/μ, and the table bounds each
    /// rate by eq:pfail with that μ (Kβ = 1 and 0.05), within the staircase's resolution ΔP.
    /// (`faultmargin calibrate` on the --json rows gives the effective μ of every rate at once.)
    #[arg(long)]
    calibrate_mu: bool,
    /// Where prepared packings are cached (shared with bench dem).
    #[arg(long, default_value = "target/faultmargin-bench")]
    cache_dir: PathBuf,
}

pub fn run(a: &SweepArgs) -> Result<(), Error> {
    let scene = &a.scene.load()?;
    let rates_pa_s = parse_rate_list_pa_s(&a.rates)?;
    let stop = stop_flag()?;
    let base_seed = scene.file.grains.as_ref().map_or(1, |g| g.seed);
    let mut jobs = Vec::new();
    let slowest = rates_pa_s.iter().copied().fold(f64::INFINITY, f64::min);
    for s in 0..a.seeds.max(1) {
        if a.calibrate_mu {
            jobs.push((slowest, base_seed + s, true));
        }
        for &rate in &rates_pa_s {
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
        prepare_packing(&sc, &opts)?;
    }
    if let Some(d) = &a.out_dir {
        std::fs::create_dir_all(d).map_err(|e| Error::Output {
            path: d.display().to_string(),
            message: e.to_string(),
        })?;
    }
    let workers = rayon::current_num_threads();
    let results: Vec<Result<RunResult, Error>> =
        run_jobs(&jobs, workers, |&(rate, seed, drained)| {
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
            output::json_line(r)?;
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
    let mut headers = vec![
        ("rate (kPa/min)", Align::Right),
        ("seeds", Align::Right),
        ("P^b_fail mean ± sd (kPa)", Align::Right),
        ("ramp-eq (kPa)", Align::Right),
        ("wall sum (s)", Align::Right),
        ("Kβ fit", Align::Right),
        ("K fit (Pa)", Align::Right),
        ("dil. exp.", Align::Right),
        ("failed", Align::Right),
    ];
    if calibration.is_some() {
        headers.push(("eq:pfail band, μ cal. (kPa)", Align::Right));
        headers.push(("inside own packing's band", Align::Right));
    }
    let mut table = Table::new(&headers);
    for &rate in &rates_pa_s {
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
            Some([
                format!("{:.2} – {:.2}", lo / 1e3, hi / 1e3),
                format!("{inside}/{}", rs.len()),
            ])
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
        let mut row = vec![
            format!("{:.0}", rate * 0.06),
            rs.len().to_string(),
            format!("{:.2} ± {:.2}", mean / 1e3, sd / 1e3),
            format!("{:.2}", ramp / 1e3),
            format!("{wall:.1}"),
            mean_of(kb, &|x| format!("{x:.3}")),
            mean_of(k_fit, &|x| format!("{x:.3e}")),
            mean_of(dil, &|x| format!("{x:.2}")),
            format!("{}/{}", rs.iter().filter(|r| r.failed).count(), rs.len()),
        ];
        row.extend(band.into_iter().flatten());
        table.row(row);
    }
    table.print();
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
    pub(crate) fn from_drained(scene: &Scene, drained: &[RunResult]) -> Option<MuCalibration> {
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
