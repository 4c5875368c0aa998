//! The `faultmargin` command line: a thin clap front over the library. Each subcommand is one
//! operator task; errors become one message on stderr and an exit code (2 = bad input,
//! 1 = a model could not answer or an output could not be written).

mod cli;

use clap::{Args, Parser, Subcommand};
use faultmargin::dem::bench::{BenchOptions, bench_dem};
use faultmargin::model::profile::Profile;
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::{FailurePrediction, ModelError, Problem, RungKind, rung};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::ros::bench::{self, Percentiles};
use faultmargin::ros::node::{NodeConfig, NodeError, run_node};
use faultmargin::ros::settings::{DEFAULT_NODE_TOML, NodeSettings};
use faultmargin::ros::source::run_demo_source;
use faultmargin::scene::{Override, ProtocolKind, Scene, SceneError};
use faultmargin::units::{parse_pressure, parse_rate_list_pa_s, parse_rate_pa_s};
use faultmargin::{Error, model};
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

mod audit_cli;

const PHYSICS: &str = "\
Physics (Sarma, Parez, Toussaint & Aharonov): fluid enters a gouge layer of length L at both ends
at the boundary pressure P^b(t). The depth-averaged excess pore pressure obeys
    ∂P/∂t = α ∂²P/∂x² − Ṗ^b/(Kβ)            (diffusion with a dilative sink)
so the centre x = L/2 lags the boundary. The fault fails as a whole when the centre reaches the
Mohr–Coulomb threshold P_c = σn − τ/μ. For a ramp at rate Ṗ^b, to first order
    P^b_fail = P_c + L² Ṗ^b (1 + 1/(Kβ)) / (8α)       (eq:pfail)
faster injection fails at a higher boundary pressure, but sooner. The margin P_c − min_x P (Pa)
says how far the fault is from failure now; positive is stable.
Pressures are excess over the scene's hydrostatic reference, in Pa. With no --scene the built-in
L = 384 d paper scene is used.";

#[derive(Parser)]
#[command(name = "faultmargin", version, about = "Forecasts the failure margin of a fluid-injected fault", long_about = PHYSICS)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Clone)]
struct SceneArgs {
    /// Scene file (TOML, see configs/). Default: the built-in L = 384 d paper scene.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Override a scene key, repeatable: --set fault.friction=0.3 --set packing.k_beta=0.2
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Mean injection rate ΔP/t_h: Pa/s, or with units: 40kPa/min, 0.5kPa/s. Overrides the scene.
    #[arg(long, value_name = "RATE")]
    rate: Option<String>,
}

#[derive(Subcommand)]
enum Command {
    /// The coupled DEM–fluid surrogate: injection to failure on the scene's layer (needs
    /// [grains]; [coupled] optional). Progress on stderr; Ctrl-C stops cleanly keeping what was
    /// written. See src/coupled/mod.rs for the model, failure detector and compression.
    Simulate {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        args: cli::coupled::SimulateArgs,
    },
    /// Coupled runs at several rates (and --seeds packings per rate), in parallel; with the
    /// spread of P^b_fail per rate and the fig:dilation, fig:Kbeta, fig:theory SVGs.
    Sweep {
        #[command(flatten)]
        scene: SceneArgs,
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
    },
    /// The effective P_c (μ) and Kβ of eq:pfail from coupled runs already made: per packing
    /// and compression, the range of P_c = σn − τ/μ for which eq:pfail's band (Kβ 0.05 … 1)
    /// holds every rate at once (or how far apart the rates' demands are when none does), the
    /// least-squares Kβ, and the packing's drained P_c where a drained run is among the rows.
    ///
    ///   faultmargin calibrate --scene configs/paper_L72.toml docs/coupled_L72_c1_seed2.jsonl
    ///
    /// (--rate is not used: each row carries its own.)
    Calibrate {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        args: cli::calibrate::CalibrateArgs,
    },
    /// Failure boundary pressure P^b_fail and failure time t_s, with each rung's error bound.
    ///
    /// Without --model every rung of the ladder answers and the rung that is exact for the
    /// scene's protocol (staircase or ramp) gives the headline figure.
    Pfail {
        #[command(flatten)]
        scene: SceneArgs,
        /// One rung: closed-form (eq:pfail), porosity (eq:pfail_phi), full (eq:pfail_full),
        /// series (eq:P_series, exact ramp), staircase (exact stepwise protocol), fd (finite
        /// differences under the scene's protocol, error estimated by grid refinement).
        #[arg(long, value_enum)]
        model: Option<RungKind>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Sweep these rates, e.g. 20,40,100,200kPa/min (the paper's fig:theory).
        #[arg(long, value_name = "RATES")]
        sweep_rates: Option<String>,
        /// With --sweep-rates: write the fig:theory chart (eq:pfail for Kβ 0.05–1) as SVG.
        #[arg(long, value_name = "FILE", requires = "sweep_rates")]
        svg: Option<PathBuf>,
    },
    /// Pressure profile P(x) along the fault when the ramp reaches a boundary pressure.
    ///
    /// Uses the exact ramp series (eq:P_series) at t = (P^b − P0)/Ṗ and reports the margin
    /// P_c − P(L/2) and the fraction of the layer above P_c.
    Profile {
        #[command(flatten)]
        scene: SceneArgs,
        /// Boundary pressure P^b (excess): Pa, 31kPa, or 0.31sn (fraction of σn).
        #[arg(long, value_name = "P")]
        boundary_pressure: String,
        /// Number of points on 0 ≤ x ≤ L.
        #[arg(long, default_value_t = 11)]
        points: usize,
        /// The profile as JSON on stdout (x, P, margin) instead of the table.
        #[arg(long, conflicts_with = "svg")]
        json: bool,
        /// Write the fig:cartoon chart (profiles at --svg-rates, threshold, crossings) as SVG.
        #[arg(long, value_name = "FILE")]
        svg: Option<PathBuf>,
        /// Rates drawn in the SVG.
        #[arg(long, default_value = "20,40,100,200kPa/min")]
        svg_rates: String,
    },
    /// Forecast the failure margin from a measured history and a proposed schedule.
    ///
    /// "Now" is the last sample of --history (time_s,pressure_pa CSV; absolute or excess as
    /// the scene's injection.measured_pressure says, or name the column absolute_pressure_pa /
    /// excess_pressure_pa). After now P^b follows --schedule (CSV time_s,pressure_pa: seconds
    /// after now, excess Pa held from then), or else the scene's protocol at the scene's rate
    /// (or --rate). Without --history the scene's equilibrated start is now.
    ///
    /// Prints the margin P_c − min P now and over the horizon, when and at which P^b the fault
    /// fails, whether holding P^b from now on (shut-in) fails it, the fraction of the layer above
    /// P_c, the rung that answered (the cheapest whose error bound meets --tolerance-pa), its
    /// error bound and the compute time.
    Forecast {
        #[command(flatten)]
        scene: SceneArgs,
        /// Measured boundary pressure so far, CSV with header time_s,pressure_pa.
        #[arg(long, value_name = "FILE.csv")]
        history: Option<PathBuf>,
        /// Proposed schedule after now, CSV time_s,pressure_pa (s after now, excess Pa).
        #[arg(long, value_name = "FILE.csv", conflicts_with = "rate")]
        schedule: Option<PathBuf>,
        /// How far ahead to look (s).
        #[arg(long, default_value_t = 600.0, value_name = "S")]
        horizon_s: f64,
        /// Error the answer may carry (Pa): the ladder climbs until the bound meets it.
        #[arg(long, default_value_t = 10.0, value_name = "PA")]
        tolerance_pa: f64,
        /// Print one JSON object (keys margin_pa, t_fail_s, p_fail_pa, shut_in_fails, model,
        /// error_bound_pa, compute_time_s, …) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Plan a stepwise schedule to a target boundary pressure under a safety envelope.
    ///
    /// From now (the last sample of --history, or the scene's equilibrated start) to --target
    /// (default 0.3 σn), never above --max-pressure (default: the target), never faster than
    /// --max-rate (default: the scene's rate), in steps the pump makes (--step-sizes LIST, or
    /// --min-step/--max-step; default 0.1–1 × the scene's step) held --min-hold-s to
    /// --max-hold-s apart, keeping --min-margin (default 0.005 σn) and --margin-bounds × the
    /// judge's error bound. The final level must be safe to hold forever unless
    /// --allow-transient (then a cyclic injection–withdrawal visit of the target is compared).
    /// When the target cannot be reached safely it says so and plans to the highest safe level.
    /// Prints the plan as a table (or --json), and --svg writes planned P^b(t), the centre
    /// pressure, P_c and the margin.
    Plan {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        args: cli::plan::PlanArgs,
    },
    /// Benchmarks: measured speed (and error) of the models; the live node's latency and rate.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Print the resolved scene: every value in SI units, α and where it came from, P_c.
    Scene {
        #[command(flatten)]
        scene: SceneArgs,
    },
    /// The MCAP audit log: verify, recover, show.
    Audit {
        #[command(subcommand)]
        command: audit_cli::AuditCommand,
    },
    /// Replay a rosbag2 MCAP recording of sensor_msgs/msg/FluidPressure through the advisor into
    /// an audit log.
    Replay(audit_cli::ReplayArgs),
    /// The live ROS 2 node: subscribes to the measured boundary pressure, publishes the proposed
    /// schedule, the forecast and /diagnostics (see README, "Lab integration").
    ///
    /// `--set` keys starting with `node.` override the node settings (configs/node.toml), e.g.
    /// --set node.timing.staleness_s=1.0; other keys override the scene. Stops cleanly on
    /// SIGINT/SIGTERM.
    Node {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        node: NodeArgs,
        /// Write the MCAP audit log here (overrides audit.file).
        #[arg(long, value_name = "FILE")]
        audit: Option<PathBuf>,
        /// Log every decision on stderr.
        #[arg(long)]
        log_decisions: bool,
    },
    /// A simulated boundary-pressure sensor (the scene's staircase) for demos.
    #[command(hide = true)]
    DemoSource {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        node: NodeArgs,
        /// Samples per second.
        #[arg(long, default_value_t = 100.0)]
        rate_hz: f64,
        /// Stop after this long (s); default: until SIGINT/SIGTERM.
        #[arg(long)]
        duration_s: Option<f64>,
    },
}

#[derive(Args, Clone)]
struct NodeArgs {
    /// Node settings (TOML). Default: the built-in configs/node.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// ROS 2 domain id (0–232). Default: $ROS_DOMAIN_ID, else 0.
    #[arg(long, value_name = "N")]
    domain: Option<u16>,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Coupled DEM–fluid speed: particle-steps per second per core on the scene's pre-stressed
    /// layer with the fluid on, beside the dry DEM on the same layer (1 thread).
    Coupled {
        #[command(flatten)]
        scene: SceneArgs,
        /// Timed DEM steps per figure (the fluid is solved every fluid_every_steps of them).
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
    Audit(audit_cli::BenchCommand),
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
    },
    /// Latency measurement-arrival → decision published (median, p99) and the sustained input
    /// rate: the node in-process, fed by a simulated source over DDS on loopback.
    Node {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        node: NodeArgs,
        /// Input rates to try, in order (Hz).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "1000,2000,5000,10000,20000"
        )]
        rates_hz: Vec<f64>,
        /// Seconds of input per rate.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Decision period during the benchmark (s); 0 = every sample is a decision.
        #[arg(long, default_value_t = 0.0)]
        decision_period_s: f64,
        /// One JSON row per input rate instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// 10⁶ samples at 1 kHz stamps through the node core (advisor included): per-sample time at
    /// the start and the end, resident memory.
    LongRun {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        node: NodeArgs,
        /// Measured samples fed through the node core.
        #[arg(long, default_value_t = 1_000_000)]
        samples: u64,
        /// Their stamp rate (Hz): sets the simulated time they span.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// Samples averaged for the start and end figures.
        #[arg(long, default_value_t = 10_000)]
        window: u64,
        /// The figures as one JSON object instead of the summary.
        #[arg(long)]
        json: bool,
    },
    /// DEM speed: particle-steps per second per core on the prepared L = 72 d and L = 384 d
    /// layers (thickness from the scene) on 1 and 2 threads, with the mean coordination number,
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
        /// Thread counts (each at least 1; LAMMPS runs on as many MPI processes).
        #[arg(long, value_delimiter = ',', default_value = "1,2",
              value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        threads: Vec<usize>,
        /// Do not run the LAMMPS peer.
        #[arg(long)]
        no_lammps: bool,
        /// Where prepared packings and LAMMPS data files are kept.
        #[arg(long, default_value = "target/faultmargin-bench")]
        cache_dir: PathBuf,
    },
}

/// Splits `--set` into scene overrides and node-settings overrides (`node.` prefix removed).
fn split_sets(args: &SceneArgs) -> Result<(SceneArgs, Vec<Override>), Error> {
    let mut scene = args.clone();
    scene.set.clear();
    let mut node = Vec::new();
    for s in &args.set {
        match s.strip_prefix("node.") {
            Some(rest) => node.push(rest.parse::<Override>()?),
            None => scene.set.push(s.clone()),
        }
    }
    Ok((scene, node))
}

fn load_node_settings(args: &NodeArgs, overrides: &[Override]) -> Result<NodeSettings, Error> {
    Ok(match &args.config {
        Some(path) => NodeSettings::from_path(path, overrides)?,
        None => {
            NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "built-in configs/node.toml", overrides)?
        }
    })
}

/// The scene's text for the audit log: the file (or the built-in one) and the overrides.
fn scene_text(args: &SceneArgs) -> Result<String, Error> {
    let mut text = match &args.scene {
        Some(path) => std::fs::read_to_string(path).map_err(|e| Error::Output {
            path: path.display().to_string(),
            message: e.to_string(),
        })?,
        None => faultmargin::scene::DEFAULT_SCENE_TOML.to_string(),
    };
    for s in &args.set {
        text.push_str(&format!("\n# --set {s}"));
    }
    if let Some(r) = &args.rate {
        text.push_str(&format!("\n# --rate {r}"));
    }
    Ok(text)
}

/// A stop channel fed by SIGINT/SIGTERM.
fn stop_on_signals() -> Result<async_channel::Receiver<()>, Error> {
    let (tx, rx) = async_channel::bounded::<()>(1);
    ctrlc::set_handler(move || {
        let _ = tx.try_send(());
    })
    .map_err(|e| NodeError::Create {
        what: "the SIGINT/SIGTERM handler".into(),
        message: e.to_string(),
    })?;
    Ok(rx)
}

fn node_cmd(
    scene_args: &SceneArgs,
    node_args: &NodeArgs,
    audit: Option<PathBuf>,
    log_decisions: bool,
) -> Result<(), Error> {
    let (scene_args, node_sets) = split_sets(scene_args)?;
    let scene = load_scene(&scene_args)?;
    let mut settings = load_node_settings(node_args, &node_sets)?;
    if let Some(path) = audit {
        settings.audit.file = path.display().to_string();
    }
    let config = NodeConfig {
        scene,
        scene_text: scene_text(&scene_args)?,
        settings,
        domain_id: faultmargin::ros::node::domain_id(node_args.domain)?,
        log_decisions,
    };
    let stop = stop_on_signals()?;
    let summary = run_node(config, stop, None)?;
    let c = &summary.counters;
    eprintln!(
        "[faultmargin node] stopped after {:.1} s: {} samples received, {} accepted, {} rejected, \
         {} decisions, {} stale episodes, {} errors; at most {} samples drained in one wake-up",
        summary.run_s,
        c.received,
        c.accepted,
        c.rejected(),
        c.decisions,
        c.stale_episodes,
        c.errors,
        summary.max_batch
    );
    if let Some(p) = Percentiles::of(&summary.decision_latency_s) {
        eprintln!(
            "[faultmargin node] arrival → forecast published: median {:.0} µs, p99 {:.0} µs over {} decisions",
            p.median_s * 1e6,
            p.p99_s * 1e6,
            p.count
        );
    }
    match (summary.audit_finished, summary.audit_verified) {
        (Some(Err(e)), _) => Err(Error::Output {
            path: "audit log".into(),
            message: e,
        }),
        (_, Some(Err(e))) => Err(Error::Output {
            path: "audit log".into(),
            message: format!("failed verification: {e}"),
        }),
        _ => Ok(()),
    }
}

fn demo_source_cmd(
    scene_args: &SceneArgs,
    node_args: &NodeArgs,
    rate_hz: f64,
    duration_s: Option<f64>,
) -> Result<(), Error> {
    let (scene_args, node_sets) = split_sets(scene_args)?;
    let scene = load_scene(&scene_args)?;
    let settings = load_node_settings(node_args, &node_sets)?;
    let domain = faultmargin::ros::node::domain_id(node_args.domain)?;
    let stop = stop_on_signals()?;
    let sent = run_demo_source(domain, &settings, &scene, rate_hz, duration_s, stop)?;
    eprintln!("[faultmargin demo-source] stopped after {sent} samples");
    Ok(())
}

fn bench_cmd(which: BenchCommand) -> Result<(), Error> {
    match which {
        BenchCommand::Audit(command) => audit_cli::bench(command),
        BenchCommand::Coupled {
            scene,
            steps,
            json,
            cache_dir,
        } => cli::coupled::bench(&load_scene(&scene)?, steps, &cache_dir, json),
        BenchCommand::Plan { repeats, json } => cli::bench::plan(repeats, json),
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
            let scene = load_scene(&scene)?;
            let opts = BenchOptions {
                lengths_d,
                threads,
                steps,
                repeats,
                cache_dir,
                lammps_script: (!no_lammps).then(|| PathBuf::from("benches/peers/lammps.sh")),
                ..BenchOptions::default()
            };
            bench_dem_cmd(&scene, &opts, json)
        }
        BenchCommand::SpeedVsError { json, svg } => {
            cli::bench::speed_vs_error(json, svg.as_deref())
        }
        BenchCommand::Node {
            scene,
            node,
            rates_hz,
            seconds,
            decision_period_s,
            json,
        } => {
            let (scene_args, node_sets) = split_sets(&scene)?;
            let scene = load_scene(&scene_args)?;
            let settings = load_node_settings(&node, &node_sets)?;
            let domain = faultmargin::ros::node::domain_id(node.domain)?;
            let report = bench::node_bench(
                &scene,
                &settings,
                domain,
                &rates_hz,
                seconds,
                decision_period_s,
            )?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).unwrap_or_default()
                );
            } else {
                println!(
                    "node benchmark ({} build, decision_period_s = {}):",
                    report.build, report.decision_period_s
                );
                println!(
                    "  rate_hz   sent_hz   sent  taken  decisions  node_median_us  node_p99_us  e2e_median_us  e2e_p99_us  kept_up"
                );
                for r in &report.rates {
                    let us = |p: &Option<bench::Percentiles>, f: fn(&bench::Percentiles) -> f64| {
                        p.as_ref()
                            .map(|p| format!("{:.0}", f(p) * 1e6))
                            .unwrap_or_else(|| "-".into())
                    };
                    println!(
                        "  {:>7.0}  {:>8.0}  {:>5}  {:>5}  {:>9}  {:>14}  {:>11}  {:>13}  {:>10}  {}",
                        r.target_rate_hz,
                        r.sent_rate_hz,
                        r.sent,
                        r.received,
                        r.decisions,
                        us(&r.node_latency, |p| p.median_s),
                        us(&r.node_latency, |p| p.p99_s),
                        us(&r.end_to_end_latency, |p| p.median_s),
                        us(&r.end_to_end_latency, |p| p.p99_s),
                        r.kept_up
                    );
                }
                match report.sustained_rate_hz {
                    Some(r) => println!("  sustained input rate: {r:.0} Hz (every sample taken)"),
                    None => println!("  sustained input rate: below the lowest rate tried"),
                }
            }
            Ok(())
        }
        BenchCommand::LongRun {
            scene,
            node,
            samples,
            rate_hz,
            window,
            json,
        } => {
            let (scene_args, node_sets) = split_sets(&scene)?;
            let scene = load_scene(&scene_args)?;
            let settings = load_node_settings(&node, &node_sets)?;
            let r = bench::long_run(&scene, &settings, samples, rate_hz, window);
            if json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                let kib = |v: Option<u64>| {
                    v.map(|k| format!("{:.1} MiB", k as f64 / 1024.0))
                        .unwrap_or_else(|| "?".into())
                };
                println!(
                    "long run ({} build): {} samples at {} Hz stamps, decision_period_s = {}, {} decisions, {:.2} s",
                    r.build,
                    r.samples,
                    r.sample_rate_hz,
                    r.decision_period_s,
                    r.decisions,
                    r.total_s
                );
                println!(
                    "  per sample: first {} samples {:.3} µs, last {} samples {:.3} µs",
                    r.window,
                    r.per_sample_start_s * 1e6,
                    r.window,
                    r.per_sample_end_s * 1e6
                );
                println!(
                    "  resident memory: start {}, end {}, peak {}",
                    kib(r.rss_start_kib),
                    kib(r.rss_end_kib),
                    kib(r.rss_peak_kib)
                );
            }
            Ok(())
        }
    }
}

fn load_scene(args: &SceneArgs) -> Result<Scene, Error> {
    let overrides = args
        .set
        .iter()
        .map(|s| s.parse::<Override>())
        .collect::<Result<Vec<_>, SceneError>>()?;
    let scene = match &args.scene {
        Some(path) => Scene::from_path(path, &overrides)?,
        None if overrides.is_empty() => Scene::builtin_default(),
        None => Scene::from_toml_str(
            faultmargin::scene::DEFAULT_SCENE_TOML,
            "built-in default (paper_L384)",
            &overrides,
        )?,
    };
    match &args.rate {
        Some(r) => Ok(scene.with_rate(parse_rate_pa_s(r)?)?),
        None => Ok(scene),
    }
}

fn kpa_min(rate_pa_s: f64) -> f64 {
    rate_pa_s * 60.0 / 1e3
}

/// The rung that is exact for the scene's protocol.
fn protocol_rung(scene: &Scene) -> RungKind {
    match scene.file.injection.protocol {
        ProtocolKind::Staircase => RungKind::Staircase,
        ProtocolKind::Ramp => RungKind::Series,
    }
}

#[derive(Serialize)]
struct RungReport {
    model: RungKind,
    #[serde(flatten)]
    prediction: Option<FailurePrediction>,
    compute_time_s: f64,
    error: Option<String>,
}

fn run_rung(kind: RungKind, problem: &Problem) -> (Result<FailurePrediction, ModelError>, f64) {
    let start = std::time::Instant::now();
    let r = rung(kind).predict(problem);
    (r, start.elapsed().as_secs_f64())
}

#[derive(Serialize)]
struct PfailJson<'a> {
    scene: &'a str,
    rate_pa_s: f64,
    hold_s: f64,
    threshold_pa: f64,
    p_fail_pa: f64,
    t_fail_s: f64,
    model: RungKind,
    error_bound_pa: f64,
    t_error_bound_s: f64,
    compute_time_s: f64,
    rungs: Vec<RungReport>,
}

fn pfail(scene: &Scene, only: Option<RungKind>, json: bool) -> Result<(), Error> {
    let problem = Problem::from_scene(scene);
    let kinds: Vec<RungKind> = match only {
        Some(k) => vec![k],
        None => vec![
            RungKind::ClosedForm,
            RungKind::Porosity,
            RungKind::Full,
            RungKind::Series,
            RungKind::Staircase,
            RungKind::Fd,
        ],
    };
    let headline = only.unwrap_or_else(|| protocol_rung(scene));
    let results: Vec<(RungKind, Result<FailurePrediction, ModelError>, f64)> = kinds
        .par_iter()
        .map(|&k| {
            let (r, dt) = run_rung(k, &problem);
            (k, r, dt)
        })
        .collect();
    let (best, dt) = match results.iter().find(|(k, _, _)| *k == headline) {
        Some((_, Ok(p), dt)) => (p.clone(), *dt),
        Some((_, Err(e), _)) => return Err(e.clone().into()),
        None => unreachable!("the headline rung is always in the list"),
    };
    let reports: Vec<RungReport> = results
        .into_iter()
        .map(|(model, r, compute_time_s)| match r {
            Ok(p) => RungReport {
                model,
                prediction: Some(p),
                compute_time_s,
                error: None,
            },
            Err(e) => RungReport {
                model,
                prediction: None,
                compute_time_s,
                error: Some(e.to_string()),
            },
        })
        .collect();
    let sn = scene.normal_stress_pa();
    if json {
        let out = PfailJson {
            scene: &scene.file.name,
            rate_pa_s: scene.rate_pa_s,
            hold_s: scene.hold_s,
            threshold_pa: scene.threshold_pa(),
            p_fail_pa: best.p_fail_pa,
            t_fail_s: best.t_fail_s,
            model: best.model,
            error_bound_pa: best.error_bound_pa,
            t_error_bound_s: best.t_error_bound_s,
            compute_time_s: dt,
            rungs: reports,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&out).expect("plain data serialises")
        );
        return Ok(());
    }
    println!(
        "scene {}: L = {} m, α = {} m²/s, Kβ = {}, P_c = σn − τ/μ = {:.1} Pa ({:.4} σn), P0 = {:.1} Pa",
        scene.file.name,
        scene.length_m(),
        scene.diffusivity_m2_s,
        scene.k_beta(),
        scene.threshold_pa(),
        scene.threshold_pa() / sn,
        scene.initial_pressure_pa()
    );
    println!(
        "rate {:.1} kPa/min ({:.3} Pa/s): steps of {:.1} Pa every {:.4} s",
        kpa_min(scene.rate_pa_s),
        scene.rate_pa_s,
        scene.step_pa(),
        scene.hold_s
    );
    println!(
        "P^b_fail = {:.3} Pa ({:.5} σn) ± {:.2e} Pa   t_fail = {:.4} s ± {:.2e} s   rung: {}",
        best.p_fail_pa,
        best.p_fail_pa / sn,
        best.error_bound_pa,
        best.t_fail_s,
        best.t_error_bound_s,
        best.model.name()
    );
    if only.is_none() {
        println!(
            "\n{:<12} {:>14} {:>10} {:>12} {:>12} {:>10}",
            "rung", "P^b_fail (Pa)", "/σn", "bound (Pa)", "t_fail (s)", "time (ms)"
        );
        for r in &reports {
            match &r.prediction {
                Some(p) => println!(
                    "{:<12} {:>14.3} {:>10.5} {:>12.2e} {:>12.4} {:>10.3}",
                    r.model.name(),
                    p.p_fail_pa,
                    p.p_fail_pa / sn,
                    p.error_bound_pa,
                    p.t_fail_s,
                    r.compute_time_s * 1e3
                ),
                None => println!(
                    "{:<12} n/a: {}",
                    r.model.name(),
                    r.error.as_deref().unwrap_or("")
                ),
            }
        }
        println!(
            "\nbounds are against the exact solution of each rung's own equation; the staircase\n\
                  and ramp rungs answer different protocols (the ramp is the paper's proxy)."
        );
    }
    Ok(())
}

#[derive(Serialize)]
struct SweepRow {
    rate_pa_s: f64,
    rate_kpa_min: f64,
    p_fail_pa: f64,
    t_fail_s: f64,
    model: RungKind,
    error_bound_pa: f64,
    closed_form_p_fail_pa: f64,
}

fn sweep(
    scene: &Scene,
    list: &str,
    only: Option<RungKind>,
    json: bool,
    svg: Option<&PathBuf>,
) -> Result<(), Error> {
    let rates = parse_rate_list_pa_s(list)?;
    let kind = only.unwrap_or_else(|| protocol_rung(scene));
    let rows: Vec<SweepRow> = rates
        .par_iter()
        .map(|&r| -> Result<SweepRow, Error> {
            let s = scene.with_rate(r)?;
            let problem = Problem::from_scene(&s);
            let p = rung(kind).predict(&problem)?;
            let cf = rung(RungKind::ClosedForm).predict(&problem)?;
            Ok(SweepRow {
                rate_pa_s: r,
                rate_kpa_min: kpa_min(r),
                p_fail_pa: p.p_fail_pa,
                t_fail_s: p.t_fail_s,
                model: p.model,
                error_bound_pa: p.error_bound_pa,
                closed_form_p_fail_pa: cf.p_fail_pa,
            })
        })
        .collect::<Result<_, _>>()?;
    let sn = scene.normal_stress_pa();
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&rows).expect("plain data serialises")
        );
    } else {
        println!(
            "scene {}: P_c = {:.1} Pa ({:.4} σn), Kβ = {}, rung {}",
            scene.file.name,
            scene.threshold_pa(),
            scene.threshold_pa() / sn,
            scene.k_beta(),
            kind.name()
        );
        println!(
            "{:>14} {:>14} {:>10} {:>12} {:>12} {:>16}",
            "rate (kPa/min)", "P^b_fail (Pa)", "/σn", "bound (Pa)", "t_fail (s)", "eq:pfail (Pa)"
        );
        for r in &rows {
            println!(
                "{:>14.1} {:>14.3} {:>10.5} {:>12.2e} {:>12.3} {:>16.3}",
                r.rate_kpa_min,
                r.p_fail_pa,
                r.p_fail_pa / sn,
                r.error_bound_pa,
                r.t_fail_s,
                r.closed_form_p_fail_pa
            );
        }
    }
    if let Some(path) = svg {
        let lo = rates.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let grid: Vec<f64> = (0..=60).map(|i| lo + (hi - lo) * i as f64 / 60.0).collect();
        let mut curves = Vec::new();
        for kb in [0.05, 0.1, 0.2, 0.5, 1.0] {
            let s = scene.with_k_beta(kb)?;
            let points = grid
                .iter()
                .map(|&r| -> Result<(f64, f64), Error> {
                    let p = Problem::from_scene(&s.with_rate(r)?);
                    Ok((
                        kpa_min(r),
                        rung(RungKind::ClosedForm).predict(&p)?.p_fail_pa / sn,
                    ))
                })
                .collect::<Result<Vec<_>, _>>()?;
            curves.push(Curve {
                label: format!("eq:pfail, Kβ = {kb}"),
                points,
                markers: vec![],
                markers_only: false,
            });
        }
        curves.push(Curve {
            label: format!("{} (exact, Kβ = {})", kind.name(), scene.k_beta()),
            points: vec![],
            markers: rows
                .iter()
                .map(|r| (r.rate_kpa_min, r.p_fail_pa / sn))
                .collect(),
            markers_only: true,
        });
        write_svg(
            path,
            &Chart {
                title: format!(
                    "fig:theory — P^b_fail vs rate, {} (τ/σn = {:.2}, L = {} m)",
                    scene.file.name,
                    scene.file.fault.shear_stress_pa / sn,
                    scene.length_m()
                ),
                x_label: "injection rate (kPa/min)".into(),
                y_label: "P^b_fail / σn".into(),
                curves,
                hlines: vec![HLine {
                    label: "P_c = σn − τ/μ (uniform pressure)".into(),
                    y: scene.threshold_pa() / sn,
                }],
            },
        )?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn ramp_profile(scene: &Scene, boundary_pa: f64, points: usize) -> Result<Profile, Error> {
    let problem = Problem::from_scene(scene);
    let p0 = scene.initial_pressure_pa();
    if boundary_pa.is_nan() || boundary_pa < p0 {
        return Err(Error::Model(ModelError::NotApplicable {
            rung: "series",
            reason: format!(
                "--boundary-pressure {boundary_pa} Pa is below the initial pressure P0 = {p0} Pa: \
                 the ramp has not started"
            ),
        }));
    }
    let t = (boundary_pa - p0) / scene.rate_pa_s;
    let settings = SeriesRamp::default();
    Ok(model::profile::profile(
        &problem,
        t,
        boundary_pa,
        points,
        |x| ramp_pressure(&problem, &settings, x, t),
    )?)
}

fn profile_cmd(
    scene: &Scene,
    boundary: &str,
    points: usize,
    json: bool,
    svg: Option<&PathBuf>,
    svg_rates: &str,
) -> Result<(), Error> {
    let sn = scene.normal_stress_pa();
    let boundary_pa = parse_pressure(boundary)?.to_pa(sn);
    let prof = ramp_profile(scene, boundary_pa, points)?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&prof).expect("plain data serialises")
        );
    } else {
        println!(
            "scene {}, ramp {:.1} kPa/min, P^b = {:.1} Pa ({:.4} σn) at t = {:.4} s; P_c = {:.1} Pa ({:.4} σn)",
            scene.file.name,
            kpa_min(scene.rate_pa_s),
            boundary_pa,
            boundary_pa / sn,
            prof.t_s,
            scene.threshold_pa(),
            scene.threshold_pa() / sn
        );
        println!(
            "{:>10} {:>8} {:>14} {:>10}",
            "x (m)", "x/L", "P (Pa)", "P/σn"
        );
        for (x, p) in prof.x_m.iter().zip(&prof.pressure_pa) {
            println!(
                "{:>10.4} {:>8.3} {:>14.3} {:>10.5}",
                x,
                x / scene.length_m(),
                p,
                p / sn
            );
        }
        let verdict = if prof.margin_pa > 0.0 {
            "stable"
        } else {
            "FAILED: the whole layer is above P_c"
        };
        println!(
            "margin P_c − P(L/2) = {:.3} Pa ({:.5} σn) ± {:.1e} Pa: {}",
            prof.margin_pa,
            prof.margin_pa / sn,
            prof.margin_error_bound_pa,
            verdict
        );
        println!(
            "fraction of the layer above P_c = {:.4} ± {:.1e}",
            prof.fraction_above_threshold, prof.fraction_error_bound
        );
    }
    if let Some(path) = svg {
        let rates = parse_rate_list_pa_s(svg_rates)?;
        let mut curves = Vec::new();
        for r in rates {
            let s = scene.with_rate(r)?;
            let pr = ramp_profile(&s, boundary_pa, 201)?;
            let half: Vec<(f64, f64)> = pr
                .x_m
                .iter()
                .zip(&pr.pressure_pa)
                .filter(|(x, _)| **x <= 0.5 * s.length_m() + 1e-12)
                .map(|(x, p)| (x / s.length_m(), p / sn))
                .collect();
            let crossing = pr.fraction_above_threshold;
            let markers = if crossing > 0.0 && crossing < 1.0 {
                vec![(0.5 * crossing, s.threshold_pa() / sn)]
            } else {
                vec![]
            };
            curves.push(Curve {
                label: format!("{:.0} kPa/min", kpa_min(r)),
                points: half,
                markers,
                markers_only: false,
            });
        }
        write_svg(
            path,
            &Chart {
                title: format!(
                    "fig:cartoon — P(x) at P^b = {:.3} σn, {} (Kβ = {})",
                    boundary_pa / sn,
                    scene.file.name,
                    scene.k_beta()
                ),
                x_label: "x / L".into(),
                y_label: "P / σn".into(),
                curves,
                hlines: vec![HLine {
                    label: "P_c = σn − τ/μ".into(),
                    y: scene.threshold_pa() / sn,
                }],
            },
        )?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn scene_cmd(scene: &Scene) {
    let f = &scene.file;
    let sn = f.fault.normal_stress_pa;
    println!("scene {}", f.name);
    println!(
        "  L = {} m, h = {} m",
        f.fault.length_m, f.fault.thickness_m
    );
    println!(
        "  σn = {} Pa, τ = {} Pa (τ/σn = {:.3}), μ = {}",
        sn,
        f.fault.shear_stress_pa,
        f.fault.shear_stress_pa / sn,
        f.fault.friction
    );
    println!(
        "  P_c = σn − τ/μ = {:.3} Pa ({:.4} σn)",
        scene.threshold_pa(),
        scene.threshold_pa() / sn
    );
    println!(
        "  α = {} m²/s from {}",
        scene.diffusivity_m2_s, scene.diffusivity_origin
    );
    println!("  Kβ = {}", f.packing.k_beta);
    println!(
        "  P0 = {} Pa, ΔP = {} Pa, rate = {:.4} Pa/s ({:.2} kPa/min), t_h = {:.5} s, {:?} protocol, {:?} sink",
        f.injection.initial_pressure_pa,
        f.injection.step_pa,
        scene.rate_pa_s,
        kpa_min(scene.rate_pa_s),
        scene.hold_s,
        f.injection.protocol,
        f.injection.staircase_sink
    );
    println!(
        "  reference (hydrostatic) pressure = {} Pa absolute",
        f.fluid.reference_pressure_pa
    );
}

fn run(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Pfail {
            scene,
            model,
            json,
            sweep_rates,
            svg,
        } => {
            let scene = load_scene(&scene)?;
            match sweep_rates {
                Some(list) => sweep(&scene, &list, model, json, svg.as_ref()),
                None => pfail(&scene, model, json),
            }
        }
        Command::Profile {
            scene,
            boundary_pressure,
            points,
            json,
            svg,
            svg_rates,
        } => {
            let scene = load_scene(&scene)?;
            profile_cmd(
                &scene,
                &boundary_pressure,
                points,
                json,
                svg.as_ref(),
                &svg_rates,
            )
        }
        Command::Forecast {
            scene,
            history,
            schedule,
            horizon_s,
            tolerance_pa,
            json,
        } => {
            let scene = load_scene(&scene)?;
            let request = cli::forecast::request(
                &scene,
                history.as_deref(),
                schedule.as_deref(),
                horizon_s,
                tolerance_pa,
            )?;
            cli::forecast::run(&scene, &request, json)
        }
        Command::Plan { scene, args } => cli::plan::run(&load_scene(&scene)?, &args),
        Command::Bench { which } => bench_cmd(which),
        Command::Simulate { scene, args } => cli::coupled::simulate(&load_scene(&scene)?, &args),
        Command::Sweep {
            scene,
            rates,
            seeds,
            json,
            svg,
            out_dir,
            compression,
            hold_s,
            calibrate_mu,
            cache_dir,
        } => cli::coupled::sweep(
            &load_scene(&scene)?,
            &cli::coupled::SweepArgs {
                rates_pa_s: parse_rate_list_pa_s(&rates)?,
                seeds,
                json,
                svg,
                out_dir,
                compression,
                hold_s,
                cache_dir,
                calibrate_mu,
            },
        ),
        Command::Calibrate { scene, args } => {
            cli::calibrate::calibrate(&load_scene(&scene)?, &args)
        }
        Command::Scene { scene } => {
            scene_cmd(&load_scene(&scene)?);
            Ok(())
        }
        Command::Audit { command } => audit_cli::audit(command),
        Command::Replay(args) => audit_cli::replay(args),
        Command::Node {
            scene,
            node,
            audit,
            log_decisions,
        } => node_cmd(&scene, &node, audit, log_decisions),
        Command::DemoSource {
            scene,
            node,
            rate_hz,
            duration_s,
        } => demo_source_cmd(&scene, &node, rate_hz, duration_s),
    }
}

fn bench_dem_cmd(scene: &Scene, opts: &BenchOptions, json: bool) -> Result<(), Error> {
    let report = bench_dem(scene, opts)?;
    if json {
        for row in &report.rows {
            println!(
                "{}",
                serde_json::to_string(row).expect("plain data serialises")
            );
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
    println!(
        "\n{:<12} {:<6} {:>7} {:>7} {:>12} {:>14} {:>6} {:>9} {:>8} {:>8} {:>14} {:>9} {:>8} {:>9}",
        "engine",
        "case",
        "threads",
        "grains",
        "p-steps/s",
        "p-steps/s/core",
        "Z",
        "par.eff.",
        "×LAMMPS",
        "×L(n)",
        "p-steps/CPU-s",
        "×LAMMPS",
        "ceiling",
        "of ceil."
    );
    for r in &report.rows {
        let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("–".to_string(), f);
        println!(
            "{:<12} {:<6} {:>7} {:>7} {:>12.4e} {:>14.4e} {:>6.3} {:>9} {:>8} {:>8} {:>14} {:>9} {:>8} {:>9}",
            r.engine,
            r.case,
            r.threads,
            r.grains,
            r.particle_steps_per_s,
            r.particle_steps_per_s_per_core,
            r.mean_coordination,
            opt(r.parallel_efficiency, &|e| format!("{:.0} %", 100.0 * e)),
            opt(r.ratio_to_lammps_per_core, &|x| format!("{x:.2}")),
            opt(r.ratio_to_lammps_same_count, &|x| format!("{x:.2}")),
            opt(r.particle_steps_per_cpu_s, &|x| format!("{x:.4e}")),
            opt(r.ratio_to_lammps_per_cpu_s, &|x| format!("{x:.2}")),
            opt(r.host_ceiling, &|x| format!("{:.0} %", 100.0 * x)),
            opt(r.efficiency_of_ceiling, &|x| format!("{:.0} %", 100.0 * x)),
        );
    }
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

fn main() -> ExitCode {
    // A closed pipe (`faultmargin plan | head`) should end the program quietly, as for any Unix
    // tool, not panic inside println!: restore the default SIGPIPE action Rust replaces.
    #[cfg(unix)]
    // SAFETY: setting a signal disposition to SIG_DFL at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
