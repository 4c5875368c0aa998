//! A streaming MCAP writer in bounded memory: what the audit writer and `recover` write with.
//!
//! An audit log has a chunk per decision (a decision is durable before it is published, and a
//! chunk cannot be appended to once written), so a node that runs for days writes millions of
//! chunks and as many metadata records (a chain link per decision). The `mcap` crate's `Writer`
//! keeps an index entry for each in memory until the summary is written; this writer holds one
//! chunk at a time and appends each chunk index and metadata index record, as it is made, to an
//! unlinked spill file beside the log, which `finish` copies into the summary. The file is
//! fully indexed (schemas, channels, statistics, chunk, attachment and metadata indexes,
//! summary offsets, every CRC written) and the writer's memory does not grow with it. A killed
//! writer leaves no spill file behind: it is unlinked as soon as it is opened.
use super::Compression;
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

/// A chunk is closed when its records reach this many bytes (uncompressed), unless the writer
/// closes it earlier.
pub(crate) const DEFAULT_CHUNK_BYTES: usize = 256 << 10;

/// Where the writer of the file at `path` keeps its spill files: the file's directory.
pub(crate) fn spill_dir(path: &Path) -> std::path::PathBuf {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    }
}

/// An index spill file: opened in `dir`, unlinked at once (so nothing is left if the process
/// dies), written forward, read back once by `finish`.
struct Spill {
    out: BufWriter<File>,
}

impl Spill {
    fn open(dir: &Path, what: &str) -> std::io::Result<Spill> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let mut attempt = 0;
        loop {
            let name = format!(
                ".faultmargin-{what}-{}-{}.spill",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::Relaxed)
            );
            let path = dir.join(name);
            match OpenOptions::new()
                .read(true)
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(file) => {
                    std::fs::remove_file(&path)?;
                    return Ok(Spill {
                        out: BufWriter::new(file),
                    });
                }
                // A name left by another process with the same id: take the next one.
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 16 => {
                    attempt += 1;
                }
                Err(e) => {
                    return Err(std::io::Error::new(
                        e.kind(),
                        format!("cannot open an index spill file in {}: {e}", dir.display()),
                    ));
                }
            }
        }
    }

    fn push(&mut self, record: &[u8]) -> std::io::Result<()> {
        self.out.write_all(record)
    }

    /// The spilled records, from the first, as a reader.
    fn into_reader(self) -> std::io::Result<File> {
        let mut file = self.out.into_inner().map_err(|e| e.into_error())?;
        file.seek(SeekFrom::Start(0))?;
        Ok(file)
    }
}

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
    /// One zstd context for every chunk: making one per chunk (a chunk per decision) costs more
    /// than compressing it.
    zstd: Option<zstd::bulk::Compressor<'static>>,
    chunk_bytes: usize,
    schemas: Vec<Vec<u8>>,
    channels: Vec<Vec<u8>>,
    /// The open chunk's records, its messages' (channel, log time, offset) and time range.
    chunk: Vec<u8>,
    chunk_index: BTreeMap<u16, Vec<(u64, u64)>>,
    chunk_times: Option<(u64, u64)>,
    /// Chunk index and metadata index records of everything written, for the summary.
    chunk_indexes: Spill,
    metadata_indexes: Spill,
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
    /// Starts the file with its magic and header; index spill files go in `spill_dir` (the
    /// log's directory, so they are on the same file system).
    pub(crate) fn create(
        file: File,
        spill_dir: &Path,
        profile: &str,
        library: &str,
        compression: Compression,
        chunk_bytes: usize,
    ) -> std::io::Result<StreamWriter> {
        let mut w = StreamWriter {
            out: BufWriter::new(file),
            position: 0,
            data_crc: crc32fast::Hasher::new(),
            compression,
            zstd: None,
            chunk_bytes,
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk: Vec::new(),
            chunk_index: BTreeMap::new(),
            chunk_times: None,
            chunk_indexes: Spill::open(spill_dir, "chunk-index")?,
            metadata_indexes: Spill::open(spill_dir, "metadata-index")?,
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

    /// Bytes written to the file so far (the open chunk excluded).
    pub(crate) fn position(&self) -> u64 {
        self.position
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
        if self.chunk.len() >= self.chunk_bytes {
            self.close_chunk()?;
        }
        Ok(())
    }

    /// Closes the open chunk and hands everything written so far to the OS (the caller
    /// fsyncs, if it wants to).
    pub(crate) fn flush(&mut self) -> std::io::Result<()> {
        self.close_chunk()?;
        self.out.flush()
    }

    fn close_chunk(&mut self) -> std::io::Result<()> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let plain = std::mem::take(&mut self.chunk);
        let crc = crc32fast::hash(&plain);
        let (name, data) = match self.compression {
            Compression::None => ("", plain.clone()),
            Compression::Zstd => {
                let zstd = match &mut self.zstd {
                    Some(zstd) => zstd,
                    None => self.zstd.insert(zstd::bulk::Compressor::new(0)?),
                };
                ("zstd", zstd.compress(&plain)?)
            }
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
        let chunk_start = self.position;
        let chunk_record = record(0x06, &body);
        self.put(&chunk_record)?;
        self.chunks += 1;
        let index_start = self.position;
        let mut index_offsets = Fields::default();
        for (channel, entries) in std::mem::take(&mut self.chunk_index) {
            let mut list = Fields::default();
            for (time, offset) in entries {
                list = list.u64(time).u64(offset);
            }
            index_offsets = index_offsets.u16(channel).u64(self.position);
            let body = Fields::default().u16(channel).bytes32(&list.0).0;
            self.put(&record(0x07, &body))?;
        }
        let chunk_index = Fields::default()
            .u64(start)
            .u64(end)
            .u64(chunk_start)
            .u64(chunk_record.len() as u64)
            .bytes32(&index_offsets.0)
            .u64(self.position - index_start)
            .str(name)
            .u64(data.len() as u64)
            .u64(plain.len() as u64)
            .0;
        self.chunk_indexes.push(&record(0x08, &chunk_index))
    }

    pub(crate) fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> std::io::Result<()> {
        self.close_chunk()?;
        let body = Fields::default().str(name).map(metadata).0;
        let rec = record(0x0C, &body);
        let index = Fields::default()
            .u64(self.position)
            .u64(rec.len() as u64)
            .str(name)
            .0;
        self.put(&rec)?;
        self.metadata_indexes.push(&record(0x0D, &index))?;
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
        let mut summary = SummaryOut {
            out: &mut self.out,
            position: self.position,
            crc: crc32fast::Hasher::new(),
            offsets: Vec::new(),
        };
        let summary_start = summary.position;
        summary.group(0x03, &mut self.schemas.concat().as_slice())?;
        summary.group(0x04, &mut self.channels.concat().as_slice())?;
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
        summary.group(0x0B, &mut record(0x0B, &statistics).as_slice())?;
        summary.group(0x08, &mut self.chunk_indexes.into_reader()?)?;
        summary.group(0x0A, &mut self.attachment_indexes.concat().as_slice())?;
        summary.group(0x0D, &mut self.metadata_indexes.into_reader()?)?;
        let summary_offset_start = summary.position;
        for o in std::mem::take(&mut summary.offsets) {
            summary.put(&o)?;
        }
        let mut footer = vec![0x02];
        footer.extend_from_slice(&20u64.to_le_bytes());
        footer.extend_from_slice(&summary_start.to_le_bytes());
        footer.extend_from_slice(&summary_offset_start.to_le_bytes());
        summary.crc.update(&footer);
        footer.extend_from_slice(&summary.crc.finalize().to_le_bytes());
        self.out.write_all(&footer)?;
        self.out.write_all(mcap::MAGIC)?;
        self.out.flush()?;
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// The summary section as it is written: its position in the file, its CRC so far and the
/// summary offset records of the groups written.
struct SummaryOut<'a> {
    out: &'a mut BufWriter<File>,
    position: u64,
    crc: crc32fast::Hasher,
    offsets: Vec<Vec<u8>>,
}

impl SummaryOut<'_> {
    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.out.write_all(bytes)?;
        self.crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }

    /// Copies one group of `op` records from `records` (to its end) and files its summary
    /// offset; an empty group is left out.
    fn group(&mut self, op: u8, records: &mut dyn Read) -> std::io::Result<()> {
        let start = self.position;
        let mut buffer = vec![0u8; 64 << 10];
        loop {
            let n = records.read(&mut buffer)?;
            if n == 0 {
                break;
            }
            self.put(&buffer[..n])?;
        }
        let length = self.position - start;
        if length > 0 {
            self.offsets.push(record(
                0x0E,
                &Fields::default().raw(&[op]).u64(start).u64(length).0,
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::audit::bench::write_bulk_log;
    use crate::audit::{AuditOptions, FsyncPolicy, METADATA_LINK, TOPIC_DECISION};

    /// The summary indexes every chunk, metadata record and attachment of the data section, an
    /// indexed reader (the `mcap` crate's) finds records through it, and no spill file is left.
    #[test]
    fn a_log_of_many_decisions_is_fully_indexed() {
        let dir = std::env::temp_dir().join(format!("fm-sink-index-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("log.mcap");
        let options = AuditOptions {
            fsync: FsyncPolicy::Never,
            ..AuditOptions::default()
        };
        let decisions = 300;
        write_bulk_log(&path, decisions, &options).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let stats = summary.stats.as_ref().unwrap();
        // A chunk per decision and one holding the schemas and channels; the run metadata, a
        // link after the preamble and after each decision, and the end record.
        assert_eq!(stats.chunk_count as u64, decisions + 1);
        assert_eq!(summary.chunk_indexes.len(), stats.chunk_count as usize);
        assert_eq!(stats.metadata_count as u64, decisions + 3);
        assert_eq!(
            summary.metadata_indexes.len(),
            stats.metadata_count as usize
        );
        assert_eq!(summary.attachment_indexes.len(), 1);
        let links = summary
            .metadata_indexes
            .iter()
            .filter(|m| mcap::read::metadata(&bytes, m).unwrap().name == METADATA_LINK)
            .count();
        assert_eq!(links as u64, decisions + 1);
        let decision_channel = summary
            .channels
            .values()
            .find(|c| c.topic == TOPIC_DECISION)
            .unwrap()
            .id;
        let mut indexed_decisions = 0;
        for index in &summary.chunk_indexes {
            for message in summary.stream_chunk(&bytes, index).unwrap() {
                if message.unwrap().channel.id == decision_channel {
                    indexed_decisions += 1;
                }
            }
        }
        assert_eq!(indexed_decisions, decisions);
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["log.mcap"]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
