//! [`AuditWriter`]: writes one audit log (format in [`crate::audit`]).
//!
//! Memory: the writer goes through the streaming sink (`sink.rs`), holding the open chunk and the
//! channels' counters only; the summary's indexes are spilled to an unlinked file beside the
//! log, so a node that writes for days stays flat.
//!
//! Durability: every message is written into the open MCAP chunk; `log_decision` closes the
//! chunk (so the decision and every input and forecast logged before it form complete records),
//! writes it to the file and, under the default [`FsyncPolicy::EveryDecision`], calls
//! `fdatasync` before it returns. A decision that `log_decision` returned for therefore survives
//! a killed process and a power cut; anything logged after the last decision is lost at most.
//! `create` makes the header, schemas, channels, run metadata and scene attachment durable the
//! same way before it returns.

use super::chain::{Chain, channel_binding};
use super::sink::{StreamWriter, spill_dir};
use super::{
    AuditError, LOG_FORMAT_VERSION, METADATA_END, METADATA_LINK, METADATA_RUN, RunInfo,
    SCENE_ATTACHMENT, TOPIC_DECISION, TOPIC_DIAGNOSTICS, TOPIC_FORECAST, TOPIC_INPUT, hex,
    stamp_ns,
};
use crate::advisor::{AdvisorStep, SampleOutcome};
use crate::msgs::{
    Decision, DiagnosticArray, DiagnosticStatus, FailureForecast, FluidPressure, Header, KeyValue,
    RosMessage, sha256, to_cdr,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

/// When the writer asks the OS to put the file on the disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FsyncPolicy {
    /// `fdatasync` after every decision (and after `create` and `finish`): a published decision
    /// survives a power cut. The default.
    EveryDecision,
    /// Write to the OS per decision (same file layout) without fsync: survives a killed process,
    /// not a power cut. `finish` still fsyncs once. For replays, benchmarks and tests.
    Never,
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    None,
    Zstd,
    Lz4,
}

impl Compression {
    pub fn name(self) -> &'static str {
        match self {
            Compression::None => "none",
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
        }
    }
}

/// How a log is written. [`AuditWriter::create`] uses the default.
#[derive(Debug, Clone)]
pub struct AuditOptions {
    pub fsync: FsyncPolicy,
    pub compression: Compression,
    /// A chunk is closed early when it grows past this (bytes, uncompressed); decisions close it
    /// anyway.
    pub chunk_size_bytes: u64,
}

impl Default for AuditOptions {
    fn default() -> Self {
        AuditOptions {
            fsync: FsyncPolicy::EveryDecision,
            compression: Compression::Zstd,
            chunk_size_bytes: 256 * 1024,
        }
    }
}

struct Channel {
    id: u16,
    next_sequence: u32,
    /// The channel's definition as the record chain binds it into each message.
    binding: [u8; 32],
}

/// Writes one audit log. A decision is on disk (flushed, and fsynced under the default policy)
/// before `log_decision` returns.
pub struct AuditWriter {
    path: String,
    mcap: Option<StreamWriter>,
    /// A second handle on the file, for fdatasync.
    file: File,
    options: AuditOptions,
    input: Channel,
    forecast: Channel,
    decision: Channel,
    diagnostics: Channel,
    decisions_logged: u64,
    last_decision_sha256: [u8; 32],
    chain: Chain,
}

impl AuditWriter {
    /// Creates (truncates) the log at `path` with the default [`AuditOptions`].
    pub fn create(path: &Path, run: &RunInfo) -> Result<AuditWriter, AuditError> {
        Self::create_with(path, run, &AuditOptions::default(), &BTreeMap::new())
    }

    /// Creates the log with explicit options; `extra_metadata` joins the run metadata record
    /// (e.g. the advisor settings, the recording a replay read).
    pub fn create_with(
        path: &Path,
        run: &RunInfo,
        options: &AuditOptions,
        extra_metadata: &BTreeMap<String, String>,
    ) -> Result<AuditWriter, AuditError> {
        Self::create_continuing(path, run, options, extra_metadata, &LogEnd::start())
    }

    /// Creates a log whose decision count and last decision digest start where `previous`
    /// (the run's previous file, see [`super::folder`]) ended, so its chain links state the
    /// run's decisions, not the file's.
    pub fn create_continuing(
        path: &Path,
        run: &RunInfo,
        options: &AuditOptions,
        extra_metadata: &BTreeMap<String, String>,
        previous: &LogEnd,
    ) -> Result<AuditWriter, AuditError> {
        let path_s = path.display().to_string();
        let io = |e: std::io::Error| AuditError::Io {
            path: path_s.clone(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(io)?;
        let sync_handle = file.try_clone().map_err(io)?;
        let write_err = |e: std::io::Error| AuditError::Write {
            path: path_s.clone(),
            message: e.to_string(),
        };
        let library = format!("faultmargin {}", env!("CARGO_PKG_VERSION"));
        let mut chain = Chain::new();
        chain.header("ros2", &library);
        let chunk_bytes = usize::try_from(options.chunk_size_bytes).unwrap_or(usize::MAX);
        let mut mcap = StreamWriter::create(
            file,
            &spill_dir(path),
            "ros2",
            &library,
            options.compression,
            chunk_bytes,
        )
        .map_err(write_err)?;

        let mut add = |topic: &str, type_name: &str, schema: String| -> Channel {
            let schema_id = mcap.add_schema(type_name, "ros2msg", schema.as_bytes());
            let id = mcap.add_channel(schema_id, topic, "cdr", &BTreeMap::new());
            Channel {
                id,
                next_sequence: 0,
                binding: channel_binding(
                    topic,
                    "cdr",
                    &BTreeMap::new(),
                    Some((type_name, "ros2msg", schema.as_bytes())),
                ),
            }
        };
        let input = add(
            TOPIC_INPUT,
            FluidPressure::TYPE_NAME,
            FluidPressure::schema_text(),
        );
        let forecast = add(
            TOPIC_FORECAST,
            FailureForecast::TYPE_NAME,
            FailureForecast::schema_text(),
        );
        let decision = add(TOPIC_DECISION, Decision::TYPE_NAME, Decision::schema_text());
        let diagnostics = add(
            TOPIC_DIAGNOSTICS,
            DiagnosticArray::TYPE_NAME,
            DiagnosticArray::schema_text(),
        );

        let mut metadata = BTreeMap::from([
            ("run_id".to_string(), run.run_id.clone()),
            ("program".to_string(), "faultmargin".to_string()),
            (
                "program_version".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            ("log_format_version".to_string(), LOG_FORMAT_VERSION.into()),
            ("scene_name".to_string(), run.scene_name.clone()),
            (
                "scene_sha256".to_string(),
                hex(&sha256(run.scene_toml.as_bytes())),
            ),
            ("scene_attachment".to_string(), SCENE_ATTACHMENT.to_string()),
            (
                "fsync_policy".to_string(),
                match options.fsync {
                    FsyncPolicy::EveryDecision => "every_decision",
                    FsyncPolicy::Never => "never",
                }
                .to_string(),
            ),
        ]);
        for (k, v) in extra_metadata {
            metadata.entry(k.clone()).or_insert_with(|| v.clone());
        }
        // Every pressure in the log says its kind: a writer that knows its reference better
        // than the attached scene does names it in `extra_metadata`.
        if let Some(reference_pa) = super::scene_reference_pressure_pa(&run.scene_toml) {
            metadata
                .entry(super::META_REFERENCE_PRESSURE.to_string())
                .or_insert_with(|| format!("{reference_pa}"));
        }
        for (key, kind) in super::PRESSURE_KINDS {
            metadata
                .entry(key.to_string())
                .or_insert_with(|| kind.to_string());
        }
        chain.metadata(METADATA_RUN, &metadata);
        mcap.write_metadata(METADATA_RUN, &metadata)
            .map_err(write_err)?;
        chain.attachment(
            SCENE_ATTACHMENT,
            "application/toml",
            0,
            0,
            run.scene_toml.as_bytes(),
        );
        mcap.attach(
            0,
            0,
            SCENE_ATTACHMENT,
            "application/toml",
            run.scene_toml.as_bytes(),
        )
        .map_err(write_err)?;

        let mut writer = AuditWriter {
            path: path_s,
            mcap: Some(mcap),
            file: sync_handle,
            options: options.clone(),
            input,
            forecast,
            decision,
            diagnostics,
            decisions_logged: previous.decisions,
            last_decision_sha256: previous.last_decision_sha256,
            chain,
        };
        writer.write_link()?;
        writer.make_durable()?;
        Ok(writer)
    }

    fn write_err(&self, message: String) -> AuditError {
        AuditError::Write {
            path: self.path.clone(),
            message,
        }
    }

    fn mcap(&mut self) -> Result<&mut StreamWriter, AuditError> {
        let path = self.path.clone();
        self.mcap.as_mut().ok_or(AuditError::Write {
            path,
            message: "the log is already finished".into(),
        })
    }

    fn write(&mut self, which: Which, header: &Header, payload: &[u8]) -> Result<(), AuditError> {
        let channel = match which {
            Which::Input => &mut self.input,
            Which::Forecast => &mut self.forecast,
            Which::Decision => &mut self.decision,
            Which::Diagnostics => &mut self.diagnostics,
        };
        let time = stamp_ns(header.stamp);
        let (channel_id, sequence) = (channel.id, channel.next_sequence);
        channel.next_sequence = channel.next_sequence.wrapping_add(1);
        self.chain
            .message(&channel.binding, sequence, time, time, payload);
        let result = self
            .mcap()?
            .write_message(channel_id, sequence, time, time, payload);
        result.map_err(|e| self.write_err(e.to_string()))?;
        if self.chain.group_is_full() && !matches!(which, Which::Decision) {
            self.write_link()?;
        }
        Ok(())
    }

    /// Closes the record chain's open group and writes its link (see [`super::chain`]).
    fn write_link(&mut self) -> Result<(), AuditError> {
        let (link, number) = self.chain.close();
        let metadata = BTreeMap::from([
            ("link".to_string(), number.to_string()),
            ("sha256".to_string(), hex(&link)),
            ("decisions".to_string(), self.decisions_logged.to_string()),
            (
                "last_decision_sha256".to_string(),
                hex(&self.last_decision_sha256),
            ),
        ]);
        let written = self.mcap()?.write_metadata(METADATA_LINK, &metadata);
        written.map_err(|e| self.write_err(e.to_string()))
    }

    /// Closes the open chunk, hands it to the OS and, per the policy, fsyncs.
    fn make_durable(&mut self) -> Result<(), AuditError> {
        let flushed = self.mcap()?.flush();
        flushed.map_err(|e| self.write_err(e.to_string()))?;
        if self.options.fsync == FsyncPolicy::EveryDecision {
            self.file
                .sync_data()
                .map_err(|e| self.write_err(format!("fdatasync: {e}")))?;
        }
        Ok(())
    }

    /// Logs one measured sample (accepted or not) as received.
    pub fn log_input(&mut self, sample: &FluidPressure) -> Result<(), AuditError> {
        let bytes = to_cdr(sample).map_err(|e| self.write_err(e.to_string()))?;
        self.write(Which::Input, &sample.header, &bytes)
    }

    pub fn log_diagnostics(&mut self, diagnostics: &DiagnosticArray) -> Result<(), AuditError> {
        let bytes = to_cdr(diagnostics).map_err(|e| self.write_err(e.to_string()))?;
        self.write(Which::Diagnostics, &diagnostics.header, &bytes)
    }

    pub fn log_forecast(&mut self, forecast: &FailureForecast) -> Result<(), AuditError> {
        let bytes = to_cdr(forecast).map_err(|e| self.write_err(e.to_string()))?;
        self.write(Which::Forecast, &forecast.header, &bytes)
    }

    /// Logs a decision and makes it durable (see the module docs) before returning: publish it
    /// only after this returned `Ok`.
    pub fn log_decision(&mut self, decision: &Decision) -> Result<(), AuditError> {
        let bytes = to_cdr(decision).map_err(|e| self.write_err(e.to_string()))?;
        self.write(Which::Decision, &decision.header, &bytes)?;
        self.decisions_logged += 1;
        self.last_decision_sha256 = sha256(&bytes);
        self.write_link()?;
        self.make_durable()
    }

    /// Logs everything one advisor step produced, in the order verify expects: the sample, then
    /// a `/diagnostics` warning if it was rejected, then the forecast (with the measured compute
    /// time) and the decision if one was made. What the live node and replay both call.
    pub fn log_step(
        &mut self,
        sample: &FluidPressure,
        step: &AdvisorStep,
    ) -> Result<(), AuditError> {
        self.log_input(sample)?;
        if let SampleOutcome::Rejected { kind, reason } = &step.outcome {
            self.log_diagnostics(&rejection_diagnostics(sample, &format!("{kind:?}"), reason))?;
        }
        if let Some(decision) = &step.decision {
            let mut forecast = decision.forecast.clone();
            forecast.compute_time_s = step.forecast_compute_time_s;
            self.log_forecast(&forecast)?;
            self.log_decision(decision)?;
        }
        Ok(())
    }

    /// Decisions logged so far.
    pub fn decisions_logged(&self) -> u64 {
        self.decisions_logged
    }

    /// Closes the record chain's open group with a link and hands everything logged to the OS
    /// (no fsync): a killed process loses nothing logged before this. Nothing to do when no
    /// record was logged since the last link.
    pub fn checkpoint(&mut self) -> Result<(), AuditError> {
        if self.chain.open_records() == 0 {
            return Ok(());
        }
        self.write_link()?;
        let flushed = self.mcap()?.flush();
        flushed.map_err(|e| self.write_err(e.to_string()))
    }

    /// Bytes handed to the file so far (the open chunk excluded).
    pub fn bytes_written(&self) -> u64 {
        self.mcap.as_ref().map_or(0, StreamWriter::position)
    }

    /// Writes the end record, the summary and the footer, and fsyncs.
    pub fn finish(self) -> Result<(), AuditError> {
        self.finish_at_end().map(|_| ())
    }

    /// [`AuditWriter::finish`], returning where the log ended (what a next file continues).
    pub fn finish_at_end(mut self) -> Result<LogEnd, AuditError> {
        let (chain_sha256, links) = self.chain.close();
        let end = LogEnd {
            chain_sha256,
            links,
            decisions: self.decisions_logged,
            last_decision_sha256: self.last_decision_sha256,
        };
        let metadata = BTreeMap::from([
            ("chain_sha256".to_string(), hex(&chain_sha256)),
            ("links".to_string(), links.to_string()),
            ("decisions".to_string(), self.decisions_logged.to_string()),
            (
                "last_decision_sha256".to_string(),
                hex(&self.last_decision_sha256),
            ),
            ("inputs".to_string(), self.input.next_sequence.to_string()),
        ]);
        let mut mcap = self.mcap.take().ok_or(AuditError::Write {
            path: self.path.clone(),
            message: "the log is already finished".into(),
        })?;
        let err = |e: std::io::Error| self.write_err(e.to_string());
        mcap.write_metadata(METADATA_END, &metadata).map_err(err)?;
        mcap.finish().map_err(err)?;
        self.file
            .sync_data()
            .map_err(|e| self.write_err(format!("fdatasync: {e}")))?;
        Ok(end)
    }
}

/// Where a log's record chain and decision chain ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogEnd {
    /// The chain's last link (the end record's `chain_sha256`).
    pub chain_sha256: [u8; 32],
    pub links: u64,
    /// Decisions of the run up to here.
    pub decisions: u64,
    pub last_decision_sha256: [u8; 32],
}

impl LogEnd {
    /// Before a run's first file: no decision yet.
    pub fn start() -> LogEnd {
        LogEnd {
            chain_sha256: [0; 32],
            links: 0,
            decisions: 0,
            last_decision_sha256: [0; 32],
        }
    }
}

impl Drop for AuditWriter {
    /// A writer dropped without [`AuditWriter::finish`] (an error path) closes its open chunk,
    /// so everything it logged is in complete records, as a killed writer's log is for
    /// `recover`; it writes no end record, which would claim the run closed cleanly.
    fn drop(&mut self) {
        if let Some(mcap) = self.mcap.as_mut() {
            let _ = mcap.flush();
        }
    }
}

#[derive(Clone, Copy)]
enum Which {
    Input,
    Forecast,
    Decision,
    Diagnostics,
}

/// The `/diagnostics` message for a rejected sample: one WARN status naming the reason.
pub fn rejection_diagnostics(sample: &FluidPressure, kind: &str, reason: &str) -> DiagnosticArray {
    let stamp = sample.header.stamp;
    DiagnosticArray {
        header: sample.header.clone(),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::LEVEL_WARN,
            name: "faultmargin: input screening".into(),
            message: format!("sample rejected: {reason}"),
            hardware_id: sample.header.frame_id.clone(),
            values: vec![
                KeyValue {
                    key: "rejection".into(),
                    value: kind.to_string(),
                },
                KeyValue {
                    key: "stamp_s".into(),
                    value: format!("{}.{:09}", stamp.sec, stamp.nanosec),
                },
                KeyValue {
                    key: "fluid_pressure_pa".into(),
                    value: format!("{}", sample.fluid_pressure),
                },
            ],
        }],
    }
}
