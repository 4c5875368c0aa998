//! Replay of a real rosbag2 recording written by the Python `rosbags` library (FluidPressure at
//! 10 Hz with noise, a 3 s gap, one out-of-order stamp, plus a Temperature topic): the CLI replays
//! the bag directory and the bare .mcap into logs that `audit verify` accepts; the out-of-order
//! sample is rejected and logged on /diagnostics; every sample is logged in recording order; and
//! the decisions are byte-identical to driving the advisor directly (what the live node does) and
//! across replays.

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
    let o = Command::new(BIN)
        .arg("replay")
        .arg(recording)
        .args(["--scene", SCENE, "--json", "--out"])
        .arg(out)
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

#[test]
fn rosbags_recording_replays_to_a_verified_reproducible_log() {
    let dir = std::env::temp_dir().join(format!("fm-audit-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bag = dir.join("bag");
    let scene = Scene::from_path(Path::new(SCENE), &[]).unwrap();
    let o = Command::new(common::interop_python())
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/audit_py/write_recording.py"
        ))
        .arg(&bag)
        .arg(scene.file.fluid.reference_pressure_pa.to_string())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "write_recording.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let written: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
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
