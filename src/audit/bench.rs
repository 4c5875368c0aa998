//! `faultmargin bench audit`: throughput of the audit log. Decisions logged per second with the
//! per-decision flush (with and without fdatasync, per compression), and replay samples per
//! second (advisor + log, end to end from a recording file). Writes into a temporary directory.

use super::replay::{ReplayConfig, replay};
use super::{AuditOptions, AuditWriter, Compression, FsyncPolicy, RunInfo, verify};
use crate::advisor::{Advisor, AdvisorSettings};
use crate::msgs::{FluidPressure, Header, Time, decision_digest, to_cdr};
use crate::scene::{DEFAULT_SCENE_TOML, Scene};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Clone, Serialize)]
pub struct WriteFigure {
    pub compression: String,
    pub fsync: String,
    pub decisions: u64,
    pub seconds: f64,
    pub decisions_per_s: f64,
    pub bytes_per_decision: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReplayFigure {
    pub fsync: String,
    pub samples: u64,
    pub decisions: u64,
    pub seconds: f64,
    pub samples_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct AuditBench {
    pub write: Vec<WriteFigure>,
    pub replay: Vec<ReplayFigure>,
    pub verify_seconds: f64,
    pub verify_messages: u64,
    pub verify_messages_per_s: f64,
}

/// Samples in one period of [`synthetic_samples`]' signal (up and down again).
pub const SYNTHETIC_PERIOD_SAMPLES: usize = 4000;

/// A synthetic 10 Hz signal of absolute pressure (Pa): from the scene's reference up by 10 Pa a
/// sample to 20 kPa above it, down again, and so on, so that a log of any length stays inside
/// the advisor's plausible band and every sample is taken (a ramp without end would leave it).
pub fn synthetic_samples(n: usize, reference_pa: f64) -> Vec<FluidPressure> {
    (0..n).map(|i| synthetic_sample(i, reference_pa)).collect()
}

/// Sample `i` of [`synthetic_samples`], for writers that must not hold the whole signal.
pub fn synthetic_sample(i: usize, reference_pa: f64) -> FluidPressure {
    let half_period = SYNTHETIC_PERIOD_SAMPLES / 2;
    let k = i % SYNTHETIC_PERIOD_SAMPLES;
    let rise = if k < half_period {
        k
    } else {
        SYNTHETIC_PERIOD_SAMPLES - k
    };
    FluidPressure {
        header: Header {
            stamp: Time::from_secs_f64(1000.0 + i as f64 * 0.1).unwrap_or_default(),
            frame_id: "wellhead".into(),
        },
        fluid_pressure: reference_pa + 10.0 * rise as f64,
        variance: 1.0,
    }
}

/// What [`write_bulk_log`] wrote.
#[derive(Debug, Clone, Serialize)]
pub struct BulkLog {
    pub decisions: u64,
    pub inputs: u64,
    pub bytes: u64,
    pub seconds: f64,
}

/// Inputs logged before each decision of a bulk log (the advisor's 1 s cadence at 10 Hz).
const BULK_INPUTS_PER_DECISION: u64 = 10;

/// Writes a log of `decisions` decisions, each after 10 inputs and with its forecast, at the
/// writer's own speed: for benchmarks and tests of large logs (writer, verify and recover
/// memory and throughput). The advisor runs on one period of the synthetic signal; the log
/// then repeats that period's forecasts and advice, each restamped to its own samples and
/// chained as a node chains them (sequence, `previous_sha256`, `inputs_sha256` over the inputs
/// logged before it). `verify` and `recover` read it as any node's log; only the forecast
/// numbers are not recomputed per sample (the advisor's forecaster, stepped on every sample,
/// costs tens of times what writing does, so a log of a million decisions would take hours).
pub fn write_bulk_log(
    path: &Path,
    decisions: u64,
    options: &AuditOptions,
) -> Result<BulkLog, crate::Error> {
    let scene = Scene::builtin_default();
    let reference = scene.file.fluid.reference_pressure_pa;
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    let mut templates = Vec::new();
    for i in 0..SYNTHETIC_PERIOD_SAMPLES {
        let step = advisor.on_sample(&synthetic_sample(i, reference))?;
        if let Some(decision) = step.decision {
            templates.push((decision, step.forecast_compute_time_s));
        }
    }
    if templates.is_empty() {
        return Err(crate::Error::Output {
            path: path.display().to_string(),
            message: "the advisor made no decision on the synthetic signal".into(),
        });
    }
    let started = Instant::now();
    let mut w = AuditWriter::create_with(path, &run_info(), options, &Default::default())?;
    let mut previous = [0u8; 32];
    let mut next_sample = 0usize;
    for k in 0..decisions {
        let mut inputs = Sha256::new();
        let mut header = Header::default();
        for _ in 0..BULK_INPUTS_PER_DECISION {
            let sample = synthetic_sample(next_sample, reference);
            next_sample += 1;
            w.log_input(&sample)?;
            inputs.update(to_cdr(&sample)?);
            header = sample.header;
        }
        let (template, compute_time_s) = &templates[(k % templates.len() as u64) as usize];
        let mut decision = template.clone();
        decision.sequence = k;
        decision.schedule.header = header.clone();
        decision.schedule.start_time = header.stamp;
        decision.forecast.header = header.clone();
        decision.header = header;
        decision.inputs_sha256 = inputs.finalize().into();
        decision.previous_sha256 = previous;
        previous = decision_digest(&decision)?;
        let mut forecast = decision.forecast.clone();
        forecast.compute_time_s = *compute_time_s;
        w.log_forecast(&forecast)?;
        w.log_decision(&decision)?;
    }
    w.finish()?;
    let seconds = started.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(BulkLog {
        decisions,
        inputs: decisions * BULK_INPUTS_PER_DECISION,
        bytes,
        seconds,
    })
}

fn run_info() -> RunInfo {
    RunInfo {
        run_id: "bench".into(),
        scene_name: "paper_L384".into(),
        scene_toml: DEFAULT_SCENE_TOML.into(),
    }
}

/// Logs `decisions` decisions (10 inputs, one forecast each) and times it.
pub fn bench_write(
    dir: &Path,
    decisions: u64,
    compression: Compression,
    fsync: FsyncPolicy,
) -> Result<WriteFigure, crate::Error> {
    let path = dir.join(format!("write-{}-{fsync:?}.mcap", compression.name()));
    let options = AuditOptions {
        fsync,
        compression,
        ..AuditOptions::default()
    };
    let scene = Scene::builtin_default();
    let reference = scene.file.fluid.reference_pressure_pa;
    let samples = synthetic_samples(10 * decisions as usize, reference);
    // Realistic decisions from the advisor (placeholder forecast until the engine lands).
    let mut advisor = Advisor::new(
        scene,
        AdvisorSettings {
            decision_period_s: 1.0,
            ..AdvisorSettings::default()
        },
    );
    let mut steps = Vec::with_capacity(samples.len());
    for s in &samples {
        steps.push(advisor.on_sample(s)?);
    }
    let started = Instant::now();
    let mut w = AuditWriter::create_with(&path, &run_info(), &options, &Default::default())?;
    let mut logged = 0;
    for (s, step) in samples.iter().zip(&steps) {
        w.log_step(s, step)?;
        if step.decision.is_some() {
            logged += 1;
        }
    }
    w.finish()?;
    let seconds = started.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok(WriteFigure {
        compression: compression.name().into(),
        fsync: format!("{fsync:?}"),
        decisions: logged,
        seconds,
        decisions_per_s: logged as f64 / seconds,
        bytes_per_decision: bytes as f64 / logged.max(1) as f64,
    })
}

/// Every figure; `scale` = 1 for the published record (docs/runs/…-bench-audit), smaller for a quick run.
pub fn run(dir: &Path, scale: f64) -> Result<AuditBench, crate::Error> {
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::Output {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    // At least two of each, so a quick run (`--scale 0.00001`) still has a rate to report.
    let n = |base: f64| ((base * scale).round() as u64).max(2);
    let mut write = Vec::new();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        write.push(bench_write(
            dir,
            n(2000.0),
            compression,
            FsyncPolicy::EveryDecision,
        )?);
        write.push(bench_write(
            dir,
            n(20000.0),
            compression,
            FsyncPolicy::Never,
        )?);
    }

    // Replay: a recording (itself an MCAP file of FluidPressure) → advisor → log; as the CLI
    // runs it (flush per decision, one fsync at the end), and with fsync per decision.
    let scene = Scene::builtin_default();
    let reference = scene.file.fluid.reference_pressure_pa;
    let mut replay_figures = Vec::new();
    let mut verify_seconds = 0.0;
    let mut verify_messages = 0;
    for (fsync, samples) in [
        (FsyncPolicy::Never, n(100000.0)),
        (FsyncPolicy::EveryDecision, n(10000.0)),
    ] {
        let recording = dir.join(format!("recording-{fsync:?}.mcap"));
        write_fluid_pressure_recording(
            &recording,
            "/pressure",
            &synthetic_samples(samples as usize, reference),
        )?;
        let out = dir.join(format!("replay-{fsync:?}.mcap"));
        let started = Instant::now();
        let report = replay(
            &recording,
            None,
            &out,
            ReplayConfig {
                scene: scene.clone(),
                scene_toml: DEFAULT_SCENE_TOML.into(),
                settings: AdvisorSettings::default(),
                options: AuditOptions {
                    fsync,
                    ..AuditOptions::default()
                },
                run_id: Some("bench"),
            },
        )?;
        let seconds = started.elapsed().as_secs_f64();
        replay_figures.push(ReplayFigure {
            fsync: format!("{fsync:?}"),
            samples: report.samples,
            decisions: report.decisions,
            seconds,
            samples_per_s: report.samples as f64 / seconds,
        });
        if fsync == FsyncPolicy::Never {
            let started = Instant::now();
            let verified = verify::verify_file(&out)?;
            verify_seconds = started.elapsed().as_secs_f64();
            verify_messages = verified.messages.values().sum();
        }
    }
    Ok(AuditBench {
        write,
        replay: replay_figures,
        verify_seconds,
        verify_messages,
        verify_messages_per_s: verify_messages as f64 / verify_seconds,
    })
}

/// Writes a bare rosbag2-style MCAP (profile `ros2`, one `sensor_msgs/msg/FluidPressure` topic).
pub fn write_fluid_pressure_recording(
    path: &Path,
    topic: &str,
    samples: &[FluidPressure],
) -> Result<(), crate::Error> {
    use crate::msgs::RosMessage;
    let p = path.display().to_string();
    let err = |e: mcap::McapError| super::AuditError::Write {
        path: p.clone(),
        message: e.to_string(),
    };
    let file = std::fs::File::create(path).map_err(|e| super::AuditError::Io {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(file))
        .map_err(err)?;
    let schema = w
        .add_schema(
            FluidPressure::TYPE_NAME,
            "ros2msg",
            FluidPressure::schema_text().as_bytes(),
        )
        .map_err(err)?;
    let channel = w
        .add_channel(schema, topic, "cdr", &Default::default())
        .map_err(err)?;
    for (i, s) in samples.iter().enumerate() {
        let t = super::stamp_ns(s.header.stamp);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &to_cdr(s)?,
        )
        .map_err(err)?;
    }
    w.finish().map_err(err)?;
    Ok(())
}

/// Text form of the figures.
pub fn render(b: &AuditBench) -> String {
    let mut out = String::from(
        "audit log write, per-decision flush (10 inputs + 1 forecast + 1 decision per decision):\n",
    );
    for w in &b.write {
        out.push_str(&format!(
            "  {:>5} fsync={:<13} {:>7} decisions in {:>7.3} s: {:>10.0} decisions/s, {:>6.0} bytes/decision\n",
            w.compression, w.fsync, w.decisions, w.seconds, w.decisions_per_s, w.bytes_per_decision
        ));
    }
    for r in &b.replay {
        out.push_str(&format!(
            "replay (read recording + advisor + log), fsync={:<13} {:>7} samples, {:>6} decisions in {:>7.3} s: {:>8.0} samples/s\n",
            r.fsync, r.samples, r.decisions, r.seconds, r.samples_per_s
        ));
    }
    out.push_str(&format!(
        "verify of the first replay log: {} messages in {:.3} s, {:.0} messages/s\n",
        b.verify_messages, b.verify_seconds, b.verify_messages_per_s
    ));
    out
}
