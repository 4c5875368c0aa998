//! Shared helpers of the audit-log harnesses: a genuine log, the log's content as a list of
//! records a forger can edit and write back (with every CRC, index and summary recomputed by
//! the `mcap` crate's writer), where each chunk is and which decisions it holds, and a seeded
//! random source.
#![allow(dead_code)]

use faultmargin::advisor::{Advisor, AdvisorSettings};
use faultmargin::audit::reader::{Event, WalkOptions, walk};
use faultmargin::audit::{
    AuditOptions, AuditWriter, Compression, FsyncPolicy, RunInfo, TOPIC_DECISION,
    bench::synthetic_samples,
};
use faultmargin::msgs::{Decision, sha256};
use faultmargin::scene::Scene;
use mcap::records::Record;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A writer of a log of the built-in scene, run `run_id`, without fsync (tests need no
/// durability across power cuts).
pub fn writer(path: &Path, run_id: &str, compression: Compression) -> AuditWriter {
    let run = RunInfo {
        run_id: run_id.into(),
        scene_name: Scene::builtin_default().file.name.clone(),
        scene_toml: faultmargin::scene::DEFAULT_SCENE_TOML.into(),
    };
    let options = AuditOptions {
        fsync: FsyncPolicy::Never,
        compression,
        ..AuditOptions::default()
    };
    AuditWriter::create_with(path, &run, &options, &BTreeMap::new()).unwrap()
}

/// A log of `samples` samples (one in ten makes a decision; one pair swapped, so one sample is
/// rejected and logged with a diagnostic) and its decisions.
pub fn genuine_log(path: &Path, samples: usize, compression: Compression) -> Vec<Decision> {
    let scene = Scene::builtin_default();
    let mut inputs = synthetic_samples(samples, scene.file.fluid.reference_pressure_pa);
    inputs.swap(42, 43);
    let mut w = writer(path, "harness", compression);
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    let mut decisions = Vec::new();
    for s in &inputs {
        let step = advisor.on_sample(s).unwrap();
        w.log_step(s, &step).unwrap();
        decisions.extend(step.decision);
    }
    w.finish().unwrap();
    decisions
}

#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    Message {
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: Vec<u8>,
    },
    Metadata {
        name: String,
        map: BTreeMap<String, String>,
    },
    Attachment {
        name: String,
        media_type: String,
        log_time: u64,
        create_time: u64,
        data: Vec<u8>,
    },
}

/// A log's content in file order, as a forger sees it.
#[derive(Debug, Clone)]
pub struct Content {
    pub profile: String,
    pub library: String,
    /// id → (name, encoding, text)
    pub schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// id → (schema id, topic, message encoding, metadata)
    pub channels: BTreeMap<u16, (u16, String, String, BTreeMap<String, String>)>,
    pub items: Vec<Item>,
}

impl Content {
    pub fn channel_of(&self, topic: &str) -> u16 {
        *self
            .channels
            .iter()
            .find(|(_, c)| c.1 == topic)
            .map(|(id, _)| id)
            .unwrap()
    }
    /// Indexes into `items` of the messages on `topic`.
    pub fn on(&self, topic: &str) -> Vec<usize> {
        let id = self.channel_of(topic);
        self.items
            .iter()
            .enumerate()
            .filter(|(_, it)| matches!(it, Item::Message { channel_id, .. } if *channel_id == id))
            .map(|(i, _)| i)
            .collect()
    }
    pub fn metadata_named(&self, name: &str) -> Vec<usize> {
        self.items
            .iter()
            .enumerate()
            .filter(|(_, it)| matches!(it, Item::Metadata { name: n, .. } if n == name))
            .map(|(i, _)| i)
            .collect()
    }
}

pub fn read_content(path: &Path) -> Content {
    let mut file = std::fs::File::open(path).unwrap();
    let len = file.metadata().unwrap().len();
    let mut c = Content {
        profile: String::new(),
        library: String::new(),
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        items: Vec::new(),
    };
    let mut in_summary = false;
    walk(&mut file, len, WalkOptions::OURS, &mut |event| {
        let Event::Record(record, _) = event else {
            return Ok(());
        };
        if in_summary {
            return Ok(());
        }
        match record {
            Record::Header(h) => {
                c.profile = h.profile.clone();
                c.library = h.library.clone();
            }
            Record::Schema { header, data } => {
                c.schemas.insert(
                    header.id,
                    (header.name.clone(), header.encoding.clone(), data.to_vec()),
                );
            }
            Record::Channel(ch) => {
                c.channels.insert(
                    ch.id,
                    (
                        ch.schema_id,
                        ch.topic.clone(),
                        ch.message_encoding.clone(),
                        ch.metadata.clone(),
                    ),
                );
            }
            Record::Message { header, data } => c.items.push(Item::Message {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: data.to_vec(),
            }),
            Record::Metadata(m) => c.items.push(Item::Metadata {
                name: m.name.clone(),
                map: m.metadata.clone(),
            }),
            Record::Attachment { header, data, .. } => c.items.push(Item::Attachment {
                name: header.name.clone(),
                media_type: header.media_type.clone(),
                log_time: header.log_time,
                create_time: header.create_time,
                data: data.to_vec(),
            }),
            Record::DataEnd(_) => in_summary = true,
            _ => {}
        }
        Ok(())
    })
    .unwrap();
    c
}

/// Writes `content` as a new MCAP with the crate's writer: every CRC, message index, chunk
/// index and statistic is computed afresh; `summary` false leaves the summary out.
pub fn write_content(content: &Content, path: &Path, summary: bool) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile(content.profile.clone())
        .library(content.library.clone())
        .compression(Some(mcap::Compression::Zstd))
        .emit_summary_records(summary)
        .emit_summary_offsets(summary)
        .create(std::io::BufWriter::new(file))
        .unwrap();
    let mut ids = BTreeMap::new();
    for (id, (schema_id, topic, encoding, metadata)) in &content.channels {
        let (name, enc, data) = &content.schemas[schema_id];
        let sid = w.add_schema(name, enc, data).unwrap();
        ids.insert(*id, w.add_channel(sid, topic, encoding, metadata).unwrap());
    }
    for item in &content.items {
        match item {
            Item::Message {
                channel_id,
                sequence,
                log_time,
                publish_time,
                data,
            } => w
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ids[channel_id],
                        sequence: *sequence,
                        log_time: *log_time,
                        publish_time: *publish_time,
                    },
                    data,
                )
                .unwrap(),
            Item::Metadata { name, map } => w
                .write_metadata(&mcap::records::Metadata {
                    name: name.clone(),
                    metadata: map.clone(),
                })
                .unwrap(),
            Item::Attachment {
                name,
                media_type,
                log_time,
                create_time,
                data,
            } => w
                .attach(&mcap::Attachment {
                    log_time: *log_time,
                    create_time: *create_time,
                    name: name.clone(),
                    media_type: media_type.clone(),
                    data: std::borrow::Cow::Borrowed(data),
                })
                .unwrap(),
        }
    }
    w.finish().unwrap();
}

/// Each chunk of a log: (offset, length, digests of the decisions it holds).
pub fn chunk_map(path: &Path) -> Vec<(u64, u64, Vec<[u8; 32]>)> {
    let mut file = std::fs::File::open(path).unwrap();
    let len = file.metadata().unwrap().len();
    let mut decision_channel = None;
    let mut chunks: Vec<(u64, u64, Vec<[u8; 32]>)> = Vec::new();
    walk(&mut file, len, WalkOptions::OURS, &mut |event| {
        match event {
            Event::ChunkStart { offset, length, .. } => chunks.push((offset, length, Vec::new())),
            Event::Record(Record::Channel(ch), _) if ch.topic == TOPIC_DECISION => {
                decision_channel = Some(ch.id)
            }
            Event::Record(Record::Message { header, data }, at)
                if Some(header.channel_id) == decision_channel && at.chunk.is_some() =>
            {
                chunks.last_mut().unwrap().2.push(sha256(data));
            }
            _ => {}
        }
        Ok(())
    })
    .unwrap();
    chunks
}

/// The digests of the decisions a log holds (read leniently: what is readable).
pub fn decision_digests(path: &Path) -> Vec<[u8; 32]> {
    chunk_map(path).into_iter().flat_map(|c| c.2).collect()
}

/// SplitMix64: a small seeded generator, so a failing case can be replayed.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// A run count from the environment (`var`), else `ci`.
pub fn runs(var: &str, ci: usize) -> usize {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(ci)
}
