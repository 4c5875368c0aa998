//! Independent readers of a log faultmargin wrote: the Python `mcap` + `mcap_ros2` libraries
//! decode every channel and the values match what was logged, field for field; `rosbags`'
//! `AnyReader` opens the same file and decodes it too. Both come from the interop venv and the
//! test fails (does not skip) without them.

mod common;

use faultmargin::audit::{
    self, AuditOptions, AuditWriter, Compression, FsyncPolicy, RunInfo, TOPIC_DECISION,
    TOPIC_DIAGNOSTICS, TOPIC_FORECAST, TOPIC_INPUT,
};
use faultmargin::msgs::{
    Decision, DiagnosticArray, DiagnosticStatus, FailureForecast, FluidPressure, Header, KeyValue,
    PressureSchedule, Time, decision_digest, sha256, to_cdr,
};
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::Path;

fn header(t_s: f64) -> Header {
    Header {
        stamp: Time::from_secs_f64(t_s).unwrap(),
        frame_id: "wellhead".into(),
    }
}

/// Writes a log exercising every field of every type; returns what was logged, per topic, in
/// order, as JSON values.
fn write_log(path: &Path, compression: Compression) -> BTreeMap<String, Vec<(u64, Value)>> {
    let run = RunInfo {
        run_id: "interop-1".into(),
        scene_name: "paper_L384".into(),
        scene_toml: faultmargin::scene::DEFAULT_SCENE_TOML.into(),
    };
    let options = AuditOptions {
        fsync: FsyncPolicy::Never,
        compression,
        ..AuditOptions::default()
    };
    let mut w = AuditWriter::create_with(path, &run, &options, &BTreeMap::new()).unwrap();
    let mut logged: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    // Through JSON text and back, so both sides go through the same float parser.
    let mut note = |topic: &str, h: &Header, v: Value| {
        let v: Value = serde_json::from_str(&v.to_string()).unwrap();
        logged
            .entry(topic.to_string())
            .or_default()
            .push((audit::stamp_ns(h.stamp), v))
    };
    let mut previous = [0u8; 32];
    let mut inputs = Sha256::new();
    for i in 0..40u32 {
        let t = 100.0 + 0.1 * i as f64;
        let sample = FluidPressure {
            header: header(t),
            fluid_pressure: 101_325.0 + 1234.5678 * i as f64 + 1e-3,
            variance: 0.25 + i as f64,
        };
        w.log_input(&sample).unwrap();
        inputs.update(to_cdr(&sample).unwrap());
        note(
            TOPIC_INPUT,
            &sample.header,
            serde_json::to_value(&sample).unwrap(),
        );
        if i == 7 {
            let diag = DiagnosticArray {
                header: header(t),
                status: vec![DiagnosticStatus {
                    level: DiagnosticStatus::LEVEL_WARN,
                    name: "faultmargin: input screening".into(),
                    message: "sample rejected: stamp older".into(),
                    hardware_id: "wellhead".into(),
                    values: vec![
                        KeyValue {
                            key: "rejection".into(),
                            value: "OutOfOrder".into(),
                        },
                        KeyValue {
                            key: "ü-unicode".into(),
                            value: "Δp = 3 Pa".into(),
                        },
                    ],
                }],
            };
            w.log_diagnostics(&diag).unwrap();
            note(
                TOPIC_DIAGNOSTICS,
                &diag.header,
                serde_json::to_value(&diag).unwrap(),
            );
        }
        if i % 10 == 9 {
            let k = (i / 10) as u64;
            let forecast = FailureForecast {
                header: header(t),
                margin_pa: 28_000.5 - k as f64,
                min_margin_pa: 12_000.25,
                horizon_s: 600.0,
                fails_within_horizon: k % 2 == 1,
                t_fail_s: if k == 0 { f64::NAN } else { 321.5 },
                p_fail_pa: 31_000.0 + k as f64,
                shut_in_fails: k == 2,
                shut_in_t_fail_s: 45.0,
                shut_in_min_margin_pa: -3.5,
                fraction_above_threshold: 0.125,
                threshold_pa: 28_571.428571428572,
                model: "staircase".into(),
                error_bound_pa: 0.01,
                compute_time_s: 0.0025,
            };
            let decision = Decision {
                header: header(t),
                sequence: k,
                action: if k == 3 {
                    "shut_in".into()
                } else {
                    "continue".into()
                },
                schedule: PressureSchedule {
                    header: header(t),
                    start_time: Time {
                        sec: 104,
                        nanosec: 5,
                    },
                    action: "continue".into(),
                    step_times_s: vec![0.0, 30.0, 60.0 + k as f64],
                    step_pressures_pa: vec![20_000.0, 21_000.5, 22_000.25],
                    equivalent_rate_pa_s: 33.3,
                    max_pressure_pa: 3.0e4,
                    max_rate_pa_s: 100.0,
                    min_margin_pa: 500.0,
                },
                forecast: FailureForecast {
                    compute_time_s: 0.0,
                    ..forecast.clone()
                },
                inputs_sha256: std::mem::replace(&mut inputs, Sha256::new())
                    .finalize()
                    .into(),
                previous_sha256: previous,
                reason: format!("decision {k}: margin above 500 Pa over the horizon"),
            };
            previous = decision_digest(&decision).unwrap();
            w.log_forecast(&forecast).unwrap();
            w.log_decision(&decision).unwrap();
            note(
                TOPIC_FORECAST,
                &forecast.header,
                serde_json::to_value(&forecast).unwrap(),
            );
            note(
                TOPIC_DECISION,
                &decision.header,
                serde_json::to_value(&decision).unwrap(),
            );
        }
    }
    w.finish().unwrap();
    assert_eq!(sha256(b"").len(), 32);
    logged
}

fn python_read(path: &Path) -> Value {
    let python = common::interop_python();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/audit_py/read_log.py");
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(path)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "read_log.py failed on {}:\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("read_log.py prints JSON")
}

fn check(compression: Compression) {
    let dir = std::env::temp_dir().join(format!(
        "fm-audit-interop-{}-{}",
        compression.name(),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("log.mcap");
    let logged = write_log(&path, compression);
    audit::verify::verify_file(&path).expect("our own verify accepts it");
    let py = python_read(&path);
    assert_eq!(py["profile"], "ros2");

    // mcap + mcap_ros2: every message, per topic in order, equal field for field.
    let mut seen: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for m in py["mcap"].as_array().unwrap() {
        assert_eq!(m["schema_encoding"], "ros2msg");
        assert_eq!(m["message_encoding"], "cdr");
        assert_eq!(m["log_time"], m["publish_time"]);
        let topic = m["topic"].as_str().unwrap().to_string();
        let expect_seq = seen.get(&topic).map_or(0, Vec::len) as u64;
        assert_eq!(m["sequence"].as_u64(), Some(expect_seq), "{topic}");
        seen.entry(topic)
            .or_default()
            .push((m["log_time"].as_u64().unwrap(), m["msg"].clone()));
    }
    assert_eq!(
        seen.keys().collect::<Vec<_>>(),
        logged.keys().collect::<Vec<_>>()
    );
    for (topic, want) in &logged {
        assert_eq!(seen[topic].len(), want.len(), "{topic}");
        for (i, (got, want)) in seen[topic].iter().zip(want).enumerate() {
            assert_eq!(got, want, "mcap_ros2: {topic} message {i} differs");
        }
    }
    let run = &py["metadata"][audit::METADATA_RUN];
    assert_eq!(run["run_id"], "interop-1");
    assert_eq!(run["program_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(
        run["scene_sha256"].as_str().unwrap(),
        audit::hex(&sha256(faultmargin::scene::DEFAULT_SCENE_TOML.as_bytes()))
    );
    assert_eq!(
        py["attachments"][audit::SCENE_ATTACHMENT],
        faultmargin::scene::DEFAULT_SCENE_TOML
    );
    assert_eq!(py["metadata"][audit::METADATA_END]["decisions"], "4");

    // rosbags AnyReader: same messages (it yields them in log-time order).
    let mut by_topic: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for m in py["rosbags"].as_array().unwrap() {
        by_topic
            .entry(m["topic"].as_str().unwrap().to_string())
            .or_default()
            .push((m["log_time"].as_u64().unwrap(), m["msg"].clone()));
    }
    for (topic, want) in &logged {
        let mut want = want.clone();
        want.sort_by_key(|(t, _)| *t);
        assert_eq!(by_topic[topic].len(), want.len(), "rosbags: {topic}");
        for (i, (got, want)) in by_topic[topic].iter().zip(&want).enumerate() {
            assert_eq!(got, want, "rosbags: {topic} message {i} differs");
        }
    }
    let types: Vec<(String, String)> = py["rosbags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["topic"].as_str().unwrap().into(),
                m["msgtype"].as_str().unwrap().into(),
            )
        })
        .collect();
    assert!(types.contains(&(
        TOPIC_DECISION.into(),
        "faultmargin_msgs/msg/Decision".into()
    )));
    assert!(types.contains(&(TOPIC_INPUT.into(), "sensor_msgs/msg/FluidPressure".into())));

    // What `recover` writes is read the same way, through its own indexes: the same messages
    // from both readers, the same metadata (a complete input keeps its end record) and scene.
    let recovered = dir.join("recovered.mcap");
    audit::recover::recover_file(&path, &recovered, compression).expect("recover");
    let py_recovered = python_read(&recovered);
    assert_eq!(py_recovered["mcap"], py["mcap"]);
    assert_eq!(py_recovered["rosbags"], py["rosbags"]);
    assert_eq!(py_recovered["metadata"][audit::METADATA_RUN], *run);
    assert_eq!(py_recovered["metadata"], py["metadata"]);
    assert_eq!(py_recovered["attachments"], py["attachments"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn python_mcap_and_rosbags_decode_every_channel_zstd() {
    check(Compression::Zstd);
}

#[test]
fn python_mcap_and_rosbags_decode_every_channel_uncompressed() {
    check(Compression::None);
}
