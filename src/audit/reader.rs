//! Reads MCAP files record by record, knowing where each record is: the byte offset of every
//! top-level record and, for a record inside a chunk, which chunk. `verify`, `recover`, `show` and
//! `replay` share it so their errors can name the bad record.
//!
//! It checks the framing (magic, record lengths), chunk CRCs (decompressing zstd/lz4 itself), the
//! data-section and summary-section CRCs and attachment CRCs. In [`Mode::Strict`] the first
//! problem is an error; in [`Mode::Salvage`] (recovery) reading stops at it and the records
//! before it are returned with the reason.

use super::{AuditError, ns_as_secs};
use mcap::records::{self, Record};
use std::collections::BTreeMap;
use std::path::Path;

const OPCODE_LEN_SIZE: usize = 9;

/// How to treat damage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Any damage, a missing footer included, is an error.
    Strict,
    /// Stop at the first damage and keep what came before.
    Salvage,
    /// Like `Strict`, but a data-section CRC mismatch is left in
    /// [`McapContents::data_section_crc_error`] for the caller (verify checks the records' own
    /// content first, so that it can name the record that was changed).
    StrictDeferDataCrc,
}

/// Where a record is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    /// Byte offset of the top-level record (the chunk, for a record inside one).
    pub offset: u64,
    /// Index (from 0) of the chunk holding the record, if any.
    pub chunk: Option<usize>,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.chunk {
            Some(c) => write!(f, "chunk {c} at byte {}", self.offset),
            None => write!(f, "byte {}", self.offset),
        }
    }
}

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

/// Everything read from one file, in file order.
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
    /// A data-section CRC mismatch (only set in [`Mode::StrictDeferDataCrc`]).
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

/// Reads the file at `path` (whole, into memory).
pub fn read_file(path: &Path, mode: Mode) -> Result<McapContents, AuditError> {
    let bytes = std::fs::read(path).map_err(|e| AuditError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    read_bytes(&bytes, &path.display().to_string(), mode)
}

struct Damage {
    offset: u64,
    truncated: bool,
    record: String,
    message: String,
}

/// Reads MCAP bytes; `path` is only used in errors.
pub fn read_bytes(buf: &[u8], path: &str, mode: Mode) -> Result<McapContents, AuditError> {
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        if mcap::MAGIC.starts_with(buf) {
            return Err(AuditError::Truncated {
                path: path.into(),
                offset: buf.len() as u64,
                message: "the file ends inside the MCAP magic bytes".into(),
            });
        }
        return Err(AuditError::NotMcap { path: path.into() });
    }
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
        file_len: buf.len() as u64,
        data_section_crc_error: None,
    };
    match walk(buf, &mut out) {
        Ok(()) => match (&out.data_section_crc_error, mode) {
            (Some(message), Mode::Strict | Mode::Salvage) => Err(AuditError::Corrupt {
                path: path.into(),
                record: "data end record".into(),
                message: message.clone(),
            }),
            _ => Ok(out),
        },
        Err(d) => match mode {
            Mode::Salvage if out.profile.is_empty() && out.library.is_empty() => {
                Err(damage_error(path, d))
            }
            Mode::Salvage => {
                out.ending = Ending::Damaged {
                    offset: d.offset,
                    reason: format!("{}: {}", d.record, d.message),
                };
                Ok(out)
            }
            Mode::Strict | Mode::StrictDeferDataCrc => Err(damage_error(path, d)),
        },
    }
}

fn damage_error(path: &str, d: Damage) -> AuditError {
    if d.truncated {
        AuditError::Truncated {
            path: path.into(),
            offset: d.offset,
            message: format!("{}: {}", d.record, d.message),
        }
    } else {
        AuditError::Corrupt {
            path: path.into(),
            record: d.record,
            message: d.message,
        }
    }
}

/// Splits `buf` at `pos` into (opcode, body, next position), or says why not.
fn frame(buf: &[u8], pos: usize) -> Result<(u8, &[u8], usize), (bool, String)> {
    if buf.len() - pos < OPCODE_LEN_SIZE {
        return Err((
            true,
            format!(
                "{} bytes left, less than a record header (9 bytes)",
                buf.len() - pos
            ),
        ));
    }
    let opcode = buf[pos];
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&buf[pos + 1..pos + 9]);
    let len = u64::from_le_bytes(len_bytes);
    let available = (buf.len() - pos - OPCODE_LEN_SIZE) as u64;
    if len > available {
        return Err((
            true,
            format!(
                "{} record (opcode 0x{opcode:02x}) claims {len} bytes, {available} remain",
                opcode_name(opcode)
            ),
        ));
    }
    let start = pos + OPCODE_LEN_SIZE;
    let end = start + len as usize;
    Ok((opcode, &buf[start..end], end))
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

fn walk(buf: &[u8], out: &mut McapContents) -> Result<(), Damage> {
    let mut pos = mcap::MAGIC.len();
    let mut seen_header = false;
    let mut data_end_at: Option<usize> = None;
    loop {
        let (opcode, body, next) = frame(buf, pos).map_err(|(truncated, message)| Damage {
            offset: pos as u64,
            truncated,
            record: format!("record at byte {pos}"),
            message: if data_end_at.is_none() && truncated {
                format!("{message}; no data end, summary or footer follows")
            } else {
                message
            },
        })?;
        let here = Location {
            offset: pos as u64,
            chunk: None,
        };
        let bad = |message: String| Damage {
            offset: pos as u64,
            truncated: false,
            record: format!("{} record at byte {pos}", opcode_name(opcode)),
            message,
        };
        if !seen_header && opcode != 0x01 {
            return Err(bad("the first record is not an MCAP header".into()));
        }
        if opcode == 0x02 {
            // Footer: check the summary CRC and the end magic.
            let record = mcap::parse_record(opcode, body).map_err(|e| bad(e.to_string()))?;
            if let Record::Footer(footer) = record
                && footer.summary_crc != 0
            {
                let start = if footer.summary_start != 0 {
                    footer.summary_start as usize
                } else {
                    pos
                };
                // Through the footer's opcode, length, summary_start, summary_offset_start.
                let through = pos + OPCODE_LEN_SIZE + 16;
                if start > through || through > buf.len() {
                    return Err(bad(format!(
                        "summary_start {} is outside the file",
                        footer.summary_start
                    )));
                }
                let calculated = crc32fast::hash(&buf[start..through]);
                if calculated != footer.summary_crc {
                    return Err(bad(format!(
                        "summary section CRC mismatch (stored {:08x}, computed {calculated:08x})",
                        footer.summary_crc
                    )));
                }
            }
            let tail = &buf[next..];
            if tail.len() < mcap::MAGIC.len() {
                return Err(Damage {
                    offset: next as u64,
                    truncated: true,
                    record: format!("end of file at byte {next}"),
                    message: "the end magic is missing".into(),
                });
            }
            if &tail[..mcap::MAGIC.len()] != mcap::MAGIC {
                return Err(Damage {
                    offset: next as u64,
                    truncated: false,
                    record: format!("end of file at byte {next}"),
                    message: "the end magic is wrong".into(),
                });
            }
            if tail.len() > mcap::MAGIC.len() {
                return Err(Damage {
                    offset: (next + mcap::MAGIC.len()) as u64,
                    truncated: false,
                    record: format!("end of file at byte {}", next + mcap::MAGIC.len()),
                    message: format!(
                        "{} bytes follow the end magic",
                        tail.len() - mcap::MAGIC.len()
                    ),
                });
            }
            if data_end_at.is_none() {
                return Err(bad("footer without a data end record".into()));
            }
            return Ok(());
        }
        if data_end_at.is_some() {
            // Summary section: indexes and repeated schemas/channels; nothing new to read.
            pos = next;
            continue;
        }
        match opcode {
            0x0F => {
                let record = mcap::parse_record(opcode, body).map_err(|e| bad(e.to_string()))?;
                if let Record::DataEnd(end) = record
                    && end.data_section_crc != 0
                {
                    let calculated = crc32fast::hash(&buf[..pos]);
                    if calculated != end.data_section_crc {
                        out.data_section_crc_error = Some(format!(
                            "data section CRC mismatch at byte {pos} (stored {:08x}, computed \
                             {calculated:08x}): bytes before it were changed, added or removed",
                            end.data_section_crc
                        ));
                    }
                }
                data_end_at = Some(pos);
            }
            0x06 => {
                let record = mcap::parse_record(opcode, body).map_err(|e| bad(e.to_string()))?;
                let chunk_index = out.chunks;
                let Record::Chunk { header, data } = record else {
                    return Err(bad("not a chunk".into()));
                };
                let name = format!(
                    "chunk {chunk_index} at byte {pos} (log times {}–{} s)",
                    ns_as_secs(header.message_start_time),
                    ns_as_secs(header.message_end_time)
                );
                let chunk_bad = |message: String| Damage {
                    offset: pos as u64,
                    truncated: false,
                    record: name.clone(),
                    message,
                };
                let plain = decompress(&header, &data).map_err(&chunk_bad)?;
                let mut records = Vec::new();
                let mut cpos = 0usize;
                while cpos < plain.len() {
                    let (op, b, n) = frame(&plain, cpos).map_err(|(_, m)| chunk_bad(m))?;
                    records.push((op, b.to_vec()));
                    cpos = n;
                }
                if header.uncompressed_crc != 0 {
                    let calculated = crc32fast::hash(&plain);
                    if calculated != header.uncompressed_crc {
                        let holds = describe_chunk(&records, out);
                        return Err(chunk_bad(format!(
                            "CRC mismatch (stored {:08x}, computed {calculated:08x}); it holds {holds}",
                            header.uncompressed_crc
                        )));
                    }
                }
                let loc = Location {
                    offset: pos as u64,
                    chunk: Some(chunk_index),
                };
                for (op, b) in &records {
                    absorb(*op, b, loc, out).map_err(&chunk_bad)?;
                }
                out.chunks += 1;
            }
            0x01 => {
                let record = mcap::parse_record(opcode, body).map_err(|e| bad(e.to_string()))?;
                if let Record::Header(h) = record {
                    out.profile = h.profile;
                    out.library = h.library;
                }
                seen_header = true;
            }
            _ => absorb(opcode, body, here, out).map_err(bad)?,
        }
        pos = next;
    }
}

/// What a chunk's records are, for naming a damaged chunk: its decisions (sequence numbers read
/// from the damaged bytes, so only a hint) and message counts.
fn describe_chunk(records: &[(u8, Vec<u8>)], out: &McapContents) -> String {
    let mut messages = 0;
    let mut decisions = Vec::new();
    for (op, body) in records {
        if let Ok(Record::Message { header, data }) = mcap::parse_record(*op, body) {
            messages += 1;
            if out
                .channels
                .get(&header.channel_id)
                .is_some_and(|c| c.topic == super::TOPIC_DECISION)
            {
                match crate::msgs::from_cdr::<crate::msgs::Decision>(&data) {
                    Ok(d) => decisions.push(format!(
                        "decision sequence {} (log time {} s)",
                        d.sequence,
                        ns_as_secs(header.log_time)
                    )),
                    Err(_) => decisions.push(format!(
                        "an undecodable decision (log time {} s)",
                        ns_as_secs(header.log_time)
                    )),
                }
            }
        }
    }
    if decisions.is_empty() {
        format!("{messages} messages, no decision")
    } else {
        format!("{messages} messages, {}", decisions.join(", "))
    }
}

fn decompress(header: &records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    let size = usize::try_from(header.uncompressed_size).map_err(|_| {
        format!(
            "uncompressed size {} is too large",
            header.uncompressed_size
        )
    })?;
    let plain = match header.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}"))?,
        "lz4" => {
            let mut decoder = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            let mut plain = Vec::with_capacity(size);
            std::io::Read::read_to_end(&mut decoder, &mut plain)
                .map_err(|e| format!("lz4: {e}"))?;
            plain
        }
        other => return Err(format!("unsupported chunk compression `{other}`")),
    };
    if plain.len() != size {
        return Err(format!(
            "decompressed to {} bytes, the header says {size}",
            plain.len()
        ));
    }
    Ok(plain)
}

/// Adds one schema/channel/message/attachment/metadata record to `out`.
fn absorb(opcode: u8, body: &[u8], loc: Location, out: &mut McapContents) -> Result<(), String> {
    let record = mcap::parse_record(opcode, body).map_err(|e| e.to_string())?;
    match record {
        Record::Schema { header, data } => {
            if header.id == 0 {
                return Err("schema with id 0".into());
            }
            let rec = SchemaRec {
                id: header.id,
                name: header.name,
                encoding: header.encoding,
                data: data.into_owned(),
            };
            if let Some(old) = out.schemas.get(&rec.id)
                && (old.name != rec.name || old.data != rec.data || old.encoding != rec.encoding)
            {
                return Err(format!("schema {} redefined differently", rec.id));
            }
            out.schemas.insert(rec.id, rec);
        }
        Record::Channel(c) => {
            if c.schema_id != 0 && !out.schemas.contains_key(&c.schema_id) {
                return Err(format!(
                    "channel {} ({}) refers to unknown schema {}",
                    c.id, c.topic, c.schema_id
                ));
            }
            let rec = ChannelRec {
                id: c.id,
                schema_id: c.schema_id,
                topic: c.topic,
                message_encoding: c.message_encoding,
                metadata: c.metadata,
            };
            if let Some(old) = out.channels.get(&rec.id)
                && (old.topic != rec.topic || old.schema_id != rec.schema_id)
            {
                return Err(format!("channel {} redefined differently", rec.id));
            }
            out.channels.insert(rec.id, rec);
        }
        Record::Message { header, data } => {
            if !out.channels.contains_key(&header.channel_id) {
                return Err(format!(
                    "message (log time {} s) on unknown channel {}",
                    ns_as_secs(header.log_time),
                    header.channel_id
                ));
            }
            out.messages.push(MessageRec {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: data.into_owned(),
                location: loc,
            });
        }
        Record::Attachment { header, data, .. } => {
            out.attachments.push(AttachmentRec {
                name: header.name,
                media_type: header.media_type,
                log_time: header.log_time,
                create_time: header.create_time,
                data: data.into_owned(),
                offset: loc.offset,
            });
        }
        Record::Metadata(m) => out.metadata.push(MetadataRec {
            name: m.name,
            metadata: m.metadata,
            offset: loc.offset,
        }),
        // Indexes and statistics in the data section carry nothing the log needs.
        _ => {}
    }
    Ok(())
}
