//! `faultmargin audit verify`: checks an audit log end to end, streaming (memory bounded by the
//! largest chunk, not the file), and names the first bad record.
//!
//! Checks, in file order: the MCAP framing and every CRC, none zero ([`super::reader`]); profile
//! `ros2`; every channel one of the log's topics, `ros2msg`/`cdr` with the schema its topic
//! should have; per-channel MCAP sequences from 0 without gaps; every payload decodes and is
//! logged at its stamp (log and publish time); decision sequences from 0 without gaps, each
//! decision's `previous_sha256` and `inputs_sha256`; the record chain over every record
//! ([`super::chain`]) at each link; the run metadata (log format 2) and the scene's SHA-256;
//! the end record (or, for a recovered log, its recovery and gap records); that each chunk's
//! header times and message indexes match its messages; and that the summary (statistics,
//! schemas, channels, chunk, attachment and metadata indexes, summary offsets) matches the data.

use super::chain::{Chain, channel_binding, parse_digest};
use super::reader::{Event, Location, Stop, WalkEnd, WalkOptions, check_magic, fill_path, open};
use super::{
    AuditError, LOG_FORMAT_VERSION, METADATA_END, METADATA_GAP, METADATA_LINK, METADATA_RECOVERY,
    METADATA_RUN, SCENE_ATTACHMENT, TOPIC_DECISION, TOPIC_DIAGNOSTICS, TOPIC_FORECAST, TOPIC_INPUT,
    hex, ns_as_secs, stamp_ns,
};
use crate::msgs::{
    Decision, DiagnosticArray, FailureForecast, FluidPressure, Header, RosMessage, from_cdr, sha256,
};
use mcap::records::Record;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::Path;

/// What a log that verified holds.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    pub path: String,
    pub run_id: String,
    pub scene_name: String,
    pub scene_sha256: String,
    pub program_version: String,
    pub log_format_version: String,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    pub decisions: u64,
    pub chunks: usize,
    /// Links of the record chain checked.
    pub links: u64,
    /// Whether the writer's end record is present (absent: a recovered log, see `recovered`).
    pub has_end_record: bool,
    pub last_decision_sha256: Option<String>,
    /// For a log made by `recover`: what its source lost, one line per gap or cut tail, as
    /// `recover` declared it (the chain is checked on each side of a gap, not across it).
    pub recovered: Option<Vec<String>>,
    /// The chain's last link (the end or recovery record's), for the link to a next file.
    #[serde(skip)]
    pub chain_end_sha256: String,
    /// The run metadata record, for the links between the files of a run folder.
    #[serde(skip)]
    pub run_metadata: BTreeMap<String, String>,
}

/// One run of an audit folder that verified: each file's report, in run order.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// The run folder.
    pub folder: String,
    pub run_id: String,
    pub files: Vec<VerifyReport>,
    /// Decisions over all the files.
    pub decisions: u64,
    /// Whether the last file ends in the writer's end record (false: the run ended in a crash
    /// and its last file was recovered).
    pub complete: bool,
}

/// What `audit verify DIR` checked: each run folder found.
#[derive(Debug, Clone, Serialize)]
pub struct FolderReport {
    pub folder: String,
    pub runs: Vec<RunReport>,
}

/// Verifies an audit folder: a run folder (its `.mcap` files, [`super::folder`]) or a folder of
/// run folders. Each file is verified on its own, then each link between consecutive files of a
/// run: the file names its predecessor, that file's last chain link, the run's decisions so
/// far and the last decision's digest. A missing, reordered, replaced or cut file is reported
/// by name.
pub fn verify_folder(dir: &Path) -> Result<FolderReport, AuditError> {
    let shown = dir.display().to_string();
    let io = |e: std::io::Error| AuditError::Io {
        path: shown.clone(),
        message: e.to_string(),
    };
    let mut runs = Vec::new();
    if super::folder::run_files(dir)?.is_empty() {
        let mut folders: Vec<_> = std::fs::read_dir(dir)
            .map_err(io)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        folders.sort();
        for folder in folders {
            if !super::folder::run_files(&folder)?.is_empty() {
                runs.push(verify_run(&folder)?);
            }
        }
    } else {
        runs.push(verify_run(dir)?);
    }
    if runs.is_empty() {
        return Err(AuditError::Recording {
            path: shown,
            message: "no audit log here: neither .mcap files nor run folders holding them".into(),
        });
    }
    Ok(FolderReport {
        folder: shown,
        runs,
    })
}

/// Verifies the files of one run folder and the links between them.
pub fn verify_run(folder: &Path) -> Result<RunReport, AuditError> {
    use super::folder::{
        KEY_CONTINUES_CHAIN, KEY_CONTINUES_DECISIONS, KEY_CONTINUES_FILE,
        KEY_CONTINUES_LAST_DECISION, KEY_PART,
    };
    let files = super::folder::run_files(folder)?;
    let names: Vec<String> = files
        .iter()
        .map(|f| {
            f.file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default()
        })
        .collect();
    let mut reports: Vec<VerifyReport> = Vec::with_capacity(files.len());
    let mut run_decisions = 0u64;
    for (i, file) in files.iter().enumerate() {
        let r = verify_file(file)?;
        let at = |message: String| AuditError::Corrupt {
            path: r.path.clone(),
            record: format!("metadata record `{METADATA_RUN}`"),
            message,
        };
        let meta = &r.run_metadata;
        let part = meta.get(KEY_PART).map(String::as_str).unwrap_or("0");
        match (reports.last(), meta.get(KEY_CONTINUES_FILE)) {
            (None, None) => {}
            (None, Some(before)) => {
                return Err(at(format!(
                    "this is the first file of the run folder, but it continues {before}, which \
                     is missing"
                )));
            }
            (Some(_), None) => {
                return Err(at(format!(
                    "a run's first file (it continues no file) after {}: two runs in one folder, \
                     or {} was renamed",
                    names[i - 1],
                    names[i]
                )));
            }
            (Some(prev), Some(before)) => {
                if *before != names[i - 1] {
                    let how = if names.contains(before) {
                        "the files are out of order (renamed)"
                    } else {
                        "that file is missing"
                    };
                    return Err(at(format!(
                        "continues {before}, but the file before it is {}: {how}",
                        names[i - 1]
                    )));
                }
                if !prev.has_end_record {
                    return Err(AuditError::Corrupt {
                        path: prev.path.clone(),
                        record: "the end of the file".into(),
                        message: format!(
                            "a file in the middle of the run without its end record (it was cut or \
                             recovered), yet {} continues it",
                            names[i]
                        ),
                    });
                }
                let stated = (
                    meta.get(KEY_CONTINUES_CHAIN).cloned().unwrap_or_default(),
                    meta.get(KEY_CONTINUES_DECISIONS)
                        .cloned()
                        .unwrap_or_default(),
                    meta.get(KEY_CONTINUES_LAST_DECISION)
                        .cloned()
                        .unwrap_or_default(),
                );
                let actual = (
                    prev.chain_end_sha256.clone(),
                    run_decisions.to_string(),
                    prev.last_decision_sha256
                        .clone()
                        .unwrap_or_else(|| hex(&[0; 32])),
                );
                if stated != actual {
                    return Err(at(format!(
                        "does not continue {}: it states the chain ended at {} after {} decisions \
                         (last {}), {} ends at {} after {} (last {}): {} was altered or replaced",
                        names[i - 1],
                        stated.0,
                        stated.1,
                        stated.2,
                        names[i - 1],
                        actual.0,
                        actual.1,
                        actual.2,
                        names[i - 1]
                    )));
                }
                if prev.run_id != r.run_id {
                    return Err(at(format!(
                        "run {} continues a file of run {}",
                        r.run_id, prev.run_id
                    )));
                }
            }
        }
        if part != i.to_string() {
            return Err(at(format!(
                "states it is part {part} of its run, but it is file {i} of the folder (from 0): \
                 a file before it is missing or the files were reordered"
            )));
        }
        run_decisions += r.decisions;
        reports.push(r);
    }
    let complete = reports.last().is_some_and(|r| r.has_end_record);
    Ok(RunReport {
        folder: folder.display().to_string(),
        run_id: reports
            .first()
            .map(|r| r.run_id.clone())
            .unwrap_or_default(),
        files: reports,
        decisions: run_decisions,
        complete,
    })
}

/// Verifies the log at `path`; the error names the first bad record.
///
/// ```no_run
/// let report = faultmargin::audit::verify::verify_file(std::path::Path::new("node.mcap"))?;
/// println!("{} decisions, last {:?}", report.decisions, report.last_decision_sha256);
/// # Ok::<(), faultmargin::audit::AuditError>(())
/// ```
pub fn verify_file(path: &Path) -> Result<VerifyReport, AuditError> {
    let (mut file, len) = open(path)?;
    verify_stream(&mut file, len, &path.display().to_string())
}

/// Verifies a log held in memory (`name` for the messages).
pub fn verify_bytes(bytes: &[u8], name: &str) -> Result<VerifyReport, AuditError> {
    verify_stream(&mut std::io::Cursor::new(bytes), bytes.len() as u64, name)
}

/// Verifies a log read from `input` (`len` bytes).
pub fn verify_stream<R: Read + Seek>(
    input: &mut R,
    len: u64,
    path: &str,
) -> Result<VerifyReport, AuditError> {
    check_magic(input, path)?;
    let mut v = Verifier::new(path);
    let end = super::reader::walk(input, len, WalkOptions::OURS, &mut |event| v.event(event));
    match end {
        Ok(end) => v.finish(end),
        Err(Stop::Visitor(e)) => Err(fill_path(e, path)),
        Err(Stop::Damage(d)) => Err(d.into_error(path)),
    }
}

fn expected_type(topic: &str) -> Option<&'static str> {
    match topic {
        TOPIC_INPUT => Some(FluidPressure::TYPE_NAME),
        TOPIC_FORECAST => Some(FailureForecast::TYPE_NAME),
        TOPIC_DECISION => Some(Decision::TYPE_NAME),
        TOPIC_DIAGNOSTICS => Some(DiagnosticArray::TYPE_NAME),
        _ => None,
    }
}

struct ChannelState {
    topic: String,
    schema_id: u16,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
    binding: [u8; 32],
    next_sequence: u32,
    /// After a declared gap the next sequence may jump forward.
    after_gap: bool,
    count: u64,
}

/// A chunk being checked against its header and the message indexes after it.
struct OpenChunk {
    offset: u64,
    length: u64,
    start: u64,
    end: u64,
    compression: String,
    compressed_size: u64,
    uncompressed_size: u64,
    /// (channel, log time, offset in chunk) of each message.
    messages: Vec<(u16, u64, u64)>,
    /// Message index records read after the chunk: channel → (record offset).
    index_offsets: BTreeMap<u16, u64>,
    index_start: Option<u64>,
    index_end: u64,
}

#[derive(PartialEq, Eq, Clone, Copy)]
enum Phase {
    Header,
    Data,
    /// After the end (or recovery) record: only message indexes and the data end may follow.
    Closed,
    Summary,
}

struct Verifier {
    path: String,
    phase: Phase,
    profile: String,
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    channels: BTreeMap<u16, ChannelState>,
    chain: Chain,
    run: Option<BTreeMap<String, String>>,
    scene_seen: bool,
    // Decisions.
    next_decision: u64,
    previous_decision: Option<[u8; 32]>,
    decisions: u64,
    inputs: Sha256,
    inputs_since_decision: u64,
    inputs_total: u64,
    has_end_record: bool,
    /// The next decision follows a declared gap.
    decision_after_gap: bool,
    recovered: Option<Vec<String>>,
    gaps: Vec<String>,
    // Indexes and statistics.
    chunk: Option<OpenChunk>,
    chunks: usize,
    chunk_index_digest: Sha256,
    metadata_index_digest: Sha256,
    attachment_index_digest: Sha256,
    metadata_count: u32,
    attachment_count: u32,
    message_count: u64,
    time_range: Option<(u64, u64)>,
    // Summary.
    summary_start: u64,
    summary_chunk_indexes: Sha256,
    summary_metadata_indexes: Sha256,
    summary_attachment_indexes: Sha256,
    statistics_seen: bool,
    /// Opcode → (first offset, bytes) of each group of summary records.
    summary_groups: BTreeMap<u8, (u64, u64)>,
    summary_offsets: Vec<(u8, u64, u64)>,
    last_summary_opcode: Option<u8>,
    footer: Option<(u64, u64, u64)>,
}

fn digest_chunk(h: &mut Sha256, c: &OpenChunk) {
    h.update(c.offset.to_le_bytes());
    h.update(c.length.to_le_bytes());
    h.update(c.start.to_le_bytes());
    h.update(c.end.to_le_bytes());
    h.update((c.compression.len() as u64).to_le_bytes());
    h.update(c.compression.as_bytes());
    h.update(c.compressed_size.to_le_bytes());
    h.update(c.uncompressed_size.to_le_bytes());
    for (channel, offset) in &c.index_offsets {
        h.update(channel.to_le_bytes());
        h.update(offset.to_le_bytes());
    }
    let index_len = c.index_start.map_or(0, |s| c.index_end - s);
    h.update(index_len.to_le_bytes());
}

fn digest_attachment_index(
    h: &mut Sha256,
    offset: u64,
    length: u64,
    times: (u64, u64),
    data_size: u64,
    name: &str,
    media_type: &str,
) {
    for x in [offset, length, times.0, times.1, data_size] {
        h.update(x.to_le_bytes());
    }
    h.update((name.len() as u64).to_le_bytes());
    h.update(name.as_bytes());
    h.update((media_type.len() as u64).to_le_bytes());
    h.update(media_type.as_bytes());
}

fn digest_metadata_index(h: &mut Sha256, offset: u64, length: u64, name: &str) {
    h.update(offset.to_le_bytes());
    h.update(length.to_le_bytes());
    h.update((name.len() as u64).to_le_bytes());
    h.update(name.as_bytes());
}

/// The keys a faultmargin metadata record must hold, exactly.
fn exact_keys(map: &BTreeMap<String, String>, keys: &[&str]) -> Result<(), String> {
    for k in keys {
        if !map.contains_key(*k) {
            return Err(format!("key `{k}` missing"));
        }
    }
    if let Some(extra) = map.keys().find(|k| !keys.contains(&k.as_str())) {
        return Err(format!("key `{extra}` is not one this record has"));
    }
    Ok(())
}

/// The stored chain position a link, gap or recovery record states.
struct ChainPoint {
    number: u64,
    link: [u8; 32],
    decisions: u64,
    last_decision: [u8; 32],
}

fn chain_point(map: &BTreeMap<String, String>, number_key: &str) -> Result<ChainPoint, String> {
    let number = map[number_key]
        .parse::<u64>()
        .map_err(|_| format!("`{number_key}` is not a number"))?;
    let link = parse_digest(&map["sha256"]).ok_or("`sha256` is not a SHA-256 in hex")?;
    let decisions = map["decisions"]
        .parse::<u64>()
        .map_err(|_| "`decisions` is not a number".to_string())?;
    let last_decision = parse_digest(&map["last_decision_sha256"])
        .ok_or("`last_decision_sha256` is not a SHA-256 in hex")?;
    Ok(ChainPoint {
        number,
        link,
        decisions,
        last_decision,
    })
}

const LINK_KEYS: [&str; 4] = ["link", "sha256", "decisions", "last_decision_sha256"];

impl Verifier {
    fn new(path: &str) -> Verifier {
        Verifier {
            path: path.into(),
            phase: Phase::Header,
            profile: String::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            chain: Chain::new(),
            run: None,
            scene_seen: false,
            next_decision: 0,
            previous_decision: None,
            decisions: 0,
            inputs: Sha256::new(),
            inputs_since_decision: 0,
            inputs_total: 0,
            has_end_record: false,
            decision_after_gap: false,
            recovered: None,
            gaps: Vec::new(),
            chunk: None,
            chunks: 0,
            chunk_index_digest: Sha256::new(),
            metadata_index_digest: Sha256::new(),
            attachment_index_digest: Sha256::new(),
            metadata_count: 0,
            attachment_count: 0,
            message_count: 0,
            time_range: None,
            summary_start: 0,
            summary_chunk_indexes: Sha256::new(),
            summary_metadata_indexes: Sha256::new(),
            summary_attachment_indexes: Sha256::new(),
            statistics_seen: false,
            summary_groups: BTreeMap::new(),
            summary_offsets: Vec::new(),
            last_summary_opcode: None,
            footer: None,
        }
    }

    fn corrupt(&self, record: String, message: String) -> AuditError {
        AuditError::Corrupt {
            path: self.path.clone(),
            record,
            message,
        }
    }

    fn event(&mut self, event: Event<'_>) -> Result<(), AuditError> {
        match event {
            Event::ChunkStart {
                index,
                offset,
                length,
                header,
            } => {
                self.close_chunk()?;
                if self.phase != Phase::Data {
                    return Err(self.corrupt(
                        format!("chunk {index} at byte {offset}"),
                        "a chunk after the end record".into(),
                    ));
                }
                self.chunk = Some(OpenChunk {
                    offset,
                    length,
                    start: header.message_start_time,
                    end: header.message_end_time,
                    compression: header.compression.clone(),
                    compressed_size: header.compressed_size,
                    uncompressed_size: header.uncompressed_size,
                    messages: Vec::new(),
                    index_offsets: BTreeMap::new(),
                    index_start: None,
                    index_end: 0,
                });
                Ok(())
            }
            Event::ChunkEnd { index } => {
                self.chunks = index + 1;
                let Some(c) = &self.chunk else {
                    return Ok(());
                };
                let (lo, hi) = c
                    .messages
                    .iter()
                    .fold((u64::MAX, 0), |(lo, hi), m| (lo.min(m.1), hi.max(m.1)));
                let (lo, hi) = if c.messages.is_empty() {
                    (0, 0)
                } else {
                    (lo, hi)
                };
                if (c.start, c.end) != (lo, hi) {
                    return Err(self.corrupt(
                        format!("chunk {index} at byte {}", c.offset),
                        format!(
                            "its header gives log times {}–{} s, its messages span {}–{} s",
                            ns_as_secs(c.start),
                            ns_as_secs(c.end),
                            ns_as_secs(lo),
                            ns_as_secs(hi)
                        ),
                    ));
                }
                Ok(())
            }
            Event::Record(record, at) => self.record(record, at),
        }
    }

    /// Checks the message indexes read after the open chunk and files the chunk for the
    /// summary's chunk index.
    fn close_chunk(&mut self) -> Result<(), AuditError> {
        let Some(c) = self.chunk.take() else {
            return Ok(());
        };
        let channels: std::collections::BTreeSet<u16> = c.messages.iter().map(|m| m.0).collect();
        let indexed: std::collections::BTreeSet<u16> = c.index_offsets.keys().copied().collect();
        if channels != indexed {
            return Err(self.corrupt(
                format!("chunk at byte {}", c.offset),
                format!(
                    "its messages are on channels {channels:?}, its message indexes cover {indexed:?}"
                ),
            ));
        }
        digest_chunk(&mut self.chunk_index_digest, &c);
        Ok(())
    }

    fn record(&mut self, record: &Record<'_>, at: Location) -> Result<(), AuditError> {
        let here = || {
            format!(
                "{} record at {at}",
                super::reader::opcode_name(record.opcode())
            )
        };
        if self.phase == Phase::Header {
            let Record::Header(h) = record else {
                return Err(self.corrupt(here(), "the first record is not an MCAP header".into()));
            };
            if h.profile != "ros2" {
                return Err(self.corrupt(
                    "header".into(),
                    format!("profile is `{}`, expected `ros2`", h.profile),
                ));
            }
            self.profile = h.profile.clone();
            self.chain.header(&h.profile, &h.library);
            self.phase = Phase::Data;
            return Ok(());
        }
        if self.phase == Phase::Summary {
            return self.summary_record(record, at);
        }
        // Message indexes belong to the chunk just read; anything else ends that chunk.
        if let Record::MessageIndex(index) = record {
            return self.message_index(index, at);
        }
        if at.chunk.is_none() {
            self.close_chunk()?;
        }
        if at.chunk.is_none()
            && matches!(
                record,
                Record::Schema { .. } | Record::Channel(_) | Record::Message { .. }
            )
        {
            return Err(self.corrupt(
                here(),
                "outside a chunk: faultmargin chunks every message, schema and channel".into(),
            ));
        }
        if self.phase == Phase::Closed && !matches!(record, Record::DataEnd(_)) {
            return Err(self.corrupt(
                here(),
                "after the log's closing record (end or recovery): records were appended".into(),
            ));
        }
        match record {
            Record::Schema { header, data } => {
                let value = (header.name.clone(), header.encoding.clone(), data.to_vec());
                if header.id == 0 {
                    return Err(self.corrupt(here(), "schema with id 0".into()));
                }
                if let Some(old) = self.schemas.get(&header.id)
                    && *old != value
                {
                    return Err(self.corrupt(
                        here(),
                        format!("schema {} redefined differently", header.id),
                    ));
                }
                self.schemas.insert(header.id, value);
                Ok(())
            }
            Record::Channel(ch) => self.channel(ch, &here()),
            Record::Message { header, data } => self.message(header, data, at),
            Record::Metadata(m) => {
                self.metadata_count += 1;
                digest_metadata_index(
                    &mut self.metadata_index_digest,
                    at.offset,
                    at.length,
                    &m.name,
                );
                self.metadata(&m.name, &m.metadata, at)
            }
            Record::Attachment { header, data, .. } => {
                self.attachment_count += 1;
                digest_attachment_index(
                    &mut self.attachment_index_digest,
                    at.offset,
                    at.length,
                    (header.log_time, header.create_time),
                    data.len() as u64,
                    &header.name,
                    &header.media_type,
                );
                self.attachment(header, data, at)
            }
            Record::DataEnd(_) => {
                if self.phase != Phase::Closed {
                    return Err(self.corrupt(
                        here(),
                        "the data section ends without the writer's end record (or a recovery \
                         record): records were removed, or the file was cut and re-closed"
                            .into(),
                    ));
                }
                self.phase = Phase::Summary;
                self.summary_start = at.offset + at.length;
                Ok(())
            }
            other => Err(self.corrupt(
                here(),
                format!(
                    "a {} record in the data section, which faultmargin does not write",
                    super::reader::opcode_name(other.opcode())
                ),
            )),
        }
    }

    fn channel(&mut self, ch: &mcap::records::Channel, here: &str) -> Result<(), AuditError> {
        let what = format!("channel {} ({})", ch.id, ch.topic);
        if ch.message_encoding != "cdr" {
            return Err(self.corrupt(
                what,
                format!("message encoding `{}`, expected `cdr`", ch.message_encoding),
            ));
        }
        let Some((name, encoding, data)) = self.schemas.get(&ch.schema_id) else {
            return Err(self.corrupt(what, "has no schema".into()));
        };
        if encoding != "ros2msg" {
            return Err(self.corrupt(
                what,
                format!("schema encoding `{encoding}`, expected `ros2msg`"),
            ));
        }
        let Some(want) = expected_type(&ch.topic) else {
            return Err(self.corrupt(what, "not a topic of a faultmargin audit log".into()));
        };
        if name != want {
            return Err(self.corrupt(what, format!("schema `{name}`, expected `{want}`")));
        }
        let binding = channel_binding(
            &ch.topic,
            &ch.message_encoding,
            &ch.metadata,
            Some((name, encoding, data)),
        );
        if let Some(old) = self.channels.get(&ch.id) {
            if old.binding != binding {
                return Err(self.corrupt(
                    here.into(),
                    format!("channel {} redefined differently", ch.id),
                ));
            }
            return Ok(());
        }
        if self.channels.values().any(|c| c.topic == ch.topic) {
            return Err(self.corrupt(what, "a second channel on this topic".into()));
        }
        self.channels.insert(
            ch.id,
            ChannelState {
                topic: ch.topic.clone(),
                schema_id: ch.schema_id,
                message_encoding: ch.message_encoding.clone(),
                metadata: ch.metadata.clone(),
                binding,
                next_sequence: 0,
                // A channel first defined after a gap (recover adds channels where first used)
                // may have lost its first messages in it.
                after_gap: !self.gaps.is_empty(),
                count: 0,
            },
        );
        Ok(())
    }

    fn message(
        &mut self,
        header: &mcap::records::MessageHeader,
        data: &[u8],
        at: Location,
    ) -> Result<(), AuditError> {
        if self.run.is_none() {
            return Err(self.corrupt(
                format!("message at {at}"),
                format!("a message before the `{METADATA_RUN}` metadata record"),
            ));
        }
        let Some(ch) = self.channels.get_mut(&header.channel_id) else {
            return Err(self.corrupt(
                format!("message at {at}"),
                format!(
                    "on unknown channel {} (log time {} s)",
                    header.channel_id,
                    ns_as_secs(header.log_time)
                ),
            ));
        };
        let topic = ch.topic.clone();
        let name = |what: &str| {
            format!(
                "{what} on {topic} (MCAP sequence {}, log time {} s, {at})",
                header.sequence,
                ns_as_secs(header.log_time),
            )
        };
        let expected = ch.next_sequence;
        let jump_ok = ch.after_gap && header.sequence >= expected;
        // On the decision topic the decision's own sequence is checked first (a clearer name).
        let decision_gap_first = topic == TOPIC_DECISION
            && !self.decision_after_gap
            && from_cdr::<Decision>(data).is_ok_and(|d| d.sequence != self.next_decision);
        if header.sequence != expected && !jump_ok && !decision_gap_first {
            let (what, how) = if header.sequence > expected {
                let missing = u64::from(header.sequence) - u64::from(expected);
                (name("message"), format!("{missing} message(s) missing"))
            } else {
                (name("message"), "repeated or reordered".to_string())
            };
            return Err(self.corrupt(
                what,
                format!(
                    "sequence gap: expected MCAP sequence {expected} on {topic}, found {} ({how})",
                    header.sequence
                ),
            ));
        }
        ch.next_sequence = header.sequence.wrapping_add(1);
        ch.after_gap = false;
        ch.count += 1;
        let binding = ch.binding;
        self.message_count += 1;
        self.time_range = Some(match self.time_range {
            None => (header.log_time, header.log_time),
            Some((lo, hi)) => (lo.min(header.log_time), hi.max(header.log_time)),
        });
        if let Some(c) = &mut self.chunk {
            c.messages
                .push((header.channel_id, header.log_time, at.in_chunk));
        }
        self.chain.message(
            &binding,
            header.sequence,
            header.log_time,
            header.publish_time,
            data,
        );
        let path = self.path.clone();
        let stamp_check = |h: &Header, label: String| -> Result<(), AuditError> {
            let want = stamp_ns(h.stamp);
            if header.log_time != want || header.publish_time != want {
                return Err(AuditError::Corrupt {
                    path: path.clone(),
                    record: label,
                    message: format!(
                        "log time {} s / publish time {} s differ from the message's stamp {}.{:09} s",
                        ns_as_secs(header.log_time),
                        ns_as_secs(header.publish_time),
                        h.stamp.sec,
                        h.stamp.nanosec
                    ),
                });
            }
            Ok(())
        };
        match topic.as_str() {
            TOPIC_INPUT => {
                let m = from_cdr::<FluidPressure>(data)
                    .map_err(|e| self.corrupt(name("input"), e.to_string()))?;
                stamp_check(&m.header, name("input"))?;
                self.inputs.update(data);
                self.inputs_since_decision += 1;
                self.inputs_total += 1;
            }
            TOPIC_FORECAST => {
                let m = from_cdr::<FailureForecast>(data)
                    .map_err(|e| self.corrupt(name("forecast"), e.to_string()))?;
                stamp_check(&m.header, name("forecast"))?;
            }
            TOPIC_DIAGNOSTICS => {
                let m = from_cdr::<DiagnosticArray>(data)
                    .map_err(|e| self.corrupt(name("diagnostics"), e.to_string()))?;
                stamp_check(&m.header, name("diagnostics"))?;
            }
            _ => {
                let d = from_cdr::<Decision>(data)
                    .map_err(|e| self.corrupt(name("decision"), e.to_string()))?;
                let label = name(&format!("decision sequence {}", d.sequence));
                self.decision(&d, data, label.clone())?;
                stamp_check(&d.header, label)?;
            }
        }
        Ok(())
    }

    fn decision(&mut self, d: &Decision, data: &[u8], label: String) -> Result<(), AuditError> {
        let after_gap = std::mem::take(&mut self.decision_after_gap);
        if after_gap && d.sequence >= self.next_decision {
            // Across a declared gap the decision chain cannot be checked (the decisions and
            // inputs before were lost); the record chain from the resumed link vouches for this
            // decision.
            self.next_decision = d.sequence;
            self.previous_decision = Some(d.previous_sha256);
        }
        let want_seq = self.next_decision;
        if d.sequence != want_seq {
            return Err(self.corrupt(
                label,
                format!(
                    "decision sequence gap: expected {want_seq}, found {} (decision(s) {}..{} missing)",
                    d.sequence,
                    want_seq,
                    d.sequence.saturating_sub(1)
                ),
            ));
        }
        let want_prev = self.previous_decision.unwrap_or([0; 32]);
        if d.previous_sha256 != want_prev {
            return Err(self.corrupt(
                label,
                format!(
                    "hash chain broken: previous_sha256 {} but decision {} as logged hashes to {}: \
                     decision {} or this one was altered",
                    hex(&d.previous_sha256),
                    want_seq.saturating_sub(1),
                    hex(&want_prev),
                    want_seq.saturating_sub(1),
                ),
            ));
        }
        let digest: [u8; 32] = std::mem::replace(&mut self.inputs, Sha256::new())
            .finalize()
            .into();
        if d.inputs_sha256 != digest && !after_gap {
            return Err(self.corrupt(
                label,
                format!(
                    "inputs_sha256 {} does not match the {} input(s) logged since the \
                     previous decision (they hash to {}): an input was altered, added or removed",
                    hex(&d.inputs_sha256),
                    self.inputs_since_decision,
                    hex(&digest)
                ),
            ));
        }
        self.inputs_since_decision = 0;
        self.previous_decision = Some(sha256(data));
        self.next_decision = want_seq + 1;
        self.decisions += 1;
        Ok(())
    }

    fn metadata(
        &mut self,
        name: &str,
        map: &BTreeMap<String, String>,
        at: Location,
    ) -> Result<(), AuditError> {
        let what = format!("metadata record `{name}` at {at}");
        let bad = |s: &Self, m: String| s.corrupt(what.clone(), m);
        match name {
            METADATA_RUN => {
                if self.run.is_some() {
                    return Err(bad(self, format!("a second `{METADATA_RUN}` record")));
                }
                let version = map.get("log_format_version").map(String::as_str);
                if version != Some(LOG_FORMAT_VERSION) {
                    return Err(bad(
                        self,
                        format!(
                            "log format version {}: this faultmargin verifies format \
                             {LOG_FORMAT_VERSION}, whose record chain covers every record; format \
                             1 chained decisions and inputs only, so its forecasts, diagnostics, \
                             metadata and log times cannot be verified (`audit show` and `replay` \
                             still read it)",
                            version.unwrap_or("absent")
                        ),
                    ));
                }
                for k in ["run_id", "scene_name", "scene_sha256", "program_version"] {
                    if !map.contains_key(k) {
                        return Err(bad(self, format!("key `{k}` missing")));
                    }
                }
                self.continues(map).map_err(|m| bad(self, m))?;
                self.chain.metadata(name, map);
                self.run = Some(map.clone());
                Ok(())
            }
            METADATA_LINK | METADATA_GAP | METADATA_END | METADATA_RECOVERY
                if self.run.is_none() =>
            {
                Err(bad(self, format!("before the `{METADATA_RUN}` record")))
            }
            METADATA_LINK => {
                exact_keys(map, &LINK_KEYS).map_err(|m| bad(self, m))?;
                let stored = chain_point(map, "link").map_err(|m| bad(self, m))?;
                let records = self.chain.open_records();
                let (link, number) = self.chain.close();
                if stored.number != number || stored.link != link {
                    return Err(bad(
                        self,
                        format!(
                            "record chain broken: link {number} over the {records} record(s) since \
                             the previous link hashes to {}, the log stores link {} = {}: a record \
                             since the previous link was altered, added, removed or reordered",
                            hex(&link),
                            stored.number,
                            hex(&stored.link)
                        ),
                    ));
                }
                self.check_decision_point(&stored).map_err(|m| bad(self, m))
            }
            METADATA_GAP => {
                exact_keys(map, &[&LINK_KEYS[..], &["skipped"]].concat())
                    .map_err(|m| bad(self, m))?;
                if self.chain.open_records() != 0 {
                    return Err(bad(self, "a gap record inside a link's group".into()));
                }
                let resume = chain_point(map, "link").map_err(|m| bad(self, m))?;
                if resume.number <= self.chain.last().1 {
                    return Err(bad(
                        self,
                        "a gap record that does not move the chain forward".into(),
                    ));
                }
                self.gaps.push(map["skipped"].clone());
                // The chain resumes at the stored link that survived the damage; nothing before
                // it can vouch for it, which is why verify reports every gap.
                self.chain = Chain::resumed(resume.link, resume.number);
                self.next_decision = resume.decisions;
                self.previous_decision = (resume.decisions > 0).then_some(resume.last_decision);
                self.inputs = Sha256::new();
                self.inputs_since_decision = 0;
                for ch in self.channels.values_mut() {
                    ch.after_gap = true;
                }
                self.decision_after_gap = true;
                Ok(())
            }
            METADATA_END => {
                exact_keys(
                    map,
                    &[
                        "chain_sha256",
                        "links",
                        "decisions",
                        "last_decision_sha256",
                        "inputs",
                    ],
                )
                .map_err(|m| bad(self, m))?;
                let (link, number) = self.chain.close();
                if map["chain_sha256"] != hex(&link) || map["links"] != number.to_string() {
                    return Err(bad(
                        self,
                        format!(
                            "record chain broken at the end: the last link {number} hashes to {}, \
                             the end record stores link {} = {}: a record after the last link \
                             was altered, added or removed",
                            hex(&link),
                            map["links"],
                            map["chain_sha256"]
                        ),
                    ));
                }
                if !self.gaps.is_empty() {
                    return Err(bad(
                        self,
                        "an end record after a gap: only a recovered log has gaps".into(),
                    ));
                }
                // The run's decisions up to here: a file that continues a previous one counts
                // from where that one ended.
                let logged = &map["decisions"];
                if *logged != self.next_decision.to_string() {
                    return Err(bad(
                        self,
                        format!(
                            "the writer logged {logged} decisions, the file holds {} (the run's \
                             decisions up to its end): decisions were removed or added",
                            self.next_decision
                        ),
                    ));
                }
                let have = hex(&self.previous_decision.unwrap_or([0; 32]));
                if map["last_decision_sha256"] != have {
                    return Err(bad(
                        self,
                        format!(
                            "the last decision hashes to {have}, the writer recorded {}: the last decision was altered",
                            map["last_decision_sha256"]
                        ),
                    ));
                }
                if map["inputs"] != self.inputs_total.to_string() {
                    return Err(bad(
                        self,
                        format!(
                            "the writer logged {} inputs, the file holds {}",
                            map["inputs"], self.inputs_total
                        ),
                    ));
                }
                self.has_end_record = true;
                self.phase = Phase::Closed;
                Ok(())
            }
            METADATA_RECOVERY => {
                exact_keys(
                    map,
                    &[&LINK_KEYS[..], &["gaps", "source", "ending"]].concat(),
                )
                .map_err(|m| bad(self, m))?;
                if self.chain.open_records() != 0 {
                    return Err(bad(
                        self,
                        "records after the last link: a recovered log ends at a link".into(),
                    ));
                }
                let stored = chain_point(map, "link").map_err(|m| bad(self, m))?;
                let (link, number) = self.chain.last();
                if stored.number != number || stored.link != link {
                    return Err(bad(
                        self,
                        format!(
                            "the recovery record states link {} = {}, the chain ends at link \
                             {number} = {}",
                            stored.number,
                            hex(&stored.link),
                            hex(&link)
                        ),
                    ));
                }
                self.check_decision_point(&stored)
                    .map_err(|m| bad(self, m))?;
                if map["gaps"] != self.gaps.len().to_string() {
                    return Err(bad(
                        self,
                        format!(
                            "states {} gaps, the log holds {} gap records",
                            map["gaps"],
                            self.gaps.len()
                        ),
                    ));
                }
                let mut lines = self.gaps.clone();
                if map["ending"] != "complete" {
                    lines.push(map["ending"].clone());
                }
                self.recovered = Some(lines);
                self.phase = Phase::Closed;
                Ok(())
            }
            other => Err(bad(
                self,
                format!("`{other}` is not a metadata record faultmargin writes"),
            )),
        }
    }

    /// A file that continues a previous file of its run ([`super::folder`]): its decisions
    /// carry on that file's decision chain. The stated values are checked against the previous
    /// file by [`verify_folder`]; on its own a file can only be checked from them.
    fn continues(&mut self, map: &BTreeMap<String, String>) -> Result<(), String> {
        use super::folder::{KEY_CONTINUES_DECISIONS, KEY_CONTINUES_LAST_DECISION};
        let (Some(n), Some(last)) = (
            map.get(KEY_CONTINUES_DECISIONS),
            map.get(KEY_CONTINUES_LAST_DECISION),
        ) else {
            return Ok(());
        };
        let n = n
            .parse::<u64>()
            .map_err(|_| format!("`{KEY_CONTINUES_DECISIONS}` is not a number"))?;
        let last = parse_digest(last).ok_or(format!(
            "`{KEY_CONTINUES_LAST_DECISION}` is not a SHA-256 in hex"
        ))?;
        self.next_decision = n;
        self.previous_decision = (n > 0).then_some(last);
        Ok(())
    }

    /// A link's or recovery record's decision count and last digest against the decisions read.
    fn check_decision_point(&self, p: &ChainPoint) -> Result<(), String> {
        let last = self.previous_decision.unwrap_or([0; 32]);
        if p.decisions != self.next_decision || p.last_decision != last {
            return Err(format!(
                "states {} decisions ending in {}, the log holds decisions up to sequence {} \
                 ending in {}",
                p.decisions,
                hex(&p.last_decision),
                self.next_decision as i128 - 1,
                hex(&last)
            ));
        }
        Ok(())
    }

    fn attachment(
        &mut self,
        header: &mcap::records::AttachmentHeader,
        data: &[u8],
        at: Location,
    ) -> Result<(), AuditError> {
        let what = format!("attachment `{}` at {at}", header.name);
        let Some(run) = &self.run else {
            return Err(self.corrupt(what, format!("before the `{METADATA_RUN}` record")));
        };
        if header.name != SCENE_ATTACHMENT {
            return Err(self.corrupt(what, "not an attachment faultmargin writes".into()));
        }
        if self.scene_seen {
            return Err(self.corrupt(what, format!("a second `{SCENE_ATTACHMENT}`")));
        }
        let want = &run["scene_sha256"];
        let actual = hex(&sha256(data));
        if actual != *want {
            return Err(self.corrupt(
                what,
                format!(
                    "scene SHA-256 {actual} does not match the run metadata's scene_sha256 {want}"
                ),
            ));
        }
        self.scene_seen = true;
        self.chain.attachment_record(header, data);
        Ok(())
    }

    fn message_index(
        &mut self,
        index: &mcap::records::MessageIndex,
        at: Location,
    ) -> Result<(), AuditError> {
        let what = format!("message index record at {at}");
        let Some(c) = &mut self.chunk else {
            return Err(self.corrupt(what, "not after a chunk".into()));
        };
        let mut have: Vec<(u64, u64)> = c
            .messages
            .iter()
            .filter(|m| m.0 == index.channel_id)
            .map(|m| (m.1, m.2))
            .collect();
        let mut listed: Vec<(u64, u64)> = index
            .records
            .iter()
            .map(|e| (e.log_time, e.offset))
            .collect();
        have.sort_unstable();
        listed.sort_unstable();
        if have != listed || c.index_offsets.contains_key(&index.channel_id) {
            let (n, m) = (listed.len(), have.len());
            let chunk = c.offset;
            return Err(self.corrupt(
                what,
                format!(
                    "lists {n} message(s) of channel {} for the chunk at byte {chunk}, which holds \
                     {m} on it at other offsets or log times",
                    index.channel_id
                ),
            ));
        }
        c.index_offsets.insert(index.channel_id, at.offset);
        c.index_start.get_or_insert(at.offset);
        c.index_end = at.offset + at.length;
        Ok(())
    }

    fn summary_record(&mut self, record: &Record<'_>, at: Location) -> Result<(), AuditError> {
        let here = format!(
            "summary {} record at byte {}",
            super::reader::opcode_name(record.opcode()),
            at.offset
        );
        let op = record.opcode();
        if !matches!(record, Record::Footer(_)) {
            if self.last_summary_opcode != Some(op) {
                if self.summary_groups.contains_key(&op) {
                    return Err(self.corrupt(here, "a second group of these records".into()));
                }
                self.summary_groups.insert(op, (at.offset, 0));
            }
            self.last_summary_opcode = Some(op);
        }
        let length = at.length;
        if let Some(g) = self.summary_groups.get_mut(&op) {
            g.1 += length;
        }
        match record {
            Record::Schema { header, data } => {
                let same = self
                    .schemas
                    .get(&header.id)
                    .is_some_and(|s| s.0 == header.name && s.1 == header.encoding && s.2 == **data);
                if !same {
                    return Err(self.corrupt(
                        here,
                        format!("schema {} differs from the data section's", header.id),
                    ));
                }
            }
            Record::Channel(ch) => {
                let same = self.channels.get(&ch.id).is_some_and(|c| {
                    c.topic == ch.topic
                        && c.schema_id == ch.schema_id
                        && c.message_encoding == ch.message_encoding
                        && c.metadata == ch.metadata
                });
                if !same {
                    return Err(self.corrupt(
                        here,
                        format!("channel {} differs from the data section's", ch.id),
                    ));
                }
            }
            Record::Statistics(s) => {
                let counts: BTreeMap<u16, u64> = self
                    .channels
                    .iter()
                    .filter(|(_, c)| c.count > 0)
                    .map(|(id, c)| (*id, c.count))
                    .collect();
                let (lo, hi) = self.time_range.unwrap_or((0, 0));
                let want = (
                    self.message_count,
                    self.schemas.len() as u16,
                    self.channels.len() as u32,
                    self.attachment_count,
                    self.metadata_count,
                    self.chunks as u32,
                    lo,
                    hi,
                );
                let have = (
                    s.message_count,
                    s.schema_count,
                    s.channel_count,
                    s.attachment_count,
                    s.metadata_count,
                    s.chunk_count,
                    s.message_start_time,
                    s.message_end_time,
                );
                if want != have || counts != s.channel_message_counts {
                    return Err(self.corrupt(
                        here,
                        format!(
                            "the statistics (messages, schemas, channels, attachments, metadata, \
                             chunks, first and last log time) are {have:?} with per-channel \
                             counts {:?}; the data section holds {want:?} with {counts:?}",
                            s.channel_message_counts
                        ),
                    ));
                }
                self.statistics_seen = true;
            }
            Record::ChunkIndex(ci) => {
                let c = OpenChunk {
                    offset: ci.chunk_start_offset,
                    length: ci.chunk_length,
                    start: ci.message_start_time,
                    end: ci.message_end_time,
                    compression: ci.compression.clone(),
                    compressed_size: ci.compressed_size,
                    uncompressed_size: ci.uncompressed_size,
                    messages: Vec::new(),
                    index_offsets: ci.message_index_offsets.clone(),
                    index_start: Some(0),
                    index_end: ci.message_index_length,
                };
                digest_chunk(&mut self.summary_chunk_indexes, &c);
            }
            Record::AttachmentIndex(a) => digest_attachment_index(
                &mut self.summary_attachment_indexes,
                a.offset,
                a.length,
                (a.log_time, a.create_time),
                a.data_size,
                &a.name,
                &a.media_type,
            ),
            Record::MetadataIndex(m) => digest_metadata_index(
                &mut self.summary_metadata_indexes,
                m.offset,
                m.length,
                &m.name,
            ),
            Record::SummaryOffset(s) => {
                self.summary_offsets
                    .push((s.group_opcode, s.group_start, s.group_length));
            }
            Record::Footer(f) => {
                self.footer = Some((at.offset, f.summary_start, f.summary_offset_start));
            }
            other => {
                return Err(self.corrupt(
                    here,
                    format!(
                        "a {} record in the summary section",
                        super::reader::opcode_name(other.opcode())
                    ),
                ));
            }
        }
        Ok(())
    }

    fn finish(mut self, end: WalkEnd) -> Result<VerifyReport, AuditError> {
        let summary = |s: &Self, m: String| s.corrupt("summary section".into(), m);
        let Some((footer_at, summary_start, summary_offset_start)) = self.footer else {
            return Err(summary(&self, "no footer".into()));
        };
        if summary_start == 0 || !self.statistics_seen {
            return Err(summary(
                &self,
                "missing or without statistics: a faultmargin log always has one (it was dropped)"
                    .into(),
            ));
        }
        if summary_start != self.summary_start {
            return Err(summary(
                &self,
                format!(
                    "the footer says it starts at byte {summary_start}, it starts at byte {}",
                    self.summary_start
                ),
            ));
        }
        // Indexes are optional in MCAP; those present must match the data section exactly.
        let digests = [
            (
                "chunk",
                0x08,
                &self.chunk_index_digest,
                &self.summary_chunk_indexes,
            ),
            (
                "metadata",
                0x0D,
                &self.metadata_index_digest,
                &self.summary_metadata_indexes,
            ),
            (
                "attachment",
                0x0A,
                &self.attachment_index_digest,
                &self.summary_attachment_indexes,
            ),
        ];
        for (what, opcode, data, summary_side) in digests {
            let present = self.summary_groups.contains_key(&opcode);
            if present && data.clone().finalize() != summary_side.clone().finalize() {
                return Err(summary(
                    &self,
                    format!(
                        "its {what} indexes do not match the {what} records of the data section"
                    ),
                ));
            }
        }
        let first_offset = self.summary_groups.get(&0x0E).map_or(0, |g| g.0);
        if summary_offset_start != first_offset {
            return Err(summary(
                &self,
                format!(
                    "the footer's summary offset start {summary_offset_start} is not where the \
                     summary offsets begin ({first_offset})"
                ),
            ));
        }
        for (opcode, start, length) in &self.summary_offsets {
            let group = self.summary_groups.get(opcode).copied();
            if group != Some((*start, *length)) || *opcode == 0x0E {
                return Err(summary(
                    &self,
                    format!(
                        "a summary offset points to {} records at byte {start} ({length} bytes), \
                         which is not where they are ({group:?})",
                        super::reader::opcode_name(*opcode)
                    ),
                ));
            }
        }
        let groups_without_offsets = self
            .summary_groups
            .keys()
            .filter(|op| **op != 0x0E && !self.summary_offsets.iter().any(|o| o.0 == **op))
            .count();
        if groups_without_offsets > 0 {
            return Err(summary(
                &self,
                "a group of summary records has no summary offset".into(),
            ));
        }
        let _ = (footer_at, end);
        let run = self.run.take().unwrap_or_default();
        if !self.scene_seen {
            return Err(self.corrupt(
                "attachments".into(),
                format!("no `{SCENE_ATTACHMENT}` attachment"),
            ));
        }
        let key = |k: &str| run.get(k).cloned().unwrap_or_default();
        let run = run.clone();
        Ok(VerifyReport {
            path: self.path.clone(),
            run_id: key("run_id"),
            scene_name: key("scene_name"),
            scene_sha256: key("scene_sha256"),
            program_version: key("program_version"),
            log_format_version: key("log_format_version"),
            messages: self
                .channels
                .values()
                .map(|c| (c.topic.clone(), c.count))
                .collect(),
            decisions: self.decisions,
            chunks: self.chunks,
            links: self.chain.last().1,
            has_end_record: self.has_end_record,
            last_decision_sha256: self.previous_decision.map(|h| hex(&h)),
            recovered: self.recovered,
            chain_end_sha256: hex(&self.chain.last().0),
            run_metadata: run,
        })
    }
}
