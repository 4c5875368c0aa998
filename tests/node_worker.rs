//! The node's forecast thread, driven through `NodeCore` without DDS: forecast requests queued
//! faster than they are computed are superseded (newest wins), requests past the deadline are
//! answered by chained holds, late forecasts still make their decisions, and the log written
//! the node's way replays byte for byte. Each computed forecast equals the one the inline
//! advisor computes at the same input. A flood behind a forecast that takes seconds is refused
//! at the door once the queue is full.
#![cfg(feature = "ros")]

use faultmargin::advisor::{Advisor, AdvisorSettings, LoggedDecision, is_overdue_decision};
use faultmargin::audit::replay::{read_recording, replay_logged};
use faultmargin::audit::verify::verify_file;
use faultmargin::audit::{AuditOptions, AuditWriter, FsyncPolicy, RunInfo};
use faultmargin::msgs::{Decision, FluidPressure, Header, Time, from_cdr, to_cdr};
use faultmargin::ros::core::{CoreTiming, NodeCore, Output};
use faultmargin::scene::Scene;
use std::collections::BTreeMap;

const DEADLINE_S: f64 = 0.5;

fn sample(k: u32, reference_pa: f64) -> FluidPressure {
    FluidPressure {
        header: Header {
            stamp: Time {
                sec: 1_700_000_000 + (k / 100) as i32,
                nanosec: (k % 100) * 10_000_000,
            },
            frame_id: "s".into(),
        },
        fluid_pressure: reference_pa + 2.0e4 + 10.0 * k as f64,
        variance: 0.0,
    }
}

/// Logs `outputs` as the node does: rejections and statuses as diagnostics, each decision after
/// its forecast. Returns the decisions.
fn log(writer: &mut AuditWriter, outputs: Vec<Output>) -> Vec<Decision> {
    let mut decisions = Vec::new();
    for o in outputs {
        match o {
            Output::Rejection(d) | Output::Diagnostics(d) => writer.log_diagnostics(&d).unwrap(),
            Output::Decision {
                decision, forecast, ..
            } => {
                if let Some(f) = &forecast {
                    writer.log_forecast(f).unwrap();
                }
                writer.log_decision(&decision).unwrap();
                decisions.push(*decision);
            }
            Output::Schedule(_) | Output::Forecast(_) => {}
        }
    }
    decisions
}

#[test]
fn queued_forecasts_are_superseded_held_when_overdue_and_replay_byte_for_byte() {
    let scene = Scene::builtin_default();
    let reference_pa = scene.file.fluid.reference_pressure_pa;
    // Every accepted sample is due: requests come far faster than forecasts.
    let settings = AdvisorSettings {
        decision_period_s: 0.0,
        ..AdvisorSettings::default()
    };
    let timing = CoreTiming {
        staleness_s: 1e9,
        diagnostics_period_s: 1e9,
        warn_min_interval_s: 0.1,
        forecast_deadline_s: DEADLINE_S,
    };
    let mut core = NodeCore::new(Advisor::new(scene.clone(), settings.clone()), timing, 0.0)
        .with_forecast_thread()
        .expect("start the forecast thread");
    let answers = core
        .forecast_answers()
        .expect("forecasts on their own thread");

    let dir = std::env::temp_dir().join(format!("fm-node-worker-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = RunInfo {
        run_id: "worker".into(),
        scene_name: scene.file.name.clone(),
        scene_toml: faultmargin::scene::DEFAULT_SCENE_TOML.to_string(),
    };
    let options = AuditOptions {
        fsync: FsyncPolicy::Never,
        ..AuditOptions::default()
    };
    let live_path = dir.join("live.mcap");
    let mut writer = AuditWriter::create_with(&live_path, &run, &options, &Default::default())
        .expect("create the log");

    let (n, wall) = (400u32, Time::default());
    let mut decisions = Vec::new();
    let mut answered = 0u32;
    let mut take_answers = |core: &mut NodeCore, writer: &mut AuditWriter, until: u32| {
        let mut out = Vec::new();
        while answered < until {
            let a = answers
                .recv_blocking()
                .expect("the forecast thread answers");
            answered += 1;
            out.extend(log(writer, core.on_answer(a, DEADLINE_S + 2.0, wall)));
        }
        out
    };
    for k in 0..n {
        let s = sample(k, reference_pa);
        writer.log_input(&s).unwrap();
        decisions.extend(log(&mut writer, core.on_sample(&s, 1e-6 * k as f64, wall)));
        if k == n / 2 {
            // Past the deadline with no answer taken: each open request is answered by a
            // hold; then the answers, the newest request's forecast among them, late.
            decisions.extend(log(&mut writer, core.on_tick(DEADLINE_S + 1.0, wall)));
            decisions.extend(take_answers(&mut core, &mut writer, k + 1));
        }
    }
    // Every request is answered: computed or superseded.
    decisions.extend(take_answers(&mut core, &mut writer, n));
    writer.finish().unwrap();
    verify_file(&live_path).expect("the node-style log verifies");

    let c = core.counters().clone();
    let overdue = decisions.iter().filter(|d| is_overdue_decision(d)).count() as u64;
    let computed = decisions.len() as u64 - overdue;
    eprintln!(
        "{n} requests: {computed} forecasts, {} superseded, {overdue} overdue holds",
        c.forecasts_superseded
    );
    assert_eq!(overdue, c.forecasts_overdue);
    assert_eq!(
        overdue,
        u64::from(n / 2 + 1),
        "every request open at the tick is held once"
    );
    assert_eq!(computed + c.forecasts_superseded, u64::from(n));
    assert!(
        c.forecasts_superseded > 0,
        "400 requests queued in microseconds: the thread skips to the newest"
    );
    // The newest request is never superseded: the mid-run one's forecast comes after its hold,
    // and the last one ends the run.
    let named: Vec<Option<LoggedDecision>> = decisions.iter().map(LoggedDecision::of).collect();
    let mid = u64::from(n / 2);
    let held_at = named
        .iter()
        .position(|d| *d == Some(LoggedDecision::Overdue(mid)));
    let late_at = named
        .iter()
        .position(|d| *d == Some(LoggedDecision::Forecast(mid)));
    assert!(
        held_at.zip(late_at).is_some_and(|(h, l)| h < l),
        "input #{mid}: a hold, then its late forecast: {named:?}"
    );
    assert_eq!(
        named.last().copied().flatten(),
        Some(LoggedDecision::Forecast(u64::from(n - 1)))
    );

    // Each computed forecast is the inline advisor's at the same input.
    let mut inline = Advisor::new(scene.clone(), settings.clone());
    let offline: BTreeMap<u64, Vec<u8>> = (0..n)
        .filter_map(|k| {
            let d = inline
                .on_sample(&sample(k, reference_pa))
                .unwrap()
                .decision?;
            Some((u64::from(k), to_cdr(&d.forecast).unwrap()))
        })
        .collect();
    for d in decisions.iter().filter(|d| !is_overdue_decision(d)) {
        let Some(LoggedDecision::Forecast(k)) = LoggedDecision::of(d) else {
            panic!("a sample decision names its input: {}", d.reason);
        };
        assert_eq!(
            to_cdr(&d.forecast).unwrap(),
            offline[&k],
            "forecast of input #{k}"
        );
    }

    // The replay follows the log's decision channel and reproduces it byte for byte.
    let rec = read_recording(&live_path, None).unwrap();
    let logged = rec
        .logged
        .as_ref()
        .expect("an audit log names its decisions");
    assert_eq!(logged.len(), decisions.len());
    let replay_path = dir.join("replay.mcap");
    let mut writer =
        AuditWriter::create_with(&replay_path, &run, &options, &Default::default()).unwrap();
    let mut advisor = Advisor::new(scene, settings);
    let report = replay_logged(&rec.samples, logged, &mut advisor, &mut writer).unwrap();
    writer.finish().unwrap();
    verify_file(&replay_path).expect("the replay verifies");
    assert_eq!(report.decisions, decisions.len() as u64);
    let replayed = faultmargin::audit::reader::read_file(
        &replay_path,
        faultmargin::audit::reader::Mode::Strict,
    )
    .unwrap();
    let id = replayed
        .channel_by_topic(faultmargin::audit::TOPIC_DECISION)
        .unwrap()
        .id;
    let again: Vec<Decision> = replayed
        .messages
        .iter()
        .filter(|m| m.channel_id == id)
        .map(|m| from_cdr(&m.data).unwrap())
        .collect();
    assert_eq!(again.len(), decisions.len());
    for (k, (a, b)) in decisions.iter().zip(&again).enumerate() {
        assert_eq!(
            to_cdr(a).unwrap(),
            to_cdr(b).unwrap(),
            "decision {k} differs: {a:?} vs {b:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_replay_refuses_a_decision_it_cannot_make() {
    let scene = Scene::builtin_default();
    let reference_pa = scene.file.fluid.reference_pressure_pa;
    let samples: Vec<FluidPressure> = (0..20).map(|k| sample(k, reference_pa)).collect();
    let dir = std::env::temp_dir().join(format!("fm-node-worker-refuse-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = RunInfo {
        run_id: "refuse".into(),
        scene_name: scene.file.name.clone(),
        scene_toml: String::new(),
    };
    let path = dir.join("replay.mcap");
    let options = AuditOptions {
        fsync: FsyncPolicy::Never,
        ..AuditOptions::default()
    };
    let mut writer = AuditWriter::create_with(&path, &run, &options, &Default::default()).unwrap();
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    // Input #5 is not a due sample (one decision a second of stamps; 10 ms apart).
    let logged = [(6usize, LoggedDecision::Forecast(5))];
    let e = replay_logged(&samples, &logged, &mut advisor, &mut writer).unwrap_err();
    assert!(e.to_string().contains("input #5"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_decision_names_its_own_input_even_when_its_reason_quotes_another() {
    let scene = Scene::builtin_default();
    let reference_pa = scene.file.fluid.reference_pressure_pa;
    let mut advisor = Advisor::new(scene, AdvisorSettings::default());
    advisor.screen_sample(&sample(0, reference_pa)).unwrap();
    let trigger = advisor
        .screen_sample(&sample(150, reference_pa))
        .unwrap()
        .trigger
        .expect("1.5 s after the first: due");
    assert_eq!(trigger.input_index, 1);
    let d = advisor
        .commit_unforecast(&trigger, "an error quoting (forecast from input #7)")
        .unwrap();
    assert_eq!(LoggedDecision::of(&d), Some(LoggedDecision::Forecast(1)));
    let d = advisor.on_overdue(&trigger).unwrap();
    assert!(is_overdue_decision(&d));
    assert_eq!(LoggedDecision::of(&d), Some(LoggedDecision::Overdue(1)));
}

/// A forecast that outlasts a flood: past `MAX_FORECAST_BACKLOG` queued jobs the node refuses
/// samples at the door, counted and named, and the queue stays bounded.
#[test]
fn a_flood_behind_a_long_forecast_is_refused_at_the_door() {
    use faultmargin::ros::core::MAX_FORECAST_BACKLOG;
    let overrides: Vec<faultmargin::scene::Override> =
        ["fault.length_m=1000", "fluid.diffusivity_m2_s=1e-6"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
    let scene = Scene::from_toml_str(
        faultmargin::scene::DEFAULT_SCENE_TOML,
        "built-in",
        &overrides,
    )
    .expect("the field-scale scene");
    let reference_pa = scene.file.fluid.reference_pressure_pa;
    // One decision, on the first sample; its forecast (250 s horizon on a 10¹² s diffusion time)
    // takes seconds.
    let settings = AdvisorSettings {
        decision_period_s: 1e9,
        horizon_s: 250.0,
        tolerance_pa: 1e5,
        ..AdvisorSettings::default()
    };
    let timing = CoreTiming {
        staleness_s: 1e9,
        diagnostics_period_s: 1e9,
        warn_min_interval_s: 0.1,
        forecast_deadline_s: DEADLINE_S,
    };
    let mut core = NodeCore::new(Advisor::new(scene, settings), timing, 0.0)
        .with_forecast_thread()
        .unwrap();
    let wall = Time::default();
    let mut refused = None;
    for k in 0..(2 * MAX_FORECAST_BACKLOG) as u32 {
        let mut s = sample(k, reference_pa);
        // 1 ms apart: within the pump's jump limit.
        s.header.stamp = Time {
            sec: 1_700_000_000 + (k / 1000) as i32,
            nanosec: (k % 1000) * 1_000_000,
        };
        s.fluid_pressure = reference_pa + 2.0e4;
        match core.admit(&s, 0.0, wall) {
            Ok(()) => {
                core.on_sample(&s, 0.0, wall);
            }
            Err(out) => {
                refused = Some((k, out));
                break;
            }
        }
    }
    let (k, out) = refused.expect("the flood reaches the backlog limit before the forecast ends");
    eprintln!(
        "refused at sample {k} with {} jobs queued",
        core.forecast_backlog()
    );
    assert!(core.forecast_backlog() <= MAX_FORECAST_BACKLOG + 1);
    assert_eq!(core.counters().forecaster_behind, 1);
    let named = out.iter().any(|o| match o {
        Output::Rejection(d) => d.status[0].message.contains("forecast thread is"),
        _ => false,
    });
    assert!(named, "refused sample {k}: {out:?}");
}
