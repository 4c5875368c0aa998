//! Inputs that cannot be misread and answers that keep one convention, through the CLI: the
//! pressure column must say absolute or excess, a history far from the scene's P0 is warned
//! about, margins are unclamped, the shipped recording replays identically, and the small
//! refusals (`profile --points 1`) say why.

mod cli_support;

use cli_support::run;
use std::path::PathBuf;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-cli-inputs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

#[test]
fn excess_values_under_a_bare_pressure_header_are_refused_naming_both_headers() {
    let path = write(
        "bare.csv",
        "time_s,pressure_pa\n0,20000\n1,21000\n2,22000\n",
    );
    let p = path.to_str().unwrap();
    for args in [
        vec!["forecast", "--history", p],
        vec!["plan", "--history", p],
        vec!["forecast", "--schedule", p],
    ] {
        let out = run(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("`time_s,absolute_pressure_pa`"),
            "{args:?}: {err}"
        );
        assert!(
            err.contains("`time_s,excess_pressure_pa`"),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn the_scene_has_no_second_switch_for_the_pressure_kind() {
    let out = run(&["scene", "--set", "injection.measured_pressure=\"excess\""]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("names the pressure's kind in its header"),
        "{err}"
    );
}

#[test]
fn a_history_100_kpa_from_p0_is_warned_about_naming_the_likely_mix_up() {
    // Excess readings labelled absolute: 20 kPa absolute is 81 kPa below the reference, and
    // 221 kPa "excess" readings are absolute values under the excess header.
    let absolute = write("abs.csv", "time_s,absolute_pressure_pa\n0,1000\n1,1000\n");
    let out = run(&[
        "forecast",
        "--history",
        absolute.to_str().unwrap(),
        "--json",
    ]);
    let err = stderr(&out);
    assert!(
        err.contains("excess values under an `absolute_pressure_pa` header"),
        "{err}"
    );
    let excess = write("exc.csv", "time_s,excess_pressure_pa\n0,121325\n1,121325\n");
    let out = run(&["forecast", "--history", excess.to_str().unwrap(), "--json"]);
    let err = stderr(&out);
    assert!(
        err.contains("absolute values under an `excess_pressure_pa` header"),
        "{err}"
    );
    // The shipped example sits near P0: no warning.
    let shipped = format!("{ROOT}/examples/history_staircase.csv");
    let out = run(&["forecast", "--history", &shipped, "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        !stderr(&out).contains("check the header"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_failing_forecast_reports_its_smallest_margin_unclamped() {
    let shipped = format!("{ROOT}/examples/history_staircase.csv");
    let out = run(&[
        "forecast",
        "--history",
        &shipped,
        "--horizon-s",
        "60",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let f: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(f["fails_within_horizon"], true, "{f}");
    let min = f["min_margin_pa"].as_f64().unwrap();
    // Past the failure the centre goes on rising with the staircase: the margin is negative,
    // and no larger than the shut-in limit P_c − P^b now (the boundary only rises from here).
    assert!(min < 0.0, "{f}");
    assert!(min <= f["shut_in_min_margin_pa"].as_f64().unwrap(), "{f}");
}

#[test]
fn the_shipped_recording_replays_with_no_other_argument_and_says_it_reproduces() {
    let recording = format!("{ROOT}/tests/data/sample-run.mcap");
    let out = run(&["replay", &recording]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", stderr(&out));
    let line = text
        .lines()
        .find(|l| l.contains("decisions identical to the recorded ones"))
        .unwrap_or_else(|| panic!("no comparison line: {text}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(words[1], "of", "{line}");
    assert_eq!(words[0], words[2], "{line}");
    assert_ne!(words[0], "0", "{line}");
    // With another advisor setting the decisions differ, and the first that does is named.
    let out = run(&["replay", &recording, "--set", "advisor.horizon_s=30"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("before the first that differs: decision"),
        "{text}"
    );
}

#[test]
fn a_profile_needs_two_points_and_says_so() {
    for points in ["0", "1"] {
        let out = run(&[
            "profile",
            "--boundary-pressure",
            "0.3sn",
            "--points",
            points,
        ]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{points}: {err}");
        assert!(err.contains("at least 2 points"), "{err}");
    }
    let out = run(&[
        "profile",
        "--boundary-pressure",
        "0.3sn",
        "--points",
        "2",
        "--json",
    ]);
    let p: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(p["x_m"].as_array().unwrap().len(), 2);
}

#[test]
fn no_plan_candidate_is_listed_twice() {
    let out = run(&["plan", "--allow-transient", "--target", "0.3sn"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", stderr(&out));
    let names: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.contains("candidates compared"))
        .skip(2)
        .take_while(|l| l.starts_with("    "))
        .map(|l| l.trim().split("  ").next().unwrap_or(""))
        .collect();
    assert!(names.len() >= 2, "{text}");
    let mut unique = names.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), names.len(), "{names:?}");
}

#[test]
fn the_audit_log_names_the_kind_of_its_pressures_and_its_reference() {
    let recording = format!("{ROOT}/tests/data/sample-run.mcap");
    let out = run(&["audit", "show", "--json", &recording]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &s["pressures"];
    assert_eq!(p["reference_from"], "run metadata", "{p}");
    assert_eq!(p["reference_pressure_pa"], 101325.0, "{p}");
    assert_eq!(
        (&p["input"], &p["forecast"]),
        (&"absolute".into(), &"excess".into())
    );
    // The run id reads as a time: the ISO 8601 second the node started.
    let id = s["run"]["run_id"].as_str().unwrap_or_default();
    assert!(
        id.len() > 20 && id.as_bytes()[10] == b'T' && id.contains("Z-"),
        "{id}"
    );
    let text = String::from_utf8_lossy(&run(&["audit", "show", &recording]).stdout).to_string();
    assert!(
        text.contains("pressures: inputs absolute; forecasts and schedules excess over the reference 101325 Pa"),
        "{text}"
    );
    assert!(text.contains("P_c excess (Pa)"), "{text}");
}
