//! The audit log: every input, forecast and decision in an MCAP file (profile `ros2`, every
//! channel `ros2msg`/`cdr`) with a hash chain over every record; verification, crash and damage
//! recovery, display, replay of rosbag2 recordings, and the throughput benchmark.
//!
//! This module owns the log's format (topics, metadata keys, the scene attachment) and its
//! errors. The pieces:
//! - [`writer`]: [`AuditWriter`], flushed and fsynced per decision, in flat memory;
//! - `sink`: the streaming MCAP writer under the writer and `recover`: one chunk in memory, the
//!   summary's indexes spilled to an unlinked file, a fully indexed file at the end;
//! - [`reader`]: a streaming MCAP walker over the `mcap` crate's sans-IO reader that knows where
//!   every record is, so errors name the record they are about, and caps record and chunk sizes;
//! - [`folder`]: a run's rotated files in a run folder, chained across files;
//! - [`chain`]: the record chain (format 2) over every record of a log;
//! - [`verify`]: CRCs, the record chain, the summary, per-channel sequences, the decision hash
//!   chain, the inputs digests, the scene digest, streaming in bounded memory;
//! - [`recover`]: a killed writer's or a damaged file → a valid, indexed file with every record
//!   the chain still vouches for, resynchronising past damage and declaring each gap;
//! - [`show`]: a readable (or JSON) summary of a log;
//! - [`replay`]: a rosbag2 MCAP recording of `sensor_msgs/msg/FluidPressure` → the advisor → a log;
//! - [`bench`](mod@bench): decisions logged per second (per-decision flush) and replay samples per second.
//!
//! ## Format (log format version 2)
//! - Topics [`TOPIC_INPUT`], [`TOPIC_FORECAST`], [`TOPIC_DECISION`], [`TOPIC_DIAGNOSTICS`], each
//!   with the rosbag2 schema text of its type; payloads are CDR with the 4-byte encapsulation
//!   header. The MCAP `sequence` of a message counts from 0 per channel, with no gaps.
//! - Log and publish times are the message's header stamp in ns (a negative stamp logs at 0), never
//!   the wall clock, so a replay reproduces the file.
//! - A metadata record [`METADATA_RUN`] (run id, program version, scene name and SHA-256, the
//!   reference pressure and the kind of each topic's pressures: [`PRESSURE_KINDS`], ...) and the
//!   scene file as attachment [`SCENE_ATTACHMENT`], both before the first message.
//! - [`crate::msgs::Decision::previous_sha256`] is the SHA-256 of the previous decision's payload
//!   bytes (all zero for the first); `inputs_sha256` is the SHA-256 of the input payloads logged
//!   since the previous decision, in log order: log each sample with `log_input` before its
//!   decision (or use [`AuditWriter::log_step`]).
//! - Every record is in the record chain ([`chain`]): the writer writes a [`METADATA_LINK`]
//!   metadata record (`link`, `sha256`, `decisions`, `last_decision_sha256`) after the preamble,
//!   after every decision (before it is made durable) and after every
//!   [`chain::LINK_EVERY_BYTES`] of messages. Every CRC is written and none may be zero.
//! - [`AuditWriter::finish`] writes a metadata record [`METADATA_END`] with the decision and
//!   input counts, the last decision's digest and the chain's last link (`chain_sha256`,
//!   `links`), then the summary. A log without it ended in a crash; `recover` makes a log that
//!   ends in a [`METADATA_RECOVERY`] record instead, with a [`METADATA_GAP`] record wherever it
//!   skipped damage.
//!
//! Version 1 logs (a chain over decisions and inputs only) are refused by `verify` and
//! `recover` with a message saying so; `show` and `replay` still read them.

pub mod bag;
pub mod bench;
pub mod chain;
pub mod folder;
pub mod reader;
pub mod recover;
pub mod replay;
pub mod show;
mod sink;
pub mod verify;
pub mod writer;

pub use writer::{AuditOptions, AuditWriter, Compression, FsyncPolicy};

use crate::msgs::Time;
use thiserror::Error;

/// Topics of an audit log (and of the live node, under its namespace).
pub const TOPIC_INPUT: &str = "/faultmargin/boundary_pressure";
pub const TOPIC_FORECAST: &str = "/faultmargin/forecast";
pub const TOPIC_DECISION: &str = "/faultmargin/decision";
pub const TOPIC_DIAGNOSTICS: &str = "/diagnostics";

/// Name of the metadata record describing the run (written by `create`).
pub const METADATA_RUN: &str = "faultmargin.run";
/// Name of the metadata record closing the run (written by `finish`).
pub const METADATA_END: &str = "faultmargin.end";
/// Name of the record chain's link records.
pub const METADATA_LINK: &str = "faultmargin.chain";
/// Name of the record `recover` writes where it skipped damage: where the chain resumes.
pub const METADATA_GAP: &str = "faultmargin.gap";
/// Name of the record closing a recovered log (in place of the end record).
pub const METADATA_RECOVERY: &str = "faultmargin.recovery";
/// Name of the attached scene file.
pub const SCENE_ATTACHMENT: &str = "scene.toml";
/// Version of the layout described in this module's documentation.
pub const LOG_FORMAT_VERSION: &str = "2";

/// An audit log or recording that could not be written, read or verified. Every variant names
/// the file, and where it is about one record, the record (kind, byte offset, what it holds).
#[derive(Debug, Error)]
pub enum AuditError {
    #[error("audit log {path}: {message}")]
    Io { path: String, message: String },
    #[error(
        "{path}: not an MCAP file (it does not start with the MCAP magic bytes 89 4D 43 41 50 30 0D 0A)"
    )]
    NotMcap { path: String },
    #[error(
        "{path}: truncated at byte {offset}: {message} (a writer that was killed leaves this; \
         `faultmargin audit recover` salvages every complete record)"
    )]
    Truncated {
        path: String,
        offset: u64,
        message: String,
    },
    #[error("{path}: {record}: {message}")]
    Corrupt {
        path: String,
        record: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Recording { path: String, message: String },
    #[error("{path}: no topic {topic}; topics present: {present}")]
    TopicAbsent {
        path: String,
        topic: String,
        present: String,
    },
    #[error("{path}: cannot write: {message}")]
    Write { path: String, message: String },
}

impl AuditError {
    /// A log that cannot be read, is corrupt or fails verification is a failure at run time
    /// (exit 1 names the bad record), not bad usage; a topic the user named that the recording
    /// does not have is bad input.
    pub fn is_input_error(&self) -> bool {
        matches!(self, AuditError::TopicAbsent { .. })
    }
}

/// What identifies a run in its log's metadata.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub run_id: String,
    pub scene_name: String,
    /// The scene file's text, attached to the log and hashed (SHA-256) into the metadata.
    pub scene_toml: String,
}

/// A live run's id: the UTC second it started, ISO 8601, and the process id
/// (`2026-12-24T16:20:03Z-2600`), so that two runs started in the same second differ.
pub fn run_id_now() -> String {
    let now_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs();
    let iso = crate::units::iso8601_utc(now_s as f64);
    let to_the_second = iso.split('.').next().unwrap_or(&iso);
    format!("{to_the_second}Z-{}", std::process::id())
}

/// Run metadata key: the reference (hydrostatic) pressure excess pressures are measured from (Pa).
pub const META_REFERENCE_PRESSURE: &str = "reference_pressure_pa";

/// Run metadata keys naming the kind of every pressure the log's messages hold, with the
/// value each is written with: the inputs are absolute (as `sensor_msgs/FluidPressure`
/// defines them), forecasts and schedules excess over [`META_REFERENCE_PRESSURE`]. Margins
/// and error bounds are differences of pressures and have no kind.
pub const PRESSURE_KINDS: [(&str, &str); 3] = [
    ("input_pressure_kind", "absolute"),
    ("forecast_pressure_kind", "excess"),
    ("schedule_pressure_kind", "excess"),
];

/// The reference pressure (Pa) of a scene file's text as a log attaches it: the file, then any
/// `# --set KEY=VALUE` lines the CLI appends for its overrides; None where it is no scene.
pub fn scene_reference_pressure_pa(scene_toml: &str) -> Option<f64> {
    let overrides: Vec<crate::scene::Override> = scene_toml
        .lines()
        .filter_map(|l| l.strip_prefix("# --set "))
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    crate::scene::Scene::from_toml_str(scene_toml, "attached scene", &overrides)
        .ok()
        .map(|s| s.file.fluid.reference_pressure_pa)
}

/// A stamp as MCAP log/publish time (ns since the stamp's epoch); negative stamps log at 0.
pub fn stamp_ns(stamp: Time) -> u64 {
    if stamp.sec < 0 {
        return 0;
    }
    stamp.sec as u64 * 1_000_000_000 + stamp.nanosec as u64
}

/// Lower-case hex of bytes (digests in metadata and reports).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A log time in ns as seconds with 9 decimals, for messages.
pub fn ns_as_secs(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_run_id_is_the_utc_second_in_iso_8601_and_the_process_id() {
        let id = super::run_id_now();
        let (stamp, pid) = id.split_once("Z-").expect("`…Z-pid`");
        assert_eq!(pid, std::process::id().to_string());
        let b = stamp.as_bytes();
        assert_eq!(stamp.len(), 19, "{id}");
        assert!(b[4] == b'-' && b[7] == b'-' && b[10] == b'T' && b[13] == b':' && b[16] == b':');
        assert!(stamp.starts_with("20"), "{id}");
    }
}
