//! Replay of a real rosbag2 recording written by the Python `rosbags` library (FluidPressure at
//! 10 Hz with noise, a 3 s gap, one out-of-order stamp, plus a Temperature topic): the CLI replays
//! the bag directory and the bare .mcap into logs that `audit verify` accepts; the out-of-order
//! sample is rejected and logged on /diagnostics; every sample is logged in recording order; and
//! the decisions are byte-identical to driving the advisor directly (what the live node does) and
//! across replays. The same samples written the other ways rosbag2 and rosbags write a bag
//! (zstd and lz4 chunks, the file zstd-compressed whole, each message zstd-compressed,
//! big-endian CDR) replay to the same decisions.

mod common;

use faultmargin::advisor::{Advisor, AdvisorSettings};
use faultmargin::audit::reader::{Mode, read_file};
use faultmargin::audit::{TOPIC_DECISION, TOPIC_DIAGNOSTICS, TOPIC_INPUT, verify::verify_file};
use faultmargin::msgs::{DiagnosticArray, FluidPressure, from_cdr, to_cdr};
use faultmargin::scene::Scene;
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_faultmargin");
const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L384.toml");

fn payloads(path: &Path, topic: &str) -> Vec<Vec<u8>> {
    let c = read_file(path, Mode::Strict).unwrap();
    c.messages
        .iter()
        .filter(|m| c.channels[&m.channel_id].topic == topic)
        .map(|m| m.data.clone())
        .collect()
}

fn replay(recording: &Path, out: &Path) -> serde_json::Value {
    replay_with(recording, out, &[])
}

fn replay_with(recording: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let o = Command::new(BIN)
        .arg("replay")
        .arg(recording)
        .args(["--scene", SCENE, "--json", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "replay {}: {}",
        recording.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Writes the test recording at `bag` with the rosbags writer, as `variant` says (see
/// `tests/audit_py/write_recording.py`); the samples written, in order.
fn write_bag(bag: &Path, variant: &str) -> Vec<serde_json::Value> {
    let scene = Scene::from_path(Path::new(SCENE), &[]).unwrap();
    let o = Command::new(common::interop_python())
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/audit_py/write_recording.py"
        ))
        .arg(bag)
        .arg(scene.file.fluid.reference_pressure_pa.to_string())
        .arg(variant)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "write_recording.py {variant}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn scratch_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn rosbags_recording_replays_to_a_verified_reproducible_log() {
    let dir = scratch_dir("audit-replay");
    let bag = dir.join("bag");
    let scene = Scene::from_path(Path::new(SCENE), &[]).unwrap();
    let written = write_bag(&bag, "plain");
    assert!(bag.join("metadata.yaml").exists());

    let log = dir.join("replay.mcap");
    let report = replay(&bag, &log);
    assert_eq!(report["topic"], "/wellhead/pressure");
    assert_eq!(report["samples"].as_u64(), Some(written.len() as u64));
    assert_eq!(report["rejected"]["OutOfOrder"].as_u64(), Some(1));
    let verified = verify_file(&log).expect("audit verify accepts the replay log");
    assert_eq!(verified.decisions, report["decisions"].as_u64().unwrap());
    assert!(verified.decisions > 20);

    // Every sample logged, in recording order, with its values.
    let inputs: Vec<FluidPressure> = payloads(&log, TOPIC_INPUT)
        .iter()
        .map(|p| from_cdr(p).unwrap())
        .collect();
    assert_eq!(inputs.len(), written.len());
    for (got, want) in inputs.iter().zip(&written) {
        assert_eq!(got.header.stamp.sec as i64, want["sec"].as_i64().unwrap());
        assert_eq!(
            got.header.stamp.nanosec as u64,
            want["nanosec"].as_u64().unwrap()
        );
        assert!((got.fluid_pressure - want["fluid_pressure"].as_f64().unwrap()).abs() < 1e-6);
    }
    // The out-of-order sample is on /diagnostics with its reason.
    let diags: Vec<DiagnosticArray> = payloads(&log, TOPIC_DIAGNOSTICS)
        .iter()
        .map(|p| from_cdr(p).unwrap())
        .collect();
    assert_eq!(diags.len(), 1);
    assert!(
        diags[0].status[0]
            .message
            .contains("older than the last accepted")
    );
    assert!(
        diags[0].status[0]
            .values
            .iter()
            .any(|kv| kv.key == "rejection" && kv.value == "OutOfOrder")
    );

    // Byte-identical to the advisor driven directly (the live node's path) ...
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    let mut direct = Vec::new();
    for s in &inputs {
        if let Some(d) = advisor.on_sample(s).unwrap().decision {
            direct.push(to_cdr(&d).unwrap());
        }
    }
    let replayed = payloads(&log, TOPIC_DECISION);
    assert_eq!(replayed, direct);
    // ... and across replays, from the bag directory or its bare .mcap.
    let again = dir.join("again.mcap");
    replay(&bag.join("bag.mcap"), &again);
    assert_eq!(payloads(&again, TOPIC_DECISION), replayed);
    verify_file(&again).unwrap();

    // A topic that is absent lists what is there.
    let o = Command::new(BIN)
        .arg("replay")
        .arg(&bag)
        .args(["--topic", "/wellhead/flow", "--scene", SCENE, "--out"])
        .arg(dir.join("x.mcap"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains("/wellhead/pressure (sensor_msgs/msg/FluidPressure)")
            && e.contains("/wellhead/temperature (sensor_msgs/msg/Temperature)"),
        "{e}"
    );
    // The wrong type on the chosen topic.
    let o = Command::new(BIN)
        .arg("replay")
        .arg(&bag)
        .args([
            "--topic",
            "/wellhead/temperature",
            "--scene",
            SCENE,
            "--out",
        ])
        .arg(dir.join("y.mcap"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("carries sensor_msgs/msg/Temperature"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A log written the way the node writes it, with stale holds (`Advisor::on_silence`) before the
/// first sample, mid-run and at the end: it verifies, and replaying it (the log as recording)
/// re-issues the holds at their stamps and reproduces every decision byte for byte.
#[test]
fn stale_holds_in_a_node_log_are_reproduced_by_replay() {
    use faultmargin::advisor::is_silence_decision;
    use faultmargin::audit::replay::{read_recording, replay_with_silences};
    use faultmargin::audit::{AuditOptions, AuditWriter, FsyncPolicy, RunInfo};
    use faultmargin::msgs::{Decision, Header, Time};

    let dir = scratch_dir("audit-silence");
    let scene = Scene::from_path(Path::new(SCENE), &[]).unwrap();
    let reference = scene.file.fluid.reference_pressure_pa;
    let run = RunInfo {
        run_id: "silence".into(),
        scene_name: scene.file.name.clone(),
        scene_toml: std::fs::read_to_string(SCENE).unwrap(),
    };
    let options = AuditOptions {
        fsync: FsyncPolicy::Never,
        ..AuditOptions::default()
    };
    let sample = |t_ns: i64, p: f64| FluidPressure {
        header: Header {
            stamp: Time {
                sec: (t_ns / 1_000_000_000) as i32,
                nanosec: (t_ns % 1_000_000_000) as u32,
            },
            frame_id: "s".into(),
        },
        fluid_pressure: p,
        variance: 0.0,
    };
    let live_path = dir.join("live.mcap");
    let mut writer =
        AuditWriter::create_with(&live_path, &run, &options, &Default::default()).unwrap();
    let mut advisor = Advisor::new(scene.clone(), AdvisorSettings::default());
    let hold = |advisor: &mut Advisor, writer: &mut AuditWriter, sec: i32| {
        let d = advisor.on_silence(Time { sec, nanosec: 7 }).unwrap();
        assert!(is_silence_decision(&d));
        writer.log_decision(&d).unwrap();
    };
    hold(&mut advisor, &mut writer, 50);
    for i in 0..40i64 {
        // 10 Hz from t = 100 s; a NaN at i = 5 (rejected, still an input); silence after i = 19.
        let p = if i == 5 {
            f64::NAN
        } else {
            reference + 2.0e4 + 100.0 * i as f64
        };
        let t_ns = 100_000_000_000 + i * 100_000_000 + if i >= 20 { 5_000_000_000 } else { 0 };
        if i == 20 {
            hold(&mut advisor, &mut writer, 104);
        }
        let s = sample(t_ns, p);
        let step = advisor.on_sample(&s).unwrap();
        writer.log_step(&s, &step).unwrap();
    }
    hold(&mut advisor, &mut writer, 200);
    writer.finish().unwrap();
    verify_file(&live_path).expect("the node-style log verifies");

    let rec = read_recording(&live_path, None).unwrap();
    assert_eq!(rec.samples.len(), 40);
    let at: Vec<usize> = rec.silences.iter().map(|&(n, _)| n).collect();
    assert_eq!(at, [0, 20, 40]);
    let replay_path = dir.join("replay.mcap");
    let mut writer =
        AuditWriter::create_with(&replay_path, &run, &options, &Default::default()).unwrap();
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    let report =
        replay_with_silences(&rec.samples, &rec.silences, &mut advisor, &mut writer).unwrap();
    writer.finish().unwrap();
    verify_file(&replay_path).expect("the replay verifies");
    assert_eq!(report.silences, 3);
    let live = payloads(&live_path, TOPIC_DECISION);
    let again = payloads(&replay_path, TOPIC_DECISION);
    assert_eq!(live.len() as u64, report.decisions);
    assert_eq!(live, again, "decisions byte for byte, holds included");
    let decoded: Vec<Decision> = live.iter().map(|b| from_cdr(b).unwrap()).collect();
    // The first hold knows no pressure; the mid-run one holds the last accepted pressure, and
    // the first sample after it makes a decision.
    assert!(decoded[0].schedule.step_pressures_pa.is_empty());
    assert_eq!(decoded[0].forecast.model, "none");
    let mid = decoded
        .iter()
        .position(|d| is_silence_decision(d) && d.header.stamp.sec == 104)
        .unwrap();
    assert_eq!(
        decoded[mid].schedule.step_pressures_pa,
        vec![2.0e4 + 1900.0]
    );
    assert!(!is_silence_decision(&decoded[mid + 1]));
    assert_eq!(decoded[mid + 1].header.stamp.sec, 107);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The chunk compressions of an MCAP file, in order.
fn chunk_compressions(file: &Path) -> Vec<String> {
    use faultmargin::audit::reader::{Event, WalkOptions, open, walk};
    let (mut f, len) = open(file).unwrap();
    let mut found = Vec::new();
    walk(&mut f, len, WalkOptions::FOREIGN, &mut |event| {
        if let Event::ChunkStart { header, .. } = event {
            found.push(header.compression.clone());
        }
        Ok(())
    })
    .unwrap();
    found
}

/// The same samples written by the rosbags writer the ways rosbag2 writes a bag replay to the
/// plain little-endian bag's decisions, byte for byte. Each variant is checked to be what it
/// claims (the file's bytes, the payloads' first bytes, the chunk compression), so a writer
/// that quietly fell back to the plain form would fail here.
#[test]
fn compressed_and_big_endian_bags_replay_to_the_plain_bags_decisions() {
    const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];
    let dir = scratch_dir("audit-replay-variants");
    // A decision every 5 s of stamps keeps the six replays cheap.
    let fast = ["--set", "advisor.decision_period_s=5"];
    let plain = dir.join("plain");
    let written = write_bag(&plain, "plain");
    let plain_log = dir.join("plain.mcap");
    let report = replay_with(&plain, &plain_log, &fast);
    assert_eq!(report["samples"].as_u64(), Some(written.len() as u64));
    let want = payloads(&plain_log, TOPIC_DECISION);
    assert!(want.len() >= 5, "{} decisions", want.len());

    let pressure = |file: &Path| -> Vec<Vec<u8>> { payloads(file, "/wellhead/pressure") };
    for variant in ["storage", "file", "message", "big-endian", "lz4"] {
        let bag = dir.join(variant);
        assert_eq!(write_bag(&bag, variant), written, "{variant}: same samples");
        let recorded = match variant {
            "lz4" => bag.clone(),
            "file" => bag.join("file.mcap.zstd"),
            _ => bag.join(format!("{variant}.mcap")),
        };
        match variant {
            "storage" => assert!(chunk_compressions(&recorded).iter().all(|c| c == "zstd")),
            "lz4" => assert!(chunk_compressions(&recorded).iter().all(|c| c == "lz4")),
            "file" => {
                let bytes = std::fs::read(&recorded).unwrap();
                assert_eq!(
                    bytes[..4],
                    ZSTD_MAGIC,
                    "the storage file is one zstd stream"
                );
                let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
                assert!(meta.contains("compression_mode: file"), "{meta}");
            }
            "message" => assert!(pressure(&recorded).iter().all(|p| p[..4] == ZSTD_MAGIC)),
            _ => assert!(pressure(&recorded).iter().all(|p| p[..4] == [0, 0, 0, 0])),
        }
        let log = dir.join(format!("{variant}-replay.mcap"));
        let report = replay_with(&bag, &log, &fast);
        assert_eq!(
            report["samples"].as_u64(),
            Some(written.len() as u64),
            "{variant}"
        );
        assert_eq!(payloads(&log, TOPIC_DECISION), want, "{variant}: decisions");
        assert_eq!(
            payloads(&log, TOPIC_INPUT),
            payloads(&plain_log, TOPIC_INPUT),
            "{variant}: every sample logged as the plain bag's"
        );
    }
    // A file-compressed storage file given alone, and a bag whose metadata names a compression
    // this reader does not have.
    let alone = dir.join("alone.mcap");
    replay_with(&dir.join("file/file.mcap.zstd"), &alone, &fast);
    assert_eq!(payloads(&alone, TOPIC_DECISION), want);
    let meta = dir.join("file/metadata.yaml");
    let text = std::fs::read_to_string(&meta).unwrap();
    std::fs::write(
        &meta,
        text.replace("compression_format: zstd", "compression_format: lz4"),
    )
    .unwrap();
    let o = Command::new(BIN)
        .arg("replay")
        .arg(dir.join("file"))
        .args(["--scene", SCENE])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("`lz4`") && e.contains("supported: zstd"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
