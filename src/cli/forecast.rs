//! `faultmargin forecast`: the margin now, over a horizon, and after shut-in.

use faultmargin::Error;
use faultmargin::forecast::{Forecast, ForecastRequest, forecast};
use faultmargin::protocol::{MeasuredHistory, Schedule};
use faultmargin::scene::Scene;
use std::path::Path;

fn read(path: &Path) -> Result<String, Error> {
    std::fs::read_to_string(path).map_err(|e| Error::Input {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Reads a measured history CSV, converted as the scene says (absolute or excess).
pub fn read_history(scene: &Scene, path: &Path) -> Result<MeasuredHistory, Error> {
    Ok(MeasuredHistory::from_csv_str(
        &read(path)?,
        &path.display().to_string(),
        scene.file.injection.measured_pressure,
        scene.file.fluid.reference_pressure_pa,
    )?)
}

/// Reads the history and schedule files and builds the request.
pub fn request(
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

/// Runs the forecast and prints it.
pub fn run(scene: &Scene, request: &ForecastRequest, json: bool) -> Result<(), Error> {
    let f = forecast(scene, request)?;
    if json {
        let text = serde_json::to_string_pretty(&f).map_err(|e| Error::Output {
            path: "stdout".into(),
            message: e.to_string(),
        })?;
        println!("{text}");
    } else {
        print_text(scene, &f);
    }
    Ok(())
}

fn print_text(scene: &Scene, f: &Forecast) {
    let verdict = if f.margin_pa <= 0.0 {
        "FAILED: the least-pressurised point is at or above P_c now"
    } else if f.fails_within_horizon {
        "fails within the horizon under this schedule"
    } else {
        "holds over the horizon under this schedule"
    };
    println!(
        "forecast for {} at t = {:.3} s (P^b = {:.1} Pa excess): {verdict}",
        scene.file.name, f.now_s, f.boundary_pressure_pa
    );
    println!("  threshold P_c                = {:.1} Pa", f.threshold_pa);
    println!("  margin now  P_c − min P      = {:.1} Pa", f.margin_pa);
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
            Some(t) => format!(" after {t:.3} s"),
            None => String::new(),
        },
        f.shut_in_min_margin_pa
    );
    println!(
        "  error bound                  = {:.3e} Pa (discretisation {:.2e}, memory {:.2e}, noise {:.2e}, gaps {:.2e}); t ± {:.3e} s",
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
    println!("  why: {}", f.reason);
}
