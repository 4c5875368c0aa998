//! `faultmargin node`, the hidden `demo-source`, `bench node` and `bench long-run`: the front
//! ends of the live ROS 2 node (`faultmargin::ros`), built with the `ros` feature.
//!
//! `--set` keys starting with `node.` go to the node settings, the others to the scene.

use super::SceneArgs;
use super::output::{self, Align, Table};
use faultmargin::Error;
use faultmargin::ros::args::RosArgs;
use faultmargin::ros::bench::{self, Percentiles};
use faultmargin::ros::logging;
use faultmargin::ros::node::{NodeConfig, NodeError, domain_id, run_node};
use faultmargin::ros::settings::{DEFAULT_NODE_TOML, NodeSettings};
use faultmargin::ros::source::run_demo_source;
use faultmargin::scene::{Override, Scene};
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct NodeArgs {
    /// Node settings (TOML). Default: the built-in configs/node.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// ROS 2 domain id (0–232). Default: $ROS_DOMAIN_ID, else 0.
    #[arg(long, value_name = "N")]
    domain: Option<u16>,
}

/// The live ROS 2 node: subscribes to the measured boundary pressure, publishes the proposed
/// schedule, the forecast and /diagnostics (see README, "Lab integration").
///
/// `--set` keys starting with `node.` override the node settings (configs/node.toml), e.g.
/// --set node.timing.staleness_s=1.0; other keys override the scene. Stops cleanly on
/// SIGINT/SIGTERM.
#[derive(clap::Args)]
pub struct NodeCmdArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    #[command(flatten)]
    node: NodeArgs,
    /// Write the audit log here: a folder (a run folder of rotated files in it) or one file
    /// ending in .mcap (never rotated). Default: audit.dir, ./audit.
    #[arg(long, value_name = "DIR|FILE", conflicts_with = "no_audit")]
    audit: Option<PathBuf>,
    /// Run without an audit log: no decision is on record (the node says so on stderr and in
    /// every /diagnostics status).
    #[arg(long)]
    no_audit: bool,
    /// Log every decision on stderr.
    #[arg(long)]
    log_decisions: bool,
    /// ROS 2 arguments, as rcl takes them, after the node's own flags: `--ros-args -r from:=to
    /// -r __ns:=/NS -r __node:=NAME -p name:=value --params-file FILE --log-level LEVEL [--]`.
    /// Parameters are the node settings' dotted names (`-p advisor.horizon_s:=300`).
    #[arg(
        long = "ros-args",
        num_args = 0..,
        allow_hyphen_values = true,
        value_name = "ARG"
    )]
    ros_args: Option<Vec<String>>,
}

#[derive(clap::Args)]
pub struct DemoSourceArgs {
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
}

/// Latency measurement-arrival → decision published (median, p99) and the sustained input
/// rate: the node in-process, fed by a simulated source over DDS on loopback.
#[derive(clap::Args)]
pub struct BenchNodeArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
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
}

/// 10⁶ samples at 1 kHz stamps through the node core (advisor included): per-sample time at
/// the start and the end, resident memory.
#[derive(clap::Args)]
pub struct LongRunArgs {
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
}

/// The scene and the node settings from the arguments; `node.` keys go to the settings.
fn load(scene: &SceneArgs, node: &NodeArgs) -> Result<(SceneArgs, Scene, NodeSettings), Error> {
    let (scene_args, node_sets) = scene.split_sets("node.", true)?;
    let scene = scene_args.load()?;
    let settings = load_node_settings(node, &node_sets)?;
    Ok((scene_args, scene, settings))
}

fn load_node_settings(args: &NodeArgs, overrides: &[Override]) -> Result<NodeSettings, Error> {
    Ok(match &args.config {
        Some(path) => NodeSettings::from_path(path, overrides)?,
        None => {
            NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "built-in configs/node.toml", overrides)?
        }
    })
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

pub fn run(a: &NodeCmdArgs) -> Result<(), Error> {
    let ros_argv: Vec<String> = std::iter::once("--ros-args".to_string())
        .chain(a.ros_args.iter().flatten().cloned())
        .collect();
    let ros = RosArgs::parse(&ros_argv).map_err(NodeError::from)?;
    logging::init(ros.log_level, &ros.logger_levels, ros.stdout_logs);
    let (scene_args, scene, settings) = load(&a.scene, &a.node)?;
    let mut settings = settings.with_ros_args(&ros)?;
    if let Some(path) = &a.audit {
        settings.audit.file = path.display().to_string();
    }
    if a.no_audit {
        settings.audit.enabled = false;
    }
    let config = NodeConfig {
        scene,
        scene_text: scene_args.text()?,
        settings,
        domain_id: domain_id(a.node.domain)?,
        log_decisions: a.log_decisions,
        rosout: ros.rosout_logs,
    };
    let stop = stop_on_signals()?;
    let summary = run_node(config, stop, None)?;
    let c = &summary.counters;
    eprintln!(
        "[faultmargin node] stopped after {:.1} s: {} samples received, {} accepted, {} rejected, \
         {} decisions ({} overdue holds), {} stale episodes, {} errors; at most {} samples \
         drained in one wake-up; {} forecast requests superseded, {} forecast requests abandoned",
        summary.run_s,
        c.received,
        c.accepted,
        c.rejected(),
        c.decisions,
        c.forecasts_overdue,
        c.stale_episodes,
        c.errors,
        summary.max_batch,
        c.forecasts_superseded,
        summary.forecasts_abandoned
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

pub fn demo_source(a: &DemoSourceArgs) -> Result<(), Error> {
    let (_, scene, settings) = load(&a.scene, &a.node)?;
    let domain = domain_id(a.node.domain)?;
    let stop = stop_on_signals()?;
    let sent = run_demo_source(domain, &settings, &scene, a.rate_hz, a.duration_s, stop)?;
    eprintln!("[faultmargin demo-source] stopped after {sent} samples");
    Ok(())
}

/// `bench node`: latency and sustained rate of the node in-process over DDS on loopback.
pub fn bench_node(a: &BenchNodeArgs) -> Result<(), Error> {
    let (_, scene, settings) = load(&a.scene, &a.node)?;
    let domain = domain_id(a.node.domain)?;
    let report = bench::node_bench(
        &scene,
        &settings,
        domain,
        &a.rates_hz,
        a.seconds,
        a.decision_period_s,
    )?;
    if a.json {
        return output::json(&report);
    }
    println!(
        "node benchmark ({} build, decision_period_s = {}):",
        report.build, report.decision_period_s
    );
    let mut table = Table::new(&[
        ("rate_hz", Align::Right),
        ("sent_hz", Align::Right),
        ("sent", Align::Right),
        ("taken", Align::Right),
        ("decisions", Align::Right),
        ("node_median_us", Align::Right),
        ("node_p99_us", Align::Right),
        ("e2e_median_us", Align::Right),
        ("e2e_p99_us", Align::Right),
        ("kept_up", Align::Left),
    ])
    .indent(2);
    let us = |p: &Option<Percentiles>, f: fn(&Percentiles) -> f64| {
        output::opt(p.as_ref().map(|p| f(p) * 1e6), |v| format!("{v:.0}"))
    };
    for r in &report.rates {
        table.row(vec![
            format!("{:.0}", r.target_rate_hz),
            format!("{:.0}", r.sent_rate_hz),
            r.sent.to_string(),
            r.received.to_string(),
            r.decisions.to_string(),
            us(&r.node_latency, |p| p.median_s),
            us(&r.node_latency, |p| p.p99_s),
            us(&r.end_to_end_latency, |p| p.median_s),
            us(&r.end_to_end_latency, |p| p.p99_s),
            r.kept_up.to_string(),
        ]);
    }
    table.print();
    match report.sustained_rate_hz {
        Some(r) => println!("  sustained input rate: {r:.0} Hz (every sample taken)"),
        None => println!("  sustained input rate: below the lowest rate tried"),
    }
    Ok(())
}

/// `bench long-run`: per-sample time at the start and the end of a long feed, resident memory.
pub fn bench_long_run(a: &LongRunArgs) -> Result<(), Error> {
    let (_, scene, settings) = load(&a.scene, &a.node)?;
    let r = bench::long_run(&scene, &settings, a.samples, a.rate_hz, a.window);
    if a.json {
        return output::json(&r);
    }
    let mib = |v: Option<u64>| output::opt(v.map(|k| k as f64 / 1024.0), |m| format!("{m:.1} MiB"));
    println!(
        "long run ({} build): {} samples at {} Hz stamps, decision_period_s = {}, {} decisions, {:.2} s",
        r.build, r.samples, r.sample_rate_hz, r.decision_period_s, r.decisions, r.total_s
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
        mib(r.rss_start_kib),
        mib(r.rss_end_kib),
        mib(r.rss_peak_kib)
    );
    Ok(())
}
