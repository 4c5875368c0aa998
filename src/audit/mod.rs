//! The audit log: every input, forecast and decision in an MCAP file (profile `ros2`, every
//! channel `ros2msg`/`cdr`) with a hash chain over decisions; verification, crash recovery and
//! display. (Interface only so far; the writer lands with the audit issue.)

use crate::msgs::{Decision, DiagnosticArray, FailureForecast, FluidPressure};
use std::path::Path;
use thiserror::Error;

/// Topics of an audit log (and of the live node, under its namespace).
pub const TOPIC_INPUT: &str = "/faultmargin/boundary_pressure";
pub const TOPIC_FORECAST: &str = "/faultmargin/forecast";
pub const TOPIC_DECISION: &str = "/faultmargin/decision";
pub const TOPIC_DIAGNOSTICS: &str = "/diagnostics";

/// An audit log that could not be written, read or verified.
#[derive(Debug, Error)]
pub enum AuditError {
    #[error("audit log {path}: {message}")]
    Io { path: String, message: String },
    #[error("audit log: not implemented yet")]
    NotImplemented,
}

/// What identifies a run in its log's metadata.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub run_id: String,
    pub scene_name: String,
    /// The scene file's text, attached to the log and hashed (SHA-256) into the metadata.
    pub scene_toml: String,
}

/// Writes one audit log. A decision is on disk (flushed) before `log_decision` returns.
pub struct AuditWriter {
    _private: (),
}

impl AuditWriter {
    pub fn create(_path: &Path, _run: &RunInfo) -> Result<AuditWriter, AuditError> {
        Err(AuditError::NotImplemented)
    }
    pub fn log_input(&mut self, _sample: &FluidPressure) -> Result<(), AuditError> {
        Err(AuditError::NotImplemented)
    }
    pub fn log_diagnostics(&mut self, _diagnostics: &DiagnosticArray) -> Result<(), AuditError> {
        Err(AuditError::NotImplemented)
    }
    pub fn log_forecast(&mut self, _forecast: &FailureForecast) -> Result<(), AuditError> {
        Err(AuditError::NotImplemented)
    }
    pub fn log_decision(&mut self, _decision: &Decision) -> Result<(), AuditError> {
        Err(AuditError::NotImplemented)
    }
    pub fn finish(self) -> Result<(), AuditError> {
        Err(AuditError::NotImplemented)
    }
}
