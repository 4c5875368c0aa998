//! Reading rosbag2 recordings for `replay`: a bag directory (`metadata.yaml` and its storage
//! files) or a single MCAP file, as rosbag2 and the `rosbags` library write them. Chunks may be
//! uncompressed, zstd or lz4 (the MCAP reader inflates them); a whole file may be zstd-compressed
//! (`compression_mode: file`, `*.mcap.zstd`: inflated as a stream, never whole); each message's
//! payload may be zstd-compressed (`compression_mode: message`); CDR payloads may be in either
//! byte order. Records are visited as they are read and only the current chunk is held, so
//! memory does not grow with the file.
//!
//! What the records mean (which samples a replay feeds, what a decision channel says) is
//! [`super::replay`]'s; this module owns finding the files, undoing the compression, choosing
//! the topic and decoding `sensor_msgs/msg/FluidPressure` from CDR.

use super::reader::{Event, WalkOptions, walk_read};
use super::{AuditError, TOPIC_DECISION, ns_as_secs};
use crate::msgs::{Decision, FluidPressure, Header, RosMessage, Time};
use mcap::records::Record;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// The first bytes of a zstd frame. A CDR payload cannot start with them (its encapsulation
/// header's first byte is 0), so a compressed message is told from a plain one by its bytes.
const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];
/// Bytes read from a storage file at a time.
const FILE_BUFFER_BYTES: usize = 256 << 10;
/// The longest message payload inflated: a FluidPressure is under a kilobyte, so more is damage
/// or a decompression bomb.
const MAX_PAYLOAD_BYTES: usize = super::reader::MAX_RECORD_BYTES;

/// What compression rosbag2 applied beyond MCAP's own chunk compression, from `metadata.yaml`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagCompression {
    None,
    /// Each storage file is one zstd stream.
    File,
    /// Each message's payload is one zstd frame.
    Message,
}

/// A recording opened for reading: its storage files in recording order.
#[derive(Debug, Clone)]
pub struct Bag {
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
    pub compression: BagCompression,
    /// `topic (type)` as `metadata.yaml` lists them (empty without one).
    pub topics: Vec<(String, String)>,
}

fn recording_error(path: &Path, message: String) -> AuditError {
    AuditError::Recording {
        path: path.display().to_string(),
        message,
    }
}

fn io_error(path: &Path, e: &std::io::Error) -> AuditError {
    AuditError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// What `metadata.yaml` says that reading needs.
struct Metadata {
    files: Vec<PathBuf>,
    compression: BagCompression,
    topics: Vec<(String, String)>,
}

/// Parses a rosbag2 `metadata.yaml` (any version that has `rosbag2_bagfile_information`).
fn parse_metadata(meta: &Path, text: &str, dir: &Path) -> Result<Metadata, AuditError> {
    let bad = |message: String| recording_error(meta, message);
    let docs = yaml_rust2::YamlLoader::load_from_str(text)
        .map_err(|e| bad(format!("not valid YAML: {e}")))?;
    let info = docs
        .first()
        .map(|d| &d["rosbag2_bagfile_information"])
        .filter(|i| i.as_hash().is_some())
        .ok_or_else(|| {
            bad("no `rosbag2_bagfile_information` mapping: not rosbag2 metadata".into())
        })?;
    if let Some(id) = info["storage_identifier"].as_str()
        && id != "mcap"
    {
        return Err(bad(format!(
            "storage_identifier is `{id}`; only MCAP recordings can be replayed \
             (record with `ros2 bag record -s mcap`, or convert the bag)"
        )));
    }
    let mode = info["compression_mode"].as_str().unwrap_or("");
    let compression = match mode.to_ascii_lowercase().as_str() {
        "" | "none" => BagCompression::None,
        "file" => BagCompression::File,
        "message" => BagCompression::Message,
        _ => {
            return Err(bad(format!(
                "compression_mode `{mode}` is not one this reader knows; supported: none, file, \
                 message"
            )));
        }
    };
    let format = info["compression_format"].as_str().unwrap_or("");
    if compression != BagCompression::None && !format.eq_ignore_ascii_case("zstd") {
        return Err(bad(format!(
            "compression_format `{format}` (compression_mode {mode}) is not supported; \
             supported: zstd"
        )));
    }
    let mut files = Vec::new();
    if let Some(list) = info["relative_file_paths"].as_vec() {
        for item in list {
            let name = item.as_str().ok_or_else(|| {
                bad("relative_file_paths holds a value that is not a path".into())
            })?;
            files.push(dir.join(name));
        }
    }
    let topics = info["topics_with_message_count"]
        .as_vec()
        .map(|list| {
            list.iter()
                .filter_map(|t| {
                    let m = &t["topic_metadata"];
                    Some((
                        m["name"].as_str()?.to_string(),
                        m["type"].as_str()?.to_string(),
                    ))
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(Metadata {
        files,
        compression,
        topics,
    })
}

fn is_storage_file(name: &str) -> bool {
    name.ends_with(".mcap") || name.ends_with(".mcap.zstd")
}

impl Bag {
    /// A bag directory (its `metadata.yaml` when there is one, else its `.mcap` and
    /// `.mcap.zstd` files by name) or a single storage file.
    pub fn open(path: &Path) -> Result<Bag, AuditError> {
        if !path.exists() {
            return Err(AuditError::Io {
                path: path.display().to_string(),
                message: "no such file or directory".into(),
            });
        }
        let mut bag = Bag {
            path: path.to_path_buf(),
            files: Vec::new(),
            compression: BagCompression::None,
            topics: Vec::new(),
        };
        if !path.is_dir() {
            bag.files.push(path.to_path_buf());
            return Ok(bag);
        }
        let meta = path.join("metadata.yaml");
        match std::fs::read_to_string(&meta) {
            Ok(text) => {
                let m = parse_metadata(&meta, &text, path)?;
                bag.files = m.files;
                bag.compression = m.compression;
                bag.topics = m.topics;
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_error(&meta, &e)),
        }
        if bag.files.is_empty() {
            let entries = std::fs::read_dir(path).map_err(|e| io_error(path, &e))?;
            bag.files = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.file_name()
                        .is_some_and(|n| is_storage_file(&n.to_string_lossy()))
                })
                .collect();
            bag.files.sort();
        }
        if bag.files.is_empty() {
            return Err(recording_error(
                path,
                "a directory without .mcap files: not an MCAP rosbag2 recording".into(),
            ));
        }
        Ok(bag)
    }

    /// The first file's MCAP header `library` (a faultmargin audit log says `faultmargin …`).
    pub fn library(&self) -> Result<String, AuditError> {
        let Some(file) = self.files.first() else {
            return Ok(String::new());
        };
        let mut input = open_storage(file)?;
        let mut head = [0u8; 9 + 8];
        read_full(&mut input, &mut head).map_err(|e| io_error(file, &e))?;
        let body_len = u64::from_le_bytes(head[9..17].try_into().unwrap_or([0; 8]));
        if head[8] != mcap::records::op::HEADER || body_len > 1 << 20 {
            return Err(recording_error(
                file,
                "the first record is not an MCAP header".into(),
            ));
        }
        let mut body = vec![0u8; body_len as usize];
        let got = read_full(&mut input, &mut body).map_err(|e| io_error(file, &e))?;
        match mcap::parse_record(mcap::records::op::HEADER, &body[..got]) {
            Ok(Record::Header(h)) => Ok(h.library),
            _ => Err(recording_error(
                file,
                "the MCAP header does not parse".into(),
            )),
        }
    }
}

/// Reads until `buf` is full or the input ends; how many bytes were read.
fn read_full(input: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// A storage file as a stream of MCAP bytes, its start magic checked: inflated as it is read
/// when the file is one zstd stream (rosbag2's file compression), whatever its name.
fn open_storage(file: &Path) -> Result<Box<dyn Read>, AuditError> {
    let f = std::fs::File::open(file).map_err(|e| io_error(file, &e))?;
    let mut buffered = BufReader::with_capacity(FILE_BUFFER_BYTES, f);
    let head = buffered.fill_buf().map_err(|e| io_error(file, &e))?;
    let mut input: Box<dyn Read> = if head.starts_with(&ZSTD_MAGIC) {
        let decoder =
            zstd::stream::read::Decoder::with_buffer(buffered).map_err(|e| io_error(file, &e))?;
        Box::new(decoder)
    } else {
        Box::new(buffered)
    };
    let mut magic = [0u8; 8];
    let got = read_full(&mut input, &mut magic).map_err(|e| {
        recording_error(
            file,
            format!("its zstd stream does not inflate ({e}); the file is damaged or incomplete"),
        )
    })?;
    let path = file.display().to_string();
    if got < magic.len() || magic != *mcap::MAGIC {
        if mcap::MAGIC.starts_with(&magic[..got]) {
            return Err(AuditError::Truncated {
                path,
                offset: got as u64,
                message: "the file ends inside the MCAP magic bytes".into(),
            });
        }
        return Err(AuditError::NotMcap { path });
    }
    Ok(Box::new(std::io::Cursor::new(magic).chain(input)))
}

/// What [`stream`] hands its caller, in file order.
pub enum Item<'a> {
    /// A sample on the chosen topic (only when [`Want::samples`]).
    Sample {
        sample: FluidPressure,
        topic: &'a str,
    },
    /// The CDR payload of a message on a faultmargin decision channel (only when
    /// [`Want::decisions`]), and how many samples came before it.
    Decision {
        payload: &'a [u8],
        samples_before: u64,
    },
}

/// What [`stream`] decodes: counting the samples costs nothing, decoding them does.
#[derive(Debug, Clone, Copy)]
pub struct Want {
    pub samples: bool,
    pub decisions: bool,
}

/// What a pass found.
#[derive(Debug, Clone, Default)]
pub struct Streamed {
    pub topic: String,
    pub samples: u64,
    pub decisions: u64,
    /// Whether a faultmargin decision channel was seen (it may hold no message).
    pub decision_channel: bool,
}

/// A channel as far as choosing and decoding go.
struct Channel {
    topic: String,
    type_name: String,
    encoding: String,
}

impl Channel {
    fn is_fluid_pressure(&self) -> bool {
        self.type_name == FluidPressure::TYPE_NAME
    }
    fn is_decision(&self) -> bool {
        self.topic == TOPIC_DECISION && self.type_name == Decision::TYPE_NAME
    }
}

/// The state of one pass: the channels of the file being read, the topic chosen, the topics
/// seen, and a buffer for inflating payloads.
struct Pass<'a> {
    bag: &'a Bag,
    chosen: Option<String>,
    /// Whether the caller named the topic (else the only FluidPressure topic is taken).
    named: bool,
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, Channel>,
    /// `topic (type)` of every channel seen, for errors.
    present: Vec<String>,
    found: bool,
    inflated: Vec<u8>,
    decompressor: Option<zstd::bulk::Decompressor<'static>>,
    streamed: Streamed,
}

impl Pass<'_> {
    fn note_channel(&mut self, file: &Path, id: u16, channel: Channel) -> Result<(), AuditError> {
        let seen = format!("{} ({})", channel.topic, channel.type_name);
        if channel.is_decision() && channel.encoding == "cdr" {
            self.streamed.decision_channel = true;
        }
        if !self.present.contains(&seen) {
            self.present.push(seen);
        }
        if self.named && self.chosen.as_deref() == Some(channel.topic.as_str()) {
            self.found = true;
            if !channel.is_fluid_pressure() || channel.encoding != "cdr" {
                return Err(recording_error(
                    file,
                    format!(
                        "topic {} carries {} ({} encoding), expected {} (cdr)",
                        channel.topic,
                        channel.type_name,
                        channel.encoding,
                        FluidPressure::TYPE_NAME
                    ),
                ));
            }
        }
        self.channels.insert(id, channel);
        Ok(())
    }

    /// Whether messages on channel `id` are the samples to replay; chooses the topic at the
    /// first FluidPressure message when none was named, and refuses a second such topic.
    fn is_sample_channel(&mut self, file: &Path, id: u16) -> Result<bool, AuditError> {
        let Some(channel) = self.channels.get(&id) else {
            return Ok(false);
        };
        if self.named {
            return Ok(self.chosen.as_deref() == Some(channel.topic.as_str()));
        }
        if !channel.is_fluid_pressure() || channel.encoding != "cdr" {
            return Ok(false);
        }
        if self.chosen.as_deref() == Some(channel.topic.as_str()) {
            return Ok(true);
        }
        let mut several: Vec<&str> = self
            .bag
            .topics
            .iter()
            .filter(|(_, ty)| ty == FluidPressure::TYPE_NAME)
            .map(|(t, _)| t.as_str())
            .chain(
                self.channels
                    .values()
                    .filter(|c| c.is_fluid_pressure())
                    .map(|c| c.topic.as_str()),
            )
            .chain(self.chosen.as_deref())
            .collect();
        several.sort_unstable();
        several.dedup();
        if several.len() > 1 {
            return Err(recording_error(
                file,
                format!(
                    "several {} topics ({}): choose one with --topic",
                    FluidPressure::TYPE_NAME,
                    several.join(", ")
                ),
            ));
        }
        self.chosen = Some(channel.topic.clone());
        self.found = true;
        Ok(true)
    }

    /// The payload with any message compression undone.
    fn payload<'d>(&'d mut self, data: &'d [u8]) -> Result<&'d [u8], String> {
        if !data.starts_with(&ZSTD_MAGIC) {
            return Ok(data);
        }
        let decompressor = match &mut self.decompressor {
            Some(d) => d,
            None => self
                .decompressor
                .insert(zstd::bulk::Decompressor::new().map_err(|e| e.to_string())?),
        };
        let size = zstd::zstd_safe::get_frame_content_size(data)
            .ok()
            .flatten()
            .unwrap_or(MAX_PAYLOAD_BYTES as u64);
        if size > MAX_PAYLOAD_BYTES as u64 {
            return Err(format!(
                "its zstd frame claims {size} bytes, more than the {MAX_PAYLOAD_BYTES} this \
                 reader inflates"
            ));
        }
        self.inflated.clear();
        self.inflated.reserve(size as usize);
        decompressor
            .decompress_to_buffer(data, &mut self.inflated)
            .map_err(|e| format!("its zstd payload does not inflate ({e})"))?;
        Ok(&self.inflated)
    }
}

/// Reads every file of `bag` in order and hands `on` the samples on `topic` (default: the
/// recording's only FluidPressure topic) and the decision payloads, as `want` says.
///
/// A wrong type on the named topic, several FluidPressure topics with none named, an absent
/// topic (the topics present are listed), a payload that does not decode: each is an error
/// naming the file and the record.
pub fn stream<E: From<AuditError>>(
    bag: &Bag,
    topic: Option<&str>,
    want: Want,
    on: &mut dyn FnMut(Item<'_>) -> Result<(), E>,
) -> Result<Streamed, E> {
    if let Some(t) = topic
        && !bag.topics.is_empty()
        && !bag.topics.iter().any(|(name, _)| name == t)
    {
        return Err(AuditError::TopicAbsent {
            path: bag.path.display().to_string(),
            topic: t.to_string(),
            present: bag
                .topics
                .iter()
                .map(|(name, ty)| format!("{name} ({ty})"))
                .collect::<Vec<_>>()
                .join(", "),
        }
        .into());
    }
    let mut pass = Pass {
        bag,
        chosen: topic.map(str::to_string),
        named: topic.is_some(),
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        present: Vec::new(),
        found: false,
        inflated: Vec::new(),
        decompressor: None,
        streamed: Streamed::default(),
    };
    for file in &bag.files {
        let fp = file.display().to_string();
        // Ids are per file.
        pass.schemas.clear();
        pass.channels.clear();
        let mut input = open_storage(file)?;
        // The caller's error stops the walk; it is kept here and returned as it was.
        let mut failed: Option<E> = None;
        let mut seen_header = false;
        let walked = walk_read(&mut input, None, WalkOptions::FOREIGN, &mut |event| {
            let Event::Record(record, at) = event else {
                return Ok(());
            };
            let corrupt = |message: String| AuditError::Corrupt {
                path: fp.clone(),
                record: format!("record at {at}"),
                message,
            };
            match record {
                Record::Header(_) => seen_header = true,
                _ if !seen_header => {
                    return Err(corrupt("the first record is not an MCAP header".into()));
                }
                Record::Schema { header, .. } => {
                    pass.schemas.insert(header.id, header.name.clone());
                }
                Record::Channel(c) => {
                    let type_name = match c.schema_id {
                        0 => "no schema".to_string(),
                        id => pass.schemas.get(&id).cloned().ok_or_else(|| {
                            corrupt(format!(
                                "channel {} ({}) refers to unknown schema {id}",
                                c.id, c.topic
                            ))
                        })?,
                    };
                    let channel = Channel {
                        topic: c.topic.clone(),
                        type_name,
                        encoding: c.message_encoding.clone(),
                    };
                    pass.note_channel(file, c.id, channel)?;
                }
                Record::Message { header, data } => {
                    let corrupt_message = |topic: &str, message: String| AuditError::Corrupt {
                        path: fp.clone(),
                        record: format!(
                            "message on {topic} (sequence {}, log time {} s, {at})",
                            header.sequence,
                            ns_as_secs(header.log_time)
                        ),
                        message,
                    };
                    let is_decision = pass
                        .channels
                        .get(&header.channel_id)
                        .is_some_and(|c| c.is_decision() && c.encoding == "cdr");
                    let result = if pass.is_sample_channel(file, header.channel_id)? {
                        pass.streamed.samples += 1;
                        if !want.samples {
                            return Ok(());
                        }
                        let sample = match pass.payload(data).and_then(decode_fluid_pressure) {
                            Ok(sample) => sample,
                            Err(message) => {
                                let topic = pass.chosen.as_deref().unwrap_or_default();
                                return Err(corrupt_message(topic, message));
                            }
                        };
                        let topic = pass.chosen.as_deref().unwrap_or_default();
                        on(Item::Sample { sample, topic })
                    } else if is_decision {
                        pass.streamed.decisions += 1;
                        if !want.decisions {
                            return Ok(());
                        }
                        let samples_before = pass.streamed.samples;
                        let payload = pass
                            .payload(data)
                            .map_err(|m| corrupt_message(TOPIC_DECISION, m))?;
                        on(Item::Decision {
                            payload,
                            samples_before,
                        })
                    } else {
                        Ok(())
                    };
                    if let Err(e) = result {
                        failed = Some(e);
                        return Err(corrupt("stopped".into()));
                    }
                }
                _ => {}
            }
            Ok(())
        });
        if let Some(e) = failed {
            return Err(e);
        }
        match walked {
            Ok(_) => {}
            Err(super::reader::Stop::Visitor(e)) => {
                return Err(super::reader::fill_path(e, &fp).into());
            }
            Err(super::reader::Stop::Damage(d)) => return Err(d.into_error(&fp).into()),
        }
    }
    let present = if pass.present.is_empty() {
        "none".to_string()
    } else {
        pass.present.join(", ")
    };
    match pass.chosen {
        Some(topic) if pass.found => {
            pass.streamed.topic = topic;
            Ok(pass.streamed)
        }
        Some(topic) => Err(AuditError::TopicAbsent {
            path: bag.path.display().to_string(),
            topic,
            present,
        }
        .into()),
        None => Err(recording_error(
            &bag.path,
            format!(
                "no topic of type {} with messages; topics present: {present}",
                FluidPressure::TYPE_NAME
            ),
        )
        .into()),
    }
}

/// The topic a pass over `bag` replays: the one named, else the only FluidPressure topic
/// `metadata.yaml` lists, else the topic of the first FluidPressure message (read up to it).
pub fn topic_of(bag: &Bag, topic: Option<&str>) -> Result<String, AuditError> {
    if let Some(t) = topic {
        return Ok(t.to_string());
    }
    if let [(only, _)] = bag
        .topics
        .iter()
        .filter(|(_, ty)| ty == FluidPressure::TYPE_NAME)
        .collect::<Vec<_>>()[..]
    {
        return Ok(only.clone());
    }
    /// Ends the pass at the first sample.
    enum Probe {
        Found(String),
        Failed(AuditError),
    }
    impl From<AuditError> for Probe {
        fn from(e: AuditError) -> Self {
            Probe::Failed(e)
        }
    }
    let want = Want {
        samples: true,
        decisions: false,
    };
    let probed = stream(bag, None, want, &mut |item| match item {
        Item::Sample { topic, .. } => Err(Probe::Found(topic.to_string())),
        Item::Decision { .. } => Ok(()),
    });
    match probed {
        Err(Probe::Found(topic)) => Ok(topic),
        Err(Probe::Failed(e)) => Err(e),
        Ok(streamed) => Ok(streamed.topic),
    }
}

/// A CDR cursor: byte order and the largest alignment (8 in classic CDR, 4 in XCDR2), with
/// alignment counted from the end of the 4-byte encapsulation header.
struct Cdr<'a> {
    body: &'a [u8],
    at: usize,
    big_endian: bool,
    max_align: usize,
}

impl Cdr<'_> {
    fn take<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        let align = N.min(self.max_align);
        let start = self.at.div_ceil(align) * align;
        let bytes = self
            .body
            .get(start..start + N)
            .ok_or_else(|| format!("the payload ends inside {what}"))?;
        self.at = start + N;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        if !self.big_endian {
            out.reverse();
        }
        // `out` is now big-endian whatever the payload's order.
        Ok(out)
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        self.take::<4>(what).map(u32::from_be_bytes)
    }
    fn f64(&mut self, what: &str) -> Result<f64, String> {
        self.take::<8>(what).map(f64::from_be_bytes)
    }
    fn string(&mut self, what: &str) -> Result<String, String> {
        let len = self.u32(what)? as usize;
        let bytes = self
            .body
            .get(self.at..self.at.saturating_add(len))
            .ok_or_else(|| format!("the payload ends inside {what} ({len} bytes stated)"))?;
        self.at += len;
        // The length counts a terminating NUL.
        let text = match bytes.split_last() {
            Some((0, text)) => text,
            Some(_) => return Err(format!("{what} is not NUL-terminated")),
            None => &[],
        };
        String::from_utf8(text.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }
}

/// Decodes a `sensor_msgs/msg/FluidPressure` CDR payload in any of the encapsulations DDS
/// writers use for a plain struct: CDR big- or little-endian (0x0000, 0x0001) and XCDR2 plain
/// big- or little-endian (0x0006, 0x0007).
pub fn decode_fluid_pressure(payload: &[u8]) -> Result<FluidPressure, String> {
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        return Err(format!(
            "a {}-byte payload, shorter than the 4-byte CDR encapsulation header",
            payload.len()
        ));
    };
    let kind = u16::from_be_bytes([header[0], header[1]]);
    let (big_endian, max_align) = match kind {
        0x0000 => (true, 8),
        0x0001 => (false, 8),
        0x0006 => (true, 4),
        0x0007 => (false, 4),
        other => {
            return Err(format!(
                "encapsulation {other:#06x} is not supported; supported: CDR_BE 0x0000, CDR_LE \
                 0x0001, PLAIN_CDR2_BE 0x0006, PLAIN_CDR2_LE 0x0007"
            ));
        }
    };
    let mut cdr = Cdr {
        body,
        at: 0,
        big_endian,
        max_align,
    };
    let sec = cdr.u32("header.stamp.sec")? as i32;
    let nanosec = cdr.u32("header.stamp.nanosec")?;
    let frame_id = cdr.string("header.frame_id")?;
    let fluid_pressure = cdr.f64("fluid_pressure")?;
    let variance = cdr.f64("variance")?;
    Ok(FluidPressure {
        header: Header {
            stamp: Time { sec, nanosec },
            frame_id,
        },
        fluid_pressure,
        variance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FluidPressure {
        FluidPressure {
            header: Header {
                stamp: Time {
                    sec: 1_765_000_123,
                    nanosec: 456_789,
                },
                frame_id: "well".into(),
            },
            fluid_pressure: 1.234_567_89e6,
            variance: 25.0,
        }
    }

    /// The layout written out by hand in one byte order: the f64s aligned to `max_align` from
    /// the body's start, which the 5-byte frame id ("well" + NUL) makes differ between CDR (8)
    /// and XCDR2 (4).
    fn by_hand(big_endian: bool, kind: u8, max_align: usize) -> Vec<u8> {
        let s = sample();
        let mut b = vec![0, kind, 0, 0];
        let put = |b: &mut Vec<u8>, bytes: &[u8], align: usize| {
            while !(b.len() - 4).is_multiple_of(align) {
                b.push(0);
            }
            if big_endian {
                b.extend(bytes.iter());
            } else {
                b.extend(bytes.iter().rev());
            }
        };
        put(&mut b, &s.header.stamp.sec.to_be_bytes(), 4);
        put(&mut b, &s.header.stamp.nanosec.to_be_bytes(), 4);
        put(&mut b, &5u32.to_be_bytes(), 4);
        b.extend(b"well\0");
        put(&mut b, &s.fluid_pressure.to_be_bytes(), max_align);
        put(&mut b, &s.variance.to_be_bytes(), max_align);
        b
    }

    #[test]
    fn both_byte_orders_and_both_alignments_decode_to_the_same_sample() {
        assert_eq!(
            by_hand(false, 1, 8),
            crate::msgs::to_cdr(&sample()).unwrap(),
            "the hand layout is what the little-endian encoder writes"
        );
        for (big, kind, align) in [(true, 0, 8), (false, 1, 8), (true, 6, 4), (false, 7, 4)] {
            let bytes = by_hand(big, kind, align);
            assert_eq!(decode_fluid_pressure(&bytes).unwrap(), sample(), "{kind}");
        }
        // XCDR2 packs the f64s at 4: read as classic CDR, they land elsewhere.
        let mut xcdr2_as_cdr = by_hand(true, 6, 4);
        xcdr2_as_cdr[1] = 0;
        assert_ne!(decode_fluid_pressure(&xcdr2_as_cdr).ok(), Some(sample()));
    }

    #[test]
    fn an_unknown_encapsulation_or_a_short_payload_is_named() {
        let mut bytes = by_hand(false, 1, 8);
        bytes[1] = 0x03;
        let e = decode_fluid_pressure(&bytes).unwrap_err();
        assert!(e.contains("0x0003") && e.contains("CDR_LE 0x0001"), "{e}");
        let e = decode_fluid_pressure(&bytes[..2]).unwrap_err();
        assert!(e.contains("2-byte payload"), "{e}");
        let cut = by_hand(false, 1, 8);
        let e = decode_fluid_pressure(&cut[..cut.len() - 3]).unwrap_err();
        assert!(e.contains("variance"), "{e}");
    }

    #[test]
    fn metadata_names_an_unsupported_compression() {
        let dir = Path::new("/bag");
        let meta = Path::new("/bag/metadata.yaml");
        let text = "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  \
                    relative_file_paths:\n    - a.mcap.zstd\n  compression_mode: file\n  \
                    compression_format: lz4\n";
        let e = parse_metadata(meta, text, dir).err().unwrap().to_string();
        assert!(e.contains("`lz4`") && e.contains("supported: zstd"), "{e}");
        let ok = text.replace("lz4", "zstd");
        let m = parse_metadata(meta, &ok, dir).unwrap();
        assert_eq!(m.compression, BagCompression::File);
        assert_eq!(m.files, [dir.join("a.mcap.zstd")]);
        let e = parse_metadata(meta, "rosbag2_bagfile_information: [", dir)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("not valid YAML"), "{e}");
    }
}
