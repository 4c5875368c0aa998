//! The advisor: the one decision loop that the live ROS 2 node and `faultmargin replay` both
//! drive, so the same inputs give the same decisions, byte for byte.
//!
//! It owns input screening (NaN, negative absolute pressure, jumps beyond the pump, stamps out of
//! order or repeated), the measured history, the decision cadence, and the hash chain of
//! decisions. It never reads a clock: every time it knows comes from a sample's stamp, which is
//! what makes a replay reproduce the live run.

use crate::msgs::{
    Decision, FailureForecast, FluidPressure, Header, MsgError, PressureSchedule, Time,
    decision_digest, to_cdr,
};
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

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
}

impl Default for AdvisorSettings {
    fn default() -> Self {
        AdvisorSettings {
            decision_period_s: 1.0,
            max_jump_rate_pa_s: 1.0e5,
            horizon_s: 600.0,
            tolerance_pa: 10.0,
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

/// The result of feeding one sample: its fate, and a decision when one was due.
#[derive(Debug, Clone, PartialEq)]
pub struct AdvisorStep {
    pub outcome: SampleOutcome,
    /// The decision made on this sample, with its forecast (compute_time_s = 0 inside the
    /// decision; the wall time is in `forecast_compute_time_s`).
    pub decision: Option<Decision>,
    pub forecast_compute_time_s: f64,
}

/// The advisor's state between samples.
pub struct Advisor {
    scene: Scene,
    settings: AdvisorSettings,
    /// Accepted samples: (stamp seconds, excess boundary pressure Pa).
    history: Vec<(f64, f64)>,
    last_stamp: Option<Time>,
    last_decision_s: Option<f64>,
    next_sequence: u64,
    previous_digest: [u8; 32],
    inputs_hasher: Sha256,
}

impl Advisor {
    pub fn new(scene: Scene, settings: AdvisorSettings) -> Advisor {
        Advisor {
            scene,
            settings,
            history: Vec::new(),
            last_stamp: None,
            last_decision_s: None,
            next_sequence: 0,
            previous_digest: [0; 32],
            inputs_hasher: Sha256::new(),
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn settings(&self) -> &AdvisorSettings {
        &self.settings
    }

    /// Screens one measured sample, adds it to the history and decides when a decision is due.
    pub fn on_sample(&mut self, sample: &FluidPressure) -> Result<AdvisorStep, MsgError> {
        // Every input, accepted or not, is part of what the next decision saw.
        self.inputs_hasher.update(to_cdr(sample)?);
        let outcome = self.screen(sample);
        if outcome != SampleOutcome::Accepted {
            return Ok(AdvisorStep {
                outcome,
                decision: None,
                forecast_compute_time_s: 0.0,
            });
        }
        let t_s = sample.header.stamp.as_secs_f64();
        let excess_pa = self.scene.excess_from_absolute_pa(sample.fluid_pressure);
        self.history.push((t_s, excess_pa));
        self.last_stamp = Some(sample.header.stamp);
        let due = self
            .last_decision_s
            .is_none_or(|last| t_s - last >= self.settings.decision_period_s);
        if !due {
            return Ok(AdvisorStep {
                outcome,
                decision: None,
                forecast_compute_time_s: 0.0,
            });
        }
        let (decision, compute_time_s) = self.decide(&sample.header)?;
        Ok(AdvisorStep {
            outcome,
            decision: Some(decision),
            forecast_compute_time_s: compute_time_s,
        })
    }

    fn screen(&self, sample: &FluidPressure) -> SampleOutcome {
        let p = sample.fluid_pressure;
        let reject = |kind, reason: String| SampleOutcome::Rejected { kind, reason };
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
        if let Some(last) = self.last_stamp {
            let stamp = sample.header.stamp;
            if stamp == last {
                return reject(
                    Rejection::Duplicate,
                    format!(
                        "stamp {}.{:09} s repeats the previous sample",
                        stamp.sec, stamp.nanosec
                    ),
                );
            }
            if stamp < last {
                return reject(
                    Rejection::OutOfOrder,
                    format!(
                        "stamp {}.{:09} s is older than the last accepted {}.{:09} s",
                        stamp.sec, stamp.nanosec, last.sec, last.nanosec
                    ),
                );
            }
            if let Some(&(t_last, p_last)) = self.history.last() {
                let dt = stamp.as_secs_f64() - t_last;
                let dp = self.scene.excess_from_absolute_pa(p) - p_last;
                if dp.abs() > self.settings.max_jump_rate_pa_s * dt + self.scene.step_pa() {
                    return reject(
                        Rejection::Jump,
                        format!(
                            "a change of {dp:.0} Pa in {dt:.3} s is beyond what the pump can do \
                             (max_jump_rate_pa_s = {} Pa/s plus one step of {} Pa)",
                            self.settings.max_jump_rate_pa_s,
                            self.scene.step_pa()
                        ),
                    );
                }
            }
        }
        SampleOutcome::Accepted
    }

    fn decide(&mut self, header: &Header) -> Result<(Decision, f64), MsgError> {
        let started = std::time::Instant::now();
        let forecast = self.placeholder_forecast(header);
        let compute_time_s = started.elapsed().as_secs_f64();
        let inputs_sha256: [u8; 32] = std::mem::replace(&mut self.inputs_hasher, Sha256::new())
            .finalize()
            .into();
        let decision = Decision {
            header: header.clone(),
            sequence: self.next_sequence,
            action: "hold".into(),
            schedule: PressureSchedule {
                header: header.clone(),
                start_time: header.stamp,
                action: "hold".into(),
                ..Default::default()
            },
            forecast,
            inputs_sha256,
            previous_sha256: self.previous_digest,
            reason: "placeholder: the forecast engine is not wired in yet".into(),
        };
        self.previous_digest = decision_digest(&decision)?;
        self.next_sequence += 1;
        self.last_decision_s = Some(header.stamp.as_secs_f64());
        Ok((decision, compute_time_s))
    }

    // PLACEHOLDER (replaced by the forecast engine of issue 3 before anything ships): only the
    // threshold and the boundary pressure, no lag of the centre.
    fn placeholder_forecast(&self, header: &Header) -> FailureForecast {
        let p_b = self.history.last().map(|&(_, p)| p).unwrap_or(0.0);
        FailureForecast {
            header: header.clone(),
            margin_pa: self.scene.threshold_pa() - p_b,
            threshold_pa: self.scene.threshold_pa(),
            horizon_s: self.settings.horizon_s,
            t_fail_s: f64::NAN,
            p_fail_pa: f64::NAN,
            shut_in_t_fail_s: f64::NAN,
            model: "placeholder".into(),
            ..Default::default()
        }
    }
}
