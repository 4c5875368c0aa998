//! The node's logic without the middleware: it drives the [`Advisor`] with each sample, owns the
//! clock-driven part the advisor must not have (staleness, the "hold" advice on silence, the
//! periodic `/diagnostics` status, throttled WARNs for rejected samples) and says what to
//! publish and log, in order, as [`Output`]s. The DDS glue in [`super::node`] only moves bytes,
//! so everything here is testable without a network.
//!
//! Times: `now_s` is a monotonic clock in seconds (the caller's `Instant` epoch); `wall` is the
//! ROS time stamped on the node's own messages (diagnostics). Decisions and forecasts carry the
//! stamp of the sample that triggered them, never the wall clock. The one decision no sample
//! triggers, the stale hold ([`Advisor::on_silence`]), is stamped in the sensor's time base: the
//! last accepted sample's stamp plus the monotonic time since it arrived (`silence_stamp`);
//! only when no sample was ever accepted does it take `wall`. The stamp is logged with the
//! decision, and a replay re-issues the hold at it.
//!
//! Stamps are checked against the receive time before anything else sees them
//! ([`NodeCore::admit`]): the sensor's clock may run on its own time base, so the offset of its
//! stamps from `wall` is learned from the first sample (re-learned from the second if they
//! disagree, so one glitched first stamp cannot lock the node out), and a stamp more than
//! [`NodeCore::with_stamp_window`] off that offset is refused at the door, recorded as a rejection but kept out of the audited input stream, so a
//! replay of the log (which has no receive times) makes the same decisions. A stream of samples
//! that are all rejected for the staleness limit is a locked-out state: an ERROR naming the
//! latest reason, not a STALE.
//!
//! Forecasts run inline ([`NodeCore::new`]: tests, benchmarks) or on the forecast thread
//! ([`NodeCore::with_forecast_thread`], the node): then [`NodeCore::on_sample`] only screens and
//! queues, and a decision comes out of [`NodeCore::on_answer`] when its forecast is back. A
//! trigger still waiting `forecast_deadline_s` after its sample is answered on the next tick by a
//! chained hold and a WARN ([`Advisor::on_overdue`]), so decisions keep their cadence whatever a
//! forecast costs; the late forecast still makes its decision. The thread's queue is bounded by
//! refusing samples at the door past [`MAX_FORECAST_BACKLOG`] jobs, like the stamp window: kept
//! out of the audited input stream.

use super::worker::{Answer, ForecastWorker, Job};
use crate::advisor::{Advisor, Forecaster, LiveOp, Rejection, SampleOutcome, Trigger};
use crate::audit::writer::rejection_diagnostics;
use crate::msgs::{
    Decision, DiagnosticArray, DiagnosticStatus, FailureForecast, FluidPressure, Header, KeyValue,
    PressureSchedule, Time,
};

/// Name of the node's status in `/diagnostics` until [`NodeCore::with_identity`] names it.
pub const DIAGNOSTIC_NAME: &str = "faultmargin: advisor";
/// `hardware_id` of the node's status until [`NodeCore::with_identity`] names it.
pub const HARDWARE_ID: &str = "faultmargin";

/// One thing to do, in the order given: log a decision before publishing its schedule. The
/// order of the audit records is [`crate::audit::AuditWriter::log_step`]'s: the sample (logged
/// by the caller before [`NodeCore::on_sample`]), its rejection record, then the forecast and
/// the decision.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// For the audit log only: the rejection of the sample just fed, with its reason (one per
    /// rejected sample; `/diagnostics` gets throttled WARNs instead).
    Rejection(DiagnosticArray),
    /// A decision for the audit log (not published on its own topic), with the forecast to log
    /// just before it (measured compute time; `None` for a hold, which runs none) and how long
    /// its trigger waited for it (s, monotonic; `None` for a hold).
    Decision {
        decision: Box<Decision>,
        forecast: Option<FailureForecast>,
        waited_s: Option<f64>,
    },
    Schedule(PressureSchedule),
    Forecast(FailureForecast),
    Diagnostics(DiagnosticArray),
}

/// The health the node reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// No sample yet and not stale yet.
    Waiting,
    Ok,
    Stale,
}

/// Counts kept over the node's life.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub received: u64,
    pub accepted: u64,
    pub not_finite: u64,
    pub negative_absolute: u64,
    pub out_of_order: u64,
    pub duplicate: u64,
    pub jump: u64,
    pub bad_stamp: u64,
    pub implausible: u64,
    /// Refused by [`NodeCore::admit`] (stamp too far from the receive time).
    pub stamp_window: u64,
    /// Refused by [`NodeCore::admit`] (the forecast thread too far behind).
    pub forecaster_behind: u64,
    /// Forecast requests not computed because a later one was queued (newest wins).
    pub forecasts_superseded: u64,
    /// Triggers answered by a hold because their forecast was past its deadline.
    pub forecasts_overdue: u64,
    /// Forecaster restarts (a gap, or a provisional sample replaced).
    pub restarts: u64,
    pub decisions: u64,
    pub stale_episodes: u64,
    /// Stale holds that went into the decision chain (`Advisor::on_silence`).
    pub silence_decisions: u64,
    /// Advisor errors (a message that could not be encoded): reported as ERROR, never fatal.
    pub errors: u64,
}

impl Counters {
    pub fn rejected(&self) -> u64 {
        self.not_finite
            + self.negative_absolute
            + self.out_of_order
            + self.duplicate
            + self.jump
            + self.bad_stamp
            + self.implausible
            + self.stamp_window
            + self.forecaster_behind
    }
}

/// Clock-driven settings of the core (from `NodeSettings::timing`).
#[derive(Debug, Clone, PartialEq)]
pub struct CoreTiming {
    pub staleness_s: f64,
    pub diagnostics_period_s: f64,
    pub warn_min_interval_s: f64,
    /// A trigger whose forecast is not back this long after its sample is answered by a hold.
    pub forecast_deadline_s: f64,
}

impl CoreTiming {
    /// The core's part of the node's `[timing]` settings.
    pub fn from_settings(t: &super::settings::TimingSection) -> CoreTiming {
        CoreTiming {
            staleness_s: t.staleness_s,
            diagnostics_period_s: t.diagnostics_period_s,
            warn_min_interval_s: t.warn_min_interval_s,
            forecast_deadline_s: t.forecast_deadline_s,
        }
    }
}

/// Most jobs queued for the forecast thread before samples are refused at the door
/// ([`Rejection::ForecasterBehind`]): a bound on the queue's memory (2¹⁸ jobs, some 10 MB;
/// over four minutes of a 1 kHz sensor).
pub const MAX_FORECAST_BACKLOG: usize = 1 << 18;

/// How a forecast thread that ended is reported.
const THREAD_GONE: &str = "the forecast thread has ended";

/// Where forecasts run: on the caller's thread (tests, benchmarks) or the forecast thread.
enum Runner {
    Inline(Box<Forecaster>),
    Worker {
        worker: ForecastWorker,
        /// Set once the thread is found gone (reported once).
        gone: bool,
    },
}

/// A trigger sent to the forecast thread and not answered yet.
struct Pending {
    trigger: Trigger,
    received_s: f64,
    /// Whether its overdue hold went out.
    held: bool,
}

/// The node's state between events.
pub struct NodeCore {
    advisor: Advisor,
    timing: CoreTiming,
    started_s: f64,
    last_accepted_s: Option<f64>,
    /// Stamp of the last accepted sample (the sensor's time base, for the stale hold's stamp).
    last_accepted_stamp: Option<Time>,
    /// Excess boundary pressure of the last accepted sample (Pa).
    last_excess_pa: Option<f64>,
    last_decision: Option<Decision>,
    health: Health,
    last_status_s: Option<f64>,
    last_warn_s: Option<f64>,
    /// Rejections not yet reported in a WARN: count and the latest reason.
    pending_rejections: u64,
    pending_reason: Option<String>,
    last_reason: Option<String>,
    /// An error not yet reported as ERROR.
    pending_error: Option<String>,
    /// Rejections since the last accepted sample (named in STALE).
    rejected_since_accepted: u64,
    /// When the latest rejection arrived (monotonic s): samples still coming but all refused is
    /// a lock-out, not silence.
    last_rejected_s: Option<f64>,
    /// A forecaster restart not yet reported as WARN.
    pending_notice: Option<String>,
    /// Largest change of (stamp − receive time) from the learned offset admitted (s); infinite
    /// = not checked.
    max_stamp_offset_s: f64,
    /// The sensor clock's offset from `wall` (s) and how many admitted samples agree with it.
    stamp_offset_s: Option<(f64, u64)>,
    runner: Runner,
    pending: std::collections::VecDeque<Pending>,
    /// An overdue forecast not yet reported as WARN.
    pending_overdue: Option<String>,
    counters: Counters,
    /// `name` and `hardware_id` of the node's status.
    diagnostic_name: String,
    hardware_id: String,
}

impl NodeCore {
    /// A core whose forecasts run inline, on the caller's thread
    /// ([`NodeCore::with_forecast_thread`] moves them off it).
    pub fn new(advisor: Advisor, timing: CoreTiming, now_s: f64) -> NodeCore {
        let forecaster = Forecaster::new(advisor.scene(), advisor.settings());
        NodeCore {
            runner: Runner::Inline(Box::new(forecaster)),
            pending: std::collections::VecDeque::new(),
            pending_overdue: None,
            advisor,
            timing,
            started_s: now_s,
            last_accepted_s: None,
            last_accepted_stamp: None,
            last_excess_pa: None,
            last_decision: None,
            health: Health::Waiting,
            last_status_s: None,
            last_warn_s: None,
            pending_rejections: 0,
            pending_reason: None,
            last_reason: None,
            pending_error: None,
            rejected_since_accepted: 0,
            last_rejected_s: None,
            pending_notice: None,
            max_stamp_offset_s: f64::INFINITY,
            stamp_offset_s: None,
            counters: Counters::default(),
            diagnostic_name: DIAGNOSTIC_NAME.to_string(),
            hardware_id: HARDWARE_ID.to_string(),
        }
    }

    /// Names the node's `/diagnostics` status after the node and the scene, so two rigs on one
    /// graph do not collide: `name` is `NS/NODE: advisor` (diagnostic_aggregator's form),
    /// `hardware_id` the scene's name and the node's fully qualified name.
    pub fn with_identity(mut self, node_fqn: &str, scene_name: &str) -> NodeCore {
        self.diagnostic_name = format!("{}: advisor", node_fqn.trim_start_matches('/'));
        self.hardware_id = format!("{scene_name}@{node_fqn}");
        self
    }

    /// Refuse samples whose stamp strays more than `max_offset_s` from their receive time plus
    /// the sensor clock's learned offset (infinite: off).
    pub fn with_stamp_window(mut self, max_offset_s: f64) -> NodeCore {
        self.max_stamp_offset_s = max_offset_s;
        self
    }

    /// Runs forecasts on a thread of their own (call before the first sample): decisions come
    /// back through [`NodeCore::forecast_answers`] and [`NodeCore::on_answer`].
    pub fn with_forecast_thread(mut self) -> std::io::Result<NodeCore> {
        let forecaster = Forecaster::new(self.advisor.scene(), self.advisor.settings());
        self.runner = Runner::Worker {
            worker: ForecastWorker::spawn(forecaster)?,
            gone: false,
        };
        Ok(self)
    }

    /// The forecast thread's answers, to await (None: forecasts run inline).
    pub fn forecast_answers(&self) -> Option<async_channel::Receiver<Answer>> {
        match &self.runner {
            Runner::Inline(_) => None,
            Runner::Worker { worker, .. } => Some(worker.answers()),
        }
    }

    /// Forecast requests sent to the forecast thread and not answered yet.
    pub fn forecasts_pending(&self) -> usize {
        self.pending.len()
    }

    /// Jobs queued for the forecast thread (0 inline).
    pub fn forecast_backlog(&self) -> usize {
        match &self.runner {
            Runner::Inline(_) => 0,
            Runner::Worker { worker, .. } => worker.backlog(),
        }
    }

    /// Whether a received sample may enter the advisor (and the audited input stream): the
    /// forecast thread's queue under [`MAX_FORECAST_BACKLOG`] and its stamp within the stamp
    /// window of `wall`. A refused one is counted and reported like any rejection; the outputs
    /// say so.
    pub fn admit(
        &mut self,
        sample: &FluidPressure,
        now_s: f64,
        wall: Time,
    ) -> Result<(), Vec<Output>> {
        let backlog = self.forecast_backlog();
        if backlog >= MAX_FORECAST_BACKLOG {
            self.counters.received += 1;
            let reason = format!(
                "the forecast thread is {backlog} jobs behind (limit {MAX_FORECAST_BACKLOG}): \
                 sample refused until it catches up"
            );
            return Err(self.rejected(sample, Rejection::ForecasterBehind, reason, now_s, wall));
        }
        let stamp = sample.header.stamp;
        let ns = |t: Time| t.sec as i64 * 1_000_000_000 + t.nanosec as i64;
        let offset_s = (ns(stamp) - ns(wall)) as f64 * 1e-9;
        let learned_s = match self.stamp_offset_s {
            Some((learned, agreeing)) => {
                if (offset_s - learned).abs() <= self.max_stamp_offset_s {
                    self.stamp_offset_s = Some((learned, agreeing + 1));
                    return Ok(());
                }
                if agreeing <= 1 {
                    // Only one sample set the offset: it, not this one, may be the glitch.
                    self.stamp_offset_s = Some((offset_s, 1));
                    return Ok(());
                }
                learned
            }
            None => {
                self.stamp_offset_s = Some((offset_s, 1));
                return Ok(());
            }
        };
        self.counters.received += 1;
        let reason = format!(
            "stamp {}.{:09} s is {:.3e} s off the sensor clock's offset from the receive time \
             {}.{:09} s (learned {learned_s:.3e} s; stamp window ±{} s)",
            stamp.sec,
            stamp.nanosec,
            offset_s - learned_s,
            wall.sec,
            wall.nanosec,
            self.max_stamp_offset_s
        );
        Err(self.rejected(sample, Rejection::StampWindow, reason, now_s, wall))
    }

    pub fn advisor(&self) -> &Advisor {
        &self.advisor
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    pub fn health(&self) -> Health {
        self.health
    }

    /// New clock-driven settings (a parameter set), in force from the next event on.
    pub fn set_timing(&mut self, timing: CoreTiming) {
        self.timing = timing;
    }

    /// A notice for the next `/diagnostics` WARN (the receive-time fallback engaging, say).
    /// Notices arriving before the next status share its WARN.
    pub fn report_notice(&mut self, message: String) {
        self.pending_notice = Some(match self.pending_notice.take() {
            Some(earlier) => format!("{earlier}; {message}"),
            None => message,
        });
    }

    /// Reports a failure outside the advisor (e.g. the audit log) as ERROR on the next status.
    pub fn report_error(&mut self, message: String) {
        self.counters.errors += 1;
        self.pending_error = Some(message);
    }

    /// Feeds one admitted sample. Inline, a decision due on it comes out here; on the forecast
    /// thread it comes out of [`NodeCore::on_answer`] (or an overdue hold of
    /// [`NodeCore::on_tick`]) later.
    pub fn on_sample(&mut self, sample: &FluidPressure, now_s: f64, wall: Time) -> Vec<Output> {
        self.counters.received += 1;
        let mut out = Vec::new();
        let screened = match self.advisor.screen_sample(sample) {
            Ok(screened) => screened,
            Err(e) => {
                self.report_error(format!("advisor could not process a sample: {e}"));
                out.push(self.status(now_s, wall));
                return out;
            }
        };
        match screened.outcome {
            SampleOutcome::Accepted => {
                self.counters.accepted += 1;
                self.rejected_since_accepted = 0;
                self.last_accepted_s = Some(now_s);
                self.last_accepted_stamp = Some(sample.header.stamp);
                self.last_excess_pa = Some(
                    self.advisor
                        .scene()
                        .excess_from_absolute_pa(sample.fluid_pressure),
                );
                if self.health != Health::Ok {
                    self.health = Health::Ok;
                    out.push(self.status(now_s, wall));
                }
            }
            SampleOutcome::Rejected { kind, reason } => {
                out.extend(self.rejected(sample, kind, reason, now_s, wall));
            }
        }
        if let Some(notice) = screened.notice {
            self.counters.restarts += 1;
            self.report_notice(format!("forecast restarted: {notice}"));
            out.push(self.status(now_s, wall));
        }
        for op in screened.ops {
            self.apply(op);
        }
        if let Some(trigger) = screened.trigger {
            out.extend(self.request_forecast(trigger, now_s, wall));
        }
        out
    }

    /// Applies one forecaster op where the forecasts run.
    fn apply(&mut self, op: LiveOp) {
        match &mut self.runner {
            Runner::Inline(forecaster) => {
                if let Err(e) = forecaster.apply(&op) {
                    self.forecaster_failed(&e.to_string(), false);
                }
            }
            Runner::Worker { worker, gone } => {
                if !*gone && !worker.send(Job::Apply(op)) {
                    self.forecaster_failed(THREAD_GONE, true);
                }
            }
        }
    }

    /// Reports a forecaster failure as ERROR; `thread_gone`: the forecast thread ended, which is
    /// reported once and leaves every later trigger to its overdue hold.
    fn forecaster_failed(&mut self, e: &str, thread_gone: bool) {
        if let Runner::Worker { gone, .. } = &mut self.runner {
            if *gone {
                return;
            }
            *gone = thread_gone;
        }
        let after = if thread_gone {
            "every decision is a hold until the node restarts"
        } else {
            "later forecasts may differ from a replay's"
        };
        self.report_error(format!("forecaster: {e}; {after}"));
    }

    /// The decision due on `trigger`: at once inline; else queued for the forecast thread.
    fn request_forecast(&mut self, trigger: Trigger, now_s: f64, wall: Time) -> Vec<Output> {
        match &mut self.runner {
            Runner::Inline(forecaster) => match forecaster.forecast() {
                Ok(f) => self.forecast_back(&trigger, f, Some(0.0), now_s, wall),
                Err(e) => self.forecast_failed(&trigger, e.to_string(), now_s, wall),
            },
            Runner::Worker { worker, gone } => {
                let sent = !*gone && worker.send(Job::Forecast(trigger.clone()));
                // Unanswerable if the thread is gone: the deadline answers it with a hold.
                self.pending.push_back(Pending {
                    trigger,
                    received_s: now_s,
                    held: false,
                });
                if !sent {
                    self.forecaster_failed(THREAD_GONE, true);
                    return vec![self.status(now_s, wall)];
                }
                Vec::new()
            }
        }
    }

    /// Takes one answer of the forecast thread.
    pub fn on_answer(&mut self, answer: Answer, now_s: f64, wall: Time) -> Vec<Output> {
        let mut answered = |trigger: &Trigger| {
            let at = self
                .pending
                .iter()
                .position(|p| p.trigger.input_index == trigger.input_index)?;
            self.pending.remove(at).map(|p| now_s - p.received_s)
        };
        match answer {
            Answer::Forecast { trigger, result } => {
                let waited_s = answered(&trigger);
                match result {
                    Ok(f) => self.forecast_back(&trigger, *f, waited_s, now_s, wall),
                    Err(e) => self.forecast_failed(&trigger, e, now_s, wall),
                }
            }
            Answer::Superseded(trigger) => {
                answered(&trigger);
                self.counters.forecasts_superseded += 1;
                Vec::new()
            }
            Answer::Failed(e) => {
                self.forecaster_failed(&e, false);
                vec![self.status(now_s, wall)]
            }
        }
    }

    /// The forecast thread ended (its answers closed): reported once; holds answer the rest.
    pub fn on_forecast_thread_gone(&mut self, now_s: f64, wall: Time) -> Vec<Output> {
        self.forecaster_failed(THREAD_GONE, true);
        vec![self.status(now_s, wall)]
    }

    fn forecast_back(
        &mut self,
        trigger: &Trigger,
        f: crate::forecast::Forecast,
        waited_s: Option<f64>,
        now_s: f64,
        wall: Time,
    ) -> Vec<Output> {
        match self.advisor.commit(trigger, &f) {
            Ok(decision) => {
                let mut forecast = decision.forecast.clone();
                forecast.compute_time_s = f.compute_time_s;
                let mut out = self.decided(decision, Some(forecast.clone()), waited_s);
                out.push(Output::Forecast(forecast));
                out
            }
            Err(e) => self.forecast_failed(trigger, e.to_string(), now_s, wall),
        }
    }

    /// A forecast that could not be made: its trigger is answered by a hold naming why (in the
    /// chain, so a replay makes it too), and the reason goes out as ERROR.
    fn forecast_failed(
        &mut self,
        trigger: &Trigger,
        e: String,
        now_s: f64,
        wall: Time,
    ) -> Vec<Output> {
        let mut out = match self.advisor.commit_unforecast(trigger, &e) {
            Ok(decision) => self.decided(decision, None, None),
            Err(e) => {
                self.report_error(format!("advisor could not record a hold: {e}"));
                Vec::new()
            }
        };
        self.report_error(format!(
            "no forecast from input #{}: {e}; advice: hold",
            trigger.input_index
        ));
        out.push(self.status(now_s, wall));
        out
    }

    /// A decision made: logged, then its schedule published.
    fn decided(
        &mut self,
        decision: Decision,
        forecast: Option<FailureForecast>,
        waited_s: Option<f64>,
    ) -> Vec<Output> {
        self.counters.decisions += 1;
        let schedule = decision.schedule.clone();
        self.last_decision = Some(decision.clone());
        vec![
            Output::Decision {
                decision: Box::new(decision),
                forecast,
                waited_s,
            },
            Output::Schedule(schedule),
        ]
    }

    /// A hold for every trigger whose forecast is past its deadline (once each), with a WARN.
    fn overdue_holds(&mut self, now_s: f64, wall: Time) -> Vec<Output> {
        let deadline_s = self.timing.forecast_deadline_s;
        let mut out = Vec::new();
        for k in 0..self.pending.len() {
            let p = &self.pending[k];
            let waited_s = now_s - p.received_s;
            if p.held || waited_s < deadline_s {
                continue;
            }
            let trigger = p.trigger.clone();
            self.pending[k].held = true;
            match self.advisor.on_overdue(&trigger) {
                Ok(decision) => {
                    self.counters.forecasts_overdue += 1;
                    out.extend(self.decided(decision, None, None));
                    self.pending_overdue = Some(format!(
                        "forecast overdue: the forecast from input #{} has taken {waited_s:.3} s \
                         (forecast_deadline_s = {deadline_s} s; {} pending); advice: hold until \
                         it is back",
                        trigger.input_index,
                        self.pending.len()
                    ));
                }
                Err(e) => {
                    self.report_error(format!("advisor could not record an overdue hold: {e}"))
                }
            }
        }
        // Nothing answers a gone thread's requests: once held they are done with.
        if let Runner::Worker { gone: true, .. } = self.runner {
            self.pending.retain(|p| !p.held);
        }
        if !out.is_empty() {
            out.push(self.status(now_s, wall));
        }
        out
    }

    /// Counts and records one rejected sample; a WARN unless one went out within
    /// `warn_min_interval_s`.
    fn rejected(
        &mut self,
        sample: &FluidPressure,
        kind: Rejection,
        reason: String,
        now_s: f64,
        wall: Time,
    ) -> Vec<Output> {
        let mut out = vec![Output::Rejection(rejection_diagnostics(
            sample,
            &format!("{kind:?}"),
            &reason,
        ))];
        let c = &mut self.counters;
        *match kind {
            Rejection::NotFinite => &mut c.not_finite,
            Rejection::NegativeAbsolute => &mut c.negative_absolute,
            Rejection::OutOfOrder => &mut c.out_of_order,
            Rejection::Duplicate => &mut c.duplicate,
            Rejection::Jump => &mut c.jump,
            Rejection::BadStamp => &mut c.bad_stamp,
            Rejection::Implausible => &mut c.implausible,
            Rejection::StampWindow => &mut c.stamp_window,
            Rejection::ForecasterBehind => &mut c.forecaster_behind,
        } += 1;
        self.pending_rejections += 1;
        self.rejected_since_accepted += 1;
        self.last_rejected_s = Some(now_s);
        self.pending_reason = Some(format!("rejected sample ({kind:?}): {reason}"));
        let due = self
            .last_warn_s
            .is_none_or(|t| now_s - t >= self.timing.warn_min_interval_s);
        if due {
            out.push(self.status(now_s, wall));
        }
        out
    }

    /// Whether every sample for the staleness limit was rejected while samples kept coming.
    fn locked_out(&self, now_s: f64) -> bool {
        let silent_s = now_s - self.last_accepted_s.unwrap_or(self.started_s);
        self.rejected_since_accepted > 0
            && silent_s >= self.timing.staleness_s
            && self
                .last_rejected_s
                .is_some_and(|t| now_s - t < self.timing.staleness_s)
    }

    /// Called periodically (a few times per staleness limit): staleness, pending WARNs and the
    /// periodic status.
    pub fn on_tick(&mut self, now_s: f64, wall: Time) -> Vec<Output> {
        let mut out = self.overdue_holds(now_s, wall);
        let silent_since = self.last_accepted_s.unwrap_or(self.started_s);
        if self.health != Health::Stale && now_s - silent_since >= self.timing.staleness_s {
            self.health = Health::Stale;
            self.counters.stale_episodes += 1;
            let stamp = self.silence_stamp(now_s, wall);
            match self.advisor.on_silence(stamp) {
                Ok(decision) => {
                    self.counters.silence_decisions += 1;
                    out.extend(self.decided(decision, None, None));
                }
                Err(e) => {
                    // Still advise the hold, unaudited, and say so.
                    self.report_error(format!("advisor could not record the stale hold: {e}"));
                    out.push(Output::Schedule(self.hold_schedule(wall)));
                }
            }
            out.push(self.status(now_s, wall));
            return out;
        }
        let pending_warn = self.pending_rejections > 0
            && self
                .last_warn_s
                .is_none_or(|t| now_s - t >= self.timing.warn_min_interval_s);
        let periodic = self
            .last_status_s
            .is_none_or(|t| now_s - t >= self.timing.diagnostics_period_s);
        if pending_warn || periodic || self.pending_error.is_some() {
            out.push(self.status(now_s, wall));
        }
        out
    }

    /// The stamp of a stale hold: the last accepted sample's stamp plus the monotonic time since
    /// it arrived (the sensor's clock, extrapolated), or `wall` when none was accepted or the sum
    /// leaves the stamp range.
    pub fn silence_stamp(&self, now_s: f64, wall: Time) -> Time {
        let (Some(stamp), Some(at_s)) = (self.last_accepted_stamp, self.last_accepted_s) else {
            return wall;
        };
        let elapsed_ns = ((now_s - at_s).max(0.0) * 1e9).round();
        if !elapsed_ns.is_finite() || elapsed_ns > i64::MAX as f64 / 2.0 {
            return wall;
        }
        let ns = stamp.sec as i64 * 1_000_000_000 + stamp.nanosec as i64 + elapsed_ns as i64;
        match i32::try_from(ns.div_euclid(1_000_000_000)) {
            Ok(sec) => Time {
                sec,
                nanosec: ns.rem_euclid(1_000_000_000) as u32,
            },
            Err(_) => wall,
        }
    }

    /// The advice on silence when the advisor could not make its hold decision: hold the
    /// boundary pressure where it was last measured (not in the audit chain).
    fn hold_schedule(&self, wall: Time) -> PressureSchedule {
        let header = Header {
            stamp: wall,
            frame_id: String::new(),
        };
        let p = self.last_excess_pa;
        PressureSchedule {
            header,
            start_time: wall,
            action: "hold".into(),
            step_times_s: p.map(|_| vec![0.0]).unwrap_or_default(),
            step_pressures_pa: p.map(|p| vec![p]).unwrap_or_default(),
            equivalent_rate_pa_s: 0.0,
            max_pressure_pa: p.unwrap_or(f64::NAN),
            max_rate_pa_s: 0.0,
            min_margin_pa: self
                .last_decision
                .as_ref()
                .map(|d| d.forecast.min_margin_pa)
                .unwrap_or(f64::NAN),
        }
    }

    /// The status now, consuming pending rejections and errors.
    fn status(&mut self, now_s: f64, wall: Time) -> Output {
        let silent_s = now_s - self.last_accepted_s.unwrap_or(self.started_s);
        let (level, message) = if let Some(err) = self.pending_error.take() {
            (DiagnosticStatus::LEVEL_ERROR, err)
        } else if self.locked_out(now_s) {
            let latest = self
                .pending_reason
                .take()
                .or_else(|| self.last_reason.clone())
                .unwrap_or_default();
            self.pending_rejections = 0;
            self.last_warn_s = Some(now_s);
            let message = format!(
                "locked out: every sample for {silent_s:.1} s was rejected ({} since the last \
                 accepted one; staleness_s = {} s); latest: {latest}; advice: hold",
                self.rejected_since_accepted, self.timing.staleness_s
            );
            self.last_reason = Some(latest);
            (DiagnosticStatus::LEVEL_ERROR, message)
        } else if let Some(notice) = self.pending_notice.take() {
            (DiagnosticStatus::LEVEL_WARN, notice)
        } else if let Some(overdue) = self.pending_overdue.take() {
            (DiagnosticStatus::LEVEL_WARN, overdue)
        } else if self.health == Health::Stale {
            let message = match self.last_accepted_s {
                Some(_) => format!(
                    "no accepted boundary-pressure sample for {silent_s:.1} s \
                     (staleness_s = {} s); advice: hold",
                    self.timing.staleness_s
                ),
                None => format!(
                    "no accepted boundary-pressure sample in {silent_s:.1} s since start \
                     (staleness_s = {} s); advice: hold",
                    self.timing.staleness_s
                ),
            };
            // Rejections while stale (e.g. a sensor sending only NaN) are named too.
            let message = match self.pending_reason.take() {
                Some(reason) => {
                    let m = format!(
                        "{message}; {} samples rejected since the last report, latest: {reason}",
                        self.pending_rejections
                    );
                    self.pending_rejections = 0;
                    self.last_warn_s = Some(now_s);
                    self.last_reason = Some(reason);
                    m
                }
                None => match (&self.last_reason, self.rejected_since_accepted) {
                    (Some(reason), n) if n > 0 => format!(
                        "{message}; {n} samples rejected since the last accepted one, latest: \
                         {reason}"
                    ),
                    _ => message,
                },
            };
            (DiagnosticStatus::LEVEL_STALE, message)
        } else if self.pending_rejections > 0 {
            let reason = self.pending_reason.take().unwrap_or_default();
            let message = if self.pending_rejections == 1 {
                reason
            } else {
                format!(
                    "{} samples rejected since the last report; latest: {reason}",
                    self.pending_rejections
                )
            };
            self.last_warn_s = Some(now_s);
            self.pending_rejections = 0;
            self.last_reason = Some(message.clone());
            (DiagnosticStatus::LEVEL_WARN, message)
        } else if self.health == Health::Waiting {
            (
                DiagnosticStatus::LEVEL_OK,
                "waiting for the first boundary-pressure sample".to_string(),
            )
        } else {
            (DiagnosticStatus::LEVEL_OK, "advising".to_string())
        };
        self.last_status_s = Some(now_s);
        let c = &self.counters;
        let kv = |key: &str, value: String| KeyValue {
            key: key.to_string(),
            value,
        };
        let mut values = vec![
            kv("received", c.received.to_string()),
            kv("accepted", c.accepted.to_string()),
            kv("rejected", c.rejected().to_string()),
            kv("rejected_not_finite", c.not_finite.to_string()),
            kv(
                "rejected_negative_absolute",
                c.negative_absolute.to_string(),
            ),
            kv("rejected_out_of_order", c.out_of_order.to_string()),
            kv("rejected_duplicate", c.duplicate.to_string()),
            kv("rejected_jump", c.jump.to_string()),
            kv("rejected_bad_stamp", c.bad_stamp.to_string()),
            kv("rejected_implausible", c.implausible.to_string()),
            kv("rejected_stamp_window", c.stamp_window.to_string()),
            kv(
                "rejected_forecaster_behind",
                c.forecaster_behind.to_string(),
            ),
            kv("forecasts_pending", self.pending.len().to_string()),
            kv("forecasts_superseded", c.forecasts_superseded.to_string()),
            kv("forecasts_overdue", c.forecasts_overdue.to_string()),
            kv("forecast_restarts", c.restarts.to_string()),
            kv("decisions", c.decisions.to_string()),
            kv("errors", c.errors.to_string()),
            kv("seconds_since_accepted_sample", format!("{silent_s:.3}")),
            kv("staleness_s", self.timing.staleness_s.to_string()),
        ];
        if let Some(d) = &self.last_decision {
            values.push(kv("last_decision_sequence", d.sequence.to_string()));
            values.push(kv("last_action", d.action.clone()));
            values.push(kv("margin_pa", d.forecast.margin_pa.to_string()));
        }
        if let Some(reason) = &self.last_reason {
            values.push(kv("last_rejection", reason.clone()));
        }
        Output::Diagnostics(DiagnosticArray {
            header: Header {
                stamp: wall,
                frame_id: String::new(),
            },
            status: vec![DiagnosticStatus {
                level,
                name: self.diagnostic_name.clone(),
                message,
                hardware_id: self.hardware_id.clone(),
                values,
            }],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::advisor::AdvisorSettings;
    use crate::scene::Scene;

    fn core() -> NodeCore {
        let advisor = Advisor::new(Scene::builtin_default(), AdvisorSettings::default());
        NodeCore::new(
            advisor,
            CoreTiming {
                staleness_s: 1.0,
                diagnostics_period_s: 0.5,
                warn_min_interval_s: 0.1,
                forecast_deadline_s: 1.0,
            },
            0.0,
        )
    }

    fn sample(t_s: f64, p: f64) -> FluidPressure {
        FluidPressure {
            header: Header {
                stamp: Time::from_secs_f64(t_s).unwrap(),
                frame_id: "sensor".into(),
            },
            fluid_pressure: p,
            variance: 0.0,
        }
    }

    fn diag(out: &[Output]) -> Vec<(u8, String)> {
        out.iter()
            .filter_map(|o| match o {
                Output::Diagnostics(d) => Some((d.status[0].level, d.status[0].message.clone())),
                _ => None,
            })
            .collect()
    }

    const P_REF: f64 = 101325.0;

    #[test]
    fn decision_is_logged_before_its_schedule_and_forecast_carry_compute_time() {
        let mut c = core();
        let out = c.on_sample(&sample(10.0, P_REF + 2.0e4), 0.0, Time::default());
        let kinds: Vec<&str> = out
            .iter()
            .map(|o| match o {
                Output::Rejection(_) => "rejection",
                Output::Decision { .. } => "decision",
                Output::Schedule(_) => "schedule",
                Output::Forecast(_) => "forecast",
                Output::Diagnostics(_) => "diagnostics",
            })
            .collect();
        assert_eq!(kinds, ["diagnostics", "decision", "schedule", "forecast"]);
        assert_eq!(diag(&out)[0].0, DiagnosticStatus::LEVEL_OK);
    }

    #[test]
    fn rejections_warn_with_the_reason_and_bursts_are_summed() {
        let mut c = core();
        c.on_sample(&sample(10.0, P_REF + 2.0e4), 0.0, Time::default());
        let out = c.on_sample(&sample(10.01, f64::NAN), 0.01, Time::default());
        let d = diag(&out);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_WARN);
        assert!(d[0].1.contains("NotFinite"), "{}", d[0].1);
        // A burst within warn_min_interval_s: no WARN each, one summary on the next tick.
        for i in 0..50 {
            let out = c.on_sample(
                &sample(9.0, P_REF + 2.0e4),
                0.02 + i as f64 * 1e-3,
                Time::default(),
            );
            assert!(diag(&out).is_empty());
        }
        let d = diag(&c.on_tick(0.2, Time::default()));
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_WARN);
        assert!(d[0].1.starts_with("50 samples rejected"), "{}", d[0].1);
        assert!(d[0].1.contains("OutOfOrder"), "{}", d[0].1);
        assert_eq!(c.counters().out_of_order, 50);
        assert_eq!(c.counters().rejected(), 51);
    }

    #[test]
    fn silence_goes_stale_once_with_a_hold_and_recovers() {
        let mut c = core();
        c.on_sample(&sample(10.0, P_REF + 2.0e4), 0.0, Time::default());
        assert!(diag(&c.on_tick(0.5, Time::default()))[0].0 == DiagnosticStatus::LEVEL_OK);
        let out = c.on_tick(1.0, Time { sec: 5, nanosec: 0 });
        let hold = out.iter().find_map(|o| match o {
            Output::Schedule(s) => Some(s.clone()),
            _ => None,
        });
        let hold = hold.expect("a hold schedule on going stale");
        assert_eq!(hold.action, "hold");
        assert_eq!(hold.step_pressures_pa, vec![2.0e4]);
        // Stamped in the sensor's time base: 10 s + the 1 s of silence.
        assert_eq!(
            hold.header.stamp,
            Time {
                sec: 11,
                nanosec: 0
            }
        );
        // The hold is a chained decision, logged before its schedule is published.
        let decision = out
            .iter()
            .position(|o| matches!(o, Output::Decision { forecast: None, .. }))
            .expect("the hold is a decision");
        let published = out
            .iter()
            .position(|o| matches!(o, Output::Schedule(_)))
            .unwrap();
        assert!(decision < published);
        if let Output::Decision { decision, .. } = &out[decision] {
            assert!(
                crate::advisor::is_silence_decision(decision),
                "{decision:?}"
            );
            assert_eq!(decision.sequence, 1);
            assert_eq!(decision.schedule, hold);
        }
        assert_eq!(c.counters().silence_decisions, 1);
        assert_eq!(diag(&out)[0].0, DiagnosticStatus::LEVEL_STALE);
        assert_eq!(c.health(), Health::Stale);
        // Still stale: periodic STALE status, no second hold.
        let out = c.on_tick(1.6, Time::default());
        assert_eq!(diag(&out)[0].0, DiagnosticStatus::LEVEL_STALE);
        assert!(!out.iter().any(|o| matches!(o, Output::Schedule(_))));
        // A sample brings it back to OK, with a fresh decision at once (0.2 s of stamps after
        // the previous one, less than the decision period: the hold is replaced anyway).
        let out = c.on_sample(&sample(10.2, P_REF + 2.0e4), 1.7, Time::default());
        assert_eq!(diag(&out)[0].0, DiagnosticStatus::LEVEL_OK);
        assert!(out.iter().any(|o| matches!(o, Output::Decision { .. })));
        assert_eq!(c.counters().stale_episodes, 1);
    }

    #[test]
    fn no_sample_at_all_goes_stale_after_the_limit() {
        let mut c = core();
        let d = diag(&c.on_tick(0.1, Time::default()));
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_OK);
        assert!(d[0].1.contains("waiting"));
        let wall = Time {
            sec: 1_700_000_000,
            nanosec: 5,
        };
        assert_eq!(c.silence_stamp(1.05, wall), wall, "no sensor time base yet");
        let out = c.on_tick(1.05, wall);
        assert_eq!(diag(&out)[0].0, DiagnosticStatus::LEVEL_STALE);
        let hold = out.iter().find_map(|o| match o {
            Output::Schedule(s) => Some(s.clone()),
            _ => None,
        });
        assert!(hold.expect("hold").step_pressures_pa.is_empty());
    }

    #[test]
    fn a_sensor_sending_only_nan_goes_stale_and_names_the_rejections() {
        let mut c = core();
        for i in 0..20 {
            c.on_sample(
                &sample(10.0 + i as f64 * 0.1, f64::NAN),
                i as f64 * 0.1,
                Time::default(),
            );
        }
        // Samples still arriving, every one rejected past the staleness limit: locked out.
        let d = diag(&c.on_tick(2.0, Time::default()));
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_ERROR);
        assert!(d[0].1.contains("locked out"), "{}", d[0].1);
        assert!(d[0].1.contains("NotFinite"), "{}", d[0].1);
        assert_eq!(c.counters().accepted, 0);
        // Once they stop coming too it is silence again.
        let d = diag(&c.on_tick(4.0, Time::default()));
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_STALE);
    }

    #[test]
    fn each_rejection_gets_an_audit_record_with_its_reason() {
        let mut c = core();
        c.on_sample(&sample(10.0, P_REF + 2.0e4), 0.0, Time::default());
        let mut records = Vec::new();
        for i in 0..5 {
            let out = c.on_sample(
                &sample(10.01 + i as f64 * 1e-3, -1.0),
                0.01,
                Time::default(),
            );
            records.extend(out.into_iter().filter_map(|o| match o {
                Output::Rejection(d) => Some(d),
                _ => None,
            }));
        }
        assert_eq!(records.len(), 5, "one per rejected sample, not throttled");
        assert!(records[0].status[0].message.contains("negative"));
    }

    #[test]
    fn errors_are_reported_as_error_level() {
        let mut c = core();
        c.report_error("audit log: disk full".into());
        let d = diag(&c.on_tick(0.1, Time::default()));
        assert_eq!(d[0].0, DiagnosticStatus::LEVEL_ERROR);
        assert!(d[0].1.contains("disk full"));
    }
}
