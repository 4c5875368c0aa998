//! The record chain of log format 2: a SHA-256 chain over every record a log holds, in file
//! order, so that no message (on any channel, with its sequence and log and publish times),
//! metadata record, attachment or schema can be changed, added, removed or reordered without
//! breaking it.
//!
//! The records between two links form a group; a link is
//! `SHA-256(previous link ‖ SHA-256(group) ‖ records in the group)`, the first "previous link"
//! being the SHA-256 of [`DOMAIN`]. The writer closes a link after the preamble (header, run
//! metadata, scene), after every decision and after every [`LINK_EVERY_BYTES`] of messages, and
//! writes it as a [`super::METADATA_LINK`] metadata record; the end record holds the last one.
//! Every field is length-prefixed, so no two different records hash alike. Schemas and
//! channels are bound into each message (its channel's topic, encodings, schema name and text)
//! rather than chained where they happen to be written, so the chain does not depend on how a
//! writer places them or numbers them.
//!
//! This module owns the encoding; the writer, `verify` and `recover` all hash through it.

use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// What the chain starts from (hashed): names the format, so a chain of another format never
/// matches.
pub const DOMAIN: &[u8] = b"faultmargin audit log record chain, log format 2";
/// The writer closes a link when this many message bytes were logged since the last one, so a
/// run of samples without a decision (a locked-out input) still comes in bounded groups.
pub const LINK_EVERY_BYTES: u64 = 1 << 20;

/// The running chain.
#[derive(Clone)]
pub struct Chain {
    link: [u8; 32],
    links: u64,
    group: Sha256,
    records: u64,
    /// Message bytes in the open group (for [`LINK_EVERY_BYTES`]).
    group_bytes: u64,
}

impl Default for Chain {
    fn default() -> Self {
        Chain::new()
    }
}

fn put(h: &mut Sha256, bytes: &[u8]) {
    h.update((bytes.len() as u64).to_le_bytes());
    h.update(bytes);
}

/// The digest that binds a channel's definition into each of its messages.
pub fn channel_binding(
    topic: &str,
    message_encoding: &str,
    metadata: &BTreeMap<String, String>,
    schema: Option<(&str, &str, &[u8])>,
) -> [u8; 32] {
    let mut h = Sha256::new();
    put(&mut h, b"channel");
    put(&mut h, topic.as_bytes());
    put(&mut h, message_encoding.as_bytes());
    put_map(&mut h, metadata);
    match schema {
        Some((name, encoding, data)) => {
            put(&mut h, b"schema");
            put(&mut h, name.as_bytes());
            put(&mut h, encoding.as_bytes());
            put(&mut h, data);
        }
        None => put(&mut h, b"no schema"),
    }
    h.finalize().into()
}

fn put_map(h: &mut Sha256, map: &BTreeMap<String, String>) {
    h.update((map.len() as u64).to_le_bytes());
    for (k, v) in map {
        put(h, k.as_bytes());
        put(h, v.as_bytes());
    }
}

impl Chain {
    pub fn new() -> Chain {
        Chain {
            link: Sha256::digest(DOMAIN).into(),
            links: 0,
            group: Sha256::new(),
            records: 0,
            group_bytes: 0,
        }
    }

    /// A chain resumed from a stored link (after a gap a recovered log declares).
    pub fn resumed(link: [u8; 32], links: u64) -> Chain {
        Chain {
            link,
            links,
            ..Chain::new()
        }
    }

    pub fn header(&mut self, profile: &str, library: &str) {
        put(&mut self.group, b"header");
        put(&mut self.group, profile.as_bytes());
        put(&mut self.group, library.as_bytes());
        self.records += 1;
    }

    pub fn message(
        &mut self,
        binding: &[u8; 32],
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) {
        put(&mut self.group, b"message");
        self.group.update(binding);
        self.group.update(sequence.to_le_bytes());
        self.group.update(log_time.to_le_bytes());
        self.group.update(publish_time.to_le_bytes());
        put(&mut self.group, data);
        self.records += 1;
        self.group_bytes += data.len() as u64;
    }

    pub fn metadata(&mut self, name: &str, metadata: &BTreeMap<String, String>) {
        put(&mut self.group, b"metadata");
        put(&mut self.group, name.as_bytes());
        put_map(&mut self.group, metadata);
        self.records += 1;
    }

    pub fn attachment(
        &mut self,
        name: &str,
        media_type: &str,
        log_time: u64,
        create_time: u64,
        data: &[u8],
    ) {
        put(&mut self.group, b"attachment");
        put(&mut self.group, name.as_bytes());
        put(&mut self.group, media_type.as_bytes());
        self.group.update(log_time.to_le_bytes());
        self.group.update(create_time.to_le_bytes());
        put(&mut self.group, data);
        self.records += 1;
    }

    /// An attachment as a reader parsed it (verify and recover both link what they read).
    pub fn attachment_record(&mut self, header: &mcap::records::AttachmentHeader, data: &[u8]) {
        self.attachment(
            &header.name,
            &header.media_type,
            header.log_time,
            header.create_time,
            data,
        );
    }

    /// Closes the open group: the new link and its number (from 1).
    pub fn close(&mut self) -> ([u8; 32], u64) {
        let group: [u8; 32] = std::mem::take(&mut self.group).finalize().into();
        let mut h = Sha256::new();
        h.update(self.link);
        h.update(group);
        h.update(self.records.to_le_bytes());
        self.link = h.finalize().into();
        self.links += 1;
        self.records = 0;
        self.group_bytes = 0;
        (self.link, self.links)
    }

    /// The last closed link and its number (0 before the first).
    pub fn last(&self) -> ([u8; 32], u64) {
        (self.link, self.links)
    }

    /// Records in the open group.
    pub fn open_records(&self) -> u64 {
        self.records
    }

    /// Whether the open group has reached [`LINK_EVERY_BYTES`].
    pub fn group_is_full(&self) -> bool {
        self.group_bytes >= LINK_EVERY_BYTES
    }
}

/// Parses a 64-digit hex digest.
pub fn parse_digest(text: &str) -> Option<[u8; 32]> {
    if text.len() != 64 || !text.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_moves_the_link() {
        let binding = channel_binding("/t", "cdr", &BTreeMap::new(), None);
        let base = |seq: u32, log: u64, publish: u64, data: &[u8]| {
            let mut c = Chain::new();
            c.message(&binding, seq, log, publish, data);
            c.close().0
        };
        let reference = base(0, 1, 1, b"x");
        assert_ne!(reference, base(1, 1, 1, b"x"));
        assert_ne!(reference, base(0, 2, 1, b"x"));
        assert_ne!(reference, base(0, 1, 2, b"x"));
        assert_ne!(reference, base(0, 1, 1, b"y"));
        let other = channel_binding("/u", "cdr", &BTreeMap::new(), None);
        let mut c = Chain::new();
        c.message(&other, 0, 1, 1, b"x");
        assert_ne!(reference, c.close().0);
        // An empty group still moves the chain, so dropping a link is seen.
        let mut c = Chain::new();
        let (a, _) = c.close();
        let (b, n) = c.close();
        assert_ne!(a, b);
        assert_eq!(n, 2);
    }

    #[test]
    fn digests_round_trip_through_hex() {
        let d: [u8; 32] = Sha256::digest(b"abc").into();
        assert_eq!(parse_digest(&super::super::hex(&d)), Some(d));
        assert_eq!(parse_digest("zz"), None);
        assert_eq!(parse_digest(&"g".repeat(64)), None);
    }
}
