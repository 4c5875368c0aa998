//! `faultmargin replay`: reads a rosbag2 MCAP recording of `sensor_msgs/msg/FluidPressure` (a bag
//! directory with `metadata.yaml` and `.mcap` files, or a bare `.mcap`), feeds the samples in the
//! recording's order (file order, i.e. the order they were received) to the same [`Advisor`] the
//! live node drives, and writes the audit log with [`AuditWriter::log_step`], as the node does.
//! Given the same samples, the decisions are byte-identical to the live run's.
//!
//! A faultmargin audit log is itself a recording: its input channel holds every sample the node
//! received, rejected ones included, in the order received. Its stale holds (decisions made by
//! [`Advisor::on_silence`] when the node's clock saw silence, which no sample shows) are read
//! from its decision channel too, and the replay re-issues `on_silence` at each one's stamp at
//! the same point between samples, so the whole decision chain is reproduced, holds included.
//!
//! The live node computes forecasts on a thread of its own, so a decision is written when its
//! forecast is back (later samples may be logged before it), a request may be superseded by a
//! newer one, and a forecast past its deadline is answered by a hold. Each decision names the
//! input index its forecast was computed from ([`LoggedDecision`]); replaying an audit log
//! follows its decision channel: it computes each logged forecast at that index, writes each
//! decision where the log has it, and re-issues holds at their places, so timing decided
//! nothing the replay cannot reproduce.
//!
//! The replayed decisions are then compared with the recorded ones byte for byte
//! ([`Comparison`]): "N of N decisions identical to the recorded ones", or the first that differs.

use super::reader::{Mode, read_file};
use super::{AuditError, AuditOptions, AuditWriter, RunInfo};
use crate::advisor::{
    Advisor, AdvisorSettings, AdvisorStep, Forecaster, LoggedDecision, SampleOutcome, Trigger,
    is_silence_decision,
};
use crate::msgs::{Decision, FluidPressure, RosMessage, Time, from_cdr};
use crate::scene::Scene;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The samples of one topic of a recording, in recording order.
#[derive(Debug, Clone)]
pub struct Recording {
    pub topic: String,
    pub files: Vec<PathBuf>,
    pub samples: Vec<FluidPressure>,
    /// Stale holds of a faultmargin audit log (empty for a plain rosbag2 recording): the number
    /// of samples before each and its stamp, in order.
    pub silences: Vec<(usize, Time)>,
    /// Every decision of a faultmargin audit log (None for a plain recording, or a log with a
    /// decision that names no input): the number of samples before each and what it was.
    pub logged: Option<Vec<(usize, LoggedDecision)>>,
    /// The decisions a faultmargin audit log recorded (serialised, in order); None for a
    /// recording without a decision channel.
    pub decisions: Option<Vec<Vec<u8>>>,
}

/// The `.mcap` files of a bag directory in recording order (from `metadata.yaml`'s
/// `relative_file_paths` when present, else by name), or the file itself.
pub fn recording_files(path: &Path) -> Result<Vec<PathBuf>, AuditError> {
    let p = path.display().to_string();
    if !path.exists() {
        return Err(AuditError::Io {
            path: p,
            message: "no such file or directory".into(),
        });
    }
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let meta = path.join("metadata.yaml");
    let mut files = Vec::new();
    if let Ok(text) = std::fs::read_to_string(&meta) {
        if let Some(line) = text
            .lines()
            .find(|l| l.trim_start().starts_with("storage_identifier:"))
        {
            let id = line
                .split(':')
                .nth(1)
                .unwrap_or("")
                .trim()
                .trim_matches('\'');
            if id != "mcap" {
                return Err(AuditError::Recording {
                    path: meta.display().to_string(),
                    message: format!(
                        "storage_identifier is `{id}`; only MCAP recordings can be replayed \
                         (record with `ros2 bag record -s mcap`, or convert the bag)"
                    ),
                });
            }
        }
        let mut in_list = false;
        for line in text.lines() {
            let t = line.trim();
            if t.starts_with("relative_file_paths:") {
                in_list = true;
                continue;
            }
            if in_list {
                if let Some(item) = t.strip_prefix("- ") {
                    files.push(path.join(item.trim().trim_matches('\'').trim_matches('"')));
                } else if !t.is_empty() {
                    in_list = false;
                }
            }
        }
    }
    if files.is_empty() {
        let entries = std::fs::read_dir(path).map_err(|e| AuditError::Io {
            path: p.clone(),
            message: e.to_string(),
        })?;
        files = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
    }
    if files.is_empty() {
        return Err(AuditError::Recording {
            path: p,
            message: "a directory without .mcap files: not an MCAP rosbag2 recording".into(),
        });
    }
    Ok(files)
}

/// Reads the `FluidPressure` samples on `topic` (default: the recording's only topic of that
/// type) with clear errors for a file that is not MCAP, truncated, a topic that is absent (the
/// topics present are listed) or of the wrong type.
pub fn read_recording(path: &Path, topic: Option<&str>) -> Result<Recording, AuditError> {
    let files = recording_files(path)?;
    let mut chosen: Option<String> = topic.map(str::to_string);
    let mut samples = Vec::new();
    let mut silences = Vec::new();
    let mut logged: Option<Vec<(usize, LoggedDecision)>> = None;
    let mut unnamed = false;
    let mut decisions: Option<Vec<Vec<u8>>> = None;
    let mut found = false;
    let mut present = Vec::new();
    for file in &files {
        let fp = file.display().to_string();
        let c = read_file(file, Mode::Strict)?;
        present.push(c.topic_list());
        let topic = match &chosen {
            Some(t) => t.clone(),
            None => {
                let candidates: Vec<_> = c
                    .channels
                    .values()
                    .filter(|ch| {
                        c.schema_of(ch)
                            .is_some_and(|s| s.name == FluidPressure::TYPE_NAME)
                    })
                    .map(|ch| ch.topic.clone())
                    .collect();
                match candidates.as_slice() {
                    [one] => one.clone(),
                    [] => {
                        return Err(AuditError::Recording {
                            path: fp,
                            message: format!(
                                "no topic of type {}; topics present: {}",
                                FluidPressure::TYPE_NAME,
                                c.topic_list()
                            ),
                        });
                    }
                    many => {
                        return Err(AuditError::Recording {
                            path: fp,
                            message: format!(
                                "several {} topics ({}): choose one with --topic",
                                FluidPressure::TYPE_NAME,
                                many.join(", ")
                            ),
                        });
                    }
                }
            }
        };
        chosen = Some(topic.clone());
        let Some(ch) = c.channel_by_topic(&topic) else {
            continue;
        };
        found = true;
        let schema = c.schema_of(ch);
        let type_name = schema.map(|s| s.name.as_str()).unwrap_or("no schema");
        if type_name != FluidPressure::TYPE_NAME || ch.message_encoding != "cdr" {
            return Err(AuditError::Recording {
                path: fp,
                message: format!(
                    "topic {topic} carries {type_name} ({} encoding), expected {} (cdr)",
                    ch.message_encoding,
                    FluidPressure::TYPE_NAME
                ),
            });
        }
        let id = ch.id;
        // A faultmargin audit log's decision channel: its stale holds are replayed too.
        let decisions_id = c
            .channel_by_topic(super::TOPIC_DECISION)
            .filter(|d| {
                d.message_encoding == "cdr"
                    && c.schema_of(d)
                        .is_some_and(|s| s.name == Decision::TYPE_NAME)
            })
            .map(|d| d.id);
        if decisions_id.is_some() {
            logged.get_or_insert_with(Vec::new);
        }
        for m in c.messages.iter() {
            if Some(m.channel_id) == decisions_id {
                decisions.get_or_insert_with(Vec::new).push(m.data.clone());
                if let Ok(d) = from_cdr::<Decision>(&m.data) {
                    if is_silence_decision(&d) {
                        silences.push((samples.len(), d.header.stamp));
                    }
                    match LoggedDecision::of(&d) {
                        Some(what) => logged
                            .get_or_insert_with(Vec::new)
                            .push((samples.len(), what)),
                        None => unnamed = true,
                    }
                }
                continue;
            }
            if m.channel_id != id {
                continue;
            }
            let sample = from_cdr::<FluidPressure>(&m.data).map_err(|e| AuditError::Corrupt {
                path: fp.clone(),
                record: format!(
                    "message on {topic} (sequence {}, log time {} s, {})",
                    m.sequence,
                    super::ns_as_secs(m.log_time),
                    m.location
                ),
                message: e.to_string(),
            })?;
            samples.push(sample);
        }
    }
    let topic = chosen.unwrap_or_default();
    if !found {
        return Err(AuditError::TopicAbsent {
            path: path.display().to_string(),
            topic,
            present: present.join("; "),
        });
    }
    Ok(Recording {
        topic,
        files,
        samples,
        silences,
        logged: if unnamed { None } else { logged },
        decisions,
    })
}

/// What a replay did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    pub topic: String,
    pub samples: u64,
    pub accepted: u64,
    /// Rejected samples per kind (`OutOfOrder`, `Jump`, ...).
    pub rejected: BTreeMap<String, u64>,
    /// Decisions, stale holds included.
    pub decisions: u64,
    /// Stale holds re-issued from an audit log's decision channel.
    pub silences: u64,
    /// Against the decisions an audit log recorded (None: the recording had none to compare).
    pub comparison: Option<Comparison>,
}

/// How the replayed decisions compare with the ones the recording holds, byte for byte.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub recorded: u64,
    pub replayed: u64,
    /// Decisions identical, in order, before the first that differs (all of them when none do).
    pub identical: u64,
    /// The first that differs, in words; None when every decision is identical.
    pub first_difference: Option<String>,
}

impl Comparison {
    /// Whether the replay reproduced every recorded decision and no more.
    pub fn reproduces(&self) -> bool {
        self.first_difference.is_none()
    }

    /// The operator's line: "N of N decisions identical to the recorded ones", or the first
    /// that differs.
    pub fn sentence(&self) -> String {
        match &self.first_difference {
            None => format!(
                "{} of {} decisions identical to the recorded ones",
                self.identical, self.recorded
            ),
            Some(why) => format!(
                "{} of {} recorded decisions identical before the first that differs: {why}",
                self.identical, self.recorded
            ),
        }
    }
}

/// A decision in words for a difference report.
fn describe(bytes: &[u8]) -> String {
    match from_cdr::<Decision>(bytes) {
        Ok(d) => format!(
            "sequence {}, {} with margin {:.1} Pa ({})",
            d.sequence, d.action, d.forecast.margin_pa, d.reason
        ),
        Err(e) => format!("an unreadable decision ({e})"),
    }
}

/// Compares replayed decisions with recorded ones, in order, byte for byte.
pub fn compare_decisions(recorded: &[Vec<u8>], replayed: &[Vec<u8>]) -> Comparison {
    let identical = recorded
        .iter()
        .zip(replayed)
        .take_while(|(a, b)| a == b)
        .count();
    let first_difference = match (recorded.get(identical), replayed.get(identical)) {
        (None, None) => None,
        (Some(r), Some(p)) => Some(format!(
            "decision {} was {}; the replay gives {}",
            identical + 1,
            describe(r),
            describe(p)
        )),
        (Some(r), None) => Some(format!(
            "the replay ends after {identical} decisions; the recording goes on with {}",
            describe(r)
        )),
        (None, Some(p)) => Some(format!(
            "the recording ends after {identical} decisions; the replay goes on with {}",
            describe(p)
        )),
    };
    Comparison {
        recorded: recorded.len() as u64,
        replayed: replayed.len() as u64,
        identical: identical as u64,
        first_difference,
    }
}

/// The serialised decisions of the audit log at `path`, in order.
fn logged_decisions(path: &Path) -> Result<Vec<Vec<u8>>, AuditError> {
    let c = read_file(path, Mode::Strict)?;
    let id = c.channel_by_topic(super::TOPIC_DECISION).map(|ch| ch.id);
    Ok(c.messages
        .iter()
        .filter(|m| Some(m.channel_id) == id)
        .map(|m| m.data.clone())
        .collect())
}

/// Feeds samples to a fresh advisor and logs every step to `writer`.
pub fn replay_samples(
    samples: &[FluidPressure],
    advisor: &mut Advisor,
    writer: &mut AuditWriter,
) -> Result<ReplayReport, crate::Error> {
    replay_with_silences(samples, &[], advisor, writer)
}

/// Feeds samples to a fresh advisor and logs every step to `writer`, calling
/// [`Advisor::on_silence`] at each `(samples before, stamp)` of `silences` (in order) and logging
/// the hold as the node does.
pub fn replay_with_silences(
    samples: &[FluidPressure],
    silences: &[(usize, Time)],
    advisor: &mut Advisor,
    writer: &mut AuditWriter,
) -> Result<ReplayReport, crate::Error> {
    let mut report = ReplayReport::default();
    let mut pending = silences.iter().peekable();
    for (i, sample) in samples.iter().enumerate() {
        while let Some(&(_, stamp)) = pending.next_if(|&&(before, _)| before <= i) {
            writer.log_decision(&advisor.on_silence(stamp)?)?;
            report.silences += 1;
            report.decisions += 1;
        }
        let step = advisor.on_sample(sample)?;
        writer.log_step(sample, &step)?;
        report.samples += 1;
        match &step.outcome {
            SampleOutcome::Accepted => report.accepted += 1,
            SampleOutcome::Rejected { kind, .. } => {
                *report.rejected.entry(format!("{kind:?}")).or_insert(0) += 1
            }
        }
        if step.decision.is_some() {
            report.decisions += 1;
        }
    }
    for &(_, stamp) in pending {
        writer.log_decision(&advisor.on_silence(stamp)?)?;
        report.silences += 1;
        report.decisions += 1;
    }
    Ok(report)
}

/// Feeds samples to a fresh advisor as an audit log's decision channel says the node did
/// (`logged`: the samples before each decision, and what it was): each logged forecast is
/// computed after the input it names and its decision written where the log has it; holds are
/// re-issued at their places. A logged decision this replay cannot make (its input not a due
/// sample here) is an error, never skipped.
pub fn replay_logged(
    samples: &[FluidPressure],
    logged: &[(usize, LoggedDecision)],
    advisor: &mut Advisor,
    writer: &mut AuditWriter,
) -> Result<ReplayReport, crate::Error> {
    let mut report = ReplayReport::default();
    let mut forecaster = Forecaster::new(advisor.scene(), advisor.settings());
    let named = |want: fn(&LoggedDecision) -> Option<u64>| -> std::collections::BTreeSet<u64> {
        logged.iter().filter_map(|(_, d)| want(d)).collect()
    };
    let forecasts_wanted = named(|d| match d {
        LoggedDecision::Forecast(i) => Some(*i),
        _ => None,
    });
    let overdue_wanted = named(|d| match d {
        LoggedDecision::Overdue(i) => Some(*i),
        _ => None,
    });
    type Computed = (Trigger, Result<crate::forecast::Forecast, String>);
    let mut computed: BTreeMap<u64, Computed> = BTreeMap::new();
    let mut triggers: BTreeMap<u64, Trigger> = BTreeMap::new();
    let unmade = |what: &str, index: u64, before: usize| AuditError::Recording {
        path: "the log's decision channel".into(),
        message: format!(
            "a decision after {before} samples is the {what} of input #{index}, which is not a              sample this replay decided on before that point"
        ),
    };
    let mut events = logged.iter().peekable();
    for i in 0..=samples.len() {
        while let Some(&(before, what)) = events.next_if(|&&(before, _)| before <= i) {
            match what {
                LoggedDecision::Silence(stamp) => {
                    writer.log_decision(&advisor.on_silence(stamp)?)?;
                    report.silences += 1;
                }
                LoggedDecision::Overdue(index) => {
                    let trigger = triggers
                        .get(&index)
                        .ok_or_else(|| unmade("overdue hold", index, before))?;
                    writer.log_decision(&advisor.on_overdue(trigger)?)?;
                }
                LoggedDecision::Forecast(index) => {
                    let (trigger, result) = computed
                        .remove(&index)
                        .ok_or_else(|| unmade("forecast", index, before))?;
                    match result {
                        Ok(f) => {
                            let decision = advisor.commit(&trigger, &f)?;
                            let mut forecast = decision.forecast.clone();
                            forecast.compute_time_s = f.compute_time_s;
                            writer.log_forecast(&forecast)?;
                            writer.log_decision(&decision)?;
                        }
                        Err(e) => writer.log_decision(&advisor.commit_unforecast(&trigger, &e)?)?,
                    }
                }
            }
            report.decisions += 1;
        }
        let Some(sample) = samples.get(i) else {
            break;
        };
        let screened = advisor.screen_sample(sample)?;
        for op in &screened.ops {
            forecaster.apply(op)?;
        }
        if let Some(trigger) = screened.trigger {
            let index = trigger.input_index;
            if forecasts_wanted.contains(&index) {
                let result = forecaster.forecast().map_err(|e| e.to_string());
                computed.insert(index, (trigger.clone(), result));
            }
            if overdue_wanted.contains(&index) {
                triggers.insert(index, trigger);
            }
        }
        let step = AdvisorStep {
            outcome: screened.outcome,
            decision: None,
            forecast_compute_time_s: 0.0,
            notice: screened.notice,
        };
        writer.log_step(sample, &step)?;
        report.samples += 1;
        match &step.outcome {
            SampleOutcome::Accepted => report.accepted += 1,
            SampleOutcome::Rejected { kind, .. } => {
                *report.rejected.entry(format!("{kind:?}")).or_insert(0) += 1
            }
        }
    }
    Ok(report)
}

/// What a replay needs besides the recording.
pub struct ReplayConfig<'a> {
    pub scene: Scene,
    /// The scene file's text (attached to the log).
    pub scene_toml: String,
    pub settings: AdvisorSettings,
    pub options: AuditOptions,
    pub run_id: Option<&'a str>,
}

/// Replays `recording` (topic `topic` or its only FluidPressure topic) into the log at `out`.
pub fn replay(
    recording: &Path,
    topic: Option<&str>,
    out: &Path,
    config: ReplayConfig<'_>,
) -> Result<ReplayReport, crate::Error> {
    let rec = read_recording(recording, topic)?;
    let name = recording
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| recording.display().to_string());
    let run = RunInfo {
        run_id: config
            .run_id
            .map(str::to_string)
            .unwrap_or_else(|| format!("replay of {name}")),
        scene_name: config.scene.file.name.clone(),
        scene_toml: config.scene_toml,
    };
    let extra = BTreeMap::from([
        (
            "replay_recording".to_string(),
            recording.display().to_string(),
        ),
        ("replay_topic".to_string(), rec.topic.clone()),
        (
            "advisor_settings".to_string(),
            serde_json::to_string(&config.settings).unwrap_or_default(),
        ),
    ]);
    let mut writer = AuditWriter::create_with(out, &run, &config.options, &extra)?;
    let mut advisor = Advisor::new(config.scene, config.settings);
    let mut report = match &rec.logged {
        Some(logged) => replay_logged(&rec.samples, logged, &mut advisor, &mut writer)?,
        None => replay_with_silences(&rec.samples, &rec.silences, &mut advisor, &mut writer)?,
    };
    writer.finish()?;
    report.topic = rec.topic;
    if let Some(recorded) = &rec.decisions {
        report.comparison = Some(compare_decisions(recorded, &logged_decisions(out)?));
    }
    Ok(report)
}
