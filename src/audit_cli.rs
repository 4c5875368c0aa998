//! The clap front of the audit log: `audit verify|recover|show`, `replay`, `bench audit`, and the
//! hidden `audit crash-writer` the crash test kills. The work is in `faultmargin::audit`.

use clap::{Args, Subcommand, ValueEnum};
use faultmargin::Error;
use faultmargin::advisor::{Advisor, AdvisorSettings};
use faultmargin::audit::replay::ReplayConfig;
use faultmargin::audit::{
    self, AuditError, AuditOptions, AuditWriter, Compression, FsyncPolicy, RunInfo,
};
use faultmargin::scene::Scene;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum AuditCommand {
    /// Check CRCs, sequence gaps, the decision hash chain, the inputs digests and the scene
    /// digest; exit 1 naming the first bad record.
    Verify {
        file: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Salvage a killed writer's log: every complete record into a valid, indexed file.
    Recover {
        file: PathBuf,
        out: PathBuf,
        /// Chunk compression of the salvaged file.
        #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
        compression: CompressionArg,
    },
    /// Summarize a log: run, scene, messages per topic, decisions with units.
    Show {
        file: PathBuf,
        /// The summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// (For the crash test.) Logs synthetic samples through the advisor and prints
    /// `published SEQ SHA256` after each decision is durable.
    #[command(hide = true)]
    CrashWriter {
        out: PathBuf,
        #[arg(long, default_value_t = 2000)]
        samples: usize,
        /// Sleep between samples (µs).
        #[arg(long, default_value_t = 0)]
        interval_us: u64,
        #[arg(long)]
        no_fsync: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum CompressionArg {
    Zstd,
    Lz4,
    None,
}

impl From<CompressionArg> for Compression {
    fn from(c: CompressionArg) -> Compression {
        match c {
            CompressionArg::Zstd => Compression::Zstd,
            CompressionArg::Lz4 => Compression::Lz4,
            CompressionArg::None => Compression::None,
        }
    }
}

#[derive(Args)]
pub struct ReplayArgs {
    /// A rosbag2 recording: a bag directory (metadata.yaml + .mcap) or a bare .mcap.
    recording: PathBuf,
    /// Topic of sensor_msgs/msg/FluidPressure (default: the recording's only such topic).
    #[arg(long)]
    topic: Option<String>,
    /// Scene file (TOML); it is attached to the log.
    #[arg(long, value_name = "FILE")]
    scene: PathBuf,
    /// Advisor settings (TOML: decision_period_s, max_jump_rate_pa_s, horizon_s, tolerance_pa;
    /// top level or under [advisor]). Default: the built-in settings.
    #[arg(long, value_name = "FILE")]
    settings: Option<PathBuf>,
    /// The audit log to write.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Run id in the log's metadata (default: "replay of RECORDING").
    #[arg(long)]
    run_id: Option<String>,
    /// fdatasync after every decision, as the live node does. By default a replay flushes per
    /// decision (same file layout) and fsyncs once at the end: it can simply be rerun.
    #[arg(long)]
    fsync_every_decision: bool,
    /// The replay's summary (decisions, verdict per decision) as JSON on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Decisions logged per second (per-decision flush) and replay samples per second.
    Audit {
        /// One JSON row per figure instead of the table.
        #[arg(long)]
        json: bool,
        /// Fraction of the full workload (1 = the README figures).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Where to write the benchmark's files (default: a directory under the system temp).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
}

fn json_out<T: serde::Serialize>(value: &T) {
    println!(
        "{}",
        serde_json::to_string_pretty(value).expect("plain data serialises")
    );
}

pub fn audit(command: AuditCommand) -> Result<(), Error> {
    match command {
        AuditCommand::Verify { file, json } => {
            let r = audit::verify::verify_file(&file)?;
            if json {
                json_out(&r);
            } else {
                let counts: Vec<String> = r
                    .messages
                    .iter()
                    .map(|(t, n)| format!("{n} on {t}"))
                    .collect();
                println!(
                    "OK {}: run {}, scene {} (SHA-256 {} matches the attachment), {} decisions \
                     chained from sequence 0{}; {}; {} chunks, CRCs good; {}",
                    r.path,
                    r.run_id,
                    r.scene_name,
                    r.scene_sha256,
                    r.decisions,
                    r.last_decision_sha256
                        .as_ref()
                        .map(|h| format!(" (last {h})"))
                        .unwrap_or_default(),
                    counts.join(", "),
                    r.chunks,
                    if r.has_end_record {
                        "closed by its writer"
                    } else {
                        "no end record (the writer did not finish: crashed, or recovered)"
                    }
                );
            }
            Ok(())
        }
        AuditCommand::Recover {
            file,
            out,
            compression,
        } => {
            let r = audit::recover::recover_file(&file, &out, compression.into())?;
            println!(
                "recovered {} messages ({} decisions), {} metadata records, {} attachments into {}",
                r.messages,
                r.decisions,
                r.metadata,
                r.attachments,
                out.display()
            );
            match (r.stopped, r.dropped_bytes) {
                (None, _) => println!("the input was complete (it had its summary and footer)"),
                (Some(_), 0) => println!(
                    "the input ended after a complete record without summary or footer (its writer \
                     did not finish); nothing dropped"
                ),
                (Some(why), n) => println!("dropped the last {n} bytes: {why}"),
            }
            Ok(())
        }
        AuditCommand::Show { file, json } => {
            let s = audit::show::summarize(&file)?;
            if json {
                json_out(&s);
            } else {
                print!("{}", audit::show::render(&s));
            }
            Ok(())
        }
        AuditCommand::CrashWriter {
            out,
            samples,
            interval_us,
            no_fsync,
        } => crash_writer(&out, samples, interval_us, no_fsync),
    }
}

fn crash_writer(out: &Path, samples: usize, interval_us: u64, no_fsync: bool) -> Result<(), Error> {
    let scene = Scene::builtin_default();
    let reference = scene.file.fluid.reference_pressure_pa;
    let options = AuditOptions {
        fsync: if no_fsync {
            FsyncPolicy::Never
        } else {
            FsyncPolicy::EveryDecision
        },
        ..AuditOptions::default()
    };
    let run = RunInfo {
        run_id: "crash-test".into(),
        scene_name: scene.file.name.clone(),
        scene_toml: faultmargin::scene::DEFAULT_SCENE_TOML.into(),
    };
    let mut writer = AuditWriter::create_with(out, &run, &options, &Default::default())?;
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    let stdout = std::io::stdout();
    for sample in audit::bench::synthetic_samples(samples, reference) {
        let step = advisor.on_sample(&sample)?;
        writer.log_step(&sample, &step)?;
        if let Some(d) = &step.decision {
            // "Publish": only after log_decision returned.
            let digest = faultmargin::msgs::decision_digest(d)?;
            let mut lock = stdout.lock();
            let _ = writeln!(lock, "published {} {}", d.sequence, audit::hex(&digest));
            let _ = lock.flush();
        }
        if interval_us > 0 {
            std::thread::sleep(std::time::Duration::from_micros(interval_us));
        }
    }
    writer.finish()?;
    Ok(())
}

fn load_settings(path: &Path) -> Result<AdvisorSettings, Error> {
    let p = path.display().to_string();
    let bad = |message: String| {
        Error::Audit(AuditError::Recording {
            path: p.clone(),
            message,
        })
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let value: toml::Table = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let table = match value.get("advisor") {
        Some(toml::Value::Table(t)) => t.clone(),
        _ => value,
    };
    table
        .try_into()
        .map_err(|e: toml::de::Error| bad(format!("advisor settings: {e}")))
}

pub fn replay(args: ReplayArgs) -> Result<(), Error> {
    let scene_toml = std::fs::read_to_string(&args.scene).map_err(|e| {
        Error::Scene(faultmargin::scene::SceneError::Io {
            path: args.scene.display().to_string(),
            source: e,
        })
    })?;
    let scene = Scene::from_path(&args.scene, &[])?;
    let settings = match &args.settings {
        Some(p) => load_settings(p)?,
        None => AdvisorSettings::default(),
    };
    let started = std::time::Instant::now();
    let report = audit::replay::replay(
        &args.recording,
        args.topic.as_deref(),
        &args.out,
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
    )?;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        json_out(&report);
    } else {
        let rejected: Vec<String> = report
            .rejected
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        println!(
            "replayed {} samples from {} ({} accepted, rejected: {}) → {} decisions{} in {} ({:.3} s)",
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
                format!(" ({} stale holds re-issued from the log)", report.silences)
            } else {
                String::new()
            },
            args.out.display(),
            seconds
        );
    }
    Ok(())
}

pub fn bench(command: BenchCommand) -> Result<(), Error> {
    match command {
        BenchCommand::Audit { json, scale, dir } => {
            let dir = dir.unwrap_or_else(|| {
                std::env::temp_dir().join(format!("faultmargin-bench-audit-{}", std::process::id()))
            });
            let result = audit::bench::run(&dir, scale);
            let _ = std::fs::remove_dir_all(&dir);
            let b = result?;
            if json {
                json_out(&b);
            } else {
                print!("{}", audit::bench::render(&b));
            }
            Ok(())
        }
    }
}
