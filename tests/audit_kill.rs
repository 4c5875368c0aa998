//! The node's audit log survives SIGKILL: `faultmargin node --scene configs/paper_L72.toml` with
//! no other flag (so into ./audit/, its default), fed at 1 kHz by `faultmargin demo-source`, is
//! killed at a random moment; `audit recover RUN` + `audit verify RUN` then hold every sample up
//! to the last flush. The loss is measured as the time from the last sample on record (its stamp
//! is the source's wall clock at publishing) to the kill, and the samples the 1 kHz source sent
//! in it. `FM_AUDIT_KILLS=N` kills N times instead of once (the record
//! docs/runs/2026-12-24-audit-kill/ is N = 10); `FM_AUDIT_KILL_RECORD=FILE` writes each trial's
//! figures there as JSON lines.
#![cfg(feature = "ros")]

mod common;
mod ros_support;

use faultmargin::audit::reader::{Mode, read_file};
use faultmargin::audit::verify::verify_run;
use faultmargin::audit::{TOPIC_INPUT, folder::run_files};
use faultmargin::msgs::{FluidPressure, from_cdr};
use ros_support::{Netns, Reaper, RunningNode, command};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml");
const RATE_HZ: f64 = 1000.0;
/// `audit.flush_s` of configs/node.toml.
const FLUSH_S: f64 = faultmargin::ros::settings::DEFAULT_AUDIT_FLUSH_S;

fn kills() -> usize {
    std::env::var("FM_AUDIT_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
}

fn epoch_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The input stamps (s) of a run folder's files, in log order.
fn input_stamps(run: &Path) -> Vec<f64> {
    let mut stamps = Vec::new();
    for file in run_files(run).unwrap() {
        let c = read_file(&file, Mode::Strict).unwrap();
        let id = c.channel_by_topic(TOPIC_INPUT).unwrap().id;
        for m in c.messages.iter().filter(|m| m.channel_id == id) {
            let s = from_cdr::<FluidPressure>(&m.data).unwrap();
            stamps.push(s.header.stamp.as_secs_f64());
        }
    }
    stamps
}

fn the_run_folder(dir: &Path) -> PathBuf {
    let audit = dir.join("audit");
    let runs: Vec<PathBuf> = std::fs::read_dir(&audit)
        .unwrap_or_else(|e| panic!("no audit folder {}: {e}", audit.display()))
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    runs[0].clone()
}

#[test]
fn sigkill_of_the_node_loses_only_what_came_after_the_last_flush() {
    let exe = ros_support::exe();
    let netns = Netns::try_new("audit-kill");
    let mut rng = common::SplitMix(0x00c0_ffee_4b1d);
    let record = std::env::var_os("FM_AUDIT_KILL_RECORD").map(PathBuf::from);
    let mut lines = Vec::new();
    for trial in 0..kills() {
        let domain = 100 + (std::process::id() as usize + trial) % 120;
        let dir =
            std::env::temp_dir().join(format!("fm-audit-kill-{}-{trial}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();

        let mut node_cmd = command(&netns, &exe);
        node_cmd
            .args(["node", "--scene", SCENE])
            .env("ROS_DOMAIN_ID", domain.to_string())
            .current_dir(&dir);
        let mut node = RunningNode::start(node_cmd);
        assert!(
            node.log().contains("audit log: audit/faultmargin-"),
            "{}",
            node.log()
        );
        let _source = Reaper(Some(
            command(&netns, &exe)
                .args(["demo-source", "--scene", SCENE, "--rate-hz", "1000"])
                .env("ROS_DOMAIN_ID", domain.to_string())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("start demo-source"),
        ));
        // Past the source's discovery and the first decisions, at a random moment.
        let wait_s = 2.0 + rng.unit() * 4.0;
        std::thread::sleep(Duration::from_secs_f64(wait_s));
        let killed_at_s = epoch_s();
        node.child.0.as_mut().unwrap().kill().expect("SIGKILL");
        let (status, _) = node.child.wait_exit(Duration::from_secs(5));
        assert!(!status.success());
        drop(_source);

        let run = the_run_folder(&dir);
        let recovered =
            ros_support::faultmargin(&["audit".as_ref(), "recover".as_ref(), run.as_os_str()]);
        let verified =
            ros_support::faultmargin(&["audit".as_ref(), "verify".as_ref(), run.as_os_str()]);
        assert!(verified.contains("OK run folder"), "{verified}");
        let report = verify_run(&run).unwrap();
        // Only the cut tail: recover declared no gap inside the log.
        let last = report.files.last().unwrap();
        let declared = last.recovered.clone().unwrap_or_default();
        assert!(declared.len() <= 1, "gaps declared: {declared:?}");

        let stamps = input_stamps(&run);
        assert!(
            stamps.len() > 500,
            "only {} samples on record",
            stamps.len()
        );
        let last_s = *stamps.last().unwrap();
        let lost_s = killed_at_s - last_s;
        let lost_samples = (lost_s * RATE_HZ).round() as u64;
        let line = serde_json::json!({
            "trial": trial,
            "killed_after_s": (wait_s * 1e3).round() / 1e3,
            "decisions_on_record": report.decisions,
            "samples_on_record": stamps.len(),
            "lost_ms": (lost_s * 1e6).round() / 1e3,
            "lost_samples_at_1khz": lost_samples,
            "recover": recovered.lines().next().unwrap_or_default(),
        });
        eprintln!("{line}");
        lines.push(line.to_string());
        // The flush cadence plus the wait of a sample in DDS and the node's queue (a drain is
        // at most 50 ms) and this machine's scheduling: far under half a second.
        assert!(
            lost_s < FLUSH_S + 0.4,
            "trial {trial}: {:.0} ms of samples lost (flush every {FLUSH_S} s)",
            lost_s * 1e3
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    if let Some(path) = record {
        std::fs::write(path, lines.join("\n") + "\n").unwrap();
    }
}
