//! The node keeps its audit log by default: with no flag it writes a run folder under ./audit/
//! and says where, on stderr and in each `/diagnostics` status (`audit_log`); `--no-audit`
//! turns it off and it says so; a folder it cannot write stops it at start with exit 2, before
//! it advises anything.
#![cfg(feature = "ros")]

mod ros_support;

use faultmargin::audit::TOPIC_DIAGNOSTICS;
use faultmargin::audit::reader::{Mode, read_file};
use faultmargin::msgs::{DiagnosticArray, from_cdr};
use ros_support::RunningNode;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml");

fn fresh(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-audit-node-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn node_in(dir: &PathBuf, args: &[&str]) -> Command {
    let mut c = Command::new(ros_support::exe());
    c.args(["node", "--scene", SCENE])
        .args(args)
        .env("ROS_DOMAIN_ID", "227")
        .current_dir(dir);
    c
}

#[test]
fn with_no_flag_the_node_writes_a_run_folder_under_audit_and_says_where() {
    let dir = fresh("default");
    let node = RunningNode::start(node_in(&dir, &[]));
    // Past the first `/diagnostics` statuses (one a second).
    std::thread::sleep(Duration::from_millis(2500));
    let (status, _, log) = node.stop("INT", Duration::from_secs(10));
    assert!(status.success(), "{log}");
    assert!(log.contains("audit log: audit/faultmargin-"), "{log}");
    assert!(log.contains("audit log verified"), "{log}");
    let runs: Vec<PathBuf> = std::fs::read_dir(dir.join("audit"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let run = &runs[0];
    let name = run.file_name().unwrap().to_string_lossy().to_string();
    // faultmargin-YYYYMMDDTHHMMSSZ
    assert_eq!(name.len(), "faultmargin-20261224T162003Z".len(), "{name}");
    assert!(run.join(format!("{name}_0000.mcap")).is_file());
    assert!(run.join("metadata.yaml").is_file());
    // Each status names where the log goes.
    let c = read_file(&run.join(format!("{name}_0000.mcap")), Mode::Strict).unwrap();
    let id = c.channel_by_topic(TOPIC_DIAGNOSTICS).unwrap().id;
    let statuses: Vec<DiagnosticArray> = c
        .messages
        .iter()
        .filter(|m| m.channel_id == id)
        .map(|m| from_cdr(&m.data).unwrap())
        .collect();
    assert!(!statuses.is_empty());
    for s in &statuses {
        let kv = s.status[0].values.iter().find(|kv| kv.key == "audit_log");
        assert_eq!(
            kv.map(|kv| kv.value.as_str()),
            Some(format!("audit/{name}").as_str())
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_audit_turns_the_log_off_and_says_so() {
    let dir = fresh("off");
    let node = RunningNode::start(node_in(&dir, &["--no-audit"]));
    let (status, _, log) = node.stop("INT", Duration::from_secs(10));
    assert!(status.success(), "{log}");
    assert!(log.contains("audit log OFF (--no-audit)"), "{log}");
    assert!(!dir.join("audit").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_audit_folder_that_cannot_be_written_is_bad_input_at_start() {
    let dir = fresh("unwritable");
    // A regular file where the folder should be: no one, root included, can make a folder in it.
    let blocked = dir.join("blocked");
    std::fs::write(&blocked, b"not a folder").unwrap();
    let out = node_in(&dir, &["--audit", blocked.join("audit").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot open the audit log"), "{err}");
    assert!(err.contains("--no-audit"), "{err}");
    assert!(!err.contains("up on domain"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
