//! `faultmargin pfail`: the failure boundary pressure P^b_fail and time t_s by every rung of the
//! ladder (or one), and with `--sweep-rates` the same over several rates (fig:theory).

use super::output::{self, Align, Table};
use super::{SceneArgs, kpa_min};
use faultmargin::Error;
use faultmargin::model::{FailurePrediction, ModelError, Problem, RungKind, rung};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::{ProtocolKind, Scene};
use faultmargin::units::parse_rate_list_pa_s;
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

/// Failure boundary pressure P^b_fail and failure time t_s, with each rung's error bound.
///
/// Without --model every rung of the ladder answers and the rung that is exact for the
/// scene's protocol (staircase or ramp) gives the headline figure.
#[derive(clap::Args)]
pub struct PfailArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// One rung: closed-form (eq:pfail), porosity (eq:pfail_phi), full (eq:pfail_full),
    /// series (eq:P_series, exact ramp), staircase (exact stepwise protocol), fd (finite
    /// differences under the scene's protocol, error estimated by grid refinement).
    #[arg(long, value_enum)]
    model: Option<RungKind>,
    /// Print one JSON object instead of text (shape: docs/schemas/v1/pfail.json; with
    /// --sweep-rates an array, docs/schemas/v1/pfail-sweep.json).
    #[arg(long)]
    json: bool,
    /// Sweep these rates, e.g. 20,40,100,200kPa/min (the paper's fig:theory).
    #[arg(long, value_name = "RATES")]
    sweep_rates: Option<String>,
    /// With --sweep-rates: write the fig:theory chart (eq:pfail for Kβ 0.05–1) as SVG.
    #[arg(long, value_name = "FILE", requires = "sweep_rates")]
    svg: Option<PathBuf>,
}

pub fn run(a: &PfailArgs) -> Result<(), Error> {
    let scene = a.scene.load()?;
    match &a.sweep_rates {
        Some(list) => sweep(&scene, list, a.model, a.json, a.svg.as_ref()),
        None => pfail(&scene, a.model, a.json),
    }
}

fn protocol_rung(scene: &Scene) -> RungKind {
    match scene.file.injection.protocol {
        ProtocolKind::Staircase => RungKind::Staircase,
        ProtocolKind::Ramp => RungKind::Series,
    }
}

/// One rung's answer in the JSON: every key once (the prediction's fields are null where the
/// rung could not answer, and `error` says why).
#[derive(Serialize)]
struct RungReport {
    model: RungKind,
    p_fail_pa: Option<f64>,
    error_bound_pa: Option<f64>,
    t_fail_s: Option<f64>,
    t_error_bound_s: Option<f64>,
    detail: Option<String>,
    compute_time_s: f64,
    error: Option<String>,
    #[serde(skip)]
    prediction: Option<FailurePrediction>,
}

impl RungReport {
    fn new(
        model: RungKind,
        answer: Result<FailurePrediction, ModelError>,
        compute_time_s: f64,
    ) -> Self {
        let (prediction, error) = match answer {
            Ok(p) => (Some(p), None),
            Err(e) => (None, Some(e.to_string())),
        };
        let field = |f: fn(&FailurePrediction) -> f64| prediction.as_ref().map(f);
        RungReport {
            model,
            p_fail_pa: field(|p| p.p_fail_pa),
            error_bound_pa: field(|p| p.error_bound_pa),
            t_fail_s: field(|p| p.t_fail_s),
            t_error_bound_s: field(|p| p.t_error_bound_s),
            detail: prediction.as_ref().map(|p| p.detail.clone()),
            compute_time_s,
            error,
            prediction,
        }
    }
}

fn run_rung(kind: RungKind, problem: &Problem) -> (Result<FailurePrediction, ModelError>, f64) {
    let start = std::time::Instant::now();
    let r = rung(kind).predict(problem);
    (r, start.elapsed().as_secs_f64())
}

#[derive(Serialize)]
struct PfailJson<'a> {
    scene: &'a str,
    rate_pa_s: f64,
    hold_s: f64,
    threshold_pa: f64,
    p_fail_pa: f64,
    t_fail_s: f64,
    model: RungKind,
    error_bound_pa: f64,
    t_error_bound_s: f64,
    compute_time_s: f64,
    rungs: Vec<RungReport>,
}

fn pfail(scene: &Scene, only: Option<RungKind>, json: bool) -> Result<(), Error> {
    let problem = Problem::from_scene(scene);
    let kinds: Vec<RungKind> = match only {
        Some(k) => vec![k],
        None => vec![
            RungKind::ClosedForm,
            RungKind::Porosity,
            RungKind::Full,
            RungKind::Series,
            RungKind::Staircase,
            RungKind::Fd,
        ],
    };
    let headline = only.unwrap_or_else(|| protocol_rung(scene));
    let results: Vec<(RungKind, Result<FailurePrediction, ModelError>, f64)> = kinds
        .par_iter()
        .map(|&k| {
            let (r, dt) = run_rung(k, &problem);
            (k, r, dt)
        })
        .collect();
    let (best, dt) = match results.iter().find(|(k, _, _)| *k == headline) {
        Some((_, Ok(p), dt)) => (p.clone(), *dt),
        Some((_, Err(e), _)) => return Err(e.clone().into()),
        None => unreachable!("the headline rung is always in the list"),
    };
    let reports: Vec<RungReport> = results
        .into_iter()
        .map(|(model, r, compute_time_s)| RungReport::new(model, r, compute_time_s))
        .collect();
    let sn = scene.normal_stress_pa();
    if json {
        let out = PfailJson {
            scene: &scene.file.name,
            rate_pa_s: scene.rate_pa_s,
            hold_s: scene.hold_s,
            threshold_pa: scene.threshold_pa(),
            p_fail_pa: best.p_fail_pa,
            t_fail_s: best.t_fail_s,
            model: best.model,
            error_bound_pa: best.error_bound_pa,
            t_error_bound_s: best.t_error_bound_s,
            compute_time_s: dt,
            rungs: reports,
        };
        return output::json(&out);
    }
    println!(
        "scene {}: L = {} m, α = {} m²/s, Kβ = {}, P_c = σn − τ/μ = {:.1} Pa ({:.4} σn), P0 = {:.1} Pa",
        scene.file.name,
        scene.length_m(),
        scene.diffusivity_m2_s,
        scene.k_beta(),
        scene.threshold_pa(),
        scene.threshold_pa() / sn,
        scene.initial_pressure_pa()
    );
    println!(
        "rate {:.1} kPa/min ({:.3} Pa/s): steps of {:.1} Pa every {:.4} s",
        kpa_min(scene.rate_pa_s),
        scene.rate_pa_s,
        scene.step_pa(),
        scene.hold_s
    );
    println!(
        "P^b_fail = {:.3} Pa ({:.5} σn) ± {:.2e} Pa   t_fail = {:.4} s ± {:.2e} s   rung: {}",
        best.p_fail_pa,
        best.p_fail_pa / sn,
        best.error_bound_pa,
        best.t_fail_s,
        best.t_error_bound_s,
        best.model.name()
    );
    for flag in faultmargin::validity::check(
        &Problem::from_scene(scene),
        f64::INFINITY,
        true,
        0.0,
        Some(best.p_fail_pa),
    ) {
        println!("{flag}");
    }
    if only.is_none() {
        let mut table = Table::new(&[
            ("rung", Align::Left),
            ("P^b_fail (Pa)", Align::Right),
            ("/σn", Align::Right),
            ("bound (Pa)", Align::Right),
            ("t_fail (s)", Align::Right),
            ("time (ms)", Align::Right),
        ]);
        for r in &reports {
            let name = r.model.name().to_string();
            match &r.prediction {
                Some(p) => table.row(vec![
                    name,
                    format!("{:.3}", p.p_fail_pa),
                    format!("{:.5}", p.p_fail_pa / sn),
                    format!("{:.2e}", p.error_bound_pa),
                    format!("{:.4}", p.t_fail_s),
                    format!("{:.3}", r.compute_time_s * 1e3),
                ]),
                None => {
                    let why = r.error.as_deref().unwrap_or("");
                    let why = why.strip_prefix(&format!("{name}: ")).unwrap_or(why);
                    table.note(format!("{name}: not run on this scene, it {why}"))
                }
            }
        }
        println!();
        table.print();
        println!(
            "\nbounds are against the exact solution of each rung's own equation; the staircase\n\
                  and ramp rungs answer different protocols (the ramp is the paper's proxy)."
        );
        if reports
            .iter()
            .any(|r| r.model == RungKind::Porosity && r.prediction.is_none())
        {
            println!(
                "the porosity rung (eq:pfail_phi) follows μ and Kβ as the layer dilates: it runs on a\n\
                 scene that gives them against dilation ([packing.table]) and a [packing.dilation_law];\n\
                 the shipped paper scenes give constant μ and Kβ, for which the closed form answers."
            );
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct SweepRow {
    rate_pa_s: f64,
    rate_kpa_min: f64,
    p_fail_pa: f64,
    t_fail_s: f64,
    model: RungKind,
    error_bound_pa: f64,
    closed_form_p_fail_pa: f64,
}

fn sweep(
    scene: &Scene,
    list: &str,
    only: Option<RungKind>,
    json: bool,
    svg: Option<&PathBuf>,
) -> Result<(), Error> {
    let rates = parse_rate_list_pa_s(list)?;
    let kind = only.unwrap_or_else(|| protocol_rung(scene));
    let rows: Vec<SweepRow> = rates
        .par_iter()
        .map(|&r| -> Result<SweepRow, Error> {
            let s = scene.with_rate(r)?;
            let problem = Problem::from_scene(&s);
            let p = rung(kind).predict(&problem)?;
            let cf = rung(RungKind::ClosedForm).predict(&problem)?;
            Ok(SweepRow {
                rate_pa_s: r,
                rate_kpa_min: kpa_min(r),
                p_fail_pa: p.p_fail_pa,
                t_fail_s: p.t_fail_s,
                model: p.model,
                error_bound_pa: p.error_bound_pa,
                closed_form_p_fail_pa: cf.p_fail_pa,
            })
        })
        .collect::<Result<_, _>>()?;
    let sn = scene.normal_stress_pa();
    if json {
        output::json(&rows)?;
    } else {
        println!(
            "scene {}: P_c = {:.1} Pa ({:.4} σn), Kβ = {}, rung {}",
            scene.file.name,
            scene.threshold_pa(),
            scene.threshold_pa() / sn,
            scene.k_beta(),
            kind.name()
        );
        let mut table = Table::new(&[
            ("rate (kPa/min)", Align::Right),
            ("P^b_fail (Pa)", Align::Right),
            ("/σn", Align::Right),
            ("bound (Pa)", Align::Right),
            ("t_fail (s)", Align::Right),
            ("eq:pfail (Pa)", Align::Right),
        ]);
        for r in &rows {
            table.row(vec![
                format!("{:.1}", r.rate_kpa_min),
                format!("{:.3}", r.p_fail_pa),
                format!("{:.5}", r.p_fail_pa / sn),
                format!("{:.2e}", r.error_bound_pa),
                format!("{:.3}", r.t_fail_s),
                format!("{:.3}", r.closed_form_p_fail_pa),
            ]);
        }
        table.print();
    }
    if let Some(path) = svg {
        let lo = rates.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let grid: Vec<f64> = (0..=60).map(|i| lo + (hi - lo) * i as f64 / 60.0).collect();
        let mut curves = Vec::new();
        for kb in [0.05, 0.1, 0.2, 0.5, 1.0] {
            let s = scene.with_k_beta(kb)?;
            let points = grid
                .iter()
                .map(|&r| -> Result<(f64, f64), Error> {
                    let p = Problem::from_scene(&s.with_rate(r)?);
                    Ok((
                        kpa_min(r),
                        rung(RungKind::ClosedForm).predict(&p)?.p_fail_pa / sn,
                    ))
                })
                .collect::<Result<Vec<_>, _>>()?;
            curves.push(Curve {
                label: format!("eq:pfail, Kβ = {kb}"),
                points,
                markers: vec![],
                markers_only: false,
            });
        }
        curves.push(Curve {
            label: format!("{} (exact, Kβ = {})", kind.name(), scene.k_beta()),
            points: vec![],
            markers: rows
                .iter()
                .map(|r| (r.rate_kpa_min, r.p_fail_pa / sn))
                .collect(),
            markers_only: true,
        });
        write_svg(
            path,
            &Chart {
                title: format!(
                    "fig:theory — P^b_fail vs rate, {} (τ/σn = {:.2}, L = {} m)",
                    scene.file.name,
                    scene.file.fault.shear_stress_pa / sn,
                    scene.length_m()
                ),
                x_label: "injection rate (kPa/min)".into(),
                y_label: "P^b_fail / σn".into(),
                curves,
                hlines: vec![HLine {
                    label: "P_c = σn − τ/μ (uniform pressure)".into(),
                    y: scene.threshold_pa() / sn,
                }],
            },
        )?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
