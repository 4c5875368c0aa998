//! Interop: `faultmargin node` driven by an independent DDS implementation (Python Cyclone DDS,
//! tests/peers/ros_peer.py). The peer publishes a measured series as
//! `sensor_msgs/msg/FluidPressure`, receives `PressureSchedule` and `FailureForecast`, and the
//! test compares them byte for byte with the same scene and series run through the advisor
//! offline (a paced series, then an unpaced burst the node must drain); then NaN / out-of-order /
//! duplicate / negative / jump samples must each be named in a WARN on
//! `/diagnostics`; then silence must give STALE and a "hold" schedule. The node must stop cleanly
//! on SIGTERM. Then its MCAP audit log must pass `faultmargin audit verify`, and `faultmargin
//! replay` of that log (its input channel: every sample in the order the node received it,
//! rejected ones included, and its stale holds, re-issued at their logged stamps) must reproduce
//! every decision payload byte for byte. Isolated in a network namespace when `ip netns` works
//! (root), on loopback otherwise. Fails loudly, never skips, without the Python peer.
#![cfg(feature = "ros")]

mod common;
mod ros_support;

use faultmargin::advisor::{Advisor, is_silence_decision};
use faultmargin::msgs::{
    FailureForecast, FluidPressure, Header, PressureSchedule, Time, from_cdr, to_cdr,
};
use faultmargin::ros::settings::{DEFAULT_NODE_TOML, NodeSettings};
use faultmargin::scene::Scene;
use ros_support::{Netns, Reaper, RunningNode, command};
use std::process::Stdio;
use std::time::{Duration, Instant};

/// The series starts at the test's wall-clock second, as a sensor's stamps do: the node refuses
/// stamps outside its window around the receive time (`timing.max_stamp_offset_s`).
fn base_s() -> i32 {
    static BASE: std::sync::OnceLock<i32> = std::sync::OnceLock::new();
    *BASE.get_or_init(|| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("clock after 1970");
        i32::try_from(now.as_secs()).expect("before 2038")
    })
}

fn stamp(i: u32) -> Time {
    Time {
        sec: base_s() + (i / 100) as i32,
        nanosec: (i % 100) * 10_000_000,
    }
}

fn sample(t: Time, p: f64) -> FluidPressure {
    FluidPressure {
        header: Header {
            stamp: t,
            frame_id: "peer_sensor".into(),
        },
        fluid_pressure: p,
        variance: 0.0,
    }
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

#[test]
fn node_interoperates_with_cyclone_dds() {
    let python = common::interop_python();
    let exe = ros_support::exe();
    let peer_script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/ros_peer.py");
    let domain = 20 + std::process::id() % 200;
    // FAULTMARGIN_INTEROP_LOOPBACK=1 forces the loopback path (to test it where netns works).
    let netns = if std::env::var_os("FAULTMARGIN_INTEROP_LOOPBACK").is_some() {
        None
    } else {
        Netns::try_new("ros")
    };
    eprintln!(
        "ros_interop: domain {domain}, {}",
        match &netns {
            Some(ns) => format!("network namespace {}", ns.0),
            None => "loopback (no network namespace)".into(),
        }
    );

    // The node's settings for this test, and the same settings offline.
    let sets = [
        "timing.staleness_s=1.5",
        "advisor.decision_period_s=0.5",
        "timing.warn_min_interval_s=0.1",
    ];
    let overrides: Vec<_> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let settings = NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "test", &overrides).unwrap();
    let scene = Scene::builtin_default();
    let reference_pa = scene.file.fluid.reference_pressure_pa;

    // The measured series: 3 s at 100 Hz, a slow ramp from 20 kPa excess (paced), then a burst
    // of 500 samples with 1 ms stamps sent as fast as the peer can (the node must drain it).
    let good: Vec<FluidPressure> = (0..300u32)
        .map(|i| sample(stamp(i), reference_pa + 2.0e4 + 10.0 * i as f64))
        .collect();
    let burst: Vec<FluidPressure> = (1..=500u32)
        .map(|k| {
            let t = Time {
                sec: base_s() + 3 + (k / 1000) as i32,
                nanosec: (k % 1000) * 1_000_000,
            };
            sample(t, reference_pa + 2.3e4 + 1.0 * k as f64)
        })
        .collect();
    let last = burst[burst.len() - 1].header.stamp;
    let after = |ms: u32| Time {
        sec: last.sec,
        nanosec: last.nanosec + ms * 1_000_000,
    };
    let bad = [
        sample(after(1), f64::NAN),
        sample(stamp(250), reference_pa + 2.3e4),
        sample(last, reference_pa + 2.3e4),
        sample(after(2), -5.0),
        sample(after(3), reference_pa + 9.0e4),
    ];
    let bad_kinds = [
        "NotFinite",
        "OutOfOrder",
        "Duplicate",
        "NegativeAbsolute",
        "Jump",
    ];

    // Offline: the same series through the same advisor.
    let mut advisor = Advisor::new(scene.clone(), settings.advisor.clone());
    let expected: Vec<_> = good
        .iter()
        .chain(&burst)
        .filter_map(|s| advisor.on_sample(s).unwrap().decision)
        .collect();
    assert!(
        expected.len() >= 5,
        "the series must give several decisions"
    );

    let dir = std::env::temp_dir().join(format!("faultmargin-ros-interop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan_path = dir.join("plan.json");
    let audit_path = dir.join("node-audit.mcap");
    let out_path = dir.join("peer-out.json");
    let triple = |s: &FluidPressure| {
        serde_json::json!([
            s.header.stamp.sec,
            s.header.stamp.nanosec,
            s.fluid_pressure.to_bits()
        ])
    };
    let plan = serde_json::json!({
        "namespace": settings.node.namespace,
        "rate_hz": 100.0,
        "good": good.iter().map(triple).collect::<Vec<_>>(),
        "burst": burst.iter().map(triple).collect::<Vec<_>>(),
        "bad": bad.iter().map(triple).collect::<Vec<_>>(),
        "bad_kinds": bad_kinds,
        "expected_decisions": expected.len(),
        "threshold_pa": scene.threshold_pa(),
        "staleness_s": settings.timing.staleness_s,
    });
    std::fs::write(&plan_path, serde_json::to_string(&plan).unwrap()).unwrap();

    // Start the node and wait until it is up.
    let mut node_cmd = command(&netns, &exe);
    node_cmd
        .args(["node", "--domain", &domain.to_string(), "--audit"])
        .arg(&audit_path);
    for s in sets {
        node_cmd.args(["--set", &format!("node.{s}")]);
    }
    let node = RunningNode::start(node_cmd);

    // Run the peer (bounded).
    let mut peer_cmd = command(&netns, &python);
    let mut peer = Reaper(Some(
        peer_cmd
            .arg(peer_script)
            .args(["--domain", &domain.to_string()])
            .arg("--plan")
            .arg(&plan_path)
            .arg("--out")
            .arg(&out_path)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the Cyclone DDS peer"),
    ));
    let peer_started = Instant::now();
    let peer_status = loop {
        if let Some(s) = peer.0.as_mut().unwrap().try_wait().unwrap() {
            break s;
        }
        if peer_started.elapsed() > Duration::from_secs(45) {
            panic!("the peer ran past 45 s; node log:\n{}", node.log());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let peer_out = peer.0.take().unwrap().wait_with_output().unwrap();
    let peer_stderr = String::from_utf8_lossy(&peer_out.stderr).to_string();

    // Stop the node with SIGTERM: it must finish cleanly.
    let (node_status, _, node_log) = node.stop("TERM", Duration::from_secs(10));
    eprintln!("--- node log ---\n{node_log}--- peer ---\n{peer_stderr}");

    assert!(
        peer_status.success(),
        "the Cyclone DDS peer failed ({peer_status}):\n{peer_stderr}\nnode log:\n{node_log}"
    );
    assert!(
        node_status.success(),
        "node exit after SIGTERM: {node_status}\n{node_log}"
    );
    assert!(node_log.contains("stopped after"), "{node_log}");
    for kind in bad_kinds {
        assert!(
            node_log.contains(&format!("WARN: rejected sample ({kind})")),
            "node log names no {kind} rejection:\n{node_log}"
        );
    }

    // Byte-for-byte: what Cyclone received, re-encoded, against the offline decisions.
    let out: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    let forecasts: Vec<FailureForecast> = out["forecasts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| from_cdr(&unhex(h.as_str().unwrap())).expect("decode forecast"))
        .collect();
    assert_eq!(forecasts.len(), expected.len(), "one forecast per decision");
    for (got, want) in forecasts.iter().zip(&expected) {
        assert!(got.compute_time_s >= 0.0 && got.compute_time_s < 1.0);
        let mut got = got.clone();
        got.compute_time_s = 0.0;
        assert_eq!(
            to_cdr(&got).unwrap(),
            to_cdr(&want.forecast).unwrap(),
            "forecast at {:?} differs from the offline advisor: {got:?} vs {:?}",
            want.header.stamp,
            want.forecast
        );
    }
    let schedules: Vec<PressureSchedule> = out["schedules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| from_cdr(&unhex(h.as_str().unwrap())).expect("decode schedule"))
        .collect();
    let decision_schedules: Vec<&PressureSchedule> = schedules
        .iter()
        .filter(|s| s.header.frame_id == "peer_sensor")
        .collect();
    assert_eq!(decision_schedules.len(), expected.len(), "{schedules:?}");
    for (got, want) in decision_schedules.iter().zip(&expected) {
        assert_eq!(to_cdr(*got).unwrap(), to_cdr(&want.schedule).unwrap());
    }
    let last_schedule = schedules.last().unwrap();
    assert_eq!(last_schedule.action, "hold");
    assert_ne!(
        last_schedule.header.frame_id, "peer_sensor",
        "the last is the stale hold"
    );
    assert_eq!(
        last_schedule.step_pressures_pa,
        vec![scene.excess_from_absolute_pa(burst[499].fluid_pressure)],
        "hold at the last accepted pressure"
    );

    // Diagnostics: each WARN names its reason, STALE at the end, counters add up.
    let diags = out["diagnostics"].as_array().unwrap();
    let stale = diags
        .iter()
        .rev()
        .find(|d| d["level"] == 3)
        .expect("a STALE status");
    assert!(stale["message"].as_str().unwrap().contains("no accepted"));
    assert_eq!(stale["values"]["rejected"], "5", "{stale}");
    assert_eq!(stale["values"]["accepted"], "800", "{stale}");
    assert!(
        node_log.contains("audit log verified"),
        "the node verifies its log on SIGTERM:\n{node_log}"
    );

    // The node's audit log verifies with the independent command...
    let run = ros_support::faultmargin;
    let verified = run(&["audit".as_ref(), "verify".as_ref(), audit_path.as_os_str()]);
    assert!(verified.starts_with("OK"), "{verified}");
    assert!(verified.contains("closed by its writer"), "{verified}");

    // ... and replaying it (same scene file, same advisor settings) gives the same decisions.
    let scene_path = dir.join("scene.toml");
    std::fs::write(&scene_path, faultmargin::scene::DEFAULT_SCENE_TOML).unwrap();
    let settings_path = dir.join("advisor.toml");
    let advisor_toml = format!(
        "[advisor]\n{}",
        toml::to_string(&settings.advisor).expect("advisor settings as TOML")
    );
    std::fs::write(&settings_path, advisor_toml).unwrap();
    let replay_path = dir.join("replay.mcap");
    let replayed = run(&[
        "replay".as_ref(),
        audit_path.as_os_str(),
        "--scene".as_ref(),
        scene_path.as_os_str(),
        "--settings".as_ref(),
        settings_path.as_os_str(),
        "--out".as_ref(),
        replay_path.as_os_str(),
    ]);
    eprintln!("{replayed}");
    assert!(replayed.contains("replayed 805 samples"), "{replayed}");
    run(&["audit".as_ref(), "verify".as_ref(), replay_path.as_os_str()]);
    let decisions = ros_support::decision_payloads;
    let live = decisions(&audit_path);
    let again = decisions(&replay_path);
    let decoded: Vec<faultmargin::msgs::Decision> = live
        .iter()
        .map(|b| from_cdr(b).expect("decision"))
        .collect();
    let holds = decoded.iter().filter(|d| is_silence_decision(d)).count();
    assert!(
        holds >= 1,
        "the final silence is a hold decision in the chain: {decoded:?}"
    );
    assert!(
        decoded.last().is_some_and(is_silence_decision),
        "the last decision is the stale hold"
    );
    assert_eq!(
        live.len() - holds,
        expected.len(),
        "one sample-triggered decision per offline decision"
    );
    assert_eq!(live.len(), again.len(), "decision count live vs replay");
    for (k, (a, b)) in live.iter().zip(&again).enumerate() {
        assert!(
            a == b,
            "decision {k} differs between the live node and the replay:\n{:?}\nvs\n{:?}",
            decoded[k],
            from_cdr::<faultmargin::msgs::Decision>(b)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The node as a lab starts it from ROS 2 (`--ros-args -r __ns:=/rig2 -r
/// boundary_pressure:=/sensors/p0 -p advisor.horizon_s:=300 --params-file F`), driven by the
/// independent Cyclone DDS peer (tests/peers/ros_args_peer.py): it finds `/rig2/faultmargin` in
/// the ROS graph, feeds `/sensors/p0` with samples stamped zero (the node advises on receive
/// time, with one WARN), reads, describes and sets parameters through the parameter services in
/// both service mappings (a read-only and an out-of-range set refused with their reasons), and
/// reads the node's records on `/rosout`.
#[test]
fn ros_args_parameters_and_rosout_work_from_cyclone_dds() {
    let python = common::interop_python();
    let exe = ros_support::exe();
    let peer_script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/ros_args_peer.py");
    let domain = 20 + (std::process::id() + 101) % 200;
    let netns = if std::env::var_os("FAULTMARGIN_INTEROP_LOOPBACK").is_some() {
        None
    } else {
        Netns::try_new("rosargs")
    };
    let dir = std::env::temp_dir().join(format!("faultmargin-ros-args-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let params = dir.join("params.yaml");
    std::fs::write(
        &params,
        "/**:\n  ros__parameters:\n    advisor:\n      tolerance_pa: 25.0\n    timing.staleness_s: 2.0\n",
    )
    .unwrap();
    let reference_pa = Scene::builtin_default().file.fluid.reference_pressure_pa;

    let mut node_cmd = command(&netns, &exe);
    node_cmd
        .args(["node", "--domain", &domain.to_string()])
        .args(["--set", "node.advisor.decision_period_s=0.5", "--ros-args"])
        .args(["-r", "__ns:=/rig2", "-r", "boundary_pressure:=/sensors/p0"])
        .args(["-p", "advisor.horizon_s:=300", "--params-file"])
        .arg(&params);
    let node = RunningNode::start(node_cmd);
    let peer = command(&netns, &python)
        .arg(peer_script)
        .args(["--domain", &domain.to_string()])
        .args(["--reference-pa", &reference_pa.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the Cyclone DDS peer");
    let mut peer = Reaper(Some(peer));
    let started = Instant::now();
    let status = loop {
        if let Some(s) = peer.0.as_mut().unwrap().try_wait().unwrap() {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the peer ran past 60 s; node log:\n{}",
            node.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = peer.0.take().unwrap().wait_with_output().unwrap();
    let (node_status, _, node_log) = node.stop("TERM", Duration::from_secs(10));
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        status.success(),
        "peer failed ({status}): {report}\n{}\nnode log:\n{node_log}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(node_status.success(), "{node_status}\n{node_log}");
    assert!(
        node_log.contains("/rig2/faultmargin <- /sensors/p0"),
        "{node_log}"
    );
    assert_eq!(
        node_log.matches("does not stamp").count(),
        1,
        "one WARN on stderr:\n{node_log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `ROS_AUTOMATIC_DISCOVERY_RANGE`: with `LOCALHOST` a Cyclone DDS participant on loopback finds
/// the node in the ROS graph; with `OFF` the same participant, looking as long, does not.
#[test]
fn the_discovery_range_decides_who_finds_the_node() {
    let python = common::interop_python();
    let exe = ros_support::exe();
    let peer_script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/ros_args_peer.py");
    let netns = if std::env::var_os("FAULTMARGIN_INTEROP_LOOPBACK").is_some() {
        None
    } else {
        Netns::try_new("range")
    };
    for (k, (range, found)) in [("LOCALHOST", true), ("OFF", false)]
        .into_iter()
        .enumerate()
    {
        let domain = 20 + (std::process::id() + 151 + k as u32) % 200;
        let mut node_cmd = command(&netns, &exe);
        node_cmd
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", range)
            .args(["node", "--domain", &domain.to_string()])
            .args(["--ros-args", "-r", "__ns:=/rig2"]);
        let node = RunningNode::start(node_cmd);
        let out = command(&netns, &python)
            .arg(peer_script)
            .args(["--domain", &domain.to_string(), "--graph-only", "6"])
            .env(
                "CYCLONEDDS_URI",
                "<General><Interfaces><NetworkInterface address=\"127.0.0.1\" \
                 multicast=\"true\"/></Interfaces></General>",
            )
            .output()
            .expect("run the Cyclone DDS peer");
        let (_, _, log) = node.stop("TERM", Duration::from_secs(10));
        let said = if found {
            "discovery range Localhost: announcing on 127.0.0.1"
        } else {
            "discovery range Off: announcing on no interface"
        };
        assert!(log.contains(said), "{log}");
        assert_eq!(
            out.status.code(),
            Some(if found { 0 } else { 3 }),
            "{range}: {}\n{}\nnode log:\n{log}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
