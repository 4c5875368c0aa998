//! `faultmargin bench …`: measured speed against error (see `faultmargin::bench`).

use faultmargin::Error;
use faultmargin::bench::speed_error;
use faultmargin::plot::write_svg;
use std::path::Path;

fn to_json<T: serde::Serialize>(value: &T) -> Result<String, Error> {
    serde_json::to_string_pretty(value).map_err(|e| Error::Output {
        path: "stdout".into(),
        message: e.to_string(),
    })
}

pub fn speed_vs_error(json: bool, svg: Option<&Path>) -> Result<(), Error> {
    eprintln!("speed against error: every rung and setting on 16 cases (progress on stderr)");
    let report = speed_error::run(|line| eprintln!("{line}"))?;
    if let Some(path) = svg {
        write_svg(path, &speed_error::chart(&report))?;
        eprintln!("wrote {}", path.display());
    }
    if json {
        println!("{}", to_json(&report)?);
        return Ok(());
    }
    println!(
        "| rung | setting | protocol | cases | median time / forecast | max rel. err. t_s | median rel. err. t_s | max rel. err. P^b_fail | bounds held | L384: time | L384: max rel. err. t_s |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &report.rows {
        println!(
            "| {} | {} | {} | {} | {} | {:.1e} | {:.1e} | {:.1e} | {}/{} | {} | {:.1e} |",
            r.rung,
            r.setting,
            r.protocol,
            r.cases,
            human_time(r.median_time_s),
            r.max_rel_error_t,
            r.median_rel_error_t,
            r.max_rel_error,
            r.bound_held,
            r.cases,
            human_time(r.l384_median_time_s),
            r.l384_max_rel_error_t
        );
    }
    let h = &report.long_history;
    println!();
    println!(
        "forecast on a measured history of {} samples ({:.0} s at 100 Hz, noisy staircase): \
         median {} per forecast ({} rung, bound {:.1} Pa); parsing the CSV took {}",
        h.samples,
        h.history_s,
        human_time(h.median_forecast_time_s),
        h.model,
        h.error_bound_pa,
        human_time(h.parse_time_s)
    );
    println!("benchmark wall time: {:.1} s", report.wall_time_s);
    Ok(())
}

fn human_time(s: f64) -> String {
    if !s.is_finite() {
        "–".into()
    } else if s < 1e-6 {
        format!("{:.0} ns", s * 1e9)
    } else if s < 1e-3 {
        format!("{:.2} µs", s * 1e6)
    } else if s < 1.0 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.2} s")
    }
}
