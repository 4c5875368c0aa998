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

use super::bag::{self, Bag, Item, Want};
use super::{AuditError, AuditOptions, AuditWriter, RunInfo};
use crate::advisor::{
    Advisor, AdvisorSettings, AdvisorStep, Forecaster, LoggedDecision, SampleOutcome, Trigger,
    is_silence_decision,
};
use crate::msgs::{Decision, FluidPressure, Time, from_cdr};
use crate::scene::Scene;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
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

/// Every decision of a log: the samples before it, and what it was.
type LoggedDecisions = Vec<(usize, LoggedDecision)>;

/// What a recording's decision channel says, gathered as it is read.
#[derive(Default)]
struct DecisionNotes {
    silences: Vec<(usize, Time)>,
    logged: Vec<(usize, LoggedDecision)>,
    /// A decision that names no input: the log predates input indices, so only its holds are
    /// placed.
    unnamed: bool,
    decisions: Vec<Vec<u8>>,
}

impl DecisionNotes {
    fn add(&mut self, payload: &[u8], samples_before: u64) {
        let before = samples_before as usize;
        self.decisions.push(payload.to_vec());
        if let Ok(d) = from_cdr::<Decision>(payload) {
            if is_silence_decision(&d) {
                self.silences.push((before, d.header.stamp));
            }
            match LoggedDecision::of(&d) {
                Some(what) => self.logged.push((before, what)),
                None => self.unnamed = true,
            }
        }
    }

    /// `(logged, decisions)` as [`Recording`] holds them.
    fn split(self, channel: bool) -> (Option<LoggedDecisions>, Option<Vec<Vec<u8>>>) {
        if !channel {
            return (None, None);
        }
        let logged = (!self.unnamed).then_some(self.logged);
        (logged, Some(self.decisions))
    }
}

/// Reads the `FluidPressure` samples on `topic` (default: the recording's only topic of that
/// type) into memory, with the decisions of a faultmargin audit log; clear errors for a file
/// that is not MCAP, truncated, a topic that is absent (the topics present are listed) or of
/// the wrong type. [`replay`] streams instead; this is for callers that want the samples.
pub fn read_recording(path: &Path, topic: Option<&str>) -> Result<Recording, AuditError> {
    let bag = Bag::open(path)?;
    let mut samples = Vec::new();
    let mut notes = DecisionNotes::default();
    let want = Want {
        samples: true,
        decisions: true,
    };
    let streamed = bag::stream(&bag, topic, want, &mut |item| {
        match item {
            Item::Sample { sample, .. } => samples.push(sample),
            Item::Decision {
                payload,
                samples_before,
            } => notes.add(payload, samples_before),
        }
        Ok::<(), AuditError>(())
    })?;
    let silences = std::mem::take(&mut notes.silences);
    let (logged, decisions) = notes.split(streamed.decision_channel);
    Ok(Recording {
        topic: streamed.topic,
        files: bag.files,
        samples,
        silences,
        logged,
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

/// The serialised decisions of the audit log at `path`, in order, read as a stream.
fn logged_decisions(path: &Path) -> Result<Vec<Vec<u8>>, AuditError> {
    let mut decisions = Vec::new();
    let want = Want {
        samples: false,
        decisions: true,
    };
    bag::stream(&Bag::open(path)?, None, want, &mut |item| {
        if let Item::Decision { payload, .. } = item {
            decisions.push(payload.to_vec());
        }
        Ok::<(), AuditError>(())
    })?;
    Ok(decisions)
}

/// Counts one sample's outcome into `report`.
fn tally(report: &mut ReplayReport, outcome: &SampleOutcome) {
    report.samples += 1;
    match outcome {
        SampleOutcome::Accepted => report.accepted += 1,
        SampleOutcome::Rejected { kind, .. } => {
            *report.rejected.entry(format!("{kind:?}")).or_insert(0) += 1
        }
    }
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
    let mut engine = Engine::Plain(PlainReplay::new(silences));
    for sample in samples {
        engine.sample(sample, advisor, writer)?;
    }
    engine.finish(advisor, writer)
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
    let mut engine = Engine::Logged(Box::new(LoggedReplay::new(logged, advisor)));
    for sample in samples {
        engine.sample(sample, advisor, writer)?;
    }
    engine.finish(advisor, writer)
}

/// A replay fed one sample at a time, so a recording can be streamed through it.
enum Engine<'a> {
    Plain(PlainReplay<'a>),
    Logged(Box<LoggedReplay<'a>>),
}

impl Engine<'_> {
    fn sample(
        &mut self,
        sample: &FluidPressure,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<(), crate::Error> {
        match self {
            Engine::Plain(r) => r.sample(sample, advisor, writer),
            Engine::Logged(r) => r.sample(sample, advisor, writer),
        }
    }

    fn finish(
        self,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<ReplayReport, crate::Error> {
        match self {
            Engine::Plain(mut r) => {
                r.holds_until(usize::MAX, advisor, writer)?;
                Ok(r.report)
            }
            Engine::Logged(mut r) => {
                r.events_until(r.fed, advisor, writer)?;
                Ok(r.report)
            }
        }
    }
}

/// Every sample through [`Advisor::on_sample`], with stale holds at their places.
struct PlainReplay<'a> {
    silences: &'a [(usize, Time)],
    next: usize,
    fed: usize,
    report: ReplayReport,
}

impl<'a> PlainReplay<'a> {
    fn new(silences: &'a [(usize, Time)]) -> Self {
        PlainReplay {
            silences,
            next: 0,
            fed: 0,
            report: ReplayReport::default(),
        }
    }

    /// Issues the holds that come after at most `fed` samples.
    fn holds_until(
        &mut self,
        fed: usize,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<(), crate::Error> {
        while let Some(&(before, stamp)) = self.silences.get(self.next) {
            if before > fed {
                break;
            }
            writer.log_decision(&advisor.on_silence(stamp)?)?;
            self.report.silences += 1;
            self.report.decisions += 1;
            self.next += 1;
        }
        Ok(())
    }

    fn sample(
        &mut self,
        sample: &FluidPressure,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<(), crate::Error> {
        self.holds_until(self.fed, advisor, writer)?;
        let step = advisor.on_sample(sample)?;
        writer.log_step(sample, &step)?;
        tally(&mut self.report, &step.outcome);
        if step.decision.is_some() {
            self.report.decisions += 1;
        }
        self.fed += 1;
        Ok(())
    }
}

type Computed = (Trigger, Result<crate::forecast::Forecast, String>);

/// Samples screened, forecasts computed where the log names them and written where it has
/// them.
struct LoggedReplay<'a> {
    logged: &'a [(usize, LoggedDecision)],
    next: usize,
    fed: usize,
    forecaster: Forecaster,
    forecasts_wanted: BTreeSet<u64>,
    overdue_wanted: BTreeSet<u64>,
    computed: BTreeMap<u64, Computed>,
    triggers: BTreeMap<u64, Trigger>,
    report: ReplayReport,
}

impl<'a> LoggedReplay<'a> {
    fn new(logged: &'a [(usize, LoggedDecision)], advisor: &Advisor) -> Self {
        let named = |want: fn(&LoggedDecision) -> Option<u64>| -> BTreeSet<u64> {
            logged.iter().filter_map(|(_, d)| want(d)).collect()
        };
        LoggedReplay {
            logged,
            next: 0,
            fed: 0,
            forecaster: Forecaster::new(advisor.scene(), advisor.settings()),
            forecasts_wanted: named(|d| match d {
                LoggedDecision::Forecast(i) => Some(*i),
                _ => None,
            }),
            overdue_wanted: named(|d| match d {
                LoggedDecision::Overdue(i) => Some(*i),
                _ => None,
            }),
            computed: BTreeMap::new(),
            triggers: BTreeMap::new(),
            report: ReplayReport::default(),
        }
    }

    /// Writes the logged decisions that come after at most `fed` samples.
    fn events_until(
        &mut self,
        fed: usize,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<(), crate::Error> {
        let unmade = |what: &str, index: u64, before: usize| AuditError::Recording {
            path: "the log's decision channel".into(),
            message: format!(
                "a decision after {before} samples is the {what} of input #{index}, which is \
                 not a sample this replay decided on before that point"
            ),
        };
        while let Some(&(before, what)) = self.logged.get(self.next) {
            if before > fed {
                break;
            }
            self.next += 1;
            match what {
                LoggedDecision::Silence(stamp) => {
                    writer.log_decision(&advisor.on_silence(stamp)?)?;
                    self.report.silences += 1;
                }
                LoggedDecision::Overdue(index) => {
                    let trigger = self
                        .triggers
                        .get(&index)
                        .ok_or_else(|| unmade("overdue hold", index, before))?;
                    writer.log_decision(&advisor.on_overdue(trigger)?)?;
                }
                LoggedDecision::Forecast(index) => {
                    let (trigger, result) = self
                        .computed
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
            self.report.decisions += 1;
        }
        Ok(())
    }

    fn sample(
        &mut self,
        sample: &FluidPressure,
        advisor: &mut Advisor,
        writer: &mut AuditWriter,
    ) -> Result<(), crate::Error> {
        self.events_until(self.fed, advisor, writer)?;
        let screened = advisor.screen_sample(sample)?;
        for op in &screened.ops {
            self.forecaster.apply(op)?;
        }
        if let Some(trigger) = screened.trigger {
            let index = trigger.input_index;
            if self.forecasts_wanted.contains(&index) {
                let result = self.forecaster.forecast().map_err(|e| e.to_string());
                self.computed.insert(index, (trigger.clone(), result));
            }
            if self.overdue_wanted.contains(&index) {
                self.triggers.insert(index, trigger);
            }
        }
        let step = AdvisorStep {
            outcome: screened.outcome,
            decision: None,
            forecast_compute_time_s: 0.0,
            notice: screened.notice,
        };
        writer.log_step(sample, &step)?;
        tally(&mut self.report, &step.outcome);
        self.fed += 1;
        Ok(())
    }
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
    let bag = Bag::open(recording)?;
    // A faultmargin audit log says where each decision was made: a first pass reads its
    // decision channel (a fraction of the log), the second streams the samples past it.
    let own_log = bag.library()?.starts_with("faultmargin");
    let chosen = bag::topic_of(&bag, topic)?;
    let mut notes = DecisionNotes::default();
    let mut decision_channel = false;
    if own_log {
        let want = Want {
            samples: false,
            decisions: true,
        };
        let first = bag::stream(&bag, topic, want, &mut |item| {
            if let Item::Decision {
                payload,
                samples_before,
            } = item
            {
                notes.add(payload, samples_before);
            }
            Ok::<(), AuditError>(())
        })?;
        decision_channel = first.decision_channel;
    }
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
        ("replay_topic".to_string(), chosen.clone()),
        (
            "advisor_settings".to_string(),
            serde_json::to_string(&config.settings).unwrap_or_default(),
        ),
    ]);
    let mut writer = AuditWriter::create_with(out, &run, &config.options, &extra)?;
    let mut advisor = Advisor::new(config.scene, config.settings);
    let silences = std::mem::take(&mut notes.silences);
    let (logged, recorded) = notes.split(decision_channel);
    let mut engine = match &logged {
        Some(logged) => Engine::Logged(Box::new(LoggedReplay::new(logged, &advisor))),
        None => Engine::Plain(PlainReplay::new(&silences)),
    };
    let want = Want {
        samples: true,
        decisions: false,
    };
    let streamed = bag::stream(&bag, topic, want, &mut |item| match item {
        Item::Sample { sample, .. } => engine.sample(&sample, &mut advisor, &mut writer),
        Item::Decision { .. } => Ok(()),
    })?;
    let mut report = engine.finish(&mut advisor, &mut writer)?;
    writer.finish()?;
    report.topic = streamed.topic;
    if let Some(recorded) = &recorded {
        report.comparison = Some(compare_decisions(recorded, &logged_decisions(out)?));
    }
    Ok(report)
}
