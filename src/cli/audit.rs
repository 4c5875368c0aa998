//! `faultmargin audit verify|recover|show`, `bench audit`, and the hidden `audit crash-writer`
//! the crash test kills. The work is in `faultmargin::audit`.

use super::output;
use clap::{Subcommand, ValueEnum};
use faultmargin::Error;
use faultmargin::advisor::{Advisor, AdvisorSettings};
use faultmargin::audit::{self, AuditOptions, AuditWriter, Compression, FsyncPolicy, RunInfo};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::Scene;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum AuditCommand {
    /// Check CRCs, sequence gaps, the decision hash chain, the inputs digests and the scene
    /// digest; exit 1 naming the first bad record. Given a folder (a run folder of rotated
    /// files, or the audit folder holding run folders), check every file and the links between
    /// a run's files: a missing, reordered, replaced or cut file is named.
    Verify {
        /// An audit log (.mcap), a run folder or the audit folder.
        file: PathBuf,
        /// Print the report as JSON (shape: docs/schemas/v1/audit-verify.json).
        #[arg(long)]
        json: bool,
    },
    /// Salvage a killed writer's log: every complete record into a valid, indexed file. Given a
    /// run folder and no OUT, recover its unfinished file in place (the original kept as
    /// NAME.crashed), so `audit verify DIR` and `replay DIR` read the run.
    Recover {
        /// An audit log, or a run folder.
        file: PathBuf,
        /// Where to write the salvaged log (required for a file).
        out: Option<PathBuf>,
        /// Chunk compression of the salvaged file.
        #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
        compression: CompressionArg,
    },
    /// Summarize a log: run, scene, messages per topic, decisions with units.
    Show {
        file: PathBuf,
        /// The summary as JSON on stdout (shape: docs/schemas/v1/audit-show.json).
        #[arg(long)]
        json: bool,
        /// Write the decisions over the run (margins against time, each decision's action) as SVG.
        #[arg(long, value_name = "FILE")]
        svg: Option<PathBuf>,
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
    /// (For the rotation record and tests.) A node's run without DDS: simulated samples at
    /// `--rate-hz` through the advisor into a run folder under DIR, rotated at
    /// `--rotate-bytes`; prints the run as JSON.
    #[command(hide = true)]
    SimulateRun {
        dir: PathBuf,
        #[command(flatten)]
        scene: super::SceneArgs,
        #[arg(long, default_value_t = 10_000)]
        samples: u64,
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        #[arg(long, default_value_t = audit::folder::DEFAULT_ROTATE_BYTES)]
        rotate_bytes: u64,
        #[arg(long, default_value_t = audit::folder::DEFAULT_ROTATE_S)]
        rotate_s: f64,
    },
    /// (For benchmarks and tests of large logs.) Writes a log of `--decisions` decisions, ten
    /// inputs and a forecast each, at the writer's speed: the advisor's forecasts of one period
    /// of the synthetic signal, repeated, restamped and chained (see
    /// `faultmargin::audit::bench::write_bulk_log`).
    #[command(hide = true)]
    BulkWriter {
        out: PathBuf,
        #[arg(long)]
        decisions: u64,
        /// Skip the fdatasync per decision (the file layout is the same).
        #[arg(long)]
        no_fsync: bool,
        #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
        compression: CompressionArg,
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

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Decisions logged per second (per-decision flush) and replay samples per second.
    Audit {
        /// One JSON row per figure instead of the table.
        #[arg(long)]
        json: bool,
        /// Fraction of the full workload (1 = the full workload of the published record).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Where to write the benchmark's files (default: a directory under the system temp).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
}

pub fn run(command: AuditCommand) -> Result<(), Error> {
    match command {
        AuditCommand::Verify { file, json } if file.is_dir() => {
            let r = audit::verify::verify_folder(&file)?;
            if json {
                return output::json(&r);
            }
            for run in &r.runs {
                let names: Vec<String> = run
                    .files
                    .iter()
                    .map(|f| {
                        Path::new(&f.path)
                            .file_name()
                            .map_or(f.path.clone(), |n| n.to_string_lossy().to_string())
                    })
                    .collect();
                println!(
                    "OK run folder {}: run {}, {} file(s), {} decisions chained across them, {}",
                    run.folder,
                    run.run_id,
                    run.files.len(),
                    run.decisions,
                    if run.complete {
                        "closed by its writer"
                    } else {
                        "its last file recovered after a crash"
                    }
                );
                for (name, f) in names.iter().zip(&run.files) {
                    println!(
                        "  {name}: {} decision(s), {} inputs, {} chunks, CRCs good{}",
                        f.decisions,
                        f.messages.get(audit::TOPIC_INPUT).copied().unwrap_or(0),
                        f.chunks,
                        if f.recovered.is_some() {
                            "; recovered"
                        } else {
                            ""
                        }
                    );
                }
                if run.files.len() > 1 {
                    println!(
                        "  links: each file names the one before it and continues its chain: {}",
                        names.join(" → ")
                    );
                }
            }
            Ok(())
        }
        AuditCommand::Verify { file, json } => {
            let r = super::progress::run("verifying", || audit::verify::verify_file(&file))?;
            if json {
                output::json(&r)?;
            } else {
                let counts: Vec<String> = r
                    .messages
                    .iter()
                    .map(|(t, n)| format!("{n} on {t}"))
                    .collect();
                println!(
                    "OK {}: run {}, scene {} (SHA-256 {} matches the attachment), {} {}{}; {}; \
                     {} chunks, CRCs good; {}",
                    r.path,
                    r.run_id,
                    r.scene_name,
                    r.scene_sha256,
                    r.decisions,
                    match (&r.recovered, r.decisions) {
                        (Some(_), _) => "decision(s) chained across the declared gaps",
                        (None, 1) => "decision",
                        (None, _) => "decisions chained from sequence 0",
                    },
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
                if let Some(gaps) = &r.recovered {
                    println!(
                        "this log was recovered: {} gap(s) declared where records were lost",
                        gaps.len()
                    );
                    for gap in gaps {
                        println!("  {gap}");
                    }
                }
            }
            Ok(())
        }
        AuditCommand::Recover {
            file,
            out: None,
            compression,
        } if file.is_dir() => {
            let done = audit::recover::recover_run_folder(&file, compression.into())?;
            if done.is_empty() {
                println!(
                    "every file of {} verifies: nothing to recover",
                    file.display()
                );
            }
            for f in &done {
                println!(
                    "recovered {} in place: {} messages ({} decisions) kept, {} bytes dropped; \
                     the file as left is {}",
                    f.file,
                    f.report.messages,
                    f.report.decisions,
                    f.report.dropped_bytes,
                    f.kept_as
                );
            }
            Ok(())
        }
        AuditCommand::Recover {
            out: None, file, ..
        } => Err(Error::Input {
            path: file.display().to_string(),
            message: "a file to recover needs OUT, the file to write (only a run folder is \
                      recovered in place)"
                .into(),
        }),
        AuditCommand::Recover {
            file,
            out: Some(out),
            compression,
        } => {
            let r = super::progress::run("recovering", || {
                audit::recover::recover_file(&file, &out, compression.into())
            })?;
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
            if !r.skipped.is_empty() {
                println!(
                    "skipped {} damaged stretch(es); the output declares {} gap(s):",
                    r.skipped.len(),
                    r.gaps
                );
                for why in &r.skipped {
                    println!("  {why}");
                }
            }
            Ok(())
        }
        AuditCommand::Show { file, json, svg } => {
            let s = super::progress::run("reading the log", || audit::show::summarize(&file))?;
            if let Some(path) = &svg {
                write_svg(path, &decisions_chart(&s))?;
                if !json {
                    eprintln!("wrote {}", path.display());
                }
            }
            if json {
                output::json(&s)?;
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
        AuditCommand::SimulateRun {
            dir,
            scene,
            samples,
            rate_hz,
            rotate_bytes,
            rotate_s,
        } => {
            let r = audit::folder::simulate_run(
                &dir,
                audit::folder::Simulation {
                    scene: scene.load()?,
                    scene_toml: scene.text()?,
                    settings: AdvisorSettings::default(),
                    samples,
                    rate_hz,
                    rotation: audit::folder::Rotation {
                        rotate_bytes,
                        rotate_s,
                    },
                    options: AuditOptions {
                        fsync: FsyncPolicy::Never,
                        ..AuditOptions::default()
                    },
                },
            )?;
            output::json(&r)
        }
        AuditCommand::BulkWriter {
            out,
            decisions,
            no_fsync,
            compression,
        } => {
            let options = AuditOptions {
                fsync: fsync_policy(no_fsync),
                compression: compression.into(),
                ..AuditOptions::default()
            };
            let b = audit::bench::write_bulk_log(&out, decisions, &options)?;
            println!(
                "wrote {} decisions, {} inputs, {} bytes into {} in {:.2} s",
                b.decisions,
                b.inputs,
                b.bytes,
                out.display(),
                b.seconds
            );
            Ok(())
        }
    }
}

fn fsync_policy(no_fsync: bool) -> FsyncPolicy {
    if no_fsync {
        FsyncPolicy::Never
    } else {
        FsyncPolicy::EveryDecision
    }
}

/// The decisions of a log against time since its start: the margin now and the smallest over
/// each decision's horizon (kPa), a marker per decision by action, and the zero margin.
fn decisions_chart(s: &audit::show::LogSummary) -> Chart {
    let kpa = |p: f64| p / 1e3;
    let line = |label: &str, f: fn(&audit::show::DecisionRow) -> Option<f64>| Curve {
        label: label.into(),
        points: s
            .decisions
            .iter()
            .filter_map(|d| Some((d.since_start_s, kpa(f(d)?))))
            .collect(),
        markers: Vec::new(),
        markers_only: false,
    };
    let mut curves = vec![
        line("margin now P_c − min P", |d| d.margin_pa),
        line("smallest margin over the horizon", |d| d.min_margin_pa),
    ];
    let mut actions: Vec<&str> = s.decisions.iter().map(|d| d.action.as_str()).collect();
    actions.sort_unstable();
    actions.dedup();
    for action in actions {
        curves.push(Curve {
            label: format!("decision: {action}"),
            points: Vec::new(),
            markers: s
                .decisions
                .iter()
                .filter(|d| d.action == action)
                // A decision without a forecast (no pressure measured yet) has no margin to
                // place it at; the title counts it.
                .filter_map(|d| Some((d.since_start_s, kpa(d.margin_pa?))))
                .collect(),
            markers_only: true,
        });
    }
    Chart {
        title: format!(
            "decisions of run {} ({} decisions)",
            s.run.get("run_id").map(String::as_str).unwrap_or("?"),
            s.decisions.len()
        ),
        x_label: "time since the run's first logged message (s)".into(),
        y_label: "margin (kPa; negative: beyond failure)".into(),
        curves,
        hlines: vec![HLine {
            label: "zero margin (failure)".into(),
            y: 0.0,
        }],
    }
}

fn crash_writer(out: &Path, samples: usize, interval_us: u64, no_fsync: bool) -> Result<(), Error> {
    let scene = Scene::builtin_default();
    let reference = scene.file.fluid.reference_pressure_pa;
    let options = AuditOptions {
        fsync: fsync_policy(no_fsync),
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
    for i in 0..samples {
        // One sample at a time: a long run must not hold its whole input.
        let sample = audit::bench::synthetic_sample(i, reference);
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
                output::json(&b)?;
            } else {
                print!("{}", audit::bench::render(&b));
            }
            Ok(())
        }
    }
}
