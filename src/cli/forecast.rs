//! `faultmargin forecast`: the margin now, over a horizon, and after shut-in.

use super::{SceneArgs, output, read_input as read};
use faultmargin::Error;
use faultmargin::calibration::banded_forecast;
use faultmargin::forecast::{Forecast, ForecastRequest, schedule_after_now};
use faultmargin::planner::verify::{MarginPoint, margin_curve_along};
use faultmargin::plot::{Chart, HLine, write_svg};
use faultmargin::protocol::{MeasuredHistory, Schedule};
use faultmargin::scene::Scene;
use std::path::{Path, PathBuf};

/// Forecast the failure margin from a measured history and a proposed schedule.
///
/// "Now" is the last sample of --history (CSV time_s,absolute_pressure_pa or
/// time_s,excess_pressure_pa: the header says whether the pressures are absolute or excess over
/// the scene's reference pressure). After now P^b follows --schedule (same headers, times in s
/// after now, the pressure held from then), or else the scene's protocol at the scene's rate
/// (or --rate). Without --history the scene's equilibrated start is now.
///
/// Prints the margin P_c − min P now and over the horizon (negative: beyond failure), when and
/// at which P^b the fault fails, whether holding P^b from now on (shut-in) fails it, the
/// fraction of the layer above P_c, the rung that answered (the cheapest whose error bound
/// meets --tolerance-pa), its error bound and the compute time. --svg draws the margin and the
/// centre pressure against time with P_c and the schedule.
#[derive(clap::Args)]
pub struct ForecastArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Measured boundary pressure so far: CSV with header time_s,absolute_pressure_pa or
    /// time_s,excess_pressure_pa.
    #[arg(long, value_name = "FILE.csv")]
    history: Option<PathBuf>,
    /// Proposed schedule after now: CSV time_s,excess_pressure_pa (or absolute_pressure_pa),
    /// times in s after now.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "rate")]
    schedule: Option<PathBuf>,
    /// How far ahead to look (s).
    #[arg(long, default_value_t = 600.0, value_name = "S")]
    horizon_s: f64,
    /// Error the answer may carry (Pa): the ladder climbs until the bound meets it.
    #[arg(long, default_value_t = 10.0, value_name = "PA")]
    tolerance_pa: f64,
    /// Print one JSON object instead of text (shape: docs/schemas/v1/forecast.json).
    #[arg(long)]
    json: bool,
    /// Write the margin and the centre pressure against time, with P_c and the schedule, as SVG.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
}

pub fn run(a: &ForecastArgs) -> Result<(), Error> {
    let scene = a.scene.load()?;
    let request = request(
        &scene,
        a.history.as_deref(),
        a.schedule.as_deref(),
        a.horizon_s,
        a.tolerance_pa,
    )?;
    let f = super::progress::run("forecasting", || banded_forecast(&scene, &request))?;
    if let Some(path) = &a.svg {
        let curve = margin_curve_along(
            &scene,
            request.history.as_ref(),
            schedule_after_now(&scene, &request),
            a.horizon_s,
            256,
            800,
        )?;
        write_svg(path, &chart(&scene, &f, &curve))?;
        if !a.json {
            eprintln!("wrote {}", path.display());
        }
    }
    if a.json {
        output::json(&f)
    } else {
        print_text(&scene, &f, a.history.is_some());
        Ok(())
    }
}

/// Reads a measured history CSV (its header says absolute or excess), warns when it sits
/// implausibly far from the scene's P0, and screens it as the live advisor screens its samples:
/// a sample outside the scene's plausible band or beyond what the pump can do is dropped, with
/// a warning on stderr naming it, so one spike cannot turn a forecast into a false "FAILED".
pub fn read_history(scene: &Scene, path: &Path) -> Result<MeasuredHistory, Error> {
    let reference_pa = scene.file.fluid.reference_pressure_pa;
    let raw =
        MeasuredHistory::from_csv_str(&read(path)?, &path.display().to_string(), reference_pa)?;
    if let Some(why) = raw.distance_warning(scene.initial_pressure_pa(), reference_pa) {
        eprintln!("warning: {}: {why}", path.display());
    }
    let (kept, dropped) = faultmargin::advisor::screen_history(
        scene,
        &faultmargin::advisor::AdvisorSettings::default(),
        &raw,
    )?;
    for why in &dropped {
        eprintln!("warning: {}: sample dropped: {why}", path.display());
    }
    Ok(kept)
}

/// Reads the history and schedule files and builds the request.
fn request(
    scene: &Scene,
    history: Option<&Path>,
    schedule: Option<&Path>,
    horizon_s: f64,
    tolerance_pa: f64,
) -> Result<ForecastRequest, Error> {
    let history = match history {
        Some(path) => Some(read_history(scene, path)?),
        None => None,
    };
    let schedule = match schedule {
        Some(path) => Some(Schedule::from_csv_str(
            &read(path)?,
            &path.display().to_string(),
            scene.file.fluid.reference_pressure_pa,
        )?),
        None => None,
    };
    Ok(ForecastRequest {
        history,
        schedule,
        horizon_s,
        tolerance_pa,
    })
}

fn opt_s(v: Option<f64>) -> String {
    v.map(|t| format!("{t:.3} s"))
        .unwrap_or_else(|| "none".into())
}

fn opt_pa(v: Option<f64>) -> String {
    v.map(|p| format!("{p:.1} Pa"))
        .unwrap_or_else(|| "none".into())
}

fn print_text(scene: &Scene, f: &Forecast, from_history: bool) {
    let verdict = if f.validity.iter().any(|v| !v.is_coverage()) {
        "OUTSIDE THE MODEL'S VALIDITY (see below): not a forecast to act on"
    } else if f.margin_pa <= 0.0 {
        "FAILED: the least-pressurised point is at or above P_c now"
    } else if f.fails_within_horizon {
        "fails within the horizon under this schedule"
    } else {
        "holds over the horizon under this schedule"
    };
    println!(
        "forecast for {} now (t = {:.3} s {}, P^b = {:.1} Pa excess): {verdict}",
        scene.file.name,
        f.now_s,
        if from_history {
            "on the history's clock"
        } else {
            "since the scene's start"
        },
        f.boundary_pressure_pa
    );
    println!("  margins are P_c − min P: positive is stable, negative is beyond failure");
    println!(
        "  threshold P_c                = {:.1} Pa excess",
        f.threshold_pa
    );
    println!("  margin now                   = {:.1} Pa", f.margin_pa);
    println!(
        "  fraction of layer above P_c  = {:.1} %",
        100.0 * f.fraction_above_threshold
    );
    println!(
        "  smallest margin in {:.0} s     = {:.1} Pa",
        f.horizon_s, f.min_margin_pa
    );
    println!(
        "  failure in                   = {} after now, at P^b = {}",
        opt_s(f.t_fail_s),
        opt_pa(f.p_fail_pa)
    );
    println!(
        "  shut-in now (hold P^b)       = {}{}; smallest margin {:.1} Pa",
        if f.shut_in_fails { "FAILS" } else { "holds" },
        match f.shut_in_t_fail_s {
            Some(t) => format!(" {t:.3} s after now"),
            None => String::new(),
        },
        f.shut_in_min_margin_pa
    );
    println!(
        "  error bound                  = {:.3e} Pa (discretisation {:.2e}, memory {:.2e}, noise {:.2e}, gaps {:.2e}); time ± {:.3e} s",
        f.error_bound_pa,
        f.error_budget.discretisation_pa,
        f.error_budget.memory_pa,
        f.error_budget.noise_pa,
        f.error_budget.gaps_pa,
        f.t_error_bound_s
    );
    println!(
        "  answered by                  = {}{} in {:.3} ms",
        f.model.name(),
        match f.grid {
            Some((cells, steps)) => format!(" ({cells} cells, {steps} steps per L²/α)"),
            None => String::new(),
        },
        1e3 * f.compute_time_s
    );
    if scene.file.calibration.is_some() {
        println!(
            "  calibration band             = worst corner reported; {:.3e} Pa from the band's value",
            f.error_budget.parameters_pa
        );
    }
    for flag in &f.validity {
        println!("  {flag}");
    }
    println!("  why: {}", f.reason);
}

/// Margin and centre pressure after now, P^b along the schedule, P_c and the zero margin.
fn chart(scene: &Scene, f: &Forecast, curve: &[MarginPoint]) -> Chart {
    let mut curves = super::plan::margin_curves(
        curve,
        [
            "boundary P^b(t), schedule",
            "centre (least) pressure",
            "margin P_c − min P (negative: beyond failure)",
        ],
    );
    curves[1].markers = f
        .t_fail_s
        .map(|t| vec![(t, f.threshold_pa / 1e3)])
        .unwrap_or_default();
    Chart {
        title: format!(
            "forecast for {}: {}",
            scene.file.name,
            match f.t_fail_s {
                Some(t) => format!("fails {t:.2} s after now"),
                None => format!("holds for {:.0} s", f.horizon_s),
            }
        ),
        x_label: "time after now (s)".into(),
        y_label: "pressure (kPa excess) / margin (kPa)".into(),
        curves,
        hlines: vec![
            super::plan::threshold_line(f.threshold_pa),
            HLine {
                label: "zero margin".into(),
                y: 0.0,
            },
        ],
    }
}
