//! `faultmargin audit recover`: a killed writer's file (complete chunks, then a torn one, no
//! summary or footer) → a valid, indexed MCAP with every complete record, in the same order,
//! with the same channels, sequences, times, metadata and attachments.
//!
//! It never invents records: a log recovered from a crash has no end record, which `verify`
//! reports as such. Recovering an intact file copies it (its end record included).

use super::reader::{Ending, Mode, read_file};
use super::{AuditError, Compression};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// What recovery kept and dropped.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecoverReport {
    pub messages: usize,
    pub decisions: usize,
    pub attachments: usize,
    pub metadata: usize,
    /// Bytes of the input after the last complete record (0 for an intact file).
    pub dropped_bytes: u64,
    /// Why reading stopped, for a damaged input.
    pub stopped: Option<String>,
}

/// Recovers `input` into `output` (which must differ from it).
pub fn recover_file(
    input: &Path,
    output: &Path,
    compression: Compression,
) -> Result<RecoverReport, AuditError> {
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let out_s = output.display().to_string();
    if same {
        return Err(AuditError::Write {
            path: out_s,
            message: "the output must not be the input".into(),
        });
    }
    let c = read_file(input, Mode::Salvage)?;
    let werr = |e: mcap::McapError| AuditError::Write {
        path: out_s.clone(),
        message: e.to_string(),
    };
    let file = File::create(output).map_err(|e| AuditError::Io {
        path: out_s.clone(),
        message: e.to_string(),
    })?;
    let sync = file.try_clone().map_err(|e| AuditError::Io {
        path: out_s.clone(),
        message: e.to_string(),
    })?;
    let compression = match compression {
        Compression::None => None,
        Compression::Zstd => Some(mcap::Compression::Zstd),
        Compression::Lz4 => Some(mcap::Compression::Lz4),
    };
    let mut w = mcap::WriteOptions::new()
        .profile(c.profile.clone())
        .library(c.library.clone())
        .compression(compression)
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(werr)?;
    let mut channel_ids: BTreeMap<u16, u16> = BTreeMap::new();
    for ch in c.channels.values() {
        let schema_id = match c.schema_of(ch) {
            Some(s) => w.add_schema(&s.name, &s.encoding, &s.data).map_err(werr)?,
            None => 0,
        };
        let id = w
            .add_channel(schema_id, &ch.topic, &ch.message_encoding, &ch.metadata)
            .map_err(werr)?;
        channel_ids.insert(ch.id, id);
    }
    // Metadata and attachments before the messages they precede; the end record (written after
    // the last message) after them.
    let mut records: Vec<(u64, usize, Item)> = Vec::new();
    for (i, m) in c.metadata.iter().enumerate() {
        records.push((m.offset, 0, Item::Metadata(i)));
    }
    for (i, a) in c.attachments.iter().enumerate() {
        records.push((a.offset, 0, Item::Attachment(i)));
    }
    for (i, m) in c.messages.iter().enumerate() {
        records.push((m.location.offset, i + 1, Item::Message(i)));
    }
    records.sort_by_key(|&(offset, order, _)| (offset, order));
    let mut decisions = 0;
    for (_, _, item) in records {
        match item {
            Item::Metadata(i) => {
                let m = &c.metadata[i];
                w.write_metadata(&mcap::records::Metadata {
                    name: m.name.clone(),
                    metadata: m.metadata.clone(),
                })
                .map_err(werr)?;
            }
            Item::Attachment(i) => {
                let a = &c.attachments[i];
                w.attach(&mcap::Attachment {
                    log_time: a.log_time,
                    create_time: a.create_time,
                    name: a.name.clone(),
                    media_type: a.media_type.clone(),
                    data: std::borrow::Cow::Borrowed(&a.data),
                })
                .map_err(werr)?;
            }
            Item::Message(i) => {
                let m = &c.messages[i];
                if c.channels[&m.channel_id].topic == super::TOPIC_DECISION {
                    decisions += 1;
                }
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel_ids[&m.channel_id],
                        sequence: m.sequence,
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                    },
                    &m.data,
                )
                .map_err(werr)?;
            }
        }
    }
    w.finish().map_err(werr)?;
    let mut inner = w.into_inner();
    std::io::Write::flush(&mut inner).map_err(|e| AuditError::Io {
        path: out_s.clone(),
        message: e.to_string(),
    })?;
    sync.sync_data().map_err(|e| AuditError::Io {
        path: out_s.clone(),
        message: e.to_string(),
    })?;
    let (dropped_bytes, stopped) = match &c.ending {
        Ending::Complete => (0, None),
        Ending::Damaged { offset, reason } => (c.file_len - offset, Some(reason.clone())),
    };
    Ok(RecoverReport {
        messages: c.messages.len(),
        decisions,
        attachments: c.attachments.len(),
        metadata: c.metadata.len(),
        dropped_bytes,
        stopped,
    })
}

enum Item {
    Metadata(usize),
    Attachment(usize),
    Message(usize),
}
