//! The advisor shared by the node and replay: screening, advice from the forecast, determinism.

use faultmargin::advisor::{Advisor, AdvisorSettings, Rejection, SampleOutcome};
use faultmargin::msgs::{FluidPressure, Header, Time, to_cdr};
use faultmargin::scene::Scene;

fn sample(t_s: f64, excess_pa: f64) -> FluidPressure {
    FluidPressure {
        header: Header {
            stamp: Time::from_secs_f64(1.7e9 + t_s).unwrap(),
            frame_id: "inlet".into(),
        },
        fluid_pressure: 101_325.0 + excess_pa,
        variance: 0.0,
    }
}

/// The paper's staircase at 40 kPa/min sampled at 10 Hz.
fn staircase(t_s: f64) -> f64 {
    20_000.0 + ((t_s / 1.5 + 1e-9).floor() + 1.0) * 1_000.0
}

fn run(seconds: f64) -> Vec<(String, Vec<u8>)> {
    let settings = AdvisorSettings {
        horizon_s: 5.0,
        ..AdvisorSettings::default()
    };
    let mut advisor = Advisor::new(Scene::builtin_default(), settings);
    let mut out = Vec::new();
    for i in 0..=(seconds * 10.0) as usize {
        let t = i as f64 * 0.1;
        let step = advisor.on_sample(&sample(t, staircase(t))).unwrap();
        assert_eq!(step.outcome, SampleOutcome::Accepted);
        if let Some(d) = step.decision {
            out.push((d.action.clone(), to_cdr(&d).unwrap()));
        }
    }
    out
}

#[test]
fn advice_follows_the_forecast_and_is_deterministic() {
    let a = run(16.0);
    let b = run(16.0);
    assert_eq!(a, b, "same inputs must give byte-identical decisions");
    let actions: Vec<&str> = a.iter().map(|(a, _)| a.as_str()).collect();
    // Early on the protocol is safe for the next 5 s; once P^b passes P_c = 28.6 kPa
    // (t ≈ 12 s) holding fails.
    assert_eq!(actions[0], "raise", "{actions:?}");
    assert!(
        actions.contains(&"reduce") || actions.contains(&"stop"),
        "{actions:?}"
    );
    assert!(actions.len() >= 15, "one decision per second: {actions:?}");
}

#[test]
fn bad_samples_are_rejected_with_reasons() {
    let mut advisor = Advisor::new(Scene::builtin_default(), AdvisorSettings::default());
    assert_eq!(
        advisor.on_sample(&sample(0.0, 20_000.0)).unwrap().outcome,
        SampleOutcome::Accepted
    );
    let cases = [
        (sample(0.1, f64::NAN), Rejection::NotFinite),
        (
            FluidPressure {
                fluid_pressure: -5.0,
                ..sample(0.2, 0.0)
            },
            Rejection::NegativeAbsolute,
        ),
        (sample(0.0, 20_000.0), Rejection::Duplicate),
        (sample(-1.0, 20_000.0), Rejection::OutOfOrder),
        (sample(0.3, 5.0e6), Rejection::Jump),
    ];
    for (s, kind) in cases {
        match advisor.on_sample(&s).unwrap().outcome {
            SampleOutcome::Rejected { kind: k, reason } => {
                assert_eq!(k, kind, "{reason}");
                assert!(!reason.is_empty());
            }
            other => panic!("{kind:?} accepted: {other:?}"),
        }
    }
}

/// A stale hold is a chained decision that depends only on the advisor's state and the stamp,
/// and the first accepted sample after it makes a decision whatever the cadence.
#[test]
fn silence_hold_is_chained_deterministic_and_resumes_at_once() {
    use faultmargin::advisor::is_silence_decision;
    use faultmargin::msgs::decision_digest;
    let run = || {
        let mut a = Advisor::new(Scene::builtin_default(), AdvisorSettings::default());
        let first = a.on_sample(&sample(10.0, 2.0e4)).unwrap().decision.unwrap();
        a.on_sample(&sample(10.1, f64::NAN)).unwrap();
        let hold = a.on_silence(sample(13.0, 0.0).header.stamp).unwrap();
        assert!(is_silence_decision(&hold));
        assert!(!is_silence_decision(&first));
        assert_eq!(hold.sequence, 1);
        assert_eq!(hold.previous_sha256, decision_digest(&first).unwrap());
        assert_eq!(hold.schedule.step_pressures_pa, vec![2.0e4]);
        assert_eq!(
            to_cdr(&hold.forecast).unwrap(),
            to_cdr(&first.forecast).unwrap(),
            "cites the last forecast"
        );
        assert!(
            hold.reason.contains("since 1700000010.000000000 s"),
            "{}",
            hold.reason
        );
        // 0.2 s after the first decision: only due because of the hold.
        let next = a.on_sample(&sample(10.2, 2.0e4)).unwrap().decision;
        let next = next.expect("a decision right after the hold");
        assert_eq!(next.previous_sha256, decision_digest(&hold).unwrap());
        assert!(
            a.on_sample(&sample(10.3, 2.0e4))
                .unwrap()
                .decision
                .is_none()
        );
        (to_cdr(&hold).unwrap(), to_cdr(&next).unwrap())
    };
    assert_eq!(run(), run());
}

/// A scene whose forecast pulls the pore pressure below the vapour pressure (impulsive steps of
/// ΔP/Kβ = 100 kPa into a layer at one atmosphere): the advisor never proposes a raise on it,
/// and says why.
#[test]
fn a_forecast_outside_the_models_validity_is_a_hold_naming_it() {
    let scene = Scene::builtin_default()
        .with_overrides(&[
            "packing.k_beta=0.01",
            "injection.staircase_sink=\"impulsive\"",
        ])
        .unwrap();
    let settings = AdvisorSettings {
        horizon_s: 5.0,
        ..AdvisorSettings::default()
    };
    let mut advisor = Advisor::new(scene, settings);
    let mut decisions = Vec::new();
    for i in 0..=30 {
        let t = i as f64 * 0.1;
        if let Some(d) = advisor
            .on_sample(&sample(t, staircase(t)))
            .unwrap()
            .decision
        {
            decisions.push(d);
        }
    }
    assert!(!decisions.is_empty());
    for d in &decisions {
        assert_ne!(d.action, "raise", "{}", d.reason);
    }
    assert!(
        decisions
            .iter()
            .any(|d| d.reason.contains("outside the model's validity")),
        "{:?}",
        decisions.iter().map(|d| &d.reason).collect::<Vec<_>>()
    );
}
