//! `audit verify` against tampering and bad files: one flipped byte in one decision, the same
//! with the chunk CRC recomputed (so only the record chain can tell), one decision deleted (with
//! and without renumbering), the last decision altered, a zeroed CRC, a format 1 log; not MCAP,
//! truncated header, truncated body, wrong schema on a topic, replay of a wrong or absent topic.
//! Each error names the record. (`audit_forgery` edits every channel and record kind.)

mod audit_support;

use faultmargin::audit::reader::{Mode, read_file};
use faultmargin::audit::replay::read_recording;
use faultmargin::audit::{
    AuditError, Compression, TOPIC_DECISION, bench::synthetic_samples, verify::verify_file,
};
use faultmargin::msgs::{Decision, to_cdr};
use faultmargin::scene::Scene;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_faultmargin");

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-audit-verify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A log of 10 decisions (100 samples, one out of order) and its decisions.
fn write_log(path: &Path, compression: Compression) -> Vec<Decision> {
    audit_support::genuine_log(path, 100, compression)
}

fn find(haystack: &[u8], needle: &[u8]) -> usize {
    let hits: Vec<usize> = haystack
        .windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(hits.len(), 1, "payload found {} times", hits.len());
    hits[0]
}

fn err_text(path: &Path) -> String {
    match verify_file(path) {
        Ok(r) => panic!("{} verified: {r:?}", path.display()),
        Err(e) => e.to_string(),
    }
}

/// Top-level records (offset, opcode, body range) of an MCAP file.
fn records(bytes: &[u8]) -> Vec<(usize, u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, bytes[pos], pos + 9..pos + 9 + len));
        if bytes[pos] == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

#[test]
fn intact_log_verifies_by_library_and_cli() {
    let path = tmp("intact.mcap");
    let decisions = write_log(&path, Compression::Zstd);
    let r = verify_file(&path).unwrap();
    assert_eq!(r.decisions, decisions.len() as u64);
    assert!(r.has_end_record);
    assert_eq!(
        r.messages["/diagnostics"], 1,
        "the swapped sample is rejected and logged"
    );
    let out = Command::new(BIN)
        .args(["audit", "verify"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("OK"));
    let show = Command::new(BIN)
        .args(["audit", "show", "--json"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(show.status.success());
    let v: serde_json::Value = serde_json::from_slice(&show.stdout).unwrap();
    assert_eq!(v["decisions"].as_array().unwrap().len(), decisions.len());
    assert_eq!(v["run"]["run_id"], "harness");
}

#[test]
fn one_flipped_byte_in_a_decision_fails_naming_it() {
    let path = tmp("flip.mcap");
    let decisions = write_log(&path, Compression::None);
    let mut bytes = std::fs::read(&path).unwrap();
    let payload = to_cdr(&decisions[4]).unwrap();
    let at = find(&bytes, &payload);
    bytes[at + payload.len() - 10] ^= 0x01; // inside the reason text
    let bad = tmp("flip-bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err_text(&bad);
    assert!(
        e.contains("CRC mismatch") && e.contains("decision sequence 4"),
        "{e}"
    );

    // The CLI exits non-zero with the same message.
    let out = Command::new(BIN)
        .args(["audit", "verify"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("decision sequence 4"));
}

#[test]
fn a_flipped_byte_in_a_compressed_log_fails_naming_the_chunk() {
    let path = tmp("flipz.mcap");
    write_log(&path, Compression::Zstd);
    let mut bytes = std::fs::read(&path).unwrap();
    // The 6th chunk holds decision 4 (the first chunk holds decision 0).
    let chunks: Vec<_> = records(&bytes)
        .into_iter()
        .filter(|(_, op, _)| *op == 0x06)
        .collect();
    let (offset, _, body) = chunks[5].clone();
    let mid = (body.start + body.end) / 2;
    bytes[mid] ^= 0x40;
    let bad = tmp("flipz-bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err_text(&bad);
    assert!(e.contains(&format!("chunk 5 at byte {offset}")), "{e}");
}

#[test]
fn an_altered_decision_with_recomputed_crc_breaks_the_hash_chain() {
    let path = tmp("chain.mcap");
    let decisions = write_log(&path, Compression::None);
    let mut bytes = std::fs::read(&path).unwrap();
    let payload = to_cdr(&decisions[4]).unwrap();
    let at = find(&bytes, &payload);
    bytes[at + payload.len() - 10] ^= 0x01;
    // Recompute the CRC of the chunk that holds it: chunk body = start u64, end u64, size u64,
    // crc u32, compression (u32 len + text), records length u64, records.
    let (_, _, body) = records(&bytes)
        .into_iter()
        .find(|(_, op, r)| *op == 0x06 && r.contains(&at))
        .unwrap();
    let comp_len =
        u32::from_le_bytes(bytes[body.start + 28..body.start + 32].try_into().unwrap()) as usize;
    let recs = body.start + 32 + comp_len + 8..body.end;
    let crc = crc32fast::hash(&bytes[recs]);
    bytes[body.start + 24..body.start + 28].copy_from_slice(&crc.to_le_bytes());
    let bad = tmp("chain-bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err_text(&bad);
    // Decision 4 closes link 6 (link 1 is the preamble's).
    assert!(
        e.contains("record chain broken")
            && e.contains("link 6")
            && e.contains("faultmargin.chain"),
        "{e}"
    );
}

#[test]
fn a_deleted_decision_fails_naming_it() {
    let path = tmp("delete.mcap");
    write_log(&path, Compression::Zstd);
    let content = audit_support::read_content(&path);
    for renumber in [false, true] {
        let mut c = content.clone();
        let i = c.on(TOPIC_DECISION)[4];
        c.items.remove(i);
        if renumber {
            for (n, i) in c.on(TOPIC_DECISION).into_iter().enumerate() {
                if let audit_support::Item::Message { sequence, .. } = &mut c.items[i] {
                    *sequence = n as u32;
                }
            }
        }
        let bad = tmp(&format!("delete-bad-{renumber}.mcap"));
        audit_support::write_content(&c, &bad, true);
        let e = err_text(&bad);
        assert!(
            e.contains("record chain broken") && e.contains("link 6"),
            "{e}"
        );
    }
}

#[test]
fn a_zero_crc_is_an_error_in_our_logs() {
    let path = tmp("zero-crc.mcap");
    write_log(&path, Compression::None);
    let mut bytes = std::fs::read(&path).unwrap();
    let (_, _, body) = records(&bytes)
        .into_iter()
        .filter(|(_, op, _)| *op == 0x06)
        .nth(3)
        .unwrap();
    bytes[body.start + 24..body.start + 28].copy_from_slice(&[0; 4]);
    let bad = tmp("zero-crc-bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err_text(&bad);
    assert!(e.contains("chunk 3") && e.contains("CRC is zero"), "{e}");
}

#[test]
fn a_format_1_log_is_refused_with_the_reason() {
    let path = tmp("v1.mcap");
    write_log(&path, Compression::Zstd);
    let mut c = audit_support::read_content(&path);
    let i = c.metadata_named("faultmargin.run")[0];
    if let audit_support::Item::Metadata { map, .. } = &mut c.items[i] {
        map.insert("log_format_version".into(), "1".into());
    }
    let old = tmp("v1-old.mcap");
    audit_support::write_content(&c, &old, true);
    let e = err_text(&old);
    assert!(
        e.contains("log format version 1") && e.contains("format 2"),
        "{e}"
    );
}

#[test]
fn an_altered_last_decision_is_caught() {
    let path = tmp("last.mcap");
    let decisions = write_log(&path, Compression::None);
    let mut bytes = std::fs::read(&path).unwrap();
    let last = decisions.last().unwrap();
    let payload = to_cdr(last).unwrap();
    let at = find(&bytes, &payload);
    bytes[at + payload.len() - 10] ^= 0x01;
    let (_, _, body) = records(&bytes)
        .into_iter()
        .find(|(_, op, r)| *op == 0x06 && r.contains(&at))
        .unwrap();
    let comp_len =
        u32::from_le_bytes(bytes[body.start + 28..body.start + 32].try_into().unwrap()) as usize;
    let crc = crc32fast::hash(&bytes[body.start + 32 + comp_len + 8..body.end]);
    bytes[body.start + 24..body.start + 28].copy_from_slice(&crc.to_le_bytes());
    let bad = tmp("last-bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err_text(&bad);
    assert!(e.contains("record chain broken"), "{e}");
}

#[test]
fn bad_files_give_clear_errors() {
    let text = tmp("not.mcap");
    std::fs::write(&text, "[fault]\nlength_m = 1\n").unwrap();
    assert!(matches!(
        verify_file(&text),
        Err(AuditError::NotMcap { .. })
    ));
    assert!(err_text(&text).contains("not an MCAP file"));

    let good = tmp("good.mcap");
    write_log(&good, Compression::Zstd);
    let bytes = std::fs::read(&good).unwrap();
    let header_cut = tmp("cut-header.mcap");
    std::fs::write(&header_cut, &bytes[..12]).unwrap();
    let e = err_text(&header_cut);
    assert!(e.contains("truncated at byte 8"), "{e}");
    let magic_cut = tmp("cut-magic.mcap");
    std::fs::write(&magic_cut, &bytes[..5]).unwrap();
    assert!(err_text(&magic_cut).contains("truncated"));
    let body_cut = tmp("cut-body.mcap");
    std::fs::write(&body_cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = err_text(&body_cut);
    assert!(
        e.contains("truncated") && e.contains("audit recover"),
        "{e}"
    );

    // Replay of those, and of a recording with the topic of the wrong type, or absent.
    assert!(matches!(
        read_recording(&text, None),
        Err(AuditError::NotMcap { .. })
    ));
    assert!(matches!(
        read_recording(&body_cut, None),
        Err(AuditError::Truncated { .. })
    ));
    let e = read_recording(&good, Some(TOPIC_DECISION))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("carries faultmargin_msgs/msg/Decision")
            && e.contains("expected sensor_msgs/msg/FluidPressure"),
        "{e}"
    );
    let e = read_recording(&good, Some("/nope"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no topic /nope")
            && e.contains("/faultmargin/boundary_pressure (sensor_msgs/msg/FluidPressure)"),
        "{e}"
    );
    let out = Command::new(BIN)
        .args(["replay"])
        .arg(&good)
        .args(["--topic", "/nope", "--scene"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/configs/paper_L384.toml"
        ))
        .arg("--out")
        .arg(tmp("never.mcap"))
        .output()
        .unwrap();
    // A topic the user named that the recording lacks is bad input.
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("topics present"));
}

#[test]
fn a_topic_with_the_wrong_schema_fails_verify() {
    let path = tmp("schema.mcap");
    write_log(&path, Compression::Zstd);
    let c = read_file(&path, Mode::Strict).unwrap();
    let out = tmp("schema-bad.mcap");
    let file = std::fs::File::create(&out).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(file))
        .unwrap();
    let sid = w
        .add_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        .unwrap();
    w.add_channel(sid, TOPIC_DECISION, "cdr", &BTreeMap::new())
        .unwrap();
    for m in &c.metadata {
        w.write_metadata(&mcap::records::Metadata {
            name: m.name.clone(),
            metadata: m.metadata.clone(),
        })
        .unwrap();
    }
    w.finish().unwrap();
    let e = err_text(&out);
    assert!(
        e.contains("/faultmargin/decision")
            && e.contains("schema `std_msgs/msg/String`, expected `faultmargin_msgs/msg/Decision`"),
        "{e}"
    );
}

#[test]
fn a_long_run_without_decisions_is_linked_in_bounded_groups() {
    // Samples with no decision (a locked-out input) still come in groups of at most
    // LINK_EVERY_BYTES, so verify checks them and recover can keep them.
    let path = tmp("no-decisions.mcap");
    let scene = Scene::builtin_default();
    let mut w = audit_support::writer(&path, "quiet", Compression::Zstd);
    let samples = synthetic_samples(40_000, scene.file.fluid.reference_pressure_pa);
    for s in &samples {
        w.log_input(s).unwrap();
    }
    w.finish().unwrap();
    let r = verify_file(&path).unwrap();
    assert_eq!(r.messages["/faultmargin/boundary_pressure"], 40_000);
    assert!(r.links >= 3, "{} links", r.links);

    // Cut at 80 %: recover keeps every input up to the last link before the cut.
    let bytes = std::fs::read(&path).unwrap();
    let cut = tmp("no-decisions-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 4 / 5]).unwrap();
    let out = tmp("no-decisions-recovered.mcap");
    let rec = faultmargin::audit::recover::recover_file(&cut, &out, Compression::Zstd).unwrap();
    let v = verify_file(&out).unwrap();
    let kept = v.messages["/faultmargin/boundary_pressure"];
    assert!(
        kept > 20_000 && kept < 40_000,
        "{kept} inputs kept: {rec:?}"
    );
    assert!(v.recovered.is_some() && !v.has_end_record);
    assert_eq!(rec.messages as u64, kept);
}

/// A writer dropped without `finish` (an error path of its owner) leaves a log as a killed
/// writer does, its open chunk written: `verify` refuses it as unfinished, and `recover` gets
/// back every decision it logged, with its inputs and forecasts, and names what it dropped.
#[test]
fn a_writer_dropped_unfinished_leaves_a_log_recover_salvages() {
    let path = tmp("dropped.mcap");
    let scene = Scene::builtin_default();
    let mut w = audit_support::writer(&path, "dropped", Compression::Zstd);
    let mut advisor = faultmargin::advisor::Advisor::new(scene.clone(), Default::default());
    let samples = synthetic_samples(25, scene.file.fluid.reference_pressure_pa);
    let mut decisions = 0;
    for s in &samples {
        let step = advisor.on_sample(s).unwrap();
        decisions += usize::from(step.decision.is_some());
        w.log_step(s, &step).unwrap();
    }
    drop(w);
    assert_eq!(decisions, 3);
    let text = err_text(&path);
    assert!(text.contains("recover"), "{text}");
    let out = tmp("dropped-recovered.mcap");
    let r = faultmargin::audit::recover::recover_file(&path, &out, Compression::Zstd).unwrap();
    assert_eq!(r.decisions, decisions);
    // Every input up to the last decision, with its forecasts and decisions; the 4 inputs
    // logged after it reached the file too, and are declared dropped, no link vouching for them.
    assert_eq!(r.messages, 21 + 2 * decisions, "{r:?}");
    assert!(
        r.skipped
            .iter()
            .any(|s| s.contains("4 record(s) after the last link")),
        "{r:?}"
    );
    let v = verify_file(&out).unwrap();
    assert_eq!(v.decisions as usize, decisions);
}
