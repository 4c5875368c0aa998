//! `faultmargin audit recover`: a killed writer's file (no summary or footer, a torn last record)
//! or a damaged one (flipped bits, a cut) → a valid, indexed MCAP with every record the record
//! chain still vouches for, in the same order, with the same channels, sequences, times, metadata
//! and scene attachment.
//!
//! It streams: records are held one chain group at a time (bounded by
//! [`super::chain::LINK_EVERY_BYTES`]) and written out when the group's link record checks. At
//! damage it resynchronises: at the next record when the damaged one's framing is intact (a
//! chunk whose CRC fails), else at the next byte where a plausible record starts (a chunk whose
//! CRC checks, a faultmargin metadata record); the group the damage hit is dropped, and the
//! chain resumes at the next link record that survived, which the output declares in a
//! [`METADATA_GAP`] record. A group whose records do not hash to their link (altered, or its
//! link record damaged) is dropped the same way, so a forgery is never re-indexed into a log
//! that verifies as clean. The output ends in the writer's end record when the input was whole,
//! else in a [`METADATA_RECOVERY`] record saying what was lost. It never invents a record the
//! chain did not vouch for, it refuses an input whose preamble (header, channels, run
//! metadata, scene) is damaged, and it returns `Ok` only when its output passes `verify`.

use super::chain::{Chain, LINK_EVERY_BYTES, channel_binding, parse_digest};
use super::reader::{
    Event, MAX_RECORD_BYTES, Stop, WalkOptions, check_magic, fill_path, open, plausible_record,
    walk,
};
use super::sink::{DEFAULT_CHUNK_BYTES, StreamWriter, spill_dir};
use super::{
    AuditError, Compression, LOG_FORMAT_VERSION, METADATA_END, METADATA_GAP, METADATA_LINK,
    METADATA_RECOVERY, METADATA_RUN, TOPIC_DECISION, TOPIC_INPUT, hex,
};
use crate::msgs::{Decision, from_cdr, sha256};
use mcap::records::Record;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// What recovery kept and dropped.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecoverReport {
    pub messages: usize,
    pub decisions: usize,
    pub attachments: usize,
    pub metadata: usize,
    /// Bytes of the input after the last record kept (0 for an intact file).
    pub dropped_bytes: u64,
    /// Why the input did not end in its writer's end record, for a damaged or cut input.
    pub stopped: Option<String>,
    /// Each stretch skipped, where and why.
    pub skipped: Vec<String>,
    /// Gaps declared in the output (places where the chain resumes after lost records).
    pub gaps: usize,
}

/// A group cannot hold more than this before it is given up (a writer links every
/// [`LINK_EVERY_BYTES`]): bounds recovery's memory on any input.
const GROUP_BYTES_MAX: u64 = 4 * LINK_EVERY_BYTES + MAX_RECORD_BYTES as u64;

enum Item {
    Message {
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: Vec<u8>,
    },
    Metadata(String, BTreeMap<String, String>),
    Attachment(mcap::records::AttachmentHeader, Vec<u8>),
}

struct InChannel {
    topic: String,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
    schema_id: u16,
    binding: [u8; 32],
}

/// The chain position after a link: link value and number, decisions so far, last decision.
#[derive(Clone, Copy)]
struct Point {
    link: [u8; 32],
    number: u64,
    decisions: u64,
    last_decision: [u8; 32],
}

fn point_of(map: &BTreeMap<String, String>, number_key: &str) -> Option<Point> {
    Some(Point {
        link: parse_digest(map.get("sha256").or_else(|| map.get("chain_sha256"))?)?,
        number: map.get(number_key)?.parse().ok()?,
        decisions: map.get("decisions")?.parse().ok()?,
        last_decision: parse_digest(map.get("last_decision_sha256")?)?,
    })
}

fn point_map(p: &Point) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("link".to_string(), p.number.to_string()),
        ("sha256".to_string(), hex(&p.link)),
        ("decisions".to_string(), p.decisions.to_string()),
        ("last_decision_sha256".to_string(), hex(&p.last_decision)),
    ])
}

struct Salvager<'o> {
    out_path: &'o str,
    compression: Compression,
    out: Option<StreamWriter>,
    header: Option<(String, String)>,
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    channels: BTreeMap<u16, InChannel>,
    out_channels: BTreeMap<u16, u16>,
    chain: Chain,
    /// Whether `chain` continues from a trusted point (false after damage, until a link).
    anchored: bool,
    group: Vec<Item>,
    group_bytes: u64,
    /// Why the open group cannot be trusted, if something in it was lost.
    group_broken: Option<String>,
    /// The last point written to the output.
    last: Option<Point>,
    /// Records dropped since the last group written, and the stored link the chain resumed
    /// at: written as a gap record before the next group that verifies.
    pending_gap: Option<(String, Point)>,
    in_summary: bool,
    end_written: bool,
    report: RecoverReport,
    /// Offset just past the last record whose group was written.
    kept_through: u64,
    /// Where the input's data section ends, once reached: bytes after it are not dropped.
    data_end: Option<u64>,
    end_seen: bool,
    preamble_done: bool,
    /// Decisions (next sequence) and the last decision's digest as of the open group's end,
    /// from the decisions read (the link records' copies of these are not in the chain).
    decision_point: (u64, [u8; 32]),
    /// Inputs read in groups written out.
    inputs_written: u64,
    inputs_in_group: u64,
}

impl Salvager<'_> {
    fn werr(&self, e: impl std::fmt::Display) -> AuditError {
        AuditError::Write {
            path: self.out_path.into(),
            message: e.to_string(),
        }
    }

    fn refuse_preamble(&self, why: &str) -> AuditError {
        AuditError::Corrupt {
            path: String::new(),
            record: "preamble (header, channels, run metadata, scene)".into(),
            message: format!(
                "{why}; without it no record after can be verified, so nothing is recovered"
            ),
        }
    }

    /// Something in the open group was lost.
    fn damage(&mut self, why: String) {
        if self.group_broken.is_none() {
            self.group_broken = Some(why);
        }
    }

    fn event(&mut self, event: Event<'_>) -> Result<(), AuditError> {
        let Event::Record(record, at) = event else {
            return Ok(());
        };
        if let Record::DataEnd(_) = record {
            self.in_summary = true;
            self.data_end.get_or_insert(at.offset);
        }
        if self.in_summary || self.end_written {
            return Ok(());
        }
        let end_of_record = at.offset + if at.chunk.is_some() { 0 } else { at.length };
        match record {
            Record::Header(h) => {
                self.header = Some((h.profile.clone(), h.library.clone()));
                self.chain.header(&h.profile, &h.library);
            }
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    (header.name.clone(), header.encoding.clone(), data.to_vec()),
                );
            }
            Record::Channel(ch) => {
                let schema = self.schemas.get(&ch.schema_id);
                let binding = channel_binding(
                    &ch.topic,
                    &ch.message_encoding,
                    &ch.metadata,
                    schema.map(|(n, e, d)| (n.as_str(), e.as_str(), d.as_slice())),
                );
                self.channels.insert(
                    ch.id,
                    InChannel {
                        topic: ch.topic.clone(),
                        message_encoding: ch.message_encoding.clone(),
                        metadata: ch.metadata.clone(),
                        schema_id: ch.schema_id,
                        binding,
                    },
                );
            }
            Record::Message { header, data } => {
                let Some(ch) = self.channels.get(&header.channel_id) else {
                    self.damage(format!(
                        "a message at {at} on channel {}, whose definition was lost",
                        header.channel_id
                    ));
                    return Ok(());
                };
                self.chain.message(
                    &ch.binding,
                    header.sequence,
                    header.log_time,
                    header.publish_time,
                    data,
                );
                if ch.topic == TOPIC_DECISION {
                    match from_cdr::<Decision>(data) {
                        Ok(d) => self.decision_point = (d.sequence + 1, sha256(data)),
                        Err(e) => self.damage(format!("a decision at {at} does not decode: {e}")),
                    }
                } else if ch.topic == TOPIC_INPUT {
                    self.inputs_in_group += 1;
                }
                self.push(
                    Item::Message {
                        channel_id: header.channel_id,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.to_vec(),
                    },
                    data.len() as u64,
                );
            }
            Record::Attachment { header, data, .. } => {
                self.chain.attachment_record(header, data);
                self.push(
                    Item::Attachment(header.clone(), data.to_vec()),
                    data.len() as u64,
                );
            }
            Record::Metadata(m) => match m.name.as_str() {
                METADATA_LINK | METADATA_GAP => {
                    let Some(stored) = point_of(&m.metadata, "link") else {
                        self.damage(format!("the link record at {at} does not parse"));
                        return Ok(());
                    };
                    let kind = if m.name == METADATA_GAP {
                        LinkKind::Gap
                    } else {
                        LinkKind::Link
                    };
                    self.link(stored, kind, at.offset)?;
                    self.kept_through = end_of_record;
                }
                METADATA_END => {
                    self.end_seen = true;
                    let Some(stored) = point_of(&m.metadata, "links") else {
                        self.damage(format!("the end record at {at} does not parse"));
                        return Ok(());
                    };
                    // The end record's counts are not in the chain: copy it only if they are
                    // what the log holds.
                    let (decisions, last) = self.decision_point;
                    let counts_hold = m.metadata.get("decisions") == Some(&decisions.to_string())
                        && m.metadata.get("last_decision_sha256") == Some(&hex(&last))
                        && m.metadata.get("inputs")
                            == Some(&(self.inputs_written + self.inputs_in_group).to_string());
                    if !counts_hold {
                        self.report.skipped.push(format!(
                            "the end record at {at} has wrong counts: not copied"
                        ));
                    }
                    let whole = self.report.gaps == 0
                        && self.pending_gap.is_none()
                        && self.group_broken.is_none()
                        && self.anchored
                        && counts_hold;
                    let kind = if whole {
                        LinkKind::EndWhole
                    } else {
                        LinkKind::EndAfterGaps
                    };
                    if self.link(stored, kind, at.offset)? && whole {
                        self.write_metadata(&m.name, m.metadata.clone())?;
                        self.end_written = true;
                    }
                    self.kept_through = end_of_record;
                }
                METADATA_RUN => {
                    let version = m.metadata.get("log_format_version").map(String::as_str);
                    if version != Some(LOG_FORMAT_VERSION) {
                        return Err(AuditError::Corrupt {
                            path: String::new(),
                            record: format!("metadata record `{METADATA_RUN}` at {at}"),
                            message: format!(
                                "log format version {}: recover reads format {LOG_FORMAT_VERSION} \
                                 (a record chain over every record)",
                                version.unwrap_or("absent")
                            ),
                        });
                    }
                    // A file that continues a previous one of its run counts its decisions
                    // from where that one ended (see `super::folder`).
                    let continued = (
                        m.metadata.get(super::folder::KEY_CONTINUES_DECISIONS),
                        m.metadata.get(super::folder::KEY_CONTINUES_LAST_DECISION),
                    );
                    if let (Some(n), Some(last)) = continued
                        && let (Ok(n), Some(last)) = (n.parse::<u64>(), parse_digest(last))
                    {
                        self.decision_point = (n, last);
                    }
                    self.chain.metadata(&m.name, &m.metadata);
                    self.push(Item::Metadata(m.name.clone(), m.metadata.clone()), 0);
                }
                _ => {
                    self.chain.metadata(&m.name, &m.metadata);
                    self.push(Item::Metadata(m.name.clone(), m.metadata.clone()), 0);
                }
            },
            _ => {}
        }
        Ok(())
    }

    fn push(&mut self, item: Item, bytes: u64) {
        self.group_bytes += bytes;
        if self.group_bytes > GROUP_BYTES_MAX {
            self.damage(format!(
                "more than {GROUP_BYTES_MAX} bytes of records without a link record"
            ));
            self.group.clear();
            return;
        }
        if self.group_broken.is_none() {
            self.group.push(item);
        }
    }

    /// A link, gap or end record: writes out the group it closes if the group hashes to it,
    /// else drops the group and resumes the chain at the stored link. Returns whether the group
    /// was kept.
    fn link(&mut self, stored: Point, kind: LinkKind, offset: u64) -> Result<bool, AuditError> {
        let records = self.chain.open_records();
        let inputs = std::mem::take(&mut self.inputs_in_group);
        let (computed, number) = self.chain.close();
        let verified = self.anchored
            && kind != LinkKind::Gap
            && self.group_broken.is_none()
            && computed == stored.link
            && number == stored.number;
        if !self.preamble_done {
            if !verified {
                let why = self.group_broken.clone().unwrap_or_else(|| {
                    format!("its records do not hash to link 1 (stored at byte {offset})")
                });
                return Err(self.refuse_preamble(&why));
            }
            self.open_output()?;
            self.preamble_done = true;
        }
        if verified {
            if let Some((gap, resume)) = self.pending_gap.take() {
                let mut map = point_map(&resume);
                map.insert("skipped".into(), gap);
                self.write_metadata(METADATA_GAP, map)?;
                self.report.gaps += 1;
            }
            self.write_group()?;
            self.inputs_written += inputs;
            // The link's digest vouches for the group; its decision fields are derived from the
            // group, so they are written as read from it (a damaged copy is not carried over).
            let point = Point {
                decisions: self.decision_point.0,
                last_decision: self.decision_point.1,
                ..stored
            };
            match kind {
                LinkKind::EndWhole => {}
                _ => self.write_metadata(METADATA_LINK, point_map(&point))?,
            }
            self.last = Some(point);
        } else {
            let why = self.group_broken.take().unwrap_or_else(|| {
                if kind == LinkKind::Gap {
                    "the input declares a gap here".into()
                } else if !self.anchored {
                    "the chain before them was lost".into()
                } else {
                    format!(
                        "they do not hash to link {} stored at byte {offset}",
                        stored.number
                    )
                }
            });
            let lost =
                format!("{records} record(s) before the record at byte {offset} dropped: {why}");
            self.report.skipped.push(lost.clone());
            let text = match self.pending_gap.take() {
                Some((earlier, _)) => format!("{earlier}; {lost}"),
                None => lost,
            };
            self.pending_gap = Some((text, stored));
            self.group.clear();
            self.decision_point = (stored.decisions, stored.last_decision);
        }
        self.chain = Chain::resumed(stored.link, stored.number);
        self.anchored = true;
        self.group_broken = None;
        self.group_bytes = 0;
        Ok(verified)
    }

    fn open_output(&mut self) -> Result<(), AuditError> {
        let (profile, library) = self.header.clone().unwrap_or_default();
        let file = File::create(self.out_path).map_err(|e| AuditError::Io {
            path: self.out_path.into(),
            message: e.to_string(),
        })?;
        let w = StreamWriter::create(
            file,
            &spill_dir(Path::new(self.out_path)),
            &profile,
            &library,
            self.compression,
            DEFAULT_CHUNK_BYTES,
        )
        .map_err(|e| self.werr(e))?;
        self.out = Some(w);
        Ok(())
    }

    fn writer(&mut self) -> Result<&mut StreamWriter, AuditError> {
        let path = self.out_path;
        self.out.as_mut().ok_or_else(|| AuditError::Write {
            path: path.into(),
            message: "the output is not open".into(),
        })
    }

    fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), AuditError> {
        let written = self.writer()?.write_metadata(name, &metadata);
        written.map_err(|e| self.werr(e))?;
        self.report.metadata += 1;
        Ok(())
    }

    fn write_group(&mut self) -> Result<(), AuditError> {
        for item in std::mem::take(&mut self.group) {
            match item {
                Item::Metadata(name, map) => self.write_metadata(&name, map)?,
                Item::Attachment(header, data) => {
                    let written = self.writer()?.attach(
                        header.log_time,
                        header.create_time,
                        &header.name,
                        &header.media_type,
                        &data,
                    );
                    written.map_err(|e| self.werr(e))?;
                    self.report.attachments += 1;
                }
                Item::Message {
                    channel_id,
                    sequence,
                    log_time,
                    publish_time,
                    data,
                } => {
                    let id = self.out_channel(channel_id)?;
                    let written =
                        self.writer()?
                            .write_message(id, sequence, log_time, publish_time, &data);
                    written.map_err(|e| self.werr(e))?;
                    self.report.messages += 1;
                    if self.channels[&channel_id].topic == TOPIC_DECISION {
                        self.report.decisions += 1;
                    }
                }
            }
        }
        Ok(())
    }

    /// The output's id for an input channel, adding it (and its schema) on first use.
    fn out_channel(&mut self, input_id: u16) -> Result<u16, AuditError> {
        if let Some(id) = self.out_channels.get(&input_id) {
            return Ok(*id);
        }
        let ch = &self.channels[&input_id];
        let (topic, encoding, metadata, schema_id) = (
            ch.topic.clone(),
            ch.message_encoding.clone(),
            ch.metadata.clone(),
            ch.schema_id,
        );
        let schema = self.schemas.get(&schema_id).cloned();
        let w = self.writer()?;
        let out_schema = match &schema {
            Some((name, enc, data)) => w.add_schema(name, enc, data),
            None => 0,
        };
        let id = w.add_channel(out_schema, &topic, &encoding, &metadata);
        self.out_channels.insert(input_id, id);
        Ok(id)
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum LinkKind {
    Link,
    Gap,
    /// The writer's end record in an input read whole: copied as it is.
    EndWhole,
    /// The end record after damage: its link is kept as a link record.
    EndAfterGaps,
}

/// Recovers `input` into `output` (which must differ from it). Returns `Ok` only when the
/// output verifies.
pub fn recover_file(
    input: &Path,
    output: &Path,
    compression: Compression,
) -> Result<RecoverReport, AuditError> {
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let in_s = input.display().to_string();
    let out_s = output.display().to_string();
    if same {
        return Err(AuditError::Write {
            path: out_s,
            message: "the output must not be the input".into(),
        });
    }
    let (mut file, len) = open(input)?;
    check_magic(&mut file, &in_s)?;
    let mut s = Salvager {
        out_path: &out_s,
        compression,
        out: None,
        header: None,
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        out_channels: BTreeMap::new(),
        chain: Chain::new(),
        anchored: true,
        group: Vec::new(),
        group_bytes: 0,
        group_broken: None,
        last: None,
        pending_gap: None,
        in_summary: false,
        end_written: false,
        report: RecoverReport {
            messages: 0,
            decisions: 0,
            attachments: 0,
            metadata: 0,
            dropped_bytes: 0,
            stopped: None,
            skipped: Vec::new(),
            gaps: 0,
        },
        kept_through: 0,
        data_end: None,
        end_seen: false,
        preamble_done: false,
        decision_point: (0, [0; 32]),
        inputs_written: 0,
        inputs_in_group: 0,
    };
    let result = salvage(&mut s, &mut file, len, &in_s);
    let finished = result.and_then(|ending| finish(&mut s, ending, input));
    if let Err(e) = finished {
        drop(s.out.take());
        if s.preamble_done {
            let _ = std::fs::remove_file(output);
        }
        return Err(match fill_path(e, &in_s) {
            AuditError::Corrupt {
                path,
                record,
                message,
            } if path.is_empty() => AuditError::Corrupt {
                path: in_s.clone(),
                record,
                message,
            },
            other => other,
        });
    }
    // The output is only handed back when it verifies.
    if let Err(e) = super::verify::verify_file(output) {
        let _ = std::fs::remove_file(output);
        return Err(AuditError::Corrupt {
            path: in_s,
            record: "recovered log".into(),
            message: format!("the recovered log failed verify (removed): {e}"),
        });
    }
    Ok(s.report)
}

/// Walks the input, resynchronising after each damage; returns how the input ended: `None`
/// when it was read to its footer, else why reading stopped for good.
fn salvage(
    s: &mut Salvager<'_>,
    file: &mut File,
    len: u64,
    path: &str,
) -> Result<Option<String>, AuditError> {
    let mut options = WalkOptions::OURS;
    loop {
        let walked = walk(file, len, options, &mut |event| s.event(event));
        let damage = match walked {
            Ok(_) => return Ok(None),
            Err(Stop::Visitor(e)) => return Err(fill_path(e, path)),
            Err(Stop::Damage(d)) => d,
        };
        if s.end_written {
            // Damage after the end record (summary, footer) costs nothing: the output gets its own.
            return Ok(None);
        }
        let why = format!("{}: {}", damage.record, damage.message);
        if s.in_summary || damage.message.starts_with("data section CRC mismatch") {
            // Every data record was read; what follows is the summary, which the output gets
            // afresh. A data-section CRC that fails after damage elsewhere is that damage.
            s.data_end = Some(damage.offset);
            return Ok(Some(why));
        }
        s.damage(why.clone());
        let resume = match damage.next {
            Some(next) if next < len => Some(next),
            Some(_) => None,
            None => next_plausible(file, damage.offset + 1, len).map_err(|e| fill_path(e, path))?,
        };
        match resume {
            Some(at) => {
                s.report.skipped.push(format!(
                    "damage at byte {}: {why}; reading again at byte {at}",
                    damage.offset
                ));
                s.anchored = false;
                options = WalkOptions {
                    require_crcs: true,
                    start: Some(at),
                };
            }
            None => return Ok(Some(why)),
        }
    }
}

/// The first offset at or after `from` where a plausible record starts. The crate's
/// `LinearReader` stops for good at its first error and cannot find the next record, so the
/// scan is ours; each candidate is checked by parsing it (and a chunk by its CRC).
fn next_plausible(file: &mut File, from: u64, len: u64) -> Result<Option<u64>, AuditError> {
    const BLOCK: usize = 1 << 20;
    let io = |e: std::io::Error| AuditError::Io {
        path: String::new(),
        message: e.to_string(),
    };
    // A damaged stretch crafted to hold a plausible record header at every byte would otherwise
    // make the scan read up to MAX_RECORD_BYTES per byte: the candidates' bodies are budgeted.
    const CANDIDATE_BYTES_BUDGET: u64 = 64 * MAX_RECORD_BYTES as u64;
    let mut candidate_bytes: u64 = 0;
    let mut block = vec![0u8; BLOCK + 9];
    let mut base = from;
    while base + 9 <= len {
        file.seek(SeekFrom::Start(base)).map_err(io)?;
        let want = ((len - base) as usize).min(block.len());
        file.read_exact(&mut block[..want]).map_err(io)?;
        let scan_to = want.saturating_sub(8).min(BLOCK);
        for i in 0..scan_to {
            let opcode = block[i];
            if !matches!(opcode, 0x06 | 0x09 | 0x0C | 0x0F) {
                continue;
            }
            let mut len_bytes = [0u8; 8];
            len_bytes.copy_from_slice(&block[i + 1..i + 9]);
            let body_len = u64::from_le_bytes(len_bytes);
            let at = base + i as u64;
            if body_len > MAX_RECORD_BYTES as u64 || at + 9 + body_len > len {
                continue;
            }
            candidate_bytes += body_len;
            if candidate_bytes > CANDIDATE_BYTES_BUDGET {
                return Err(AuditError::Io {
                    path: String::new(),
                    message: format!(
                        "resynchronising after byte {from}: {candidate_bytes} bytes of candidate \
                         records checked without finding an intact one (budget \
                         {CANDIDATE_BYTES_BUDGET}); the rest of the file is not salvageable"
                    ),
                });
            }
            let mut body = vec![0u8; body_len as usize];
            file.seek(SeekFrom::Start(at + 9)).map_err(io)?;
            file.read_exact(&mut body).map_err(io)?;
            if plausible_record(opcode, &body) {
                return Ok(Some(at));
            }
        }
        base += scan_to.max(1) as u64;
    }
    Ok(None)
}

/// Closes the output: the end record was copied, or a recovery record says what was lost.
fn finish(s: &mut Salvager<'_>, ending: Option<String>, input: &Path) -> Result<(), AuditError> {
    if !s.preamble_done {
        return Err(s.refuse_preamble(
            "the file ends before the preamble's link record (the writer was killed while \
             creating the log)",
        ));
    }
    let input_len = std::fs::metadata(input).map(|m| m.len()).unwrap_or(0);
    if !s.end_written {
        let Some(last) = s.last else {
            return Err(s.refuse_preamble("no link was verified"));
        };
        let mut ending_text = match (&ending, s.data_end, s.end_seen) {
            (_, Some(_), true) => "the input was read to the end of its data section; its end \
                                   record is not kept because records before it were lost"
                .to_string(),
            (_, Some(_), false) => {
                "the input was read to the end of its data section, which has no end record"
                    .to_string()
            }
            (Some(why), None, _) => format!("the input stops being readable: {why}"),
            (None, None, _) => "the input ends without its data end record".to_string(),
        };
        let unlinked = s.chain.open_records();
        if unlinked > 0 {
            ending_text.push_str(&format!(
                "; {unlinked} record(s) after the last link dropped (no link vouches for them)"
            ));
            s.report.skipped.push(format!(
                "{unlinked} record(s) after the last link record dropped"
            ));
        }
        if let Some((gap, _)) = s.pending_gap.take() {
            ending_text.push_str(&format!("; {gap}"));
        }
        let mut map = point_map(&last);
        map.insert("gaps".into(), s.report.gaps.to_string());
        map.insert(
            "source".into(),
            input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        map.insert("ending".into(), ending_text.clone());
        s.write_metadata(METADATA_RECOVERY, map)?;
        s.report.stopped = Some(ending_text);
    }
    s.report.dropped_bytes = s
        .data_end
        .unwrap_or(input_len)
        .saturating_sub(s.kept_through.max(1));
    let w = s
        .out
        .take()
        .ok_or_else(|| s.werr("the output is not open"))?;
    let file = w.finish().map_err(|e| s.werr(e))?;
    file.sync_data()
        .map_err(|e| s.werr(format!("fdatasync: {e}")))?;
    Ok(())
}
/// What [`recover_run_folder`] did to one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecoveredFile {
    /// The file, now recovered in place.
    pub file: String,
    /// Where the file as the killed writer left it was kept.
    pub kept_as: String,
    pub report: RecoverReport,
}

/// Recovers, in place, each file of a run folder ([`super::folder`]) that its writer did not
/// finish (only the last, after a crash): the salvaged log takes the file's name, the original
/// is kept beside it as `NAME.crashed` (not a `.mcap`, so the folder reads as the recovered
/// run). Files that verify are left alone.
pub fn recover_run_folder(
    folder: &Path,
    compression: Compression,
) -> Result<Vec<RecoveredFile>, AuditError> {
    let mut done = Vec::new();
    for file in super::folder::run_files(folder)? {
        if super::verify::verify_file(&file).is_ok() {
            continue;
        }
        let mut staged = file.clone().into_os_string();
        staged.push(".recovering");
        let staged = std::path::PathBuf::from(staged);
        let mut kept = file.clone().into_os_string();
        kept.push(".crashed");
        let kept = std::path::PathBuf::from(kept);
        let report = recover_file(&file, &staged, compression)?;
        let io = |p: &Path, e: std::io::Error| AuditError::Io {
            path: p.display().to_string(),
            message: e.to_string(),
        };
        std::fs::rename(&file, &kept).map_err(|e| io(&file, e))?;
        std::fs::rename(&staged, &file).map_err(|e| io(&file, e))?;
        done.push(RecoveredFile {
            file: file.display().to_string(),
            kept_as: kept.display().to_string(),
            report,
        });
    }
    Ok(done)
}
