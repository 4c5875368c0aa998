//! Reads MCAP files with the `mcap` crate's sans-IO [`LinearReader`], streaming: the file is read
//! in pieces and each record is handed to a visitor with where it is (byte offset of the
//! top-level record, the chunk index, the offset inside the chunk), so memory stays bounded by
//! the largest record, not the file. `verify`, `recover`, `show` and `replay` share it so their
//! errors can name the bad record.
//!
//! What it checks: the framing, chunk CRCs, the data- and summary-section CRCs and attachment
//! CRCs (the crate's), that no record is longer than [`MAX_RECORD_BYTES`] and no chunk claims more
//! than [`MAX_CHUNK_BYTES`] uncompressed (so a decompression bomb is refused before it is
//! inflated), and, with [`WalkOptions::require_crcs`] (faultmargin's own logs), that no CRC is
//! zero. Everything about what the records mean is the caller's.

use super::{AuditError, ns_as_secs};
use mcap::records::{self, Record, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// The longest record the reader accepts (bytes): larger claims are damage, not data. A
/// faultmargin chunk is 256 KiB; rosbag2's default is under 1 MiB.
pub const MAX_RECORD_BYTES: usize = 16 << 20;
/// The most a chunk may decompress to (bytes).
pub const MAX_CHUNK_BYTES: u64 = 16 << 20;
const OPCODE_LEN_SIZE: u64 = 9;
/// Bytes asked of the file per read.
const READ_BYTES: usize = 256 << 10;

/// How to treat damage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Any damage, a missing footer included, is an error.
    Strict,
    /// Stop at the first damage and keep what came before.
    Salvage,
    /// Same as `Strict`: records are visited in file order, so a changed record is named before
    /// the data-section CRC (checked at the data end record) can fail.
    StrictDeferDataCrc,
}

/// Where a record is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    /// Byte offset of the top-level record (the chunk, for a record inside one).
    pub offset: u64,
    /// Index (from 0) of the chunk holding the record, if any.
    pub chunk: Option<usize>,
    /// Offset of the record inside its chunk's uncompressed records (0 outside chunks): what
    /// message index records point at.
    pub in_chunk: u64,
    /// The record's length in bytes, opcode and length prefix included.
    pub length: u64,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.chunk {
            Some(c) => write!(f, "chunk {c} at byte {}", self.offset),
            None => write!(f, "byte {}", self.offset),
        }
    }
}

/// One step of a walk through a file.
pub enum Event<'a> {
    /// A record outside chunks, or one inside a chunk whose CRC checked.
    Record(&'a Record<'a>, Location),
    /// A chunk whose records follow as [`Event::Record`]s; `length` is the whole record's.
    ChunkStart {
        index: usize,
        offset: u64,
        length: u64,
        header: &'a records::ChunkHeader,
    },
    ChunkEnd {
        index: usize,
    },
}

/// What the reader does beyond the crate's framing checks.
#[derive(Debug, Clone, Copy)]
pub struct WalkOptions {
    /// Refuse a zero CRC (chunk, attachment, data section, summary section): faultmargin writes
    /// every CRC, so a zero one was cleared to hide an edit.
    pub require_crcs: bool,
    /// Begin at this offset (a record boundary) instead of the file's start magic; used to
    /// resynchronise after damage. The end magic is then not required either.
    pub start: Option<u64>,
}

impl WalkOptions {
    pub const OURS: WalkOptions = WalkOptions {
        require_crcs: true,
        start: None,
    };
    pub const FOREIGN: WalkOptions = WalkOptions {
        require_crcs: false,
        start: None,
    };
}

/// Why a walk stopped early.
#[derive(Debug)]
pub enum Stop {
    /// The file is damaged at `offset`; `truncated` when it ends inside a record.
    Damage(Damage),
    /// The visitor refused a record.
    Visitor(AuditError),
}

#[derive(Debug, Clone)]
pub struct Damage {
    pub offset: u64,
    pub truncated: bool,
    pub record: String,
    pub message: String,
    /// Where the next record starts, when the damaged one's framing is intact (a chunk whose
    /// CRC fails, a record that does not parse): where recovery can go on reading.
    pub next: Option<u64>,
}

impl Damage {
    pub fn into_error(self, path: &str) -> AuditError {
        if self.truncated {
            AuditError::Truncated {
                path: path.into(),
                offset: self.offset,
                message: format!("{}: {}", self.record, self.message),
            }
        } else {
            AuditError::Corrupt {
                path: path.into(),
                record: self.record,
                message: self.message,
            }
        }
    }
}

/// How a walk ended without error.
#[derive(Debug, Clone, Copy)]
pub struct WalkEnd {
    /// Offset just past the last record read.
    pub end: u64,
    pub chunks: usize,
}

pub fn opcode_name(op: u8) -> &'static str {
    match op {
        0x01 => "header",
        0x02 => "footer",
        0x03 => "schema",
        0x04 => "channel",
        0x05 => "message",
        0x06 => "chunk",
        0x07 => "message index",
        0x08 => "chunk index",
        0x09 => "attachment",
        0x0A => "attachment index",
        0x0B => "statistics",
        0x0C => "metadata",
        0x0D => "metadata index",
        0x0E => "summary offset",
        0x0F => "data end",
        _ => "unknown",
    }
}

/// Walks `input` (of `len` bytes) record by record, calling `visit` for each.
///
/// The crate's [`LinearReader`] is run with `emit_chunks`, and each chunk is opened by a second
/// `LinearReader` here, because the crate's reader does not say where a record came from (chunk,
/// offsets) and hands records out before the chunk CRC is known; here a chunk's records are
/// held until its CRC has checked, so a damaged chunk never yields a record, and its header is
/// checked (size cap, CRC present) before anything is decompressed.
pub fn walk<R: Read + Seek>(
    input: &mut R,
    len: u64,
    options: WalkOptions,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), AuditError>,
) -> Result<WalkEnd, Stop> {
    if let Err(e) = input.seek(SeekFrom::Start(options.start.unwrap_or(0))) {
        return Err(Stop::Visitor(AuditError::Io {
            path: String::new(),
            message: e.to_string(),
        }));
    }
    walk_read(input, Some(len), options, visit)
}

/// [`walk`] over a stream positioned at the file's first byte (or at `options.start`): a
/// decompressing reader, say, which cannot seek. With `len` None the file's length is not
/// checked against what was read.
pub fn walk_read<R: Read>(
    input: &mut R,
    len: Option<u64>,
    options: WalkOptions,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), AuditError>,
) -> Result<WalkEnd, Stop> {
    let resync = options.start.is_some();
    let mut pos = options.start.unwrap_or(mcap::MAGIC.len() as u64);
    // A walk resumed mid-file cannot check the data- and summary-section CRCs: the crate hashes
    // from the first byte it is given.
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_skip_start_magic(resync)
            .with_skip_end_magic(resync)
            .with_check_finishes_after_end_magic(true)
            .with_validate_data_section_crc(!resync)
            .with_validate_summary_section_crc(!resync)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut read_so_far = if resync { pos } else { 0 };
    let mut chunks = 0usize;
    let mut seen_data_end = false;
    let mut seen_footer = false;
    while let Some(event) = reader.next_event() {
        let at_record = |message: String, truncated: bool, opcode: Option<u8>| Damage {
            offset: pos,
            truncated,
            next: None,
            record: match opcode {
                Some(op) => format!("{} record at byte {pos}", opcode_name(op)),
                None => format!("record at byte {pos}"),
            },
            message,
        };
        match event {
            Err(e) => {
                let truncated = matches!(e, mcap::McapError::UnexpectedEof);
                let message = match &e {
                    mcap::McapError::UnexpectedEof if pos == read_so_far && !seen_data_end => {
                        "the file ends here, with no data end, summary or footer".to_string()
                    }
                    mcap::McapError::UnexpectedEof => format!(
                        "the file ends inside a record ({} bytes after its start)",
                        read_so_far - pos
                    ),
                    mcap::McapError::BadMagic
                        if pos == mcap::MAGIC.len() as u64 && !seen_footer =>
                    {
                        "the file does not start with the MCAP magic bytes".to_string()
                    }
                    mcap::McapError::BadMagic => "the end magic is wrong".to_string(),
                    mcap::McapError::BadDataCrc { saved, calculated } => format!(
                        "data section CRC mismatch at byte {pos} (stored {saved:08x}, computed \
                         {calculated:08x}): bytes before it were changed, added or removed"
                    ),
                    mcap::McapError::BadSummaryCrc { saved, calculated } => format!(
                        "summary section CRC mismatch (stored {saved:08x}, computed {calculated:08x})"
                    ),
                    other => other.to_string(),
                };
                return Err(Stop::Damage(at_record(message, truncated, None)));
            }
            Ok(LinearReadEvent::ReadRequest(want)) => {
                let want = want.max(READ_BYTES);
                let buf = reader.insert(want);
                let got = loop {
                    match input.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => {
                            return Err(Stop::Visitor(AuditError::Io {
                                path: String::new(),
                                message: e.to_string(),
                            }));
                        }
                    }
                };
                read_so_far += got as u64;
                reader.notify_read(got);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                let length = OPCODE_LEN_SIZE + data.len() as u64;
                let framed = |message: String| {
                    Stop::Damage(Damage {
                        next: Some(pos + length),
                        ..at_record(message, false, Some(opcode))
                    })
                };
                let record = mcap::parse_record(opcode, data).map_err(|e| framed(e.to_string()))?;
                let here = Location {
                    offset: pos,
                    chunk: None,
                    in_chunk: 0,
                    length,
                };
                match &record {
                    Record::Chunk { header, data } => {
                        let index = chunks;
                        open_chunk(header, data, index, pos, length, options, visit)?;
                        chunks += 1;
                    }
                    Record::DataEnd(end) => {
                        if options.require_crcs && end.data_section_crc == 0 && !resync {
                            return Err(Stop::Damage(at_record(
                                "the data section CRC is zero (faultmargin writes one)".into(),
                                false,
                                Some(opcode),
                            )));
                        }
                        seen_data_end = true;
                        visit(Event::Record(&record, here)).map_err(Stop::Visitor)?;
                    }
                    Record::Footer(footer) => {
                        if options.require_crcs && footer.summary_crc == 0 && !resync {
                            return Err(Stop::Damage(at_record(
                                "the summary section CRC is zero (faultmargin writes one)".into(),
                                false,
                                Some(opcode),
                            )));
                        }
                        seen_footer = true;
                        visit(Event::Record(&record, here)).map_err(Stop::Visitor)?;
                    }
                    Record::Attachment { crc, .. } if options.require_crcs && *crc == 0 => {
                        return Err(framed(
                            "the attachment CRC is zero (faultmargin writes one)".into(),
                        ));
                    }
                    _ => visit(Event::Record(&record, here)).map_err(Stop::Visitor)?,
                }
                pos += length;
            }
        }
    }
    if let Some(len) = len.filter(|&len| !resync && read_so_far != len) {
        return Err(Stop::Damage(Damage {
            offset: read_so_far,
            truncated: false,
            next: None,
            record: format!("end of file at byte {read_so_far}"),
            message: if read_so_far > len {
                // The file grew while it was read (a log still being written).
                format!(
                    "{} bytes more than the {len} the file had when opened",
                    read_so_far - len
                )
            } else {
                format!("{} bytes follow the end magic", len - read_so_far)
            },
        }));
    }
    Ok(WalkEnd { end: pos, chunks })
}

/// Decompresses one chunk (with the crate's reader), checks its CRC, then visits its records.
fn open_chunk(
    header: &records::ChunkHeader,
    data: &[u8],
    index: usize,
    offset: u64,
    length: u64,
    options: WalkOptions,
    visit: &mut dyn FnMut(Event<'_>) -> Result<(), AuditError>,
) -> Result<(), Stop> {
    let name = format!(
        "chunk {index} at byte {offset} (log times {}–{} s)",
        ns_as_secs(header.message_start_time),
        ns_as_secs(header.message_end_time)
    );
    let bad = |message: String| {
        Stop::Damage(Damage {
            offset,
            truncated: false,
            record: name.clone(),
            message,
            next: Some(offset + length),
        })
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(bad(format!(
            "claims {} bytes uncompressed, more than the {MAX_CHUNK_BYTES} this reader inflates",
            header.uncompressed_size
        )));
    }
    if options.require_crcs && header.uncompressed_crc == 0 {
        return Err(bad(
            "the chunk CRC is zero (faultmargin writes one for every chunk)".into(),
        ));
    }
    if !matches!(header.compression.as_str(), "" | "zstd" | "lz4") {
        return Err(bad(format!(
            "unsupported chunk compression `{}`",
            header.compression
        )));
    }
    let (records, error) = chunk_records(header, data);
    if let Some(message) = error {
        let holds = describe_chunk(&records);
        return Err(bad(format!("{message}; it holds {holds}")));
    }
    visit(Event::ChunkStart {
        index,
        offset,
        length,
        header,
    })
    .map_err(Stop::Visitor)?;
    let mut in_chunk = 0u64;
    for (op, body) in &records {
        let record = mcap::parse_record(*op, body).map_err(|e| bad(e.to_string()))?;
        if !matches!(
            record,
            Record::Schema { .. } | Record::Channel(_) | Record::Message { .. }
        ) {
            return Err(bad(format!(
                "holds a {} record, which a chunk may not",
                opcode_name(*op)
            )));
        }
        let record_length = OPCODE_LEN_SIZE + body.len() as u64;
        let at = Location {
            offset,
            chunk: Some(index),
            in_chunk,
            length: record_length,
        };
        visit(Event::Record(&record, at)).map_err(Stop::Visitor)?;
        in_chunk += record_length;
    }
    visit(Event::ChunkEnd { index }).map_err(Stop::Visitor)
}

/// The records of a chunk, read by a `LinearReader` over the chunk record alone, and the error
/// that stopped it (a CRC mismatch arrives after the records it covers).
pub(crate) fn chunk_records(
    header: &records::ChunkHeader,
    data: &[u8],
) -> (Vec<(u8, Vec<u8>)>, Option<String>) {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    // zstd chunks are inflated here, with one context per thread: a fresh reader per chunk
    // would make a zstd context per chunk, which costs more than the chunk (a chunk per
    // decision). The inner reader is then given the chunk uncompressed, and checks its CRC.
    let inflated;
    let (compression, data) = if header.compression == "zstd" {
        match inflate_zstd(data, header.uncompressed_size) {
            Ok(bytes) => inflated = bytes,
            Err(e) => {
                return (
                    Vec::new(),
                    Some(format!(
                        "its zstd data does not inflate to the {} bytes its header states ({e})",
                        header.uncompressed_size
                    )),
                );
            }
        }
        (&[][..], &inflated[..])
    } else {
        (header.compression.as_bytes(), data)
    };
    // The inner reader parses the chunk record itself: give it the record as written.
    let mut body = Vec::with_capacity(data.len() + 64);
    body.extend_from_slice(&header.message_start_time.to_le_bytes());
    body.extend_from_slice(&header.message_end_time.to_le_bytes());
    body.extend_from_slice(&header.uncompressed_size.to_le_bytes());
    body.extend_from_slice(&header.uncompressed_crc.to_le_bytes());
    body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
    body.extend_from_slice(compression);
    body.extend_from_slice(&(data.len() as u64).to_le_bytes());
    body.extend_from_slice(data);
    let mut fed = false;
    let mut records = Vec::new();
    let mut uncompressed = 0u64;
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => return (records, Some(chunk_error(e))),
            Ok(LinearReadEvent::ReadRequest(_)) if fed => reader.notify_read(0),
            Ok(LinearReadEvent::ReadRequest(_)) => {
                let total = OPCODE_LEN_SIZE as usize + body.len();
                let buf = reader.insert(total);
                buf[0] = op::CHUNK;
                buf[1..9].copy_from_slice(&(body.len() as u64).to_le_bytes());
                buf[9..total].copy_from_slice(&body);
                reader.notify_read(total);
                fed = true;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                uncompressed += OPCODE_LEN_SIZE + data.len() as u64;
                if uncompressed > header.uncompressed_size {
                    return (
                        records,
                        Some(format!(
                            "its records run past the {} bytes its header states",
                            header.uncompressed_size
                        )),
                    );
                }
                records.push((opcode, data.to_vec()));
            }
        }
    }
    if uncompressed != header.uncompressed_size {
        return (
            records,
            Some(format!(
                "its records make {uncompressed} bytes, the header says {}",
                header.uncompressed_size
            )),
        );
    }
    (records, None)
}

/// A zstd chunk's records, at most `uncompressed_size` bytes (the caller caps it at
/// [`MAX_CHUNK_BYTES`]), with this thread's decompression context.
fn inflate_zstd(data: &[u8], uncompressed_size: u64) -> std::io::Result<Vec<u8>> {
    thread_local! {
        static CONTEXT: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
            const { std::cell::RefCell::new(None) };
    }
    let capacity = usize::try_from(uncompressed_size.min(MAX_CHUNK_BYTES)).unwrap_or(0);
    CONTEXT.with(|context| {
        let mut context = context.borrow_mut();
        let context = match &mut *context {
            Some(c) => c,
            None => context.insert(zstd::bulk::Decompressor::new()?),
        };
        context.decompress(data, capacity)
    })
}

/// Whether `body` under `opcode` is a record recovery can resynchronise at: a chunk whose CRC
/// checks, a metadata record faultmargin writes, an attachment with a good CRC, a data end.
pub(crate) fn plausible_record(opcode: u8, body: &[u8]) -> bool {
    match mcap::parse_record(opcode, body) {
        Ok(Record::Chunk { header, data }) => {
            header.uncompressed_crc != 0
                && header.uncompressed_size <= MAX_CHUNK_BYTES
                && chunk_records(&header, &data).1.is_none()
        }
        Ok(Record::Metadata(m)) => m.name.starts_with("faultmargin."),
        Ok(Record::Attachment { crc, .. }) => crc != 0,
        Ok(Record::DataEnd(_)) => body.len() == 4,
        _ => false,
    }
}

fn chunk_error(e: mcap::McapError) -> String {
    match e {
        mcap::McapError::BadChunkCrc { saved, calculated } => {
            format!("CRC mismatch (stored {saved:08x}, computed {calculated:08x})")
        }
        other => other.to_string(),
    }
}

/// What a damaged chunk's readable records are, for naming it: message counts and the decisions'
/// sequence numbers (read from the damaged bytes, so only a hint).
fn describe_chunk(records: &[(u8, Vec<u8>)]) -> String {
    let mut messages = 0;
    let mut decisions = Vec::new();
    for (op, body) in records {
        if let Ok(Record::Message { header, data }) = mcap::parse_record(*op, body) {
            messages += 1;
            if let Ok(d) = crate::msgs::from_cdr::<crate::msgs::Decision>(&data)
                && super::stamp_ns(d.header.stamp) == header.log_time
            {
                decisions.push(format!(
                    "decision sequence {} (log time {} s)",
                    d.sequence,
                    ns_as_secs(header.log_time)
                ));
            }
        }
    }
    if decisions.is_empty() {
        format!("{messages} readable messages, no decision")
    } else {
        format!("{messages} readable messages, {}", decisions.join(", "))
    }
}

// ---------------------------------------------------------------------------------------------
// Whole-file reading, for `show`, `replay` and tests: everything in memory.

#[derive(Debug, Clone)]
pub struct SchemaRec {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone)]
pub struct ChannelRec {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, Clone)]
pub struct MessageRec {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
    pub location: Location,
}

#[derive(Debug, Clone)]
pub struct AttachmentRec {
    pub name: String,
    pub media_type: String,
    pub log_time: u64,
    pub create_time: u64,
    pub data: Vec<u8>,
    pub offset: u64,
}

#[derive(Debug, Clone)]
pub struct MetadataRec {
    pub name: String,
    pub metadata: BTreeMap<String, String>,
    pub offset: u64,
}

/// How the file ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// Data end, summary and footer present, CRCs good.
    Complete,
    /// (Salvage mode) reading stopped at `offset` for `reason`.
    Damaged { offset: u64, reason: String },
}

/// Everything read from one file, in file order (data section only).
#[derive(Debug, Clone)]
pub struct McapContents {
    pub profile: String,
    pub library: String,
    pub schemas: BTreeMap<u16, SchemaRec>,
    pub channels: BTreeMap<u16, ChannelRec>,
    pub messages: Vec<MessageRec>,
    pub attachments: Vec<AttachmentRec>,
    pub metadata: Vec<MetadataRec>,
    pub chunks: usize,
    pub ending: Ending,
    pub file_len: u64,
    /// Kept for callers of the earlier reader; the data-section CRC is now checked in order.
    pub data_section_crc_error: Option<String>,
}

impl McapContents {
    pub fn channel_by_topic(&self, topic: &str) -> Option<&ChannelRec> {
        self.channels.values().find(|c| c.topic == topic)
    }
    pub fn schema_of(&self, channel: &ChannelRec) -> Option<&SchemaRec> {
        self.schemas.get(&channel.schema_id)
    }
    /// "topic (type)" for every channel, for error messages.
    pub fn topic_list(&self) -> String {
        if self.channels.is_empty() {
            return "none".into();
        }
        self.channels
            .values()
            .map(|c| {
                let ty = self
                    .schema_of(c)
                    .map(|s| s.name.as_str())
                    .unwrap_or("no schema");
                format!("{} ({ty})", c.topic)
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Opens `path` for a walk: the file and its length.
pub fn open(path: &Path) -> Result<(std::fs::File, u64), AuditError> {
    let io = |e: std::io::Error| AuditError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    Ok((file, len))
}

/// Checks the start magic, so that a file that is not MCAP gets its own error.
pub fn check_magic<R: Read + Seek>(input: &mut R, path: &str) -> Result<(), AuditError> {
    let mut magic = [0u8; 8];
    let mut got = 0;
    let io = |e: std::io::Error| AuditError::Io {
        path: path.into(),
        message: e.to_string(),
    };
    input.seek(SeekFrom::Start(0)).map_err(io)?;
    while got < magic.len() {
        let n = input.read(&mut magic[got..]).map_err(io)?;
        if n == 0 {
            break;
        }
        got += n;
    }
    if got < magic.len() || magic != *mcap::MAGIC {
        if mcap::MAGIC.starts_with(&magic[..got]) {
            return Err(AuditError::Truncated {
                path: path.into(),
                offset: got as u64,
                message: "the file ends inside the MCAP magic bytes".into(),
            });
        }
        return Err(AuditError::NotMcap { path: path.into() });
    }
    Ok(())
}

/// Reads the file at `path` into memory (for `show`, `replay` and tests; `verify` and `recover`
/// stream instead).
pub fn read_file(path: &Path, mode: Mode) -> Result<McapContents, AuditError> {
    let (mut file, len) = open(path)?;
    read_from(&mut file, len, &path.display().to_string(), mode)
}

/// Reads MCAP bytes; `path` is only used in errors.
pub fn read_bytes(buf: &[u8], path: &str, mode: Mode) -> Result<McapContents, AuditError> {
    read_from(&mut std::io::Cursor::new(buf), buf.len() as u64, path, mode)
}

fn read_from<R: Read + Seek>(
    input: &mut R,
    len: u64,
    path: &str,
    mode: Mode,
) -> Result<McapContents, AuditError> {
    check_magic(input, path)?;
    let mut out = McapContents {
        profile: String::new(),
        library: String::new(),
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        messages: Vec::new(),
        attachments: Vec::new(),
        metadata: Vec::new(),
        chunks: 0,
        ending: Ending::Complete,
        file_len: len,
        data_section_crc_error: None,
    };
    let mut seen_header = false;
    let mut in_summary = false;
    let result = walk(input, len, WalkOptions::FOREIGN, &mut |event| {
        let Event::Record(record, at) = event else {
            if let Event::ChunkEnd { .. } = event {
                out.chunks += 1;
            }
            return Ok(());
        };
        if !seen_header && !matches!(record, Record::Header(_)) {
            return Err(corrupt(path, at, "the first record is not an MCAP header"));
        }
        if in_summary {
            return Ok(());
        }
        absorb(record, at, &mut out, path)?;
        match record {
            Record::Header(_) => seen_header = true,
            Record::DataEnd(_) => in_summary = true,
            _ => {}
        }
        Ok(())
    });
    match result {
        Ok(_) => Ok(out),
        Err(Stop::Visitor(e)) => Err(fill_path(e, path)),
        Err(Stop::Damage(d)) => match mode {
            Mode::Salvage if seen_header => {
                out.ending = Ending::Damaged {
                    offset: d.offset,
                    reason: format!("{}: {}", d.record, d.message),
                };
                Ok(out)
            }
            _ => Err(d.into_error(path)),
        },
    }
}

/// Puts the file name into an I/O error raised inside a walk (which does not know it).
pub fn fill_path(e: AuditError, path: &str) -> AuditError {
    match e {
        AuditError::Io { path: p, message } if p.is_empty() => AuditError::Io {
            path: path.into(),
            message,
        },
        other => other,
    }
}

fn corrupt(path: &str, at: Location, message: &str) -> AuditError {
    AuditError::Corrupt {
        path: path.into(),
        record: format!("record at {at}"),
        message: message.into(),
    }
}

/// Adds one record to `out`.
fn absorb(
    record: &Record<'_>,
    at: Location,
    out: &mut McapContents,
    path: &str,
) -> Result<(), AuditError> {
    let bad = |message: String| AuditError::Corrupt {
        path: path.into(),
        record: format!("record at {at}"),
        message,
    };
    match record {
        Record::Header(h) => {
            out.profile = h.profile.clone();
            out.library = h.library.clone();
        }
        Record::Schema { header, data } => {
            if header.id == 0 {
                return Err(bad("schema with id 0".into()));
            }
            let rec = SchemaRec {
                id: header.id,
                name: header.name.clone(),
                encoding: header.encoding.clone(),
                data: data.to_vec(),
            };
            if let Some(old) = out.schemas.get(&rec.id)
                && (old.name != rec.name || old.data != rec.data || old.encoding != rec.encoding)
            {
                return Err(bad(format!("schema {} redefined differently", rec.id)));
            }
            out.schemas.insert(rec.id, rec);
        }
        Record::Channel(c) => {
            if c.schema_id != 0 && !out.schemas.contains_key(&c.schema_id) {
                return Err(bad(format!(
                    "channel {} ({}) refers to unknown schema {}",
                    c.id, c.topic, c.schema_id
                )));
            }
            let rec = ChannelRec {
                id: c.id,
                schema_id: c.schema_id,
                topic: c.topic.clone(),
                message_encoding: c.message_encoding.clone(),
                metadata: c.metadata.clone(),
            };
            if let Some(old) = out.channels.get(&rec.id)
                && (old.topic != rec.topic || old.schema_id != rec.schema_id)
            {
                return Err(bad(format!("channel {} redefined differently", rec.id)));
            }
            out.channels.insert(rec.id, rec);
        }
        Record::Message { header, data } => {
            if !out.channels.contains_key(&header.channel_id) {
                return Err(bad(format!(
                    "message (log time {} s) on unknown channel {}",
                    ns_as_secs(header.log_time),
                    header.channel_id
                )));
            }
            out.messages.push(MessageRec {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: data.to_vec(),
                location: at,
            });
        }
        Record::Attachment { header, data, .. } => out.attachments.push(AttachmentRec {
            name: header.name.clone(),
            media_type: header.media_type.clone(),
            log_time: header.log_time,
            create_time: header.create_time,
            data: data.to_vec(),
            offset: at.offset,
        }),
        Record::Metadata(m) => out.metadata.push(MetadataRec {
            name: m.name.clone(),
            metadata: m.metadata.clone(),
            offset: at.offset,
        }),
        // Indexes and statistics in the data section carry nothing a reader of the log needs.
        _ => {}
    }
    Ok(())
}
