//! A streaming MCAP writer in bounded memory, for `recover`'s output.
//!
//! The `mcap` crate's `Writer` keeps a chunk index for every chunk in memory until the summary
//! is written (whatever `emit_chunk_indexes` says: that option only decides whether they are
//! written), and an audit log has a chunk per decision, so recovering a long log would take
//! memory in proportion to it. This writer holds one chunk at a time and writes a summary of
//! schemas, channels, statistics, attachment indexes and summary offsets, without chunk or
//! metadata indexes (they are optional in MCAP; readers then read the file linearly). Every CRC is written.

use super::Compression;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};

const CHUNK_BYTES: usize = 256 << 10;

/// Bytes of one record's fields.
#[derive(Default)]
struct Fields(Vec<u8>);

impl Fields {
    fn u16(mut self, v: u16) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(mut self, v: u32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u64(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn str(self, s: &str) -> Self {
        self.bytes32(s.as_bytes())
    }
    fn bytes32(mut self, b: &[u8]) -> Self {
        self.0.extend_from_slice(&(b.len() as u32).to_le_bytes());
        self.0.extend_from_slice(b);
        self
    }
    fn raw(mut self, b: &[u8]) -> Self {
        self.0.extend_from_slice(b);
        self
    }
    fn map(self, m: &BTreeMap<String, String>) -> Self {
        let mut inner = Fields::default();
        for (k, v) in m {
            inner = inner.str(k).str(v);
        }
        self.bytes32(&inner.0)
    }
}

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(body.len() + 9);
    out.push(op);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    out
}

pub(crate) struct StreamWriter {
    out: BufWriter<File>,
    position: u64,
    data_crc: crc32fast::Hasher,
    compression: Compression,
    schemas: Vec<Vec<u8>>,
    channels: Vec<Vec<u8>>,
    /// The open chunk's records, its messages' (channel, log time, offset) and time range.
    chunk: Vec<u8>,
    chunk_index: BTreeMap<u16, Vec<(u64, u64)>>,
    chunk_times: Option<(u64, u64)>,
    // Statistics.
    messages: u64,
    per_channel: BTreeMap<u16, u64>,
    chunks: u32,
    metadata: u32,
    attachments: u32,
    /// Attachment index records (a log has one attachment, the scene).
    attachment_indexes: Vec<Vec<u8>>,
    times: Option<(u64, u64)>,
}

impl StreamWriter {
    pub(crate) fn create(
        file: File,
        profile: &str,
        library: &str,
        compression: Compression,
    ) -> std::io::Result<StreamWriter> {
        let mut w = StreamWriter {
            out: BufWriter::new(file),
            position: 0,
            data_crc: crc32fast::Hasher::new(),
            compression,
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk: Vec::new(),
            chunk_index: BTreeMap::new(),
            chunk_times: None,
            messages: 0,
            per_channel: BTreeMap::new(),
            chunks: 0,
            metadata: 0,
            attachments: 0,
            attachment_indexes: Vec::new(),
            times: None,
        };
        w.put(mcap::MAGIC)?;
        w.put(&record(
            0x01,
            &Fields::default().str(profile).str(library).0,
        ))?;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.out.write_all(bytes)?;
        self.data_crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }

    pub(crate) fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        let id = self.schemas.len() as u16 + 1;
        let body = Fields::default()
            .u16(id)
            .str(name)
            .str(encoding)
            .bytes32(data)
            .0;
        let rec = record(0x03, &body);
        self.chunk.extend_from_slice(&rec);
        self.schemas.push(rec);
        id
    }

    pub(crate) fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> u16 {
        let id = self.channels.len() as u16 + 1;
        let body = Fields::default()
            .u16(id)
            .u16(schema_id)
            .str(topic)
            .str(encoding)
            .map(metadata)
            .0;
        let rec = record(0x04, &body);
        self.chunk.extend_from_slice(&rec);
        self.channels.push(rec);
        id
    }

    pub(crate) fn write_message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> std::io::Result<()> {
        let offset = self.chunk.len() as u64;
        let body = Fields::default()
            .u16(channel_id)
            .u32(sequence)
            .u64(log_time)
            .u64(publish_time)
            .raw(data)
            .0;
        self.chunk.extend_from_slice(&record(0x05, &body));
        self.chunk_index
            .entry(channel_id)
            .or_default()
            .push((log_time, offset));
        let widen = |r: Option<(u64, u64)>| {
            Some(r.map_or((log_time, log_time), |(a, b)| {
                (a.min(log_time), b.max(log_time))
            }))
        };
        self.chunk_times = widen(self.chunk_times);
        self.times = widen(self.times);
        self.messages += 1;
        *self.per_channel.entry(channel_id).or_insert(0) += 1;
        if self.chunk.len() >= CHUNK_BYTES {
            self.close_chunk()?;
        }
        Ok(())
    }

    fn close_chunk(&mut self) -> std::io::Result<()> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let plain = std::mem::take(&mut self.chunk);
        let crc = crc32fast::hash(&plain);
        let (name, data) = match self.compression {
            Compression::None => ("", plain.clone()),
            Compression::Zstd => ("zstd", zstd::bulk::compress(&plain, 0)?),
            Compression::Lz4 => {
                let mut enc = lz4::EncoderBuilder::new().build(Vec::new())?;
                enc.write_all(&plain)?;
                let (data, result) = enc.finish();
                result?;
                ("lz4", data)
            }
        };
        let (start, end) = self.chunk_times.take().unwrap_or((0, 0));
        let body = Fields::default()
            .u64(start)
            .u64(end)
            .u64(plain.len() as u64)
            .u32(crc)
            .str(name)
            .u64(data.len() as u64)
            .raw(&data)
            .0;
        self.put(&record(0x06, &body))?;
        self.chunks += 1;
        for (channel, entries) in std::mem::take(&mut self.chunk_index) {
            let mut list = Fields::default();
            for (time, offset) in entries {
                list = list.u64(time).u64(offset);
            }
            let body = Fields::default().u16(channel).bytes32(&list.0).0;
            self.put(&record(0x07, &body))?;
        }
        Ok(())
    }

    pub(crate) fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> std::io::Result<()> {
        self.close_chunk()?;
        let body = Fields::default().str(name).map(metadata).0;
        self.put(&record(0x0C, &body))?;
        self.metadata += 1;
        Ok(())
    }

    pub(crate) fn attach(
        &mut self,
        log_time: u64,
        create_time: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> std::io::Result<()> {
        self.close_chunk()?;
        let mut body = Fields::default()
            .u64(log_time)
            .u64(create_time)
            .str(name)
            .str(media_type)
            .u64(data.len() as u64)
            .raw(data)
            .0;
        let crc = crc32fast::hash(&body);
        body.extend_from_slice(&crc.to_le_bytes());
        let rec = record(0x09, &body);
        let index = Fields::default()
            .u64(self.position)
            .u64(rec.len() as u64)
            .u64(log_time)
            .u64(create_time)
            .u64(data.len() as u64)
            .str(name)
            .str(media_type)
            .0;
        self.attachment_indexes.push(record(0x0A, &index));
        self.put(&rec)?;
        self.attachments += 1;
        Ok(())
    }

    /// Writes the data end, the summary and the footer; returns the file, flushed.
    pub(crate) fn finish(mut self) -> std::io::Result<File> {
        self.close_chunk()?;
        let data_crc = std::mem::take(&mut self.data_crc).finalize();
        self.put(&record(0x0F, &data_crc.to_le_bytes()))?;
        let summary_start = self.position;
        let mut summary = Vec::new();
        let mut offsets = Vec::new();
        let mut group = |op: u8, records: &[Vec<u8>], summary: &mut Vec<u8>| {
            if records.is_empty() {
                return;
            }
            let start = summary_start + summary.len() as u64;
            for r in records {
                summary.extend_from_slice(r);
            }
            let len = summary_start + summary.len() as u64 - start;
            offsets.push(record(
                0x0E,
                &Fields::default().raw(&[op]).u64(start).u64(len).0,
            ));
        };
        group(0x03, &self.schemas, &mut summary);
        group(0x04, &self.channels, &mut summary);
        let mut counts = Fields::default();
        for (channel, n) in &self.per_channel {
            counts = counts.u16(*channel).u64(*n);
        }
        let (first, last) = self.times.unwrap_or((0, 0));
        let statistics = Fields::default()
            .u64(self.messages)
            .u16(self.schemas.len() as u16)
            .u32(self.channels.len() as u32)
            .u32(self.attachments)
            .u32(self.metadata)
            .u32(self.chunks)
            .u64(first)
            .u64(last)
            .bytes32(&counts.0)
            .0;
        group(0x0B, &[record(0x0B, &statistics)], &mut summary);
        group(0x0A, &self.attachment_indexes, &mut summary);
        let summary_offset_start = summary_start + summary.len() as u64;
        for o in &offsets {
            summary.extend_from_slice(o);
        }
        let mut footer = vec![0x02];
        footer.extend_from_slice(&20u64.to_le_bytes());
        footer.extend_from_slice(&summary_start.to_le_bytes());
        footer.extend_from_slice(&summary_offset_start.to_le_bytes());
        let mut summary_crc = crc32fast::Hasher::new();
        summary_crc.update(&summary);
        summary_crc.update(&footer);
        footer.extend_from_slice(&summary_crc.finalize().to_le_bytes());
        self.out.write_all(&summary)?;
        self.out.write_all(&footer)?;
        self.out.write_all(mcap::MAGIC)?;
        self.out.flush()?;
        self.out.into_inner().map_err(|e| e.into_error())
    }
}
