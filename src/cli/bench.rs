//! `faultmargin bench …`: the benchmarks' front ends: speed against error of the rungs
//! (`faultmargin::bench`), planning, the DEM and the coupled surrogate, the audit log, and with
//! the `ros` feature the live node.

use super::SceneArgs;
use super::output::{self, Align, Table};
use super::simulate::run_on_one_thread;
use clap::Subcommand;
use faultmargin::Error;
use faultmargin::bench::speed_error;
use faultmargin::coupled::RunOptions;
use faultmargin::dem::bench::{BenchOptions, BenchReport, bench_dem};
use faultmargin::plot::write_svg;
use faultmargin::scene::Scene;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Coupled DEM–fluid speed: particle-steps per second per core on the scene's pre-stressed
    /// layer with the fluid on, beside the dry DEM on the same layer (1 thread).
    Coupled {
        #[command(flatten)]
        scene: SceneArgs,
        /// Timed DEM steps per figure (the fluid is solved every coupled.fluid_every_steps of them).
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
        /// One JSON row per figure (dry, fluid on) instead of the table.
        #[arg(long)]
        json: bool,
        /// Where prepared packings are cached (shared with bench dem).
        #[arg(long, default_value = "target/faultmargin-bench")]
        cache_dir: PathBuf,
    },
    #[command(flatten)]
    Audit(super::audit::BenchCommand),
    /// Planning speed: one schedule on the paper scenes (level-bound strategies, analytic) and
    /// with the cyclic option (judged by the fd rung); median and max over --repeats.
    Plan {
        /// Plans timed per case (median and max reported).
        #[arg(long, default_value_t = 200)]
        repeats: usize,
        /// One JSON row per case instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Every rung and setting on the paper scenes (3 lengths × 4 rates) and hard cases against a
    /// converged reference: median time per forecast, max and median relative error of P^b_fail,
    /// whether the bound held; and a forecast on a 10⁵-sample measured history.
    SpeedVsError {
        /// One JSON row per rung, setting and case instead of the table.
        #[arg(long)]
        json: bool,
        /// Write the Pareto chart (log time against log error) as SVG.
        #[arg(long, value_name = "FILE")]
        svg: Option<PathBuf>,
        /// One case, the two coarsest fd settings and a 10³-sample history: seconds instead of
        /// minutes, to check the benchmark runs (its figures are not the published record's).
        #[arg(long)]
        quick: bool,
    },
    #[cfg(feature = "ros")]
    Node(super::node::BenchNodeArgs),
    #[cfg(feature = "ros")]
    LongRun(super::node::LongRunArgs),
    /// DEM speed: particle-steps per second per core on the prepared L = 72 d and L = 384 d
    /// layers (thickness from the scene) on 1, 2 and all cores, with the mean coordination number,
    /// and the same packing through LAMMPS (benches/peers/lammps.sh) when `lmp` is installed,
    /// on one process and on as many MPI processes as threads (with `mpirun`). Prepared
    /// packings are cached under --cache-dir.
    Dem {
        #[command(flatten)]
        scene: SceneArgs,
        /// One JSON row per case, engine and thread count.
        #[arg(long)]
        json: bool,
        /// Timed steps per run.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Timed runs per figure (the median is reported). The repeats interleave LAMMPS and
        /// the thread counts, and each ratio is the median of the ratios within a repeat.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Layer lengths in mean grain diameters.
        #[arg(long, value_delimiter = ',', default_value = "72,384")]
        lengths_d: Vec<f64>,
        /// Thread counts (each at least 1; LAMMPS runs on as many MPI processes) [default: 1, 2
        /// and the machine's core count].
        #[arg(long, value_delimiter = ',',
              value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        threads: Option<Vec<usize>>,
        /// Do not run the LAMMPS peer.
        #[arg(long)]
        no_lammps: bool,
        /// Where prepared packings and LAMMPS data files are kept.
        #[arg(long, default_value = "target/faultmargin-bench")]
        cache_dir: PathBuf,
    },
}

pub fn run(which: BenchCommand) -> Result<(), Error> {
    match which {
        BenchCommand::Audit(command) => {
            super::progress::run("bench audit", || super::audit::bench(command))
        }
        BenchCommand::Coupled {
            scene,
            steps,
            json,
            cache_dir,
        } => {
            let scene = scene.load()?;
            super::progress::run("bench coupled", || coupled(&scene, steps, &cache_dir, json))
        }
        BenchCommand::Plan { repeats, json } => {
            super::progress::run("bench plan", || plan(repeats, json))
        }
        BenchCommand::Dem {
            scene,
            json,
            steps,
            repeats,
            lengths_d,
            threads,
            no_lammps,
            cache_dir,
        } => {
            let opts = BenchOptions {
                lengths_d,
                threads: threads.unwrap_or_else(faultmargin::dem::bench::default_thread_counts),
                steps,
                repeats,
                cache_dir,
                lammps_script: (!no_lammps).then(|| PathBuf::from("benches/peers/lammps.sh")),
                ..BenchOptions::default()
            };
            let scene = scene.load()?;
            super::progress::run("bench dem (the first run prepares the packings)", || {
                dem(&scene, &opts, json)
            })
        }
        BenchCommand::SpeedVsError { json, svg, quick } => {
            let size = if quick {
                speed_error::Size::Quick
            } else {
                speed_error::Size::Full
            };
            speed_vs_error(size, json, svg.as_deref())
        }
        #[cfg(feature = "ros")]
        BenchCommand::Node(a) => super::node::bench_node(&a),
        #[cfg(feature = "ros")]
        BenchCommand::LongRun(a) => super::node::bench_long_run(&a),
    }
}

fn speed_vs_error(size: speed_error::Size, json: bool, svg: Option<&Path>) -> Result<(), Error> {
    if size == speed_error::Size::Full {
        eprintln!("speed against error: every rung and setting on 16 cases (progress on stderr)");
    } else {
        eprintln!(
            "speed against error, quick: one case, the coarser settings (progress on stderr)"
        );
    }
    let report = speed_error::run(size, |line| eprintln!("{line}"))?;
    if let Some(path) = svg {
        write_svg(path, &speed_error::chart(&report))?;
        eprintln!("wrote {}", path.display());
    }
    if json {
        return output::json(&report);
    }
    let mut table = Table::new(&[
        ("rung", Align::Left),
        ("setting", Align::Left),
        ("protocol", Align::Left),
        ("cases", Align::Right),
        ("median time / forecast", Align::Right),
        ("max rel. err. t_s", Align::Right),
        ("median rel. err. t_s", Align::Right),
        ("max rel. err. P^b_fail", Align::Right),
        ("bounds held", Align::Right),
        ("L384: time", Align::Right),
        ("L384: max rel. err. t_s", Align::Right),
    ]);
    for r in &report.rows {
        table.row(vec![
            r.rung.to_string(),
            r.setting.to_string(),
            r.protocol.to_string(),
            r.cases.to_string(),
            human_time(r.median_time_s),
            format!("{:.1e}", r.max_rel_error_t),
            format!("{:.1e}", r.median_rel_error_t),
            format!("{:.1e}", r.max_rel_error),
            format!("{}/{}", r.bound_held, r.cases),
            human_time(r.l384_median_time_s),
            format!("{:.1e}", r.l384_max_rel_error_t),
        ]);
    }
    table.print_markdown();
    let h = &report.long_history;
    println!();
    println!(
        "forecast on a measured history of {} samples ({:.0} s at 100 Hz, noisy staircase): \
         median {} per forecast ({} rung, bound {:.1} Pa); parsing the CSV took {}",
        h.samples,
        h.history_s,
        human_time(h.median_forecast_time_s),
        h.model,
        h.error_bound_pa,
        human_time(h.parse_time_s)
    );
    println!("benchmark wall time: {:.1} s", report.wall_time_s);
    Ok(())
}

fn human_time(s: f64) -> String {
    if !s.is_finite() {
        "–".into()
    } else if s < 1e-6 {
        format!("{:.0} ns", s * 1e9)
    } else if s < 1e-3 {
        format!("{:.2} µs", s * 1e6)
    } else if s < 1.0 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.2} s")
    }
}

#[derive(serde::Serialize)]
struct PlanBenchRow {
    scene: String,
    case: String,
    strategy: String,
    judged_by: String,
    feasible: bool,
    repeats: usize,
    median_s: f64,
    max_s: f64,
}

/// `faultmargin bench plan`: wall time of one `planner::plan` call.
fn plan(repeats: usize, json: bool) -> Result<(), Error> {
    use faultmargin::planner::{Constraints, plan};
    use faultmargin::scene::Scene;
    let repeats = repeats.max(1);
    let mut rows = Vec::new();
    for (name, toml) in [
        ("paper_L72", include_str!("../../configs/paper_L72.toml")),
        ("paper_L192", include_str!("../../configs/paper_L192.toml")),
        ("paper_L384", include_str!("../../configs/paper_L384.toml")),
    ] {
        let scene = Scene::from_toml_str(toml, name, &[])?;
        let sn = scene.normal_stress_pa();
        let mut cases = Vec::new();
        let c = Constraints::for_scene(&scene, 0.3 * sn);
        cases.push(("to 0.3 σn, hold safe (analytic)", c.clone()));
        let mut c2 = Constraints::for_scene(&scene, 0.27 * sn);
        c2.envelope.max_pressure_pa = 0.3 * sn;
        cases.push(("to 0.27 σn (analytic)", c2));
        let mut c3 = c.clone();
        c3.hold_safe_forever = false;
        c3.envelope.max_rate_pa_s = 200e3 / 60.0;
        cases.push(("to 0.3 σn, cyclic allowed, 200 kPa/min (fd)", c3));
        for (case, c) in cases {
            let mut times = Vec::with_capacity(repeats);
            let mut last = None;
            for _ in 0..repeats {
                let started = std::time::Instant::now();
                let p = plan(&scene, None, &c)?;
                times.push(started.elapsed().as_secs_f64());
                last = Some(p);
            }
            times.sort_by(f64::total_cmp);
            let p = last.expect("repeats ≥ 1");
            rows.push(PlanBenchRow {
                scene: name.into(),
                case: case.into(),
                strategy: p.strategy.name().into(),
                judged_by: p.judged_by.clone(),
                feasible: p.feasible,
                repeats,
                median_s: times[times.len() / 2],
                max_s: times[times.len() - 1],
            });
        }
    }
    if json {
        return output::json(&rows);
    }
    let mut table = Table::new(&[
        ("scene", Align::Left),
        ("case", Align::Left),
        ("chosen", Align::Left),
        ("judged by", Align::Left),
        ("feasible", Align::Left),
        ("median / plan", Align::Right),
        ("max / plan", Align::Right),
    ]);
    for r in &rows {
        table.row(vec![
            r.scene.clone(),
            r.case.clone(),
            r.strategy.clone(),
            r.judged_by.clone(),
            r.feasible.to_string(),
            human_time(r.median_s),
            human_time(r.max_s),
        ]);
    }
    table.print_markdown();
    println!("({} plans per row, release build)", repeats);
    Ok(())
}

/// `bench coupled`: the pre-stressed layer, fluid on against dry, particle-steps per second.
fn coupled(scene: &Scene, steps: u64, cache_dir: &Path, json: bool) -> Result<(), Error> {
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
            output::json_line(r)?;
        }
    } else {
        let mut table = Table::new(&[
            ("case", Align::Left),
            ("grains", Align::Right),
            ("steps", Align::Right),
            ("wall (s)", Align::Right),
            ("p-steps/s/core", Align::Right),
            ("p-steps/CPU-s", Align::Right),
        ]);
        for r in &rows {
            table.row(vec![
                r["case"].as_str().unwrap_or("").to_string(),
                r["grains"].to_string(),
                r["steps"].to_string(),
                format!("{:.2}", r["wall_s"].as_f64().unwrap_or(0.0)),
                format!(
                    "{:.4e}",
                    r["particle_steps_per_s_per_core"].as_f64().unwrap_or(0.0)
                ),
                output::opt(r["particle_steps_per_cpu_s"].as_f64(), |v| {
                    format!("{v:.4e}")
                }),
            ]);
        }
        table.print();
        println!(
            "(lineage Fortran code, fluid on: ~8e6 particle-steps per CPU-second, as published for that code)"
        );
    }
    Ok(())
}

/// `bench dem`: one row per case, engine and thread count, and the notes under them.
fn dem(scene: &Scene, opts: &BenchOptions, json: bool) -> Result<(), Error> {
    let report = bench_dem(scene, opts)?;
    if json {
        for row in &report.rows {
            output::json_line(row)?;
        }
        if let Some(note) = &report.lammps_note {
            eprintln!("LAMMPS: {note}");
        }
        return Ok(());
    }
    println!(
        "DEM bench: dt = {:.4e} s, {} timed steps, median of {} interleaved repeats (ratios: median of the ratios within a repeat)",
        report.dt_s, opts.steps, opts.repeats
    );
    println!(
        "  host: {}, DEM loops {}",
        report.host_cpu, report.dem_vector_width
    );
    for (case, r) in &report.packings {
        println!(
            "  packing {case}: thickness {:.4} m, porosity {:.4}, coordination {:.3}, at rest after compaction: {} ({} compaction steps)",
            r.thickness_m, r.porosity, r.mean_coordination, r.settled, r.steps
        );
    }
    println!();
    dem_table(&report).print();
    println!(
        "(per core = rate / threads (LAMMPS: MPI processes), wall clock; ×LAMMPS = per core over \
         LAMMPS's on one process; ×L(n) = rate over LAMMPS's on as many processes as threads, \
         i.e. on the same cores; per CPU-s = rate / CPU seconds used per wall \
         second, i.e. with the time other processes took on a shared machine removed; \
         ceiling = the slowest of n one-thread copies run at once, over one copy alone: the \
         efficiency this machine allows a split with no hand-overs between cores; of ceil. = \
         par. eff. / ceiling within a repeat, median over the repeats)"
    );
    let checked: Vec<String> = report
        .rows
        .iter()
        .filter(|r| r.threads > 1)
        .filter_map(|r| {
            r.same_bits_as_one_thread.map(|same| {
                let verdict = if same { "same bits" } else { "DIFFERENT bits" };
                format!("{} on {} threads: {verdict}", r.case, r.threads)
            })
        })
        .collect();
    if !checked.is_empty() {
        println!("end state against one thread: {}", checked.join("; "));
    }
    for r in &report.rows {
        match (&r.repeat_parallel_efficiency, &r.repeat_core_round_trip_ns) {
            (Some(effs), Some(trips)) => {
                let each: Vec<String> = effs
                    .iter()
                    .zip(trips)
                    .map(|(e, t)| format!("{:.0} % at {t:.0} ns", 100.0 * e))
                    .collect();
                println!(
                    "{} on {} threads, each repeat's efficiency at the round trip of a cache line between its two CPUs: {}",
                    r.case,
                    r.threads,
                    each.join(", ")
                );
            }
            // No one-thread row to take an efficiency against (`--threads 2`).
            (None, Some(trips)) => {
                let each: Vec<String> = trips.iter().map(|t| format!("{t:.0} ns")).collect();
                println!(
                    "{} on {} threads, each repeat's round trip of a cache line between its two CPUs: {}",
                    r.case,
                    r.threads,
                    each.join(", ")
                );
            }
            _ => {}
        }
    }
    if let Some(note) = &report.lammps_note {
        println!("\nLAMMPS: {note}");
    }
    Ok(())
}

fn dem_table(report: &BenchReport) -> Table {
    let mut table = Table::new(&[
        ("engine", Align::Left),
        ("case", Align::Left),
        ("threads", Align::Right),
        ("grains", Align::Right),
        ("p-steps/s", Align::Right),
        ("p-steps/s/core", Align::Right),
        ("Z", Align::Right),
        ("par.eff.", Align::Right),
        ("×LAMMPS", Align::Right),
        ("×L(n)", Align::Right),
        ("p-steps/CPU-s", Align::Right),
        ("×LAMMPS", Align::Right),
        ("ceiling", Align::Right),
        ("of ceil.", Align::Right),
    ]);
    let percent = |x: f64| format!("{:.0} %", 100.0 * x);
    let ratio = |x: f64| format!("{x:.2}");
    for r in &report.rows {
        table.row(vec![
            r.engine.to_string(),
            r.case.to_string(),
            r.threads.to_string(),
            r.grains.to_string(),
            format!("{:.4e}", r.particle_steps_per_s),
            format!("{:.4e}", r.particle_steps_per_s_per_core),
            format!("{:.3}", r.mean_coordination),
            output::opt(r.parallel_efficiency, percent),
            output::opt(r.ratio_to_lammps_per_core, ratio),
            output::opt(r.ratio_to_lammps_same_count, ratio),
            output::opt(r.particle_steps_per_cpu_s, |x| format!("{x:.4e}")),
            output::opt(r.ratio_to_lammps_per_cpu_s, ratio),
            output::opt(r.host_ceiling, percent),
            output::opt(r.efficiency_of_ceiling, percent),
        ]);
    }
    table
}
