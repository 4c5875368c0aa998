//! The advisor: the one decision loop that the live ROS 2 node and `faultmargin replay` both
//! drive, so the same inputs give the same decisions, byte for byte.
//!
//! It owns input screening (NaN, negative absolute pressure, stamps that are not normalised,
//! pressures outside the scene's plausible band, jumps beyond the pump, stamps out of order or
//! repeated), the measured history, the decision cadence, and the hash chain of decisions.
//!
//! Time is validated before it is used: a stamp with `nanosec ≥ 10⁹` is refused (stamps are
//! compared as integer nanoseconds, which only a normalised stamp makes the same order as its
//! fields), and a gap between accepted samples longer than [`AdvisorSettings::max_gap_s`] ends
//! the forecaster's continuity: it restarts from the sample after the gap (a notice says so)
//! rather than integrating the layer through time nobody measured. That also bounds what one
//! sample can cost: at most `max_gap_s` of solver steps per grid.
//!
//! One glitch cannot lock the advisor out: the only sample since a (re)start is provisional. If
//! the next one, itself plausible, jumps from it beyond the pump, or is older than it by more
//! than `max_gap_s`, the provisional sample was the glitch and the forecaster restarts from the
//! newer evidence. It never reads a clock: every time it knows comes from a sample's stamp, which is
//! what makes a replay reproduce the live run.
//!
//! Silence is the one thing the advisor cannot see from samples: the node's clock notices it and
//! calls [`Advisor::on_silence`] with a stamp, which makes a chained "hold" decision like any
//! other. Its stamp is the node's (see `ros::core`), so the audit log records it and a replay of
//! the node's log re-issues `on_silence` at the logged stamp, in the logged order.
//!
//! Deciding is two steps, so the forecast can run elsewhere: [`Advisor::screen_sample`] screens a
//! sample, keeps the cadence and says which [`LiveOp`]s the [`Forecaster`] must apply and whether a
//! decision is due (a [`Trigger`]); [`Advisor::commit`] makes the decision from the trigger's
//! forecast once it is back. [`Advisor::on_sample`] does both at once (replay of a plain recording,
//! the CLI, benchmarks); the node runs the forecaster on a thread of its own. Applied in the same
//! order the ops give the same forecasts wherever they run, so the only things timing decides are
//! which triggers were forecast and where each decision lands between samples: every decision
//! names its trigger's input index in its reason ([`decision_input_index`]), and a replay of the
//! log recomputes at that index ([`LoggedDecision`]). A trigger whose forecast is late gets a
//! chained hold ([`Advisor::on_overdue`]); one whose forecast cannot be made (the scene beyond a
//! rung's work bound) gets a hold naming why ([`Advisor::commit_unforecast`]).

use crate::forecast::Forecast;
use crate::forecast::live::LiveForecast;
use crate::msgs::{
    Decision, FailureForecast, FluidPressure, Header, MsgError, PressureSchedule, Time,
    decision_digest, to_cdr,
};
use crate::protocol::{MeasuredHistory, Schedule};
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// A decision that could not be made (never a bad sample: those are rejected, not errors).
#[derive(Debug, thiserror::Error)]
pub enum AdvisorError {
    #[error(transparent)]
    Msg(#[from] MsgError),
    #[error(transparent)]
    Forecast(#[from] crate::forecast::ForecastError),
    #[error(transparent)]
    Protocol(#[from] crate::protocol::ProtocolError),
}

impl AdvisorError {
    /// Each wrapped error answers for itself.
    pub fn is_input_error(&self) -> bool {
        match self {
            AdvisorError::Msg(e) => e.is_input_error(),
            AdvisorError::Forecast(e) => e.is_input_error(),
            AdvisorError::Protocol(e) => e.is_input_error(),
        }
    }
}

/// How the advisor screens samples and how often it decides. `configs/node.toml` holds these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdvisorSettings {
    /// Measurement time between decisions (s): a decision is made on the first accepted sample
    /// at least this long after the previous decision.
    pub decision_period_s: f64,
    /// A sample whose excess pressure differs from the last accepted one by more than this per
    /// second of stamp difference cannot come from the pump and is rejected (Pa/s).
    pub max_jump_rate_pa_s: f64,
    /// Forecast horizon (s).
    pub horizon_s: f64,
    /// Error the forecast may carry (Pa); the fidelity ladder climbs until its bound meets it.
    pub tolerance_pa: f64,
    /// A longer stamp gap between accepted samples than this (s) restarts the forecaster from
    /// the sample after it: nothing is integrated through a gap (the node's staleness limit by
    /// default).
    #[serde(default = "default_max_gap_s")]
    pub max_gap_s: f64,
}

fn default_max_gap_s() -> f64 {
    DEFAULT_MAX_GAP_S
}

/// [`AdvisorSettings::max_gap_s`] by default (s): the node's default staleness limit.
pub const DEFAULT_MAX_GAP_S: f64 = 2.0;

impl Default for AdvisorSettings {
    fn default() -> Self {
        AdvisorSettings {
            decision_period_s: 1.0,
            max_jump_rate_pa_s: 1.0e5,
            horizon_s: 600.0,
            tolerance_pa: 10.0,
            max_gap_s: DEFAULT_MAX_GAP_S,
        }
    }
}

/// Why a sample was not used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rejection {
    NotFinite,
    NegativeAbsolute,
    OutOfOrder,
    Duplicate,
    Jump,
    /// `header.stamp.nanosec ≥ 10⁹`: not a normalised stamp.
    BadStamp,
    /// Outside the scene's plausible band of boundary pressures ([`plausible_band_pa`]).
    Implausible,
    /// Refused by the node before the advisor: the stamp is too far from the receive time.
    StampWindow,
    /// Refused by the node before the advisor: its forecast thread is too far behind.
    ForecasterBehind,
}

/// What the advisor did with one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum SampleOutcome {
    Accepted,
    /// Rejected, with the kind and a sentence for the operator (and `/diagnostics`).
    Rejected {
        kind: Rejection,
        reason: String,
    },
}

/// `header.frame_id` of a decision made by [`Advisor::on_silence`] (sample-triggered decisions
/// carry their sample's header).
pub const SILENCE_FRAME_ID: &str = "faultmargin/stale_input";
/// How the reason of a decision made by [`Advisor::on_silence`] starts.
pub const SILENCE_REASON_PREFIX: &str = "hold: stale input";

/// Whether `decision` was made by [`Advisor::on_silence`] (a replay re-issues it at its stamp).
pub fn is_silence_decision(decision: &Decision) -> bool {
    decision.header.frame_id == SILENCE_FRAME_ID
        && decision.action == "hold"
        && decision.reason.starts_with(SILENCE_REASON_PREFIX)
}

/// The result of feeding one sample: its fate, and a decision when one was due.
#[derive(Debug, Clone, PartialEq)]
pub struct AdvisorStep {
    pub outcome: SampleOutcome,
    /// The decision made on this sample, with its forecast (compute_time_s = 0 inside the
    /// decision; the wall time is in `forecast_compute_time_s`).
    pub decision: Option<Decision>,
    pub forecast_compute_time_s: f64,
    /// Why the forecaster restarted on this sample (a gap, or a provisional sample replaced), for
    /// a WARN; None when it carried on.
    pub notice: Option<String>,
}

/// What screening decided beyond accept/reject: carry on, or restart the forecaster here.
#[derive(Debug, Clone, PartialEq)]
enum Continuity {
    Carry,
    Restart(String),
}

/// `header.frame_id` of a hold made by [`Advisor::on_overdue`] (its stamp is the triggering
/// sample's).
pub const OVERDUE_FRAME_ID: &str = "faultmargin/forecast_overdue";
/// How the reason of a decision made by [`Advisor::on_overdue`] starts.
pub const OVERDUE_REASON_PREFIX: &str = "hold: forecast overdue";
/// How a decision's reason ends when it names the input its forecast was computed from
/// (`… (forecast from input #N)`): where a replay recomputes it.
pub const INPUT_MARKER: &str = " (forecast from input #";

/// `reason` with the input its forecast was computed from appended ([`INPUT_MARKER`]).
fn naming_input(reason: &str, input_index: u64) -> String {
    format!("{reason}{INPUT_MARKER}{input_index})")
}

/// Whether `decision` was made by [`Advisor::on_overdue`].
pub fn is_overdue_decision(decision: &Decision) -> bool {
    decision.header.frame_id == OVERDUE_FRAME_ID
        && decision.action == "hold"
        && decision.reason.starts_with(OVERDUE_REASON_PREFIX)
}

/// The input a decision's forecast was computed from (sample-triggered and overdue decisions
/// name it in their reason), by its index among every sample the advisor was fed.
pub fn decision_input_index(decision: &Decision) -> Option<u64> {
    let (_, tail) = decision
        .reason
        .strip_suffix(')')?
        .rsplit_once(INPUT_MARKER)?;
    tail.parse().ok()
}

/// How a replay re-issues one decision of an audit log, at the point of the log it was
/// written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoggedDecision {
    /// A stale hold: [`Advisor::on_silence`] at this stamp.
    Silence(Time),
    /// An overdue hold: [`Advisor::on_overdue`] for the trigger at this input index.
    Overdue(u64),
    /// The decision of the forecast computed after this input index ([`Advisor::commit`]).
    Forecast(u64),
}

impl LoggedDecision {
    /// What `decision` was, or None for one that names no input (not written by this advisor).
    pub fn of(decision: &Decision) -> Option<LoggedDecision> {
        if is_silence_decision(decision) {
            return Some(LoggedDecision::Silence(decision.header.stamp));
        }
        let index = decision_input_index(decision)?;
        Some(if is_overdue_decision(decision) {
            LoggedDecision::Overdue(index)
        } else {
            LoggedDecision::Forecast(index)
        })
    }
}

/// One change to the forecaster's state, in sample order: what [`Advisor::screen_sample`] asks
/// of the [`Forecaster`] (inline, or on the node's forecast thread).
#[derive(Debug, Clone, PartialEq)]
pub enum LiveOp {
    /// Start afresh: the next push is the new first sample.
    Restart,
    /// An accepted sample: seconds since the forecaster's origin, excess boundary pressure (Pa).
    Push { t_s: f64, excess_pa: f64 },
}

/// A decision due on a sample: its forecast is the forecaster's state after this sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Trigger {
    /// The triggering sample's index among every sample the advisor was fed (0-based, rejected
    /// ones included): the position in an audit log's input channel.
    pub input_index: u64,
    pub header: Header,
    /// Excess boundary pressure of the triggering sample (Pa).
    pub now_pa: f64,
}

/// What screening one sample decided, before any forecast: its fate, the forecaster ops to
/// apply in order, and the decision it triggers.
#[derive(Debug, Clone, PartialEq)]
pub struct Screened {
    pub outcome: SampleOutcome,
    pub notice: Option<String>,
    pub ops: Vec<LiveOp>,
    pub trigger: Option<Trigger>,
}

/// The fd forecaster behind an advisor, separable from it: the advisor screens and decides,
/// this integrates, so the node can run it on a thread of its own. Fed the same [`LiveOp`]s in
/// the same order it computes the same forecasts, wherever it runs.
pub struct Forecaster {
    scene: Scene,
    settings: AdvisorSettings,
    live: LiveForecast,
}

impl Forecaster {
    pub fn new(scene: &Scene, settings: &AdvisorSettings) -> Forecaster {
        Forecaster {
            scene: scene.clone(),
            settings: settings.clone(),
            live: new_live(scene, settings),
        }
    }

    pub fn apply(&mut self, op: &LiveOp) -> Result<(), AdvisorError> {
        match *op {
            LiveOp::Restart => self.live = new_live(&self.scene, &self.settings),
            LiveOp::Push { t_s, excess_pa } => self.live.push(t_s, excess_pa)?,
        }
        Ok(())
    }

    /// The forecast after every op applied so far.
    pub fn forecast(&mut self) -> Result<Forecast, AdvisorError> {
        Ok(self.live.forecast()?)
    }
}

/// The advisor's state between samples.
pub struct Advisor {
    scene: Scene,
    settings: AdvisorSettings,
    /// Accepted samples (seconds since the first accepted stamp, excess boundary pressure Pa)
    /// and the fd states carried forward with them, for [`Advisor::on_sample`]: memory and work
    /// per sample stay bounded. The node keeps its own on its forecast thread instead.
    forecaster: Forecaster,
    /// Excess boundary pressure of the newest accepted sample since the last restart (Pa).
    newest_pa: Option<f64>,
    /// Samples fed so far: the next one's input index.
    inputs_seen: u64,
    /// The first accepted stamp: times are kept relative to it so f64 keeps sub-µs resolution.
    origin: Option<Time>,
    last_stamp: Option<Time>,
    last_decision_s: Option<f64>,
    next_sequence: u64,
    previous_digest: [u8; 32],
    inputs_hasher: Sha256,
    /// The forecast of the last sample-triggered decision (what a silence hold can cite).
    last_forecast: Option<FailureForecast>,
    /// Set by a silence hold: the next accepted sample makes a decision whatever the cadence, so
    /// the hold is replaced as soon as input resumes.
    decide_next: bool,
    /// Samples accepted since the forecaster last (re)started: the first is provisional.
    since_start: u64,
    /// The scene's plausible band of excess boundary pressures (Pa).
    band_pa: (f64, f64),
}

/// The boundary pressures (excess Pa) a sample of `scene` may plausibly have: from σn below P0
/// to twice σn above it. The fault fails once the centre passes P_c ≤ σn, so a boundary more
/// than σn past it (or a pore pressure σn below the start) is a sensor fault, not the
/// experiment.
pub fn plausible_band_pa(scene: &Scene) -> (f64, f64) {
    let p0 = scene.file.injection.initial_pressure_pa;
    let sn = scene.normal_stress_pa().abs();
    (p0 - sn, p0 + 2.0 * sn)
}

impl Advisor {
    pub fn new(scene: Scene, settings: AdvisorSettings) -> Advisor {
        let forecaster = Forecaster::new(&scene, &settings);
        let band_pa = plausible_band_pa(&scene);
        Advisor {
            scene,
            settings,
            forecaster,
            newest_pa: None,
            inputs_seen: 0,
            origin: None,
            last_stamp: None,
            last_decision_s: None,
            next_sequence: 0,
            previous_digest: [0; 32],
            inputs_hasher: Sha256::new(),
            last_forecast: None,
            decide_next: false,
            since_start: 0,
            band_pa,
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn settings(&self) -> &AdvisorSettings {
        &self.settings
    }

    /// Screens one measured sample, adds it to the history and decides when a decision is due
    /// (the forecast computed at once: [`Advisor::screen_sample`], the [`Forecaster`], then
    /// [`Advisor::commit`]).
    ///
    /// ```no_run
    /// use faultmargin::advisor::{Advisor, AdvisorSettings};
    /// use faultmargin::msgs::{FluidPressure, Header, Time};
    /// let scene = faultmargin::scene::Scene::builtin_default();
    /// let absolute_pa = scene.file.fluid.reference_pressure_pa + 20_000.0;
    /// let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    /// let sample = FluidPressure {
    ///     header: Header { stamp: Time { sec: 1_700_000_000, nanosec: 0 }, frame_id: "p0".into() },
    ///     fluid_pressure: absolute_pa,
    ///     variance: 0.0,
    /// };
    /// let step = advisor.on_sample(&sample)?;
    /// if let Some(d) = step.decision {
    ///     println!("{}: {}", d.action, d.reason);
    /// }
    /// # Ok::<(), faultmargin::advisor::AdvisorError>(())
    /// ```
    pub fn on_sample(&mut self, sample: &FluidPressure) -> Result<AdvisorStep, AdvisorError> {
        let screened = self.screen_sample(sample)?;
        for op in &screened.ops {
            self.forecaster.apply(op)?;
        }
        let (decision, forecast_compute_time_s) = match &screened.trigger {
            Some(trigger) => match self.forecaster.forecast() {
                Ok(f) => (Some(self.commit(trigger, &f)?), f.compute_time_s),
                Err(e) => (Some(self.commit_unforecast(trigger, &e.to_string())?), 0.0),
            },
            None => (None, 0.0),
        };
        Ok(AdvisorStep {
            outcome: screened.outcome,
            decision,
            forecast_compute_time_s,
            notice: screened.notice,
        })
    }

    /// Screens one measured sample and keeps the cadence, without forecasting: the ops say what
    /// the [`Forecaster`] must apply, and a trigger says a decision is due on this sample. Its
    /// decision is made by [`Advisor::commit`] once its forecast is back, or answered by
    /// [`Advisor::on_overdue`] while it is not.
    pub fn screen_sample(&mut self, sample: &FluidPressure) -> Result<Screened, AdvisorError> {
        let input_index = self.inputs_seen;
        self.inputs_seen += 1;
        // Every input, accepted or not, is part of what the next decision saw.
        self.inputs_hasher.update(to_cdr(sample)?);
        let (outcome, continuity) = self.screen(sample);
        let mut screened = Screened {
            outcome,
            notice: None,
            ops: Vec::new(),
            trigger: None,
        };
        if screened.outcome != SampleOutcome::Accepted {
            return Ok(screened);
        }
        if let Continuity::Restart(why) = continuity {
            self.restart();
            screened.ops.push(LiveOp::Restart);
            screened.notice = Some(why);
        }
        self.since_start += 1;
        let origin = *self.origin.get_or_insert(sample.header.stamp);
        let t_s = seconds_between(origin, sample.header.stamp);
        let excess_pa = self.scene.excess_from_absolute_pa(sample.fluid_pressure);
        screened.ops.push(LiveOp::Push { t_s, excess_pa });
        self.newest_pa = Some(excess_pa);
        self.last_stamp = Some(sample.header.stamp);
        let due = self.decide_next
            || self
                .last_decision_s
                .is_none_or(|last| t_s - last >= self.settings.decision_period_s);
        if due {
            // The cadence counts from the trigger, whenever its forecast comes back.
            self.decide_next = false;
            self.last_decision_s = Some(t_s);
            screened.trigger = Some(Trigger {
                input_index,
                header: sample.header.clone(),
                now_pa: excess_pa,
            });
        }
        Ok(screened)
    }

    /// A fresh forecaster from the next accepted sample: its times count from that sample's
    /// stamp, and it decides at once (the cadence counted from the old origin no longer holds).
    fn restart(&mut self) {
        self.origin = None;
        self.last_decision_s = None;
        self.since_start = 0;
        self.newest_pa = None;
    }

    /// The advice on silence: a chained "hold" decision at the last accepted pressure, stamped
    /// `stamp` (the caller's clock: the advisor reads none), with header frame
    /// [`SILENCE_FRAME_ID`]. Its `inputs_sha256` covers the samples received since the previous
    /// decision (rejected ones included); its forecast is the last decision's (stamped when it
    /// was computed), or an empty one (NaN, model "none") before the first. No forecast is run:
    /// the decision depends only on the advisor's state and `stamp`, so a replay that calls
    /// this at the same point with the same stamp reproduces it byte for byte. The next
    /// accepted sample makes a decision whatever the cadence.
    pub fn on_silence(&mut self, stamp: Time) -> Result<Decision, AdvisorError> {
        let hold_pa = self.newest_pa;
        let since = match self.last_stamp {
            Some(last) => format!(
                "{SILENCE_REASON_PREFIX} since {}.{:09} s (the last accepted sample; silence \
                 noticed at {}.{:09} s)",
                last.sec, last.nanosec, stamp.sec, stamp.nanosec
            ),
            None => format!(
                "{SILENCE_REASON_PREFIX}: no sample accepted yet (silence noticed at {}.{:09} s)",
                stamp.sec, stamp.nanosec
            ),
        };
        let reason = match hold_pa {
            Some(p) => {
                format!("{since}; hold P^b at the last accepted {p:.0} Pa until input resumes")
            }
            None => format!("{since}; hold: no pressure measured yet, do not raise"),
        };
        let decision = self.hold(stamp, SILENCE_FRAME_ID, reason)?;
        self.decide_next = true;
        Ok(decision)
    }

    /// The advice while the forecast of `trigger` is not back (the node's forecast deadline
    /// passed): a chained "hold" at the last accepted pressure, stamped with the trigger's
    /// stamp, header frame [`OVERDUE_FRAME_ID`], citing the last decision's forecast as
    /// [`Advisor::on_silence`] does. Like it, it depends only on the advisor's state and the
    /// trigger, so a replay re-issues it at the same point of the log. The forecast's own
    /// decision follows when it comes back.
    pub fn on_overdue(&mut self, trigger: &Trigger) -> Result<Decision, AdvisorError> {
        let stamp = trigger.header.stamp;
        let hold = match self.newest_pa {
            Some(p) => format!("hold P^b at the last accepted {p:.0} Pa until it is"),
            None => "do not raise until it is".to_string(),
        };
        let reason = naming_input(
            &format!(
                "{OVERDUE_REASON_PREFIX}: the forecast of the sample stamped {}.{:09} s is not \
                 back within the node's deadline; {hold}",
                stamp.sec, stamp.nanosec
            ),
            trigger.input_index,
        );
        self.hold(stamp, OVERDUE_FRAME_ID, reason)
    }

    /// The decision of `trigger` when its forecast could not be made (the scene beyond the fd
    /// rung's work bound, say): a chained "hold" at the last accepted pressure with the
    /// trigger's header, naming the input and the reason. The reason is the forecaster's,
    /// which the same ops reproduce, so a replay makes the same hold.
    pub fn commit_unforecast(
        &mut self,
        trigger: &Trigger,
        error: &str,
    ) -> Result<Decision, AdvisorError> {
        let hold = match self.newest_pa {
            Some(p) => format!("hold P^b at the last accepted {p:.0} Pa"),
            None => "do not raise".to_string(),
        };
        let reason = naming_input(
            &format!("hold: no forecast: {error}; {hold}"),
            trigger.input_index,
        );
        let (stamp, frame_id) = (trigger.header.stamp, trigger.header.frame_id.clone());
        self.hold(stamp, &frame_id, reason)
    }

    /// A chained hold decision at the last accepted pressure (silence, overdue forecast, no
    /// forecast).
    fn hold(
        &mut self,
        stamp: Time,
        frame_id: &str,
        reason: String,
    ) -> Result<Decision, AdvisorError> {
        let header = Header {
            stamp,
            frame_id: frame_id.to_string(),
        };
        let hold_pa = self.newest_pa;
        let forecast = self.last_forecast.clone().unwrap_or_else(|| {
            no_forecast(&header, self.settings.horizon_s, self.scene.threshold_pa())
        });
        let inputs_sha256: [u8; 32] = std::mem::replace(&mut self.inputs_hasher, Sha256::new())
            .finalize()
            .into();
        let decision = Decision {
            header: header.clone(),
            sequence: self.next_sequence,
            action: "hold".into(),
            schedule: PressureSchedule {
                header: header.clone(),
                start_time: stamp,
                action: "hold".into(),
                step_times_s: hold_pa.map(|_| vec![0.0]).unwrap_or_default(),
                step_pressures_pa: hold_pa.map(|p| vec![p]).unwrap_or_default(),
                equivalent_rate_pa_s: 0.0,
                max_pressure_pa: forecast.threshold_pa,
                max_rate_pa_s: 0.0,
                min_margin_pa: 0.0,
            },
            forecast,
            inputs_sha256,
            previous_sha256: self.previous_digest,
            reason,
        };
        self.previous_digest = decision_digest(&decision)?;
        self.next_sequence += 1;
        Ok(decision)
    }
    fn screen(&self, sample: &FluidPressure) -> (SampleOutcome, Continuity) {
        let p = sample.fluid_pressure;
        let reject =
            |kind, reason: String| (SampleOutcome::Rejected { kind, reason }, Continuity::Carry);
        if !p.is_finite() || !sample.variance.is_finite() {
            return reject(
                Rejection::NotFinite,
                format!("fluid_pressure = {p} Pa is not a finite number"),
            );
        }
        if p < 0.0 {
            return reject(
                Rejection::NegativeAbsolute,
                format!("fluid_pressure = {p} Pa: an absolute pressure cannot be negative"),
            );
        }
        let stamp = sample.header.stamp;
        if stamp.nanosec >= NANOS_PER_SEC {
            return reject(
                Rejection::BadStamp,
                format!(
                    "stamp {} s + {} ns: nanosec must be below 10⁹ (a normalised stamp)",
                    stamp.sec, stamp.nanosec
                ),
            );
        }
        let excess_pa = self.scene.excess_from_absolute_pa(p);
        let (lo, hi) = self.band_pa;
        let plausible = (lo..=hi).contains(&excess_pa);
        let provisional = self.since_start == 1;
        let mut continuity = Continuity::Carry;
        if let Some(last) = self.last_stamp {
            if stamp == last {
                return reject(
                    Rejection::Duplicate,
                    format!(
                        "stamp {}.{:09} s repeats the previous sample",
                        stamp.sec, stamp.nanosec
                    ),
                );
            }
            let after_last_s = seconds_between(last, stamp);
            if stamp < last {
                if provisional && plausible && -after_last_s > self.settings.max_gap_s {
                    return (
                        SampleOutcome::Accepted,
                        Continuity::Restart(format!(
                            "the only sample since the start, stamped {}.{:09} s, is {:.3e} s \
                             ahead of the next ({}.{:09} s): its stamp was the glitch; the \
                             forecast restarts from the newer sample",
                            last.sec, last.nanosec, -after_last_s, stamp.sec, stamp.nanosec
                        )),
                    );
                }
                return reject(
                    Rejection::OutOfOrder,
                    format!(
                        "stamp {}.{:09} s is older than the last accepted {}.{:09} s",
                        stamp.sec, stamp.nanosec, last.sec, last.nanosec
                    ),
                );
            }
            if after_last_s > self.settings.max_gap_s {
                continuity = Continuity::Restart(format!(
                    "{after_last_s:.3e} s since the last accepted sample (max_gap_s = {} s): \
                     the forecast restarts from the measured state, not integrated through the gap",
                    self.settings.max_gap_s
                ));
            } else if let Some(p_last) = self.newest_pa {
                let dp = excess_pa - p_last;
                if beyond_pump(&self.settings, &self.scene, dp, after_last_s) {
                    if provisional && plausible {
                        return (
                            SampleOutcome::Accepted,
                            Continuity::Restart(format!(
                                "the only sample since the start ({p_last:.0} Pa) and this one \
                                 ({excess_pa:.0} Pa) differ by {dp:.0} Pa in {after_last_s:.3} s, \
                                 beyond the pump: the first was the glitch; the forecast restarts \
                                 from this one"
                            )),
                        );
                    }
                    return reject(
                        Rejection::Jump,
                        format!(
                            "a change of {dp:.0} Pa in {after_last_s:.3} s is beyond what the pump \
                             can do (max_jump_rate_pa_s = {} Pa/s plus one step of {} Pa)",
                            self.settings.max_jump_rate_pa_s,
                            self.scene.step_pa()
                        ),
                    );
                }
            }
        }
        if !plausible {
            return reject(
                Rejection::Implausible,
                format!(
                    "excess pressure {excess_pa:.6e} Pa is outside the scene's plausible band \
                     [{lo:.6e}, {hi:.6e}] Pa (P0 − σn to P0 + 2σn)"
                ),
            );
        }
        (SampleOutcome::Accepted, continuity)
    }

    /// The decision of `trigger` from its forecast `f` (the [`Forecaster`]'s after the
    /// trigger's sample). Its `inputs_sha256` covers the samples fed since the previous
    /// decision, and its reason names the trigger's input index, so a replay of the log knows
    /// where to recompute the forecast and where the decision was written.
    pub fn commit(&mut self, trigger: &Trigger, f: &Forecast) -> Result<Decision, AdvisorError> {
        let header = &trigger.header;
        let now_pa = trigger.now_pa;
        let schedule = protocol_schedule(&self.scene);
        let (action, steps, reason) = advise(&self.scene, f, &schedule, now_pa);
        let reason = naming_input(&reason, trigger.input_index);
        let inputs_sha256: [u8; 32] = std::mem::replace(&mut self.inputs_hasher, Sha256::new())
            .finalize()
            .into();
        let (step_times_s, step_pressures_pa): (Vec<f64>, Vec<f64>) = steps.into_iter().unzip();
        let decision = Decision {
            header: header.clone(),
            sequence: self.next_sequence,
            action: action.into(),
            schedule: PressureSchedule {
                header: header.clone(),
                start_time: header.stamp,
                action: action.into(),
                equivalent_rate_pa_s: if action == "raise" {
                    schedule.equivalent_rate_pa_s(now_pa)
                } else {
                    0.0
                },
                step_times_s,
                step_pressures_pa,
                max_pressure_pa: f.threshold_pa,
                max_rate_pa_s: self.scene.rate_pa_s,
                min_margin_pa: 0.0,
            },
            forecast: to_message(header, f, 0.0),
            inputs_sha256,
            previous_sha256: self.previous_digest,
            reason,
        };
        self.previous_digest = decision_digest(&decision)?;
        self.next_sequence += 1;
        self.last_forecast = Some(decision.forecast.clone());
        Ok(decision)
    }
}

/// Whether a change of `dp_pa` in `dt_s` is more than the pump can do: the jump limit's rate
/// over the interval plus one of the scene's steps.
fn beyond_pump(settings: &AdvisorSettings, scene: &Scene, dp_pa: f64, dt_s: f64) -> bool {
    dp_pa.abs() > settings.max_jump_rate_pa_s * dt_s + scene.step_pa()
}

/// A measured history (a CLI `--history`) screened as the advisor screens live samples: a
/// sample outside the scene's plausible band, or one that jumps from the last kept sample
/// beyond the pump, is dropped (the first sample is provisional: if the second, itself
/// plausible, disagrees with it, the first goes). Returns the kept history and one sentence per
/// dropped sample; an error only when nothing is left.
pub fn screen_history(
    scene: &Scene,
    settings: &AdvisorSettings,
    history: &MeasuredHistory,
) -> Result<(MeasuredHistory, Vec<String>), crate::protocol::ProtocolError> {
    let (lo, hi) = plausible_band_pa(scene);
    let mut kept: Vec<(f64, f64)> = Vec::with_capacity(history.len());
    let mut dropped = Vec::new();
    for (&t, &p) in history.times_s().iter().zip(history.pressures_pa()) {
        if !(lo..=hi).contains(&p) {
            dropped.push(format!(
                "t = {t} s: {p:.6e} Pa is outside the scene's plausible band [{lo:.6e}, {hi:.6e}] Pa"
            ));
            continue;
        }
        if let Some(&(t_last, p_last)) = kept.last()
            && beyond_pump(settings, scene, p - p_last, t - t_last)
        {
            if kept.len() == 1 {
                dropped.push(format!(
                    "t = {t_last} s: the first sample ({p_last:.0} Pa) disagrees with the second \
                     ({p:.0} Pa at {t} s) beyond the pump; the first was the glitch"
                ));
                kept.clear();
            } else {
                dropped.push(format!(
                    "t = {t} s: a change of {:.0} Pa in {:.3} s is beyond what the pump can do",
                    p - p_last,
                    t - t_last
                ));
                continue;
            }
        }
        kept.push((t, p));
    }
    let (times_s, pressures_pa): (Vec<f64>, Vec<f64>) = kept.into_iter().unzip();
    let screened = MeasuredHistory::new(times_s, pressures_pa, "screened history")?;
    Ok((screened, dropped))
}

/// Nanoseconds in a second: a normalised stamp's `nanosec` is below this.
pub const NANOS_PER_SEC: u32 = 1_000_000_000;

/// The live forecaster an advisor starts (and restarts) with.
fn new_live(scene: &Scene, settings: &AdvisorSettings) -> LiveForecast {
    let schedule = protocol_schedule(scene);
    LiveForecast::new(scene, schedule, settings.horizon_s, settings.tolerance_pa)
}

/// The scene's protocol continued after the newest sample (its first step one hold on): what
/// each decision forecasts.
fn protocol_schedule(scene: &Scene) -> Schedule {
    crate::forecast::protocol_schedule(scene, scene.hold_s)
}

/// Seconds from `origin` to `stamp`, exact in integer nanoseconds before the conversion.
fn seconds_between(origin: Time, stamp: Time) -> f64 {
    let ns = |t: Time| t.sec as i64 * 1_000_000_000 + t.nanosec as i64;
    (ns(stamp) - ns(origin)) as f64 * 1e-9
}

/// The forecast as a message; `compute_time_s` is 0 inside a decision (replay determinism).
pub fn to_message(header: &Header, f: &Forecast, compute_time_s: f64) -> FailureForecast {
    FailureForecast {
        header: header.clone(),
        margin_pa: f.margin_pa,
        min_margin_pa: f.min_margin_pa,
        horizon_s: f.horizon_s,
        fails_within_horizon: f.fails_within_horizon,
        t_fail_s: f.t_fail_s.unwrap_or(f64::NAN),
        p_fail_pa: f.p_fail_pa.unwrap_or(f64::NAN),
        shut_in_fails: f.shut_in_fails,
        shut_in_t_fail_s: f.shut_in_t_fail_s.unwrap_or(f64::NAN),
        shut_in_min_margin_pa: f.shut_in_min_margin_pa,
        fraction_above_threshold: f.fraction_above_threshold,
        threshold_pa: f.threshold_pa,
        model: f.model.name().into(),
        error_bound_pa: f.error_bound_pa,
        compute_time_s,
    }
}

/// The forecast of a silence hold before any decision: nothing but the scene's threshold is known
/// (NaN elsewhere, model "none").
fn no_forecast(header: &Header, horizon_s: f64, threshold_pa: f64) -> FailureForecast {
    FailureForecast {
        header: header.clone(),
        margin_pa: f64::NAN,
        min_margin_pa: f64::NAN,
        horizon_s,
        fails_within_horizon: false,
        t_fail_s: f64::NAN,
        p_fail_pa: f64::NAN,
        shut_in_fails: false,
        shut_in_t_fail_s: f64::NAN,
        shut_in_min_margin_pa: f64::NAN,
        fraction_above_threshold: f64::NAN,
        threshold_pa,
        model: "none".into(),
        error_bound_pa: f64::NAN,
        compute_time_s: 0.0,
    }
}

/// The advice from one forecast, until the planner proposes schedules of its own: continue the
/// scene's protocol while it stays safe over the horizon and after a shut-in; hold when it would
/// fail within the horizon, or when the forecast is outside the model's validity; reduce when
/// even holding would fail; stop when failing now.
fn advise(
    scene: &Scene,
    f: &Forecast,
    schedule: &Schedule,
    now_pa: f64,
) -> (&'static str, Vec<(f64, f64)>, String) {
    let bound = f.error_bound_pa;
    if f.margin_pa <= bound {
        let target = (f.threshold_pa - bound - scene.step_pa()).min(now_pa);
        return (
            "stop",
            vec![(0.0, target)],
            format!(
                "stop: the margin now is {:.0} Pa, within its error bound {:.0} Pa of failure; \
                 lower P^b to {:.0} Pa",
                f.margin_pa, bound, target
            ),
        );
    }
    if f.shut_in_fails {
        let target = f.threshold_pa - bound - scene.step_pa();
        return (
            "reduce",
            vec![(0.0, target.min(now_pa))],
            format!(
                "reduce: holding P^b = {:.0} Pa fails the fault{} (P_c = {:.0} Pa); lower it to \
                 {:.0} Pa",
                now_pa,
                f.shut_in_t_fail_s
                    .map(|t| format!(" {t:.1} s after shut-in"))
                    .unwrap_or_default(),
                f.threshold_pa,
                target.min(now_pa)
            ),
        );
    }
    if f.fails_within_horizon {
        return (
            "hold",
            vec![(0.0, now_pa)],
            format!(
                "hold: continuing the protocol fails the fault in {:.1} s at P^b = {:.0} Pa; \
                 holding keeps a margin of {:.0} Pa",
                f.t_fail_s.unwrap_or(f64::NAN),
                f.p_fail_pa.unwrap_or(f64::NAN),
                f.shut_in_min_margin_pa
            ),
        );
    }
    if f.validity.iter().any(|v| !v.is_coverage()) {
        // A forecast the model cannot stand behind never advises a raise.
        let flags: Vec<String> = f.validity.iter().map(ToString::to_string).collect();
        return (
            "hold",
            vec![(0.0, now_pa)],
            format!("hold: continuing the protocol is {}", flags.join("; ")),
        );
    }
    let steps = match schedule {
        Schedule::Staircase {
            step_pa,
            hold_s,
            first_step_s,
        } => (0..64)
            .map(|k| first_step_s + k as f64 * hold_s)
            .take_while(|&t| t <= f.horizon_s)
            .enumerate()
            .map(|(k, t)| (t, now_pa + (k + 1) as f64 * step_pa))
            .collect(),
        _ => vec![(
            f.horizon_s,
            now_pa + schedule.equivalent_rate_pa_s(now_pa) * f.horizon_s,
        )],
    };
    (
        "raise",
        steps,
        format!(
            "raise: the protocol keeps a margin of at least {:.0} Pa over {:.0} s ({} rung, \
             bound {:.0} Pa), and a shut-in would hold",
            f.min_margin_pa,
            f.horizon_s,
            f.model.name(),
            bound
        ),
    )
}
