//! `faultmargin replay`: a rosbag2 recording of the boundary pressure through the advisor into an
//! audit log. The scene comes as for every subcommand (`--scene`, default the built-in one, and
//! `--set`); `--set advisor.KEY=VALUE` overrides the advisor settings instead.

use super::{SceneArgs, output, progress, read_input};
use faultmargin::Error;
use faultmargin::advisor::AdvisorSettings;
use faultmargin::audit::replay::ReplayConfig;
use faultmargin::audit::{self, AuditOptions, FsyncPolicy};
use faultmargin::scene::Override;
use std::path::{Path, PathBuf};

/// Replay a rosbag2 MCAP recording of sensor_msgs/msg/FluidPressure through the advisor into
/// an audit log.
///
/// Like every command it takes the built-in scene unless --scene says otherwise. When the
/// recording is a faultmargin audit log, the replayed decisions are compared with the recorded
/// ones byte for byte: "N of N decisions identical to the recorded ones", or the first that
/// differs. A small recording ships: `faultmargin replay tests/data/sample-run.mcap`.
///
/// `--set` keys starting with `advisor.` override the advisor settings (e.g. --set
/// advisor.horizon_s=300); other keys override the scene, which is attached to the log with
/// the overrides.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A rosbag2 recording: a bag directory (metadata.yaml + .mcap or .mcap.zstd files) or one
    /// such file alone.
    recording: PathBuf,
    #[command(flatten)]
    scene: SceneArgs,
    /// Topic of sensor_msgs/msg/FluidPressure (default: the recording's only such topic).
    #[arg(long)]
    topic: Option<String>,
    /// Advisor settings (TOML: decision_period_s, max_jump_rate_pa_s, horizon_s, tolerance_pa;
    /// top level or under [advisor]). Default: the built-in settings.
    #[arg(long, value_name = "FILE")]
    settings: Option<PathBuf>,
    /// The audit log to write. Default: none kept (the replay is written to a temporary file,
    /// compared, and removed).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Run id in the log's metadata (default: "replay of RECORDING").
    #[arg(long)]
    run_id: Option<String>,
    /// fdatasync after every decision, as the live node does. By default a replay flushes per
    /// decision (same file layout) and fsyncs once at the end: it can simply be rerun.
    #[arg(long)]
    fsync_every_decision: bool,
    /// The replay's summary (samples, decisions, the comparison with the recorded decisions)
    /// as JSON on stdout (shape: docs/schemas/v1/replay.json).
    #[arg(long)]
    json: bool,
}

/// The advisor settings: the file (or the defaults), then the `advisor.` overrides, checked.
fn load_settings(path: Option<&Path>, overrides: &[Override]) -> Result<AdvisorSettings, Error> {
    let origin = path.map_or("the advisor settings (--set advisor.*)".to_string(), |p| {
        p.display().to_string()
    });
    let bad = |message: String| Error::Input {
        path: origin.clone(),
        message,
    };
    let table = match path {
        Some(p) => {
            let value: toml::Table =
                toml::from_str(&read_input(p)?).map_err(|e| bad(e.to_string()))?;
            match value.get("advisor") {
                Some(toml::Value::Table(t)) => t.clone(),
                _ => value,
            }
        }
        None => toml::Table::try_from(AdvisorSettings::default())
            .map_err(|e| bad(format!("advisor settings: {e}")))?,
    };
    // Overrides name the section (`advisor.horizon_s`), so they apply under it.
    let mut root = toml::Table::new();
    root.insert("advisor".into(), toml::Value::Table(table));
    for ov in overrides {
        ov.apply_to(&mut root, false).map_err(|segment| {
            bad(format!(
                "--set {}: `{segment}` is a value, not a section",
                ov.key
            ))
        })?;
    }
    let settings: AdvisorSettings = root
        .remove("advisor")
        .unwrap_or_else(|| toml::Value::Table(toml::Table::new()))
        .try_into()
        .map_err(|e: toml::de::Error| bad(format!("advisor settings: {e}")))?;
    check_settings(&settings).map_err(bad)?;
    Ok(settings)
}

/// The ranges the advisor needs: every value finite, periods and tolerances not negative, the
/// horizon and the jump limit positive.
fn check_settings(s: &AdvisorSettings) -> Result<(), String> {
    let fields = [
        ("advisor.decision_period_s", s.decision_period_s, false),
        ("advisor.max_jump_rate_pa_s", s.max_jump_rate_pa_s, true),
        ("advisor.horizon_s", s.horizon_s, true),
        ("advisor.tolerance_pa", s.tolerance_pa, true),
        ("advisor.max_gap_s", s.max_gap_s, true),
    ];
    for (field, value, positive) in fields {
        let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
        if !ok {
            let rule = if positive { "> 0" } else { "≥ 0" };
            return Err(format!("{field} = {value}: must be finite and {rule}"));
        }
    }
    Ok(())
}

pub fn run(args: &ReplayArgs) -> Result<(), Error> {
    let (scene_args, advisor_sets) = args.scene.split_sets("advisor.", false)?;
    let scene = scene_args.load()?;
    let scene_toml = scene_args.text()?;
    let settings = load_settings(args.settings.as_deref(), &advisor_sets)?;
    // Without --out the log is written where no one's file can be, and removed after.
    let scratch = std::env::temp_dir().join(format!(
        "faultmargin-replay-{}-{}.mcap",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos())
    ));
    let out = args.out.clone().unwrap_or_else(|| scratch.clone());
    let started = std::time::Instant::now();
    let result = progress::run("replaying", || {
        audit::replay::replay(
            &args.recording,
            args.topic.as_deref(),
            &out,
            ReplayConfig {
                scene,
                scene_toml,
                settings,
                options: AuditOptions {
                    fsync: if args.fsync_every_decision {
                        FsyncPolicy::EveryDecision
                    } else {
                        FsyncPolicy::Never
                    },
                    ..AuditOptions::default()
                },
                run_id: args.run_id.as_deref(),
            },
        )
    });
    if args.out.is_none() {
        let _ = std::fs::remove_file(&scratch);
    }
    let report = result?;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        return output::json(&report);
    }
    let rejected: Vec<String> = report
        .rejected
        .iter()
        .map(|(k, n)| format!("{n} {}", rejection_words(k)))
        .collect();
    println!(
        "replayed {} samples from {} ({} accepted, rejected: {}) → {} decisions{} in {:.3} s",
        report.samples,
        report.topic,
        report.accepted,
        if rejected.is_empty() {
            "none".to_string()
        } else {
            rejected.join(", ")
        },
        report.decisions,
        if report.silences > 0 {
            format!(
                " ({} stale hold{} re-issued from the log)",
                report.silences,
                if report.silences == 1 { "" } else { "s" }
            )
        } else {
            String::new()
        },
        seconds
    );
    match &args.out {
        Some(path) => println!("audit log written to {}", path.display()),
        None => println!("no audit log kept (give --out FILE to keep one)"),
    }
    match &report.comparison {
        Some(c) => println!("{}", c.sentence()),
        None => println!(
            "no recorded decisions to compare with (only a faultmargin audit log holds them)"
        ),
    }
    Ok(())
}

/// A rejection kind in words (`OutOfOrder` → "out of order").
fn rejection_words(kind: &str) -> String {
    let mut words = String::new();
    for (i, c) in kind.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            words.push(' ');
        }
        words.extend(c.to_lowercase());
    }
    words
}
