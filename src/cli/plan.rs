//! `faultmargin plan`: a stepwise schedule to a target under the envelope, as a table with units,
//! JSON, and an SVG of the planned P^b(t), the least (centre) pressure, P_c and the margin.

use super::SceneArgs;
use super::output::{self, Align, Table};
use faultmargin::Error;
use faultmargin::calibration::banded_plan;
use faultmargin::planner::verify::{MarginPoint, margin_curve};
use faultmargin::planner::{Constraints, Plan, Proposal, StepSizes};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::Scene;
use faultmargin::units::{parse_pressure, parse_rate_pa_s};
use serde::Serialize;
use std::path::PathBuf;

/// Plan a stepwise schedule to a target boundary pressure under a safety envelope.
///
/// From now (the last sample of --history, or the scene's equilibrated start) to --target
/// (default 0.3 σn), never above --max-pressure (default: the target), never faster than
/// --max-rate (default: the scene's rate), in steps the pump makes (--step-sizes LIST, or
/// --min-step/--max-step; default 0.1–1 × the scene's step) held --min-hold-s to
/// --max-hold-s apart, keeping --min-margin (default 0.005 σn) and --margin-bounds × the
/// judge's error bound. The final level must be safe to hold forever unless
/// --allow-transient (then a cyclic injection–withdrawal visit of the target is compared).
/// When the target cannot be reached safely it says so and plans to the highest safe level.
/// Prints the plan as a table (or --json), and --svg writes planned P^b(t), the centre
/// pressure, P_c and the margin.
#[derive(clap::Args, Clone)]
pub struct PlanArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Measured boundary pressure so far: CSV with header time_s,absolute_pressure_pa or
    /// time_s,excess_pressure_pa.
    #[arg(long, value_name = "FILE.csv")]
    pub history: Option<PathBuf>,
    /// Target boundary pressure (excess): Pa, 30kPa, or 0.3sn.
    #[arg(
        long,
        value_name = "P",
        default_value = "0.3sn",
        allow_hyphen_values = true
    )]
    pub target: String,
    /// Maximum boundary pressure (excess); default: the target.
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub max_pressure: Option<String>,
    /// Maximum raise rate (step over the time since the previous step): 40kPa/min, Pa/s.
    #[arg(long, value_name = "RATE", allow_hyphen_values = true)]
    pub max_rate: Option<String>,
    /// Margin to keep at all times: Pa, 0.5kPa, 0.005sn.
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub min_margin: Option<String>,
    /// … and at least this many times the judge's error bound.
    #[arg(long, value_name = "X")]
    pub margin_bounds: Option<f64>,
    /// The pump's allowed step sizes, e.g. 250,500,1000 (Pa or with units; overrides
    /// --min-step/--max-step).
    #[arg(long, value_name = "LIST", allow_hyphen_values = true)]
    pub step_sizes: Option<String>,
    /// Smallest pressure step the pump can make (Pa or with units, e.g. 250 or 0.25kPa).
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub min_step: Option<String>,
    /// Largest pressure step (Pa or with units).
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub max_step: Option<String>,
    /// Shortest time between steps (s).
    #[arg(long, value_name = "S")]
    pub min_hold_s: Option<f64>,
    /// Longest time between steps inside the schedule (s).
    #[arg(long, value_name = "S")]
    pub max_hold_s: Option<f64>,
    /// The final level need not be safe to hold forever (compares a cyclic visit).
    #[arg(long)]
    pub allow_transient: bool,
    /// The plan as JSON on stdout (schedule, margins, judge) instead of the table (shape:
    /// docs/schemas/v1/plan.json).
    #[arg(long)]
    pub json: bool,
    /// Write the proposed schedule and its forecast margin against time as SVG.
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
}

/// The constraints from the arguments, the scene's defaults for what is not given.
pub fn constraints(scene: &Scene, a: &PlanArgs) -> Result<Constraints, Error> {
    let sn = scene.normal_stress_pa();
    let p = |s: &str| -> Result<f64, Error> { Ok(parse_pressure(s)?.to_pa(sn)) };
    let target = p(&a.target)?;
    let mut c = Constraints::for_scene(scene, target);
    if let Some(s) = &a.max_pressure {
        c.envelope.max_pressure_pa = p(s)?;
    }
    if let Some(s) = &a.max_rate {
        c.envelope.max_rate_pa_s = parse_rate_pa_s(s)?;
    }
    if let Some(s) = &a.min_margin {
        c.min_margin_pa = p(s)?;
        if c.min_margin_pa < 0.0 {
            eprintln!(
                "warning: --min-margin is negative ({:.1} Pa): the plan may take the centre past \
                 P_c by that much, where the fault fails; use it to study the edge, not to inject",
                c.min_margin_pa
            );
        }
    }
    if let Some(x) = a.margin_bounds {
        c.min_margin_bounds = x;
    }
    if let Some(list) = &a.step_sizes {
        let sizes = list
            .split(',')
            .map(|s| p(s.trim()))
            .collect::<Result<Vec<f64>, Error>>()?;
        c.envelope.step_sizes = StepSizes::List(sizes);
    } else if let StepSizes::Range { min_pa, max_pa } = &mut c.envelope.step_sizes {
        if let Some(s) = &a.min_step {
            *min_pa = p(s)?;
        }
        if let Some(s) = &a.max_step {
            *max_pa = p(s)?;
        }
    }
    if let Some(t) = a.min_hold_s {
        c.envelope.min_hold_s = t;
    }
    if let Some(t) = a.max_hold_s {
        c.envelope.max_hold_s = t;
    }
    c.hold_safe_forever = !a.allow_transient;
    Ok(c)
}

#[derive(Serialize)]
struct PlanJson<'a> {
    #[serde(flatten)]
    plan: &'a Plan,
    /// The chosen plan's margin over time by the finite-difference rung (256 cells).
    margin_curve: Vec<MarginPoint>,
}

/// Plans, prints, and writes the plot.
pub fn run(a: &PlanArgs) -> Result<(), Error> {
    let scene = &a.scene.load()?;
    let history = match &a.history {
        Some(path) => Some(super::forecast::read_history(scene, path)?),
        None => None,
    };
    let c = constraints(scene, a)?;
    let plan = super::progress::run("planning", || banded_plan(scene, history.as_ref(), &c))?;
    let diffusion_s = scene.length_m().powi(2) / scene.diffusivity_m2_s;
    let t_end = plan.schedule.last_time_s() + 0.5 * diffusion_s;
    let curve = margin_curve(scene, history.as_ref(), &plan.schedule, t_end, 256, 800)?;
    if let Some(path) = &a.svg {
        write_svg(path, &chart(scene, &plan, &curve))?;
        if !a.json {
            eprintln!("wrote {}", path.display());
        }
    }
    if a.json {
        output::json(&PlanJson {
            plan: &plan,
            margin_curve: curve,
        })?;
    } else {
        print_text(scene, &plan, &curve);
    }
    Ok(())
}

/// The smallest margin on the curve at or after `t0` and before `t1`.
fn min_margin_between(curve: &[MarginPoint], t0: f64, t1: f64) -> f64 {
    curve
        .iter()
        .filter(|m| m.t_s >= t0 - 1e-12 && m.t_s < t1)
        .map(|m| m.margin_pa)
        .fold(f64::INFINITY, f64::min)
}

fn print_text(scene: &Scene, plan: &Plan, curve: &[MarginPoint]) {
    println!(
        "plan for {} from P^b = {:.1} Pa excess now (t = {:.3} s; 0 is the scene's start, or the history's clock) to the target {:.1} Pa excess ({:.4} σn): {}",
        scene.file.name,
        plan.now_pa,
        plan.now_s,
        plan.target_pa,
        plan.target_pa / scene.normal_stress_pa(),
        if plan.feasible {
            "FEASIBLE"
        } else {
            "NOT REACHABLE SAFELY"
        }
    );
    println!(
        "  action {} — {} (judged by {}); P_c = {:.1} Pa, required margin {:.1} Pa, highest safe level {:.1} Pa",
        plan.action.name().to_uppercase(),
        plan.strategy.name(),
        plan.judged_by,
        plan.threshold_pa,
        plan.required_margin_pa,
        plan.highest_safe_pa
    );
    println!();
    let mut table = Table::new(&[
        ("step", Align::Right),
        ("time after now (s)", Align::Right),
        ("ΔP (Pa)", Align::Right),
        ("P^b (Pa excess)", Align::Right),
        ("P^b (σn)", Align::Right),
        ("hold (s)", Align::Right),
        ("fd min margin in hold (Pa)", Align::Right),
    ]);
    let times = &plan.schedule.step_times_s;
    let levels = &plan.schedule.step_pressures_pa;
    let end = curve.last().map(|m| m.t_s).unwrap_or(0.0);
    let mut prev = plan.now_pa;
    for (k, (&t, &p)) in times.iter().zip(levels).enumerate() {
        let next = times.get(k + 1).copied();
        let hold = next
            .map(|n| format!("{:.3}", n - t))
            .unwrap_or("held".into());
        table.row(vec![
            (k + 1).to_string(),
            format!("{t:.3}"),
            format!("{:+.1}", p - prev),
            format!("{p:.1}"),
            format!("{:.4}", p / scene.normal_stress_pa()),
            hold,
            format!(
                "{:.1}",
                min_margin_between(curve, t, next.unwrap_or(end + 1.0))
            ),
        ]);
        prev = p;
    }
    if times.is_empty() {
        table.row(vec![
            "–".into(),
            "–".into(),
            "0".into(),
            format!("{:.1}", plan.now_pa),
            format!("{:.4}", plan.now_pa / scene.normal_stress_pa()),
            "held".into(),
            format!("{:.1}", min_margin_between(curve, 0.0, end + 1.0)),
        ]);
    }
    table.print_markdown();
    println!();
    let fd_min = curve
        .iter()
        .map(|m| m.margin_pa)
        .fold(f64::INFINITY, f64::min);
    println!(
        "  time to target   = {}",
        match plan.time_to_target_s {
            Some(t) if plan.feasible => format!("{t:.3} s"),
            Some(t) => format!(
                "{t:.3} s to the final level {:.1} Pa (target not reached)",
                plan.final_pa
            ),
            None => "–".into(),
        }
    );
    println!(
        "  mean rate        = {:.1} Pa/s ({:.1} kPa/min)",
        plan.equivalent_rate_pa_s,
        plan.equivalent_rate_pa_s * 0.06
    );
    println!(
        "  margin ≥         = {:.1} Pa (planner's judge); fd curve minimum {:.1} Pa over {:.2} s (256 cells)",
        plan.min_margin_pa, fd_min, end
    );
    println!(
        "  centre lag C at the max rate = {:.1} Pa (eq:pfail){}",
        plan.lag_at_max_rate_pa,
        plan.min_rate_to_target_pa_s
            .map(|r| format!("; reaching the target needs ≥ {:.1} kPa/min", r * 0.06))
            .unwrap_or_default()
    );
    println!("  candidates compared:");
    let mut candidates = Table::new(&[
        ("strategy", Align::Left),
        ("safe", Align::Left),
        ("final (Pa)", Align::Right),
        ("peak (Pa)", Align::Right),
        ("time (s)", Align::Right),
        ("margin ≥ (Pa)", Align::Right),
        ("judged by", Align::Left),
    ])
    .indent(4);
    for p in &plan.proposals {
        candidates.row(vec![
            candidate_name(plan, p),
            if p.safe { "safe" } else { "NO" }.to_string(),
            format!("{:.1}", p.final_pa),
            format!("{:.1}", p.peak_pa),
            output::opt(p.time_to_target_s, |t| format!("{t:.2}")),
            format!("{:.1}", p.min_margin_pa),
            p.judged_by.clone(),
        ]);
    }
    candidates.print();
    println!("  planned in {:.3} ms", plan.compute_time_s * 1e3);
    for flag in &plan.validity {
        println!("  {flag}");
    }
    println!("  why: {}", plan.reason);
}

/// A candidate's name in the table: its strategy, and where two share one (the cyclic visit
/// is tried with two descent spacings) the spacing of its last steps, so no row repeats.
fn candidate_name(plan: &Plan, p: &Proposal) -> String {
    let name = p.strategy.name();
    let shared = plan
        .proposals
        .iter()
        .filter(|q| q.strategy == p.strategy)
        .count()
        > 1;
    match p.schedule.step_times_s.as_slice() {
        [.., a, b] if shared => format!("{name}, last steps {:.3} s apart", b - a),
        _ => name.to_string(),
    }
}

/// The three curves every margin figure draws from a [`MarginPoint`] series, in kPa: the
/// boundary pressure, the centre (least) pressure and the margin, labelled in that order.
pub fn margin_curves(curve: &[MarginPoint], labels: [&str; 3]) -> Vec<Curve> {
    let kpa = |p: f64| p / 1e3;
    let sel = |f: fn(&MarginPoint) -> f64| curve.iter().map(|m| (m.t_s, kpa(f(m)))).collect();
    vec![
        Curve::line(labels[0], sel(|m| m.boundary_pa)),
        Curve::line(labels[1], sel(|m| m.min_pressure_pa)),
        Curve::line(labels[2], sel(|m| m.margin_pa)),
    ]
}

/// The dashed P_c line of a margin figure (kPa).
pub fn threshold_line(threshold_pa: f64) -> HLine {
    HLine {
        label: format!("threshold P_c = {:.2} kPa", threshold_pa / 1e3),
        y: threshold_pa / 1e3,
    }
}

fn chart(scene: &Scene, plan: &Plan, curve: &[MarginPoint]) -> Chart {
    let kpa = |p: f64| p / 1e3;
    let mut curves = margin_curves(
        curve,
        [
            "planned P^b(t)",
            "forecast centre (least) pressure, fd",
            "margin P_c − min P",
        ],
    );
    curves[0].markers = plan
        .schedule
        .step_times_s
        .iter()
        .zip(&plan.schedule.step_pressures_pa)
        .map(|(&t, &p)| (t, kpa(p)))
        .collect();
    Chart {
        title: format!(
            "plan for {}: {} to {:.2} kPa ({})",
            scene.file.name,
            plan.strategy.name(),
            plan.final_pa / 1e3,
            plan.action.name()
        ),
        x_label: "time after now (s)".into(),
        y_label: "pressure (kPa)".into(),
        curves,
        hlines: vec![
            threshold_line(plan.threshold_pa),
            HLine {
                label: format!("required margin {:.2} kPa", kpa(plan.required_margin_pa)),
                y: kpa(plan.required_margin_pa),
            },
        ],
    }
}
