//! The live node under hostile input, over DDS: the real `faultmargin node` binary with an audit
//! log, driven by an independent Cyclone DDS peer (tests/peers/hostile_peer.py) that plays a
//! timed script of samples and records, with its own receive times, everything the node
//! publishes. Four runs, one node each:
//!
//! - stamps: a zero stamp first, then a 50 Hz series stamped in wall-clock time with a
//!   2³¹−1 s stamp and a `nanosec = 2·10⁹` stamp mid-run;
//! - pressure: a first sample of 10³⁰⁰ Pa, then the same series;
//! - extreme: a 1000 m fault of a 10⁻⁶ m²/s gouge (`--set fault.length_m=1000 --set
//!   fluid.diffusivity_m2_s=1e-6`), the same series: beyond the fd rung's work bound, every
//!   decision a hold naming why;
//! - slow: the same scene over a 250 s horizon, whose forecasts outlast the forecast deadline:
//!   overdue holds keep the cadence, and SIGINT comes with a forecast in flight.
//!
//! Each run must keep `/diagnostics` and the decisions at their cadence (measured on the peer's
//! side), report each hostile sample on `/diagnostics` (level and message), exit within 1 s of
//! SIGINT with a log that `faultmargin audit verify` accepts, and `faultmargin replay` of that
//! log must reproduce every decision byte for byte. The measured figures are printed;
//! `FAULTMARGIN_HOSTILE_KEEP=DIR` keeps each run's received messages and node log there.
#![cfg(feature = "ros")]

mod common;
mod ros_support;

use faultmargin::msgs::DiagnosticStatus;
use faultmargin::scene::Scene;
use ros_support::{Netns, Reaper, RunningNode, command, decision_payloads, faultmargin};
use serde_json::Value;
use std::path::Path;
use std::process::Stdio;
use std::sync::Mutex;
use std::time::Duration;

/// One node at a time: the runs measure cadence on a small machine.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The node's settings in every run: statuses and decisions twice a second, a forecast not back
/// within a quarter second answered by a hold.
const NODE_SETS: [&str; 5] = [
    "node.timing.diagnostics_period_s=0.5",
    "node.timing.warn_min_interval_s=0.1",
    "node.timing.staleness_s=2.0",
    "node.timing.forecast_deadline_s=0.25",
    "node.advisor.decision_period_s=0.5",
];
const DIAGNOSTICS_PERIOD_S: f64 = 0.5;
const DECISION_PERIOD_S: f64 = 0.5;

/// Samples per second of the series and its length (s).
const RATE_HZ: f64 = 50.0;
const SERIES_S: f64 = 2.5;

/// One sample of a script: when the peer sends it (s after the start), its stamp and pressure.
#[derive(Clone, Copy)]
struct Scripted {
    at_s: f64,
    sec: i32,
    nanosec: u32,
    pressure_pa: f64,
}

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock after 1970")
        .as_secs_f64()
}

/// The 50 Hz series: a slow ramp from 20 kPa excess, stamped `base_s` + its send time (the
/// sensor's clock reads the wall clock), starting `from_s` into the script.
fn series(base_s: f64, from_s: f64) -> Vec<Scripted> {
    let reference = Scene::builtin_default().file.fluid.reference_pressure_pa;
    let n = (SERIES_S * RATE_HZ) as usize;
    (0..n)
        .map(|k| {
            let at_s = from_s + k as f64 / RATE_HZ;
            let ns = ((base_s + at_s) * 1e9).round() as i64;
            Scripted {
                at_s,
                sec: (ns / 1_000_000_000) as i32,
                nanosec: (ns % 1_000_000_000) as u32,
                pressure_pa: reference + 2.0e4 + 10.0 * k as f64,
            }
        })
        .collect()
}

/// What one run measured.
struct Run {
    peer: Value,
    log: String,
    sigint_to_exit_s: f64,
}

impl Run {
    fn times(&self, what: &str, keep: impl Fn(&Value) -> bool) -> Vec<f64> {
        self.peer[what]
            .as_array()
            .unwrap()
            .iter()
            .filter(|m| keep(m))
            .map(|m| m["t"].as_f64().unwrap())
            .collect()
    }

    fn statuses(&self) -> &Vec<Value> {
        self.peer["diagnostics"].as_array().unwrap()
    }

    /// Whether a status of `level` has a message containing every one of `words`.
    fn reported(&self, level: u8, words: &[&str]) -> bool {
        self.statuses().iter().any(|s| {
            s["level"] == level && {
                let m = s["message"].as_str().unwrap();
                words.iter().all(|w| m.contains(w))
            }
        })
    }
}

/// Largest and mean interval between consecutive `times` within [from_s, to_s] (s).
fn intervals(times: &[f64], from_s: f64, to_s: f64) -> (f64, f64, usize) {
    let t: Vec<f64> = times
        .iter()
        .copied()
        .filter(|&t| (from_s..=to_s).contains(&t))
        .collect();
    assert!(
        t.len() >= 2,
        "fewer than two messages in [{from_s}, {to_s}] s: {times:?}"
    );
    let gaps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let max = gaps.iter().copied().fold(0.0, f64::max);
    (max, gaps.iter().sum::<f64>() / gaps.len() as f64, t.len())
}

/// Runs the node with the scene overrides `scene_sets` and the node settings `node_sets`
/// (`node.…`, after [`NODE_SETS`]) on `script`, stops it with SIGINT, verifies and replays its
/// log, and checks the cadence of statuses and decisions. The peer listens `listen_s` after its
/// last sample; SIGINT follows at once.
fn run(
    name: &str,
    scene_sets: &[&str],
    node_sets: &[&str],
    script: &[Scripted],
    listen_s: f64,
) -> Run {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let python = common::interop_python();
    let exe = ros_support::exe();
    let peer_script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/hostile_peer.py");
    let netns = Netns::try_new(&format!("hostile-{name}"));
    let domain = 100 + std::process::id() % 120;
    let dir = std::env::temp_dir().join(format!(
        "faultmargin-node-hostile-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let audit_path = dir.join("node-audit.mcap");
    let plan_path = dir.join("plan.json");
    let out_path = dir.join("peer-out.json");
    let plan = serde_json::json!({
        "namespace": "/faultmargin",
        "samples": script
            .iter()
            .map(|s| serde_json::json!([s.at_s, s.sec, s.nanosec, s.pressure_pa.to_bits()]))
            .collect::<Vec<_>>(),
        "listen_s": listen_s,
    });
    std::fs::write(&plan_path, plan.to_string()).unwrap();

    let mut node_cmd = command(&netns, &exe);
    node_cmd
        .args(["node", "--domain", &domain.to_string(), "--audit"])
        .arg(&audit_path);
    for s in NODE_SETS.iter().chain(node_sets).chain(scene_sets) {
        node_cmd.args(["--set", s]);
    }
    let node = RunningNode::start(node_cmd);
    let mut peer = Reaper(Some(
        command(&netns, &python)
            .arg(peer_script)
            .args(["--domain", &domain.to_string()])
            .arg("--plan")
            .arg(&plan_path)
            .arg("--out")
            .arg(&out_path)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the Cyclone DDS peer"),
    ));
    let (peer_status, _) = peer.wait_exit(Duration::from_secs(45));
    // While the node is still running: SIGINT, then its exit, timed.
    let (status, took, log) = node.stop("INT", Duration::from_secs(10));
    eprintln!("--- node log ({name}) ---\n{log}");
    assert!(peer_status.success(), "the peer failed ({peer_status})");
    assert!(status.success(), "node exit after SIGINT: {status}\n{log}");
    assert!(log.contains("audit log verified"), "{log}");
    // FAULTMARGIN_HOSTILE_KEEP=DIR keeps what the peer received and the node's log (a record).
    if let Some(keep) = std::env::var_os("FAULTMARGIN_HOSTILE_KEEP") {
        let keep = Path::new(&keep);
        std::fs::create_dir_all(keep).unwrap();
        std::fs::copy(&out_path, keep.join(format!("{name}-peer.json"))).unwrap();
        std::fs::write(keep.join(format!("{name}-node.log")), &log).unwrap();
    }
    let peer: Value = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(peer["failures"], serde_json::json!([]), "{peer}");

    let verified = faultmargin(&["audit".as_ref(), "verify".as_ref(), audit_path.as_os_str()]);
    assert!(verified.starts_with("OK"), "{verified}");
    assert!(verified.contains("closed by its writer"), "{verified}");
    replay_reproduces(&dir, &audit_path, scene_sets, node_sets);

    let run = Run {
        peer,
        log,
        sigint_to_exit_s: took.as_secs_f64(),
    };
    // Cadence over the script (the last sample sent, plus the settling half second).
    let end_s = script.last().unwrap().at_s + 0.5;
    let (diag_max, diag_mean, diag_n) = intervals(&run.times("diagnostics", |_| true), 0.0, end_s);
    let decisions = run.times("schedules", |_| true);
    let first = decisions.first().copied().expect("a decision");
    let (dec_max, dec_mean, dec_n) = intervals(&decisions, first, end_s);
    let computed: Vec<f64> = run.peer["forecasts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["compute_time_s"].as_f64().unwrap())
        .collect();
    let overdue = run.peer["schedules"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["frame_id"] == faultmargin::advisor::OVERDUE_FRAME_ID)
        .count();
    eprintln!(
        "node_hostile {name}: /diagnostics every {diag_mean:.3} s (max {diag_max:.3} s, {diag_n} \
         statuses); decisions every {dec_mean:.3} s (max {dec_max:.3} s, {dec_n} schedules, \
         {overdue} overdue holds, {} forecasts, longest compute {:.3} s); SIGINT to exit {:.3} s",
        computed.len(),
        computed.iter().copied().fold(0.0, f64::max),
        run.sigint_to_exit_s
    );
    assert!(
        diag_max <= DIAGNOSTICS_PERIOD_S + 0.35,
        "{name}: /diagnostics went quiet for {diag_max:.3} s"
    );
    assert!(
        dec_max <= DECISION_PERIOD_S + 0.5,
        "{name}: no decision for {dec_max:.3} s"
    );
    assert!(
        run.sigint_to_exit_s < 1.0,
        "{name}: {:.3} s from SIGINT to exit",
        run.sigint_to_exit_s
    );
    let _ = std::fs::remove_dir_all(&dir);
    run
}

/// `faultmargin replay` of the node's log, with the node's scene and advisor settings, gives the
/// same decision payloads, byte for byte.
fn replay_reproduces(dir: &Path, audit_path: &Path, scene_sets: &[&str], node_sets: &[&str]) {
    let scene_path = dir.join("scene.toml");
    std::fs::write(&scene_path, faultmargin::scene::DEFAULT_SCENE_TOML).unwrap();
    let replay_path = dir.join("replay.mcap");
    let mut args: Vec<std::ffi::OsString> = vec![
        "replay".into(),
        audit_path.into(),
        "--scene".into(),
        scene_path.into(),
        "--out".into(),
        replay_path.clone().into(),
    ];
    let advisor_sets = NODE_SETS
        .iter()
        .chain(node_sets)
        .filter_map(|s| s.strip_prefix("node."))
        .filter(|s| s.starts_with("advisor."));
    for s in scene_sets.iter().copied().chain(advisor_sets) {
        args.push("--set".into());
        args.push(s.into());
    }
    let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    let replayed = faultmargin(&args);
    eprintln!("{replayed}");
    faultmargin(&["audit".as_ref(), "verify".as_ref(), replay_path.as_os_str()]);
    let live = decision_payloads(audit_path);
    let again = decision_payloads(&replay_path);
    assert!(!live.is_empty());
    assert_eq!(live.len(), again.len(), "decision count live vs replay");
    for (k, (a, b)) in live.iter().zip(&again).enumerate() {
        assert!(
            a == b,
            "decision {k} differs between the live node and the replay"
        );
    }
}

fn sample(at_s: f64, sec: i32, nanosec: u32, pressure_pa: f64) -> Scripted {
    Scripted {
        at_s,
        sec,
        nanosec,
        pressure_pa,
    }
}

#[test]
fn zero_saturated_and_unnormalised_stamps_do_not_wedge_the_node() {
    let base_s = wall_s();
    let mut script = series(base_s, 0.1);
    let reference = script[0].pressure_pa;
    // A zero stamp first; 2³¹−1 s one second in; nanosec = 2·10⁹ at 1.5 s.
    script.insert(0, sample(0.0, 0, 0, reference));
    let k1 = script.iter().position(|s| s.at_s >= 1.0).unwrap();
    let s1 = script[k1];
    script.insert(k1 + 1, sample(s1.at_s + 0.005, i32::MAX, 0, s1.pressure_pa));
    let k2 = script.iter().position(|s| s.at_s >= 1.5).unwrap();
    let s2 = script[k2];
    script.insert(
        k2 + 1,
        sample(s2.at_s + 0.005, s2.sec, 2_000_000_000, s2.pressure_pa),
    );
    let r = run("stamps", &[], &[], &script, 1.0);
    // The zero stamp was the glitch: the forecaster restarts on the next sample, never
    // integrating through 1.7·10⁹ s.
    assert!(
        r.reported(
            DiagnosticStatus::LEVEL_WARN,
            &["forecast restarted", "since the last accepted sample"]
        ),
        "no restart WARN: {:?}",
        r.statuses()
    );
    assert!(
        r.reported(DiagnosticStatus::LEVEL_WARN, &["StampWindow", "2147483647"]),
        "the 2³¹−1 s stamp is not reported: {:?}",
        r.statuses()
    );
    assert!(
        r.reported(DiagnosticStatus::LEVEL_WARN, &["BadStamp", "2000000000 ns"]),
        "the nanosec = 2·10⁹ stamp is not reported: {:?}",
        r.statuses()
    );
    let last = r.statuses().last().unwrap();
    assert_eq!(last["values"]["rejected_stamp_window"], "1", "{last}");
    assert_eq!(last["values"]["rejected_bad_stamp"], "1", "{last}");
    assert!(r.log.contains("stopped after"), "{}", r.log);
}

#[test]
fn an_absurd_first_pressure_does_not_lock_the_node_out() {
    let base_s = wall_s();
    let mut script = series(base_s, 0.1);
    let first = script[0];
    script.insert(
        0,
        sample(0.0, first.sec, first.nanosec.saturating_sub(1), 1e300),
    );
    let r = run("pressure", &[], &[], &script, 1.0);
    assert!(
        r.reported(
            DiagnosticStatus::LEVEL_WARN,
            &["Implausible", "plausible band"]
        ),
        "the 10³⁰⁰ Pa sample is not reported: {:?}",
        r.statuses()
    );
    let last = r.statuses().last().unwrap();
    let accepted: usize = last["values"]["accepted"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        accepted,
        script.len() - 1,
        "every genuine sample accepted: {last}"
    );
    for s in r.peer["schedules"].as_array().unwrap() {
        for p in s["pressures"].as_array().unwrap() {
            let p = p.as_f64().unwrap();
            assert!(p.abs() < 1e7, "a schedule at {p} Pa: {s}");
        }
    }
}

#[test]
fn decisions_keep_their_cadence_on_an_extreme_scene() {
    let base_s = wall_s();
    let script = series(base_s, 0.0);
    let r = run("extreme", &EXTREME_SCENE, &[], &script, 1.0);
    // Whatever the rungs make of it, each decision is a forecast or a hold that says why (the
    // fd rung's work bound refuses this scene over the 600 s horizon): no trigger goes
    // unanswered, and an unforecast one is an ERROR naming its input.
    let stamp = |m: &Value| (m["sec"].as_i64(), m["nanosec"].as_i64());
    let forecast_stamps: Vec<_> = r.peer["forecasts"]
        .as_array()
        .unwrap()
        .iter()
        .map(stamp)
        .collect();
    let schedules = r.peer["schedules"].as_array().unwrap();
    let unforecast: Vec<&Value> = schedules
        .iter()
        .filter(|s| !forecast_stamps.contains(&stamp(s)))
        .collect();
    for s in &unforecast {
        assert_eq!(s["action"], "hold", "a decision without a forecast: {s}");
    }
    if !unforecast.is_empty() {
        assert!(
            r.reported(DiagnosticStatus::LEVEL_ERROR, &["no forecast from input #"]),
            "{:?}",
            r.statuses()
        );
    }
}

/// A 1000 m fault of a 10⁻⁶ m²/s gouge: diffusion across it takes 10¹² s.
const EXTREME_SCENE: [&str; 2] = ["fault.length_m=1000", "fluid.diffusivity_m2_s=1e-6"];

#[test]
fn a_forecast_in_flight_neither_stalls_decisions_nor_delays_sigint() {
    let base_s = wall_s();
    // Ending on a due sample, with SIGINT as soon as it is sent: its forecast is in flight.
    let mut script = series(base_s, 0.0);
    script.truncate(1 + (2.0 * RATE_HZ) as usize);
    // Over a 250 s horizon the extreme scene is within the work bound, and each forecast takes
    // longer than the deadline: decisions keep their cadence as overdue holds, and SIGINT comes
    // while one is in flight (tests/node_worker.rs has the late forecasts' own decisions).
    let r = run(
        "slow",
        &EXTREME_SCENE,
        &[
            "node.advisor.horizon_s=250",
            "node.advisor.tolerance_pa=1e5",
        ],
        &script,
        0.0,
    );
    let overdue = r.peer["schedules"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["frame_id"] == faultmargin::advisor::OVERDUE_FRAME_ID)
        .count();
    assert!(overdue > 0, "no overdue hold: {}", r.peer["schedules"]);
    assert!(
        r.reported(
            DiagnosticStatus::LEVEL_WARN,
            &["forecast overdue", "input #"]
        ),
        "{:?}",
        r.statuses()
    );
    assert!(
        !r.log.contains(" 0 forecast requests abandoned"),
        "a forecast in flight when SIGINT came:\n{}",
        r.log
    );
}
