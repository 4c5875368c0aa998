//! `faultmargin audit verify`: checks an audit log end to end and names the first bad record.
//!
//! Checks, in file order: the MCAP framing, chunk/attachment/data-section/summary CRCs (in
//! [`super::reader`]); profile `ros2`; every channel `ros2msg`/`cdr` with the schema its topic
//! should have; per-channel MCAP sequences from 0 without gaps; every payload decodes; decision
//! sequences from 0 without gaps; each decision's `previous_sha256` is the SHA-256 of the previous
//! decision's payload; each decision's `inputs_sha256` is the SHA-256 of the inputs logged since
//! the previous decision; a decision's log time is its stamp; the run metadata is present and the
//! attached scene's SHA-256 matches it; the end record (if present) matches the last decision.

use super::reader::{Location, McapContents, Mode, read_file};
use super::{
    AuditError, METADATA_END, METADATA_RUN, SCENE_ATTACHMENT, TOPIC_DECISION, TOPIC_DIAGNOSTICS,
    TOPIC_FORECAST, TOPIC_INPUT, hex, ns_as_secs, stamp_ns,
};
use crate::msgs::{
    Decision, DiagnosticArray, FailureForecast, FluidPressure, RosMessage, from_cdr, sha256,
};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::Path;

/// What a log that verified holds.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    pub path: String,
    pub run_id: String,
    pub scene_name: String,
    pub scene_sha256: String,
    pub program_version: String,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    pub decisions: u64,
    pub chunks: usize,
    /// Whether the writer's end record is present (absent: the writer crashed; recovered file).
    pub has_end_record: bool,
    pub last_decision_sha256: Option<String>,
}

/// Verifies the log at `path`; the error names the first bad record.
pub fn verify_file(path: &Path) -> Result<VerifyReport, AuditError> {
    let contents = read_file(path, Mode::StrictDeferDataCrc)?;
    let report = verify_contents(&contents, &path.display().to_string())?;
    if let Some(message) = &contents.data_section_crc_error {
        return Err(AuditError::Corrupt {
            path: report.path,
            record: "data end record".into(),
            message: message.clone(),
        });
    }
    Ok(report)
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

/// Verifies already-read contents (`path` for the messages).
pub fn verify_contents(c: &McapContents, path: &str) -> Result<VerifyReport, AuditError> {
    let corrupt = |record: String, message: String| AuditError::Corrupt {
        path: path.into(),
        record,
        message,
    };
    if c.profile != "ros2" {
        return Err(corrupt(
            "header".into(),
            format!("profile is `{}`, expected `ros2`", c.profile),
        ));
    }
    for ch in c.channels.values() {
        let schema = c.schema_of(ch);
        let what = format!("channel {} ({})", ch.id, ch.topic);
        if ch.message_encoding != "cdr" {
            return Err(corrupt(
                what,
                format!("message encoding `{}`, expected `cdr`", ch.message_encoding),
            ));
        }
        let Some(schema) = schema else {
            return Err(corrupt(what, "has no schema".into()));
        };
        if schema.encoding != "ros2msg" {
            return Err(corrupt(
                what,
                format!("schema encoding `{}`, expected `ros2msg`", schema.encoding),
            ));
        }
        if let Some(want) = expected_type(&ch.topic)
            && schema.name != want
        {
            return Err(corrupt(
                what,
                format!("schema `{}`, expected `{want}`", schema.name),
            ));
        }
    }

    // Run metadata and scene.
    let runs: Vec<_> = c
        .metadata
        .iter()
        .filter(|m| m.name == METADATA_RUN)
        .collect();
    let run = match runs.as_slice() {
        [one] => *one,
        [] => {
            return Err(corrupt(
                "metadata".into(),
                format!("no `{METADATA_RUN}` metadata record: not a faultmargin audit log"),
            ));
        }
        more => {
            return Err(corrupt(
                format!("metadata record at byte {}", more[1].offset),
                format!("a second `{METADATA_RUN}` record"),
            ));
        }
    };
    let key = |k: &str| -> Result<String, AuditError> {
        run.metadata.get(k).cloned().ok_or_else(|| {
            corrupt(
                format!("metadata record `{METADATA_RUN}` at byte {}", run.offset),
                format!("key `{k}` missing"),
            )
        })
    };
    let scene_sha256 = key("scene_sha256")?;
    let scenes: Vec<_> = c
        .attachments
        .iter()
        .filter(|a| a.name == SCENE_ATTACHMENT)
        .collect();
    let [scene] = scenes.as_slice() else {
        return Err(corrupt(
            "attachments".into(),
            format!(
                "expected one `{SCENE_ATTACHMENT}` attachment, found {}",
                scenes.len()
            ),
        ));
    };
    let actual = hex(&sha256(&scene.data));
    if actual != scene_sha256 {
        return Err(corrupt(
            format!("attachment `{SCENE_ATTACHMENT}` at byte {}", scene.offset),
            format!(
                "scene SHA-256 {actual} does not match the run metadata's scene_sha256 {scene_sha256}"
            ),
        ));
    }

    // Messages.
    let mut next_seq: BTreeMap<u16, u32> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = c
        .channels
        .values()
        .map(|ch| (ch.topic.clone(), 0))
        .collect();
    let mut inputs = Sha256::new();
    let mut inputs_since_decision = 0u64;
    let mut previous: Option<(u64, [u8; 32])> = None; // (sequence, digest)
    let mut decisions = 0u64;
    for m in &c.messages {
        let ch = &c.channels[&m.channel_id];
        let name = |what: &str| {
            format!(
                "{what} on {} (MCAP sequence {}, log time {} s, {})",
                ch.topic,
                m.sequence,
                ns_as_secs(m.log_time),
                describe(m.location)
            )
        };
        let expected = next_seq.entry(m.channel_id).or_insert(0);
        // On the decision topic the decision's own sequence is checked first (a clearer name).
        let decision_gap_first = ch.topic == TOPIC_DECISION
            && from_cdr::<Decision>(&m.data)
                .is_ok_and(|d| d.sequence != previous.map_or(0, |(s, _)| s + 1));
        if m.sequence != *expected && !decision_gap_first {
            return Err(corrupt(
                name("message"),
                format!(
                    "sequence gap: expected MCAP sequence {expected} on {}, found {} ({} message(s) missing or reordered)",
                    ch.topic,
                    m.sequence,
                    m.sequence.wrapping_sub(*expected)
                ),
            ));
        }
        *expected = expected.wrapping_add(1);
        *counts.entry(ch.topic.clone()).or_insert(0) += 1;
        match ch.topic.as_str() {
            TOPIC_INPUT => {
                from_cdr::<FluidPressure>(&m.data)
                    .map_err(|e| corrupt(name("input"), e.to_string()))?;
                inputs.update(&m.data);
                inputs_since_decision += 1;
            }
            TOPIC_FORECAST => {
                from_cdr::<FailureForecast>(&m.data)
                    .map_err(|e| corrupt(name("forecast"), e.to_string()))?;
            }
            TOPIC_DIAGNOSTICS => {
                from_cdr::<DiagnosticArray>(&m.data)
                    .map_err(|e| corrupt(name("diagnostics"), e.to_string()))?;
            }
            TOPIC_DECISION => {
                let d = from_cdr::<Decision>(&m.data)
                    .map_err(|e| corrupt(name("decision"), e.to_string()))?;
                let label = name(&format!("decision sequence {}", d.sequence));
                let want_seq = previous.map_or(0, |(s, _)| s + 1);
                if d.sequence != want_seq {
                    return Err(corrupt(
                        label,
                        format!(
                            "decision sequence gap: expected {want_seq}, found {} (decision(s) {}..{} missing)",
                            d.sequence,
                            want_seq,
                            d.sequence.saturating_sub(1)
                        ),
                    ));
                }
                let want_prev = previous.map_or([0; 32], |(_, h)| h);
                if d.previous_sha256 != want_prev {
                    return Err(corrupt(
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
                let digest: [u8; 32] = std::mem::replace(&mut inputs, Sha256::new())
                    .finalize()
                    .into();
                if d.inputs_sha256 != digest {
                    return Err(corrupt(
                        label,
                        format!(
                            "inputs_sha256 {} does not match the {inputs_since_decision} input(s) logged since the \
                             previous decision (they hash to {}): an input was altered, added or removed",
                            hex(&d.inputs_sha256),
                            hex(&digest)
                        ),
                    ));
                }
                if m.log_time != stamp_ns(d.header.stamp) {
                    return Err(corrupt(
                        label,
                        format!(
                            "log time differs from the decision's stamp {}.{:09} s",
                            d.header.stamp.sec, d.header.stamp.nanosec
                        ),
                    ));
                }
                inputs_since_decision = 0;
                previous = Some((d.sequence, sha256(&m.data)));
                decisions += 1;
            }
            _ => {}
        }
    }

    let ends: Vec<_> = c
        .metadata
        .iter()
        .filter(|m| m.name == METADATA_END)
        .collect();
    let has_end_record = !ends.is_empty();
    if let Some(end) = ends.first() {
        let what = format!("metadata record `{METADATA_END}` at byte {}", end.offset);
        let logged = end.metadata.get("decisions").cloned().unwrap_or_default();
        if logged != decisions.to_string() {
            return Err(corrupt(
                what,
                format!(
                    "the writer logged {logged} decisions, the file holds {decisions}: decisions were removed or added"
                ),
            ));
        }
        let last = end
            .metadata
            .get("last_decision_sha256")
            .cloned()
            .unwrap_or_default();
        let have = hex(&previous.map_or([0; 32], |(_, h)| h));
        if last != have {
            return Err(corrupt(
                what,
                format!(
                    "the last decision hashes to {have}, the writer recorded {last}: the last decision was altered"
                ),
            ));
        }
    }

    Ok(VerifyReport {
        path: path.into(),
        run_id: key("run_id")?,
        scene_name: key("scene_name")?,
        scene_sha256,
        program_version: key("program_version")?,
        messages: counts,
        decisions,
        chunks: c.chunks,
        has_end_record,
        last_decision_sha256: previous.map(|(_, h)| hex(&h)),
    })
}

fn describe(loc: Location) -> String {
    loc.to_string()
}
