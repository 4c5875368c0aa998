//! `faultmargin node` front: bad settings, a bad domain or a bad ROS argument exit 2 naming the
//! field before any DDS entity exists; an audit log that cannot be opened exits 2 saying so (never advises silently
//! without it).
#![cfg(feature = "ros")]

use std::process::Command;

fn node(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .arg("node")
        .args(args)
        .env("ROS_DOMAIN_ID", "231")
        .output()
        .expect("run faultmargin node");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn unknown_and_invalid_node_settings_name_the_field() {
    let (code, err) = node(&["--set", "node.timing.stale=1.0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("stale"), "{err}");
    let (code, err) = node(&["--set", "node.advisor.decision_period_s=-1"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("advisor.decision_period_s"), "{err}");
    let (code, err) = node(&["--config", "/nonexistent/node.toml"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/nonexistent/node.toml"), "{err}");
}

#[test]
fn a_bad_domain_is_refused_as_bad_input() {
    let (code, err) = node(&["--domain", "500"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("500"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .arg("node")
        .env("ROS_DOMAIN_ID", "999")
        .output()
        .expect("run faultmargin node");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("999"), "{err}");
}

/// A ROS argument rcl would refuse exits 2 naming it, before any DDS entity exists; so does a
/// parameter the settings refuse, with the settings' own reason.
#[test]
fn bad_ros_arguments_are_refused_as_bad_input() {
    for (args, needle) in [
        (&["--ros-args", "-r", "nonsense"][..], "nonsense"),
        (&["--ros-args", "--frobnicate"][..], "--frobnicate"),
        (
            &["--ros-args", "-r", "__ns:=relative"][..],
            "__ns:=relative",
        ),
        (
            &["--ros-args", "-p", "advisor.horizon_s:=-1"][..],
            "advisor.horizon_s",
        ),
        (&["--ros-args", "-p", "advisor.horizn_s:=1"][..], "horizn_s"),
        (
            &["--ros-args", "--params-file", "/nonexistent/p.yaml"][..],
            "/nonexistent/p.yaml",
        ),
        (&["--ros-args", "--log-level", "chatty"][..], "chatty"),
    ] {
        let (code, err) = node(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn an_audit_log_that_cannot_be_opened_stops_the_node_with_a_clear_message() {
    // A directory that does not exist: no writer, stub or real, can create this file.
    let path = std::path::PathBuf::from(format!(
        "/nonexistent-faultmargin-dir-{}/audit.mcap",
        std::process::id()
    ));
    let (code, err) = node(&["--audit", path.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("cannot open the audit log"), "{err}");
    assert!(err.contains(path.to_str().unwrap()), "{err}");
}

mod ros_support;

/// A log past `audit.verify_on_exit_max_bytes` is finished at SIGINT but not verified there (the
/// exit stays short whatever the log's length), the node says how to check it, and it verifies.
#[test]
fn a_log_too_long_to_verify_on_exit_is_finished_and_named() {
    let dir = std::env::temp_dir().join(format!("faultmargin-exit-verify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let audit = dir.join("node.mcap");
    let mut cmd = Command::new(ros_support::exe());
    cmd.args(["node", "--domain", "229", "--audit"])
        .arg(&audit)
        .args(["--set", "node.audit.verify_on_exit_max_bytes=1"]);
    let node = ros_support::RunningNode::start(cmd);
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (status, took, log) = node.stop("INT", std::time::Duration::from_secs(10));
    assert!(status.success(), "{status}\n{log}");
    assert!(took.as_secs_f64() < 1.0, "exit took {took:?}\n{log}");
    assert!(log.contains("audit log not verified on exit"), "{log}");
    assert!(log.contains("faultmargin audit verify"), "{log}");
    let verified =
        ros_support::faultmargin(&["audit".as_ref(), "verify".as_ref(), audit.as_os_str()]);
    assert!(verified.starts_with("OK"), "{verified}");
    std::fs::remove_dir_all(&dir).ok();
}
