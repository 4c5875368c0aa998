//! The audit folder: where the node keeps its logs on the record by default. Each run gets a
//! folder of its own under the audit directory, named by its UTC start time
//! (`faultmargin-20261224T162003Z`), holding the run's files in order
//! (`faultmargin-20261224T162003Z_0000.mcap`, `_0001`, ...) and a rosbag2 `metadata.yaml`, so
//! the folder is a rosbag2 MCAP bag that `ros2 bag info`, the rosbags library and `faultmargin
//! replay` read as one recording.
//!
//! This module owns the file layout of a run, rotation and the cross-file link. A file is
//! closed (end record, summary, fsync) and the next one opened at the first decision after the
//! current file reached [`Rotation::rotate_bytes`] or spans [`Rotation::rotate_s`] of log time
//! (rotating only after a decision keeps each decision's inputs digest inside one file). Each
//! file is a complete audit log on its own; a file after the first states in its run metadata
//! record, which the record chain covers from the file's first link, the previous file's name,
//! its last chain link and the run's decisions so far ([`KEY_CONTINUES_FILE`] and siblings), and
//! its decisions carry on the previous file's decision chain. `audit verify DIR`
//! ([`super::verify::verify_folder`]) checks each file and each of these links.

use super::writer::LogEnd;
use super::{AuditError, AuditOptions, AuditWriter, RunInfo, hex};
use crate::advisor::AdvisorStep;
use crate::msgs::{Decision, DiagnosticArray, FailureForecast, FluidPressure};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Run-metadata key: the file's place in its run (0 for the first).
pub const KEY_PART: &str = "part";
/// Run-metadata key: the name of the run's previous file (files after the first).
pub const KEY_CONTINUES_FILE: &str = "continues_file";
/// Run-metadata key: the previous file's last record-chain link (its end record's).
pub const KEY_CONTINUES_CHAIN: &str = "continues_chain_sha256";
/// Run-metadata key: the run's decisions in the files before this one.
pub const KEY_CONTINUES_DECISIONS: &str = "continues_decisions";
/// Run-metadata key: the SHA-256 of the run's last decision before this file.
pub const KEY_CONTINUES_LAST_DECISION: &str = "continues_last_decision_sha256";

/// Default size a file may reach before the run rotates to the next (bytes).
pub const DEFAULT_ROTATE_BYTES: u64 = 64_000_000;
/// Default log time a file may span before the run rotates to the next (s).
pub const DEFAULT_ROTATE_S: f64 = 3600.0;

/// When a run moves to its next file; 0 turns a limit off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation {
    pub rotate_bytes: u64,
    pub rotate_s: f64,
}

impl Default for Rotation {
    fn default() -> Self {
        Rotation {
            rotate_bytes: DEFAULT_ROTATE_BYTES,
            rotate_s: DEFAULT_ROTATE_S,
        }
    }
}

/// Where a run's audit log goes.
#[derive(Debug, Clone, PartialEq)]
pub enum AuditTarget {
    /// One file, never rotated.
    File(PathBuf),
    /// A folder of run folders, rotated.
    Folder(PathBuf),
}

impl AuditTarget {
    /// A path as the operator gave it: a name ending in `.mcap` is one file, anything else a
    /// folder.
    pub fn from_path(path: &Path) -> AuditTarget {
        if path.extension().is_some_and(|e| e == "mcap") && !path.is_dir() {
            AuditTarget::File(path.to_path_buf())
        } else {
            AuditTarget::Folder(path.to_path_buf())
        }
    }
}

/// `20261224T162003Z` for a time in seconds since the Unix epoch (ISO 8601 basic, UTC).
pub fn utc_basic(epoch_s: u64) -> String {
    crate::units::iso8601_utc(epoch_s as f64)
        .split('.')
        .next()
        .unwrap_or_default()
        .replace(['-', ':'], "")
        + "Z"
}

/// The name of a run's file `part`.
pub fn part_file_name(run_folder: &str, part: u64) -> String {
    format!("{run_folder}_{part:04}.mcap")
}

/// A run's audit log: one file, or the rotated files of a run folder.
pub struct RunLog {
    /// The run folder (None: one file, no rotation).
    folder: Option<PathBuf>,
    run: RunInfo,
    options: AuditOptions,
    extra: BTreeMap<String, String>,
    rotation: Rotation,
    writer: Option<AuditWriter>,
    path: PathBuf,
    part: u64,
    /// Log time of the current file's first decision (ns).
    file_first_ns: Option<u64>,
    /// Every file of the run so far, in order, with its decisions.
    files: Vec<PathBuf>,
    /// Messages per topic in the finished files, for the bag's metadata.
    topics: BTreeMap<&'static str, u64>,
    /// The run's first and last log times (ns).
    times: Option<(u64, u64)>,
}

fn io_error(path: &Path, e: std::io::Error) -> AuditError {
    AuditError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

impl RunLog {
    /// Opens the run's log at `target`: the file itself, or a new run folder in the folder
    /// (created if absent) named by `started_epoch_s`. `run.run_id` names the run inside.
    pub fn create(
        target: &AuditTarget,
        started_epoch_s: u64,
        run: &RunInfo,
        options: &AuditOptions,
        extra: &BTreeMap<String, String>,
        rotation: Rotation,
    ) -> Result<RunLog, AuditError> {
        let (folder, path) = match target {
            AuditTarget::File(path) => (None, path.clone()),
            AuditTarget::Folder(dir) => {
                std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
                let base = format!("faultmargin-{}", utc_basic(started_epoch_s));
                let mut attempt = 1;
                let folder = loop {
                    let name = match attempt {
                        1 => base.clone(),
                        n => format!("{base}-{n}"),
                    };
                    let folder = dir.join(&name);
                    match std::fs::create_dir(&folder) {
                        Ok(()) => break folder,
                        // Another run started in the same second: the next name.
                        Err(e)
                            if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 100 =>
                        {
                            attempt += 1;
                        }
                        Err(e) => return Err(io_error(&folder, e)),
                    }
                };
                let path = folder.join(part_file_name(&folder_name(&folder), 0));
                (Some(folder), path)
            }
        };
        let mut extra = extra.clone();
        extra.insert(KEY_PART.into(), "0".into());
        let writer = AuditWriter::create_with(&path, run, options, &extra)?;
        let log = RunLog {
            folder,
            run: run.clone(),
            options: options.clone(),
            extra,
            rotation,
            writer: Some(writer),
            path: path.clone(),
            part: 0,
            file_first_ns: None,
            files: vec![path],
            topics: BTreeMap::new(),
            times: None,
        };
        log.write_bag_metadata()?;
        Ok(log)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The run folder (None for a single file).
    pub fn folder(&self) -> Option<&Path> {
        self.folder.as_deref()
    }

    /// Every file of the run so far, in order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    fn writer(&mut self) -> Result<&mut AuditWriter, AuditError> {
        let path = self.path.display().to_string();
        self.writer.as_mut().ok_or(AuditError::Write {
            path,
            message: "the log is already finished (an earlier rotation failed)".into(),
        })
    }

    fn seen(&mut self, topic: &'static str, stamp: crate::msgs::Time) {
        let t = super::stamp_ns(stamp);
        *self.topics.entry(topic).or_insert(0) += 1;
        self.times = Some(self.times.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
    }

    pub fn log_input(&mut self, sample: &FluidPressure) -> Result<(), AuditError> {
        self.writer()?.log_input(sample)?;
        self.seen(super::TOPIC_INPUT, sample.header.stamp);
        Ok(())
    }

    pub fn log_diagnostics(&mut self, diagnostics: &DiagnosticArray) -> Result<(), AuditError> {
        self.writer()?.log_diagnostics(diagnostics)?;
        self.seen(super::TOPIC_DIAGNOSTICS, diagnostics.header.stamp);
        Ok(())
    }

    pub fn log_forecast(&mut self, forecast: &FailureForecast) -> Result<(), AuditError> {
        self.writer()?.log_forecast(forecast)?;
        self.seen(super::TOPIC_FORECAST, forecast.header.stamp);
        Ok(())
    }

    /// [`AuditWriter::log_decision`]; then, past a rotation limit, the next file.
    pub fn log_decision(&mut self, decision: &Decision) -> Result<(), AuditError> {
        self.writer()?.log_decision(decision)?;
        self.seen(super::TOPIC_DECISION, decision.header.stamp);
        let t = super::stamp_ns(decision.header.stamp);
        let first = *self.file_first_ns.get_or_insert(t);
        if self.due(t.saturating_sub(first)) {
            self.rotate()?;
        }
        Ok(())
    }

    /// [`AuditWriter::log_step`]'s order, through this log (so a decision may rotate).
    pub fn log_step(
        &mut self,
        sample: &FluidPressure,
        step: &AdvisorStep,
    ) -> Result<(), AuditError> {
        self.log_input(sample)?;
        if let crate::advisor::SampleOutcome::Rejected { kind, reason } = &step.outcome {
            let d = super::writer::rejection_diagnostics(sample, &format!("{kind:?}"), reason);
            self.log_diagnostics(&d)?;
        }
        if let Some(decision) = &step.decision {
            let mut forecast = decision.forecast.clone();
            forecast.compute_time_s = step.forecast_compute_time_s;
            self.log_forecast(&forecast)?;
            self.log_decision(decision)?;
        }
        Ok(())
    }

    /// [`AuditWriter::checkpoint`]: everything logged so far survives a killed process.
    pub fn checkpoint(&mut self) -> Result<(), AuditError> {
        self.writer()?.checkpoint()
    }

    pub fn decisions_logged(&self) -> u64 {
        self.writer
            .as_ref()
            .map_or(0, AuditWriter::decisions_logged)
    }

    fn due(&self, file_span_ns: u64) -> bool {
        if self.folder.is_none() {
            return false;
        }
        let Some(w) = &self.writer else {
            return false;
        };
        let by_size =
            self.rotation.rotate_bytes > 0 && w.bytes_written() >= self.rotation.rotate_bytes;
        let by_time = self.rotation.rotate_s > 0.0
            && self.rotation.rotate_s.is_finite()
            && file_span_ns as f64 >= self.rotation.rotate_s * 1e9;
        by_size || by_time
    }

    /// Closes the current file and opens the next, which names it and its last link.
    fn rotate(&mut self) -> Result<(), AuditError> {
        let Some(folder) = self.folder.clone() else {
            return Ok(());
        };
        let writer = self.writer.take().ok_or(AuditError::Write {
            path: self.path.display().to_string(),
            message: "the log is already finished".into(),
        })?;
        let end = writer.finish_at_end()?;
        let previous_name = file_name(&self.path);
        self.part += 1;
        let path = folder.join(part_file_name(&folder_name(&folder), self.part));
        let mut extra = self.extra.clone();
        extra.insert(KEY_PART.into(), self.part.to_string());
        extra.insert(KEY_CONTINUES_FILE.into(), previous_name);
        extra.insert(KEY_CONTINUES_CHAIN.into(), hex(&end.chain_sha256));
        extra.insert(KEY_CONTINUES_DECISIONS.into(), end.decisions.to_string());
        extra.insert(
            KEY_CONTINUES_LAST_DECISION.into(),
            hex(&end.last_decision_sha256),
        );
        let writer = AuditWriter::create_continuing(&path, &self.run, &self.options, &extra, &end)?;
        self.writer = Some(writer);
        self.path = path.clone();
        self.files.push(path);
        self.file_first_ns = None;
        self.write_bag_metadata()
    }

    /// Finishes the current file (end record, summary, fsync) and the bag's metadata.
    pub fn finish(mut self) -> Result<LogEnd, AuditError> {
        let writer = self.writer.take().ok_or(AuditError::Write {
            path: self.path.display().to_string(),
            message: "the log is already finished".into(),
        })?;
        let end = writer.finish_at_end()?;
        self.write_bag_metadata()?;
        Ok(end)
    }

    /// rosbag2's `metadata.yaml` for the run folder (none for a single file), rewritten at each
    /// rotation and at the end (written beside, then renamed, so a reader never sees half).
    fn write_bag_metadata(&self) -> Result<(), AuditError> {
        let Some(folder) = &self.folder else {
            return Ok(());
        };
        let (first, last) = self.times.unwrap_or((0, 0));
        let text = bag_metadata_yaml(&self.files, &self.topics, first, last);
        let path = folder.join("metadata.yaml");
        let tmp = folder.join(".metadata.yaml.tmp");
        std::fs::write(&tmp, text).map_err(|e| io_error(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| io_error(&path, e))
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

fn folder_name(folder: &Path) -> String {
    file_name(folder)
}

/// The rosbag2 bag metadata (version 4, storage `mcap`) of a run folder: its files and topics
/// with their types, `cdr` serialization and message counts. QoS profiles are left empty (the
/// log is a record, not a replay of the node's QoS).
fn bag_metadata_yaml(
    files: &[PathBuf],
    topics: &BTreeMap<&'static str, u64>,
    first_ns: u64,
    last_ns: u64,
) -> String {
    use crate::msgs::RosMessage;
    let types: [(&str, &str); 4] = [
        (super::TOPIC_INPUT, FluidPressure::TYPE_NAME),
        (super::TOPIC_FORECAST, FailureForecast::TYPE_NAME),
        (super::TOPIC_DECISION, Decision::TYPE_NAME),
        (super::TOPIC_DIAGNOSTICS, DiagnosticArray::TYPE_NAME),
    ];
    let total: u64 = topics.values().sum();
    let mut y = String::new();
    y.push_str("rosbag2_bagfile_information:\n");
    y.push_str("  version: 4\n");
    y.push_str("  storage_identifier: mcap\n");
    y.push_str("  duration:\n");
    y.push_str(&format!(
        "    nanoseconds: {}\n",
        last_ns.saturating_sub(first_ns)
    ));
    y.push_str("  starting_time:\n");
    y.push_str(&format!("    nanoseconds_since_epoch: {first_ns}\n"));
    y.push_str(&format!("  message_count: {total}\n"));
    y.push_str("  topics_with_message_count:\n");
    for (topic, type_name) in types {
        y.push_str("    - topic_metadata:\n");
        y.push_str(&format!("        name: {topic}\n"));
        y.push_str(&format!("        type: {type_name}\n"));
        y.push_str("        serialization_format: cdr\n");
        y.push_str("        offered_qos_profiles: \"\"\n");
        y.push_str(&format!(
            "      message_count: {}\n",
            topics.get(topic).copied().unwrap_or(0)
        ));
    }
    y.push_str("  compression_format: \"\"\n");
    y.push_str("  compression_mode: \"\"\n");
    y.push_str("  relative_file_paths:\n");
    for f in files {
        y.push_str(&format!("    - {}\n", file_name(f)));
    }
    y
}

/// The `.mcap` files of a run folder in run order (by name: parts are numbered with leading
/// zeros), without any other file.
pub fn run_files(folder: &Path) -> Result<Vec<PathBuf>, AuditError> {
    let entries = std::fs::read_dir(folder).map_err(|e| io_error(folder, e))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    Ok(files)
}

/// What [`simulate_run`] wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SimulatedRun {
    pub folder: String,
    pub files: Vec<String>,
    /// Each file's size (bytes), in run order.
    pub file_bytes: Vec<u64>,
    pub samples: u64,
    pub decisions: u64,
    /// Wall time of the whole run (s).
    pub seconds: f64,
}

/// Sample `i` of a simulated input at `rate_hz`: absolute pressure (Pa) rising from
/// `reference_pa` by 0.5 Pa a sample to 2 kPa above it and down again (an 8000-sample period),
/// stamped from 1000 s, so that a run of any length stays inside the advisor's plausible band.
pub fn simulated_sample(i: u64, rate_hz: f64, reference_pa: f64) -> FluidPressure {
    const PERIOD: u64 = 8000;
    let k = i % PERIOD;
    let rise = if k < PERIOD / 2 { k } else { PERIOD - k };
    FluidPressure {
        header: crate::msgs::Header {
            stamp: crate::msgs::Time::from_secs_f64(1000.0 + i as f64 / rate_hz)
                .unwrap_or_default(),
            frame_id: "wellhead".into(),
        },
        fluid_pressure: reference_pa + 0.5 * rise as f64,
        variance: 1.0,
    }
}

/// What [`simulate_run`] feeds and how it writes.
pub struct Simulation {
    pub scene: crate::scene::Scene,
    /// The scene file's text (attached to each file).
    pub scene_toml: String,
    pub settings: crate::advisor::AdvisorSettings,
    pub samples: u64,
    pub rate_hz: f64,
    pub rotation: Rotation,
    pub options: AuditOptions,
}

/// A node's run without DDS: `samples` simulated samples ([`simulated_sample`]) through the
/// advisor and into a [`RunLog`] in a run folder under `dir`, rotated as `rotation` says: the
/// writer path the live node takes, every sample through [`RunLog::log_step`].
pub fn simulate_run(dir: &Path, sim: Simulation) -> Result<SimulatedRun, crate::Error> {
    let Simulation {
        scene,
        scene_toml,
        settings,
        samples,
        rate_hz,
        rotation,
        options,
    } = sim;
    let started = std::time::Instant::now();
    let reference = scene.file.fluid.reference_pressure_pa;
    let run = RunInfo {
        run_id: "simulated".into(),
        scene_name: scene.file.name.clone(),
        scene_toml,
    };
    let extra = BTreeMap::from([(
        "advisor_settings".to_string(),
        serde_json::to_string(&settings).unwrap_or_default(),
    )]);
    let epoch_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let target = AuditTarget::Folder(dir.to_path_buf());
    let mut log = RunLog::create(&target, epoch_s, &run, &options, &extra, rotation)?;
    let mut advisor = crate::advisor::Advisor::new(scene, settings);
    let mut decisions = 0;
    for i in 0..samples {
        let sample = simulated_sample(i, rate_hz, reference);
        let step = advisor.on_sample(&sample)?;
        decisions += u64::from(step.decision.is_some());
        log.log_step(&sample, &step)?;
    }
    let folder = log.folder().map(Path::to_path_buf).unwrap_or_default();
    let files = log.files().to_vec();
    log.finish()?;
    Ok(SimulatedRun {
        folder: folder.display().to_string(),
        file_bytes: files
            .iter()
            .map(|f| std::fs::metadata(f).map_or(0, |m| m.len()))
            .collect(),
        files: files.iter().map(|f| f.display().to_string()).collect(),
        samples,
        decisions,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_folders_are_named_by_their_utc_start_in_iso_8601_basic() {
        // 2026-12-24T16:20:03Z
        assert_eq!(utc_basic(1_798_129_203), "20261224T162003Z");
        assert_eq!(utc_basic(0), "19700101T000000Z");
        assert_eq!(
            part_file_name("faultmargin-20261224T162003Z", 12),
            "faultmargin-20261224T162003Z_0012.mcap"
        );
    }

    #[test]
    fn a_name_ending_in_mcap_is_one_file_anything_else_a_folder() {
        assert_eq!(
            AuditTarget::from_path(Path::new("/x/node.mcap")),
            AuditTarget::File("/x/node.mcap".into())
        );
        assert_eq!(
            AuditTarget::from_path(Path::new("audit")),
            AuditTarget::Folder("audit".into())
        );
        assert_eq!(
            AuditTarget::from_path(Path::new("/x/logs/")),
            AuditTarget::Folder("/x/logs/".into())
        );
    }
}
