//! Speed against error: every rung, at every setting that trades one for the other, on the three
//! paper scenes at the four paper rates and on hard cases, against a converged reference.
//!
//! References: ramp-proxy rungs (closed form, full, series, fd on the ramp) are judged against
//! the ramp's exact series at tolerance 1e-15; the staircase rung and fd on the staircase against
//! the staircase rung at 1e-15. Times are medians over batches of repeated calls, so sub-µs rungs
//! are timed honestly.

use crate::Error;
use crate::forecast::{ForecastRequest, forecast};
use crate::model::fd::FiniteDifference;
use crate::model::series::SeriesRamp;
use crate::model::staircase::Staircase;
use crate::model::{FailureModel, Problem, RungKind};
use crate::protocol::MeasuredHistory;
use crate::scene::{Override, Scene};
use serde::Serialize;
use std::time::Instant;

/// One rung at one setting, aggregated over the cases.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub rung: &'static str,
    pub setting: String,
    pub protocol: &'static str,
    pub cases: usize,
    pub median_time_s: f64,
    /// Relative error of P^b_fail (quantised to the steps for a staircase).
    pub max_rel_error: f64,
    pub median_rel_error: f64,
    /// Relative error of the failure time t_s (continuous for every protocol).
    pub max_rel_error_t: f64,
    pub median_rel_error_t: f64,
    /// Cases where the reported bound (proof or estimate) was ≥ the actual error.
    pub bound_held: usize,
    /// The same figures on the four L = 384 d paper cases alone.
    pub l384_median_time_s: f64,
    pub l384_max_rel_error: f64,
    pub l384_max_rel_error_t: f64,
}

/// The forecast on a long measured history.
#[derive(Debug, Clone, Serialize)]
pub struct HistoryTiming {
    pub samples: usize,
    pub history_s: f64,
    pub parse_time_s: f64,
    pub median_forecast_time_s: f64,
    pub model: &'static str,
    pub error_bound_pa: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// `full` (the published record) or `quick` (one case, the coarser fd settings, a shorter
    /// history: a check that the benchmark runs, not a figure to quote).
    pub size: &'static str,
    pub rows: Vec<Row>,
    pub long_history: HistoryTiming,
    pub wall_time_s: f64,
}

/// How much of the benchmark runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    /// Every case, every setting, the 10⁵-sample history: the published record.
    Full,
    /// The first case, the two coarsest fd settings, a 10³-sample history.
    Quick,
}

impl Size {
    fn name(self) -> &'static str {
        match self {
            Size::Full => "full",
            Size::Quick => "quick",
        }
    }
}

struct Case {
    name: String,
    ramp: Problem,
    stair: Problem,
}

fn cases() -> Result<Vec<Case>, Error> {
    let scenes = [
        ("L72", include_str!("../../configs/paper_L72.toml")),
        ("L192", include_str!("../../configs/paper_L192.toml")),
        ("L384", include_str!("../../configs/paper_L384.toml")),
    ];
    let mut out = Vec::new();
    let make = |name: String, text: &str, sets: &[String]| -> Result<Case, Error> {
        let overrides = sets
            .iter()
            .map(|s| s.parse::<Override>())
            .collect::<Result<Vec<_>, _>>()?;
        let stair = Scene::from_toml_str(text, &name, &overrides)?;
        let mut ramp_sets = overrides.clone();
        ramp_sets.push("injection.protocol=\"ramp\"".parse()?);
        let ramp = Scene::from_toml_str(text, &name, &ramp_sets)?;
        Ok(Case {
            name,
            ramp: Problem::from_scene(&ramp),
            stair: Problem::from_scene(&stair),
        })
    };
    for (name, text) in scenes {
        for kpa_min in [20.0, 40.0, 100.0, 200.0] {
            let rate = kpa_min * 1e3 / 60.0;
            out.push(make(
                format!("{name} {kpa_min} kPa/min"),
                text,
                &[format!("injection.rate_pa_s={rate}")],
            )?);
        }
    }
    // Hard cases: Kβ → 0, a very slow and a very fast rate, a long fault.
    let l384 = scenes[2].1;
    for (label, sets) in [
        ("Kβ = 0.01", vec!["packing.k_beta=0.01".to_string()]),
        (
            "1 kPa/min",
            vec![format!("injection.rate_pa_s={}", 1e3 / 60.0)],
        ),
        (
            "2000 kPa/min",
            vec![format!("injection.rate_pa_s={}", 2e6 / 60.0)],
        ),
        ("L = 38.4 m", vec!["fault.length_m=38.4".to_string()]),
    ] {
        out.push(make(format!("hard: {label}"), l384, &sets)?);
    }
    Ok(out)
}

/// Median seconds per call of `f`, over batches sized to last ≥ 2 ms each.
fn time_per_call(mut f: impl FnMut()) -> f64 {
    let mut reps = 1usize;
    loop {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        if t.elapsed().as_secs_f64() > 2e-3 || reps > 1 << 22 {
            break;
        }
        reps *= 4;
    }
    let mut samples: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    samples[2]
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

type Setting = (
    &'static str,
    String,
    &'static str,
    Box<dyn FailureModel + Send + Sync>,
);

fn settings() -> Vec<Setting> {
    let mut s: Vec<Setting> = vec![
        (
            "closed-form",
            "eq:pfail".into(),
            "ramp",
            crate::model::rung(RungKind::ClosedForm),
        ),
        (
            "full",
            "eq:pfail_full".into(),
            "ramp",
            crate::model::rung(RungKind::Full),
        ),
    ];
    for tol in [1e-4, 1e-8, 1e-13] {
        s.push((
            "series",
            format!("tolerance {tol:.0e}"),
            "ramp",
            Box::new(SeriesRamp {
                tolerance_rel: tol,
                ..SeriesRamp::default()
            }),
        ));
    }
    for tol in [1e-4, 1e-8, 1e-13] {
        s.push((
            "staircase",
            format!("tolerance {tol:.0e}"),
            "staircase",
            Box::new(Staircase {
                tolerance_rel: tol,
                ..Staircase::default()
            }),
        ));
    }
    // Grid cells and time steps refined together, then time alone on a coarse grid (under a
    // staircase the failure time's error is mostly in time).
    for (cells, steps) in [
        (16, 25),
        (32, 50),
        (64, 100),
        (128, 200),
        (256, 400),
        (16, 200),
        (16, 400),
        (16, 800),
    ] {
        for protocol in ["ramp", "staircase"] {
            s.push((
                "fd",
                format!(
                    "{cells}→{} cells, {steps}→{} steps/(L²/α)",
                    2 * cells,
                    2 * steps
                ),
                protocol,
                Box::new(FiniteDifference {
                    cells,
                    steps_per_diffusion_time: steps,
                }),
            ));
        }
    }
    s
}

/// Runs the benchmark; `progress` receives one line per rung setting.
pub fn run(size: Size, mut progress: impl FnMut(&str)) -> Result<Report, Error> {
    let started = Instant::now();
    let mut cases = cases()?;
    let mut settings = settings();
    if size == Size::Quick {
        cases.truncate(1);
        settings.retain(|(rung, setting, _, _)| {
            *rung != "fd"
                || setting.starts_with("16→32 cells, 25→")
                || setting.starts_with("32→64 cells, 50→")
        });
    }
    let ramp_ref = SeriesRamp {
        tolerance_rel: 1e-15,
        ..SeriesRamp::default()
    };
    let stair_ref = Staircase {
        tolerance_rel: 1e-15,
        ..Staircase::default()
    };
    type Reference = (
        crate::model::FailurePrediction,
        crate::model::FailurePrediction,
    );
    let references: Vec<Reference> = cases
        .iter()
        .map(|c| -> Result<Reference, Error> {
            Ok((ramp_ref.predict(&c.ramp)?, stair_ref.predict(&c.stair)?))
        })
        .collect::<Result<_, _>>()?;
    let mut rows = Vec::new();
    for (rung, setting, protocol, model) in settings {
        let mut times = Vec::new();
        let mut errors = Vec::new();
        let mut held = 0;
        let mut answered = 0;
        let mut errors_t = Vec::new();
        let (mut l384_times, mut l384_err, mut l384_err_t) = (Vec::new(), 0.0f64, 0.0f64);
        for (case, (ramp_ref, stair_ref)) in cases.iter().zip(&references) {
            let (problem, reference) = if protocol == "ramp" {
                (&case.ramp, ramp_ref)
            } else {
                (&case.stair, stair_ref)
            };
            let Ok(prediction) = model.predict(problem) else {
                continue;
            };
            answered += 1;
            let error = (prediction.p_fail_pa - reference.p_fail_pa).abs();
            let error_t = (prediction.t_fail_s - reference.t_fail_s).abs();
            errors.push(error / reference.p_fail_pa.abs());
            errors_t.push(error_t / reference.t_fail_s.abs());
            // Both bounds must hold; 1e-9 relative slack for the reference's own rounding.
            if error <= prediction.error_bound_pa + 1e-9 * reference.p_fail_pa.abs()
                && error_t <= prediction.t_error_bound_s + 1e-9 * reference.t_fail_s
            {
                held += 1;
            } else {
                progress(&format!(
                    "  bound missed: {rung} {setting} on {}: |Δt_s| {error_t:.3e} s > bound {:.3e} s \
                     or |ΔP| {error:.3e} Pa > bound {:.3e} Pa",
                    case.name, prediction.t_error_bound_s, prediction.error_bound_pa
                ));
            }
            let time = time_per_call(|| {
                std::hint::black_box(model.predict(std::hint::black_box(problem)).ok());
            });
            times.push(time);
            if case.name.starts_with("L384 ") {
                l384_times.push(time);
                l384_err = l384_err.max(error / reference.p_fail_pa.abs());
                l384_err_t = l384_err_t.max(error_t / reference.t_fail_s);
            }
        }
        let row = Row {
            rung,
            setting,
            protocol,
            cases: answered,
            median_time_s: median(&mut times),
            max_rel_error: errors.iter().copied().fold(0.0, f64::max),
            median_rel_error: median(&mut errors),
            max_rel_error_t: errors_t.iter().copied().fold(0.0, f64::max),
            median_rel_error_t: median(&mut errors_t),
            bound_held: held,
            l384_median_time_s: median(&mut l384_times),
            l384_max_rel_error: l384_err,
            l384_max_rel_error_t: l384_err_t,
        };
        progress(&format!(
            "  {:<11} {:<28} {:<9} {:>2} cases  {:>10.3e} s  max err P {:.2e}, t {:.2e}",
            row.rung,
            row.setting,
            row.protocol,
            row.cases,
            row.median_time_s,
            row.max_rel_error,
            row.max_rel_error_t
        ));
        rows.push(row);
    }
    let long_history = long_history_timing(match size {
        Size::Full => 100_000,
        Size::Quick => 1_000,
    })?;
    Ok(Report {
        size: size.name(),
        rows,
        long_history,
        wall_time_s: started.elapsed().as_secs_f64(),
    })
}

/// A measured history of `samples` samples at 100 Hz (10⁵: 1000 s): the paper's staircase at
/// 20 kPa/min up to 0.27 σn, then held, with Gaussian sensor noise of σ = 30 Pa; forecast
/// continuing the scene's protocol.
fn long_history_timing(samples: usize) -> Result<HistoryTiming, Error> {
    let scene = Scene::builtin_default();
    let (p0, step, hold) = (20_000.0, 1_000.0, 3.0);
    let mut rng = crate::dem::packing::Rng::new(0x9e37_79b9_7f4a_7c15);
    let mut noise = || 30.0 * rng.normal();
    let mut csv = String::from("time_s,excess_pressure_pa\n");
    for i in 0..samples {
        let t = i as f64 * 0.01;
        let level = (p0 + ((t / hold).floor() + 1.0) * step).min(27_000.0);
        csv.push_str(&format!("{t:.2},{:.3}\n", level + noise()));
    }
    let t = Instant::now();
    let history =
        MeasuredHistory::from_csv_str(&csv, "synthetic", scene.file.fluid.reference_pressure_pa)?;
    let parse_time_s = t.elapsed().as_secs_f64();
    let request = ForecastRequest {
        history: Some(history),
        schedule: None,
        horizon_s: 600.0,
        tolerance_pa: 10.0,
    };
    let first = forecast(&scene, &request)?;
    let mut times: Vec<f64> = (0..7)
        .map(|_| -> Result<f64, Error> {
            let t = Instant::now();
            std::hint::black_box(forecast(&scene, &request)?);
            Ok(t.elapsed().as_secs_f64())
        })
        .collect::<Result<_, _>>()?;
    Ok(HistoryTiming {
        samples,
        history_s: samples as f64 * 0.01,
        parse_time_s,
        median_forecast_time_s: median(&mut times),
        model: first.model.name(),
        error_bound_pa: first.error_bound_pa,
    })
}

/// The Pareto chart: log₁₀ time per forecast against log₁₀ max relative error, one curve per rung.
pub fn chart(report: &Report) -> crate::plot::Chart {
    use crate::plot::{Chart, Curve};
    let mut curves: Vec<Curve> = Vec::new();
    for row in &report.rows {
        let label = if row.rung == "fd" {
            format!("fd ({})", row.protocol)
        } else {
            row.rung.to_string()
        };
        let point = (
            row.median_time_s.log10(),
            row.max_rel_error_t.max(1e-17).log10(),
        );
        match curves.iter_mut().find(|c| c.label == label) {
            Some(c) => {
                c.points.push(point);
                c.markers.push(point);
            }
            None => curves.push(Curve {
                label,
                points: vec![point],
                markers: vec![point],
                markers_only: false,
            }),
        }
    }
    Chart {
        title: "Speed against error (all paper scenes, rates and hard cases)".into(),
        x_label: "log10 median time per forecast (s)".into(),
        y_label: "log10 max relative error of the failure time".into(),
        curves,
        hlines: Vec::new(),
    }
}
