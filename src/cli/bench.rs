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

#[derive(serde::Serialize)]
struct PlanBenchRow {
    scene: String,
    case: String,
    strategy: String,
    judged_by: String,
    feasible: bool,
    repeats: usize,
    median_s: f64,
    max_s: f64,
}

/// `faultmargin bench plan`: wall time of one `planner::plan` call.
pub fn plan(repeats: usize, json: bool) -> Result<(), Error> {
    use faultmargin::planner::{Constraints, plan};
    use faultmargin::scene::Scene;
    let repeats = repeats.max(1);
    let mut rows = Vec::new();
    for (name, toml) in [
        ("paper_L72", include_str!("../../configs/paper_L72.toml")),
        ("paper_L192", include_str!("../../configs/paper_L192.toml")),
        ("paper_L384", include_str!("../../configs/paper_L384.toml")),
    ] {
        let scene = Scene::from_toml_str(toml, name, &[])?;
        let sn = scene.normal_stress_pa();
        let mut cases = Vec::new();
        let c = Constraints::for_scene(&scene, 0.3 * sn);
        cases.push(("to 0.3 σn, hold safe (analytic)", c.clone()));
        let mut c2 = Constraints::for_scene(&scene, 0.27 * sn);
        c2.envelope.max_pressure_pa = 0.3 * sn;
        cases.push(("to 0.27 σn (analytic)", c2));
        let mut c3 = c.clone();
        c3.hold_safe_forever = false;
        c3.envelope.max_rate_pa_s = 200e3 / 60.0;
        cases.push(("to 0.3 σn, cyclic allowed, 200 kPa/min (fd)", c3));
        for (case, c) in cases {
            let mut times = Vec::with_capacity(repeats);
            let mut last = None;
            for _ in 0..repeats {
                let started = std::time::Instant::now();
                let p = plan(&scene, None, &c)?;
                times.push(started.elapsed().as_secs_f64());
                last = Some(p);
            }
            times.sort_by(f64::total_cmp);
            let p = last.expect("repeats ≥ 1");
            rows.push(PlanBenchRow {
                scene: name.into(),
                case: case.into(),
                strategy: p.strategy.name().into(),
                judged_by: p.judged_by.clone(),
                feasible: p.feasible,
                repeats,
                median_s: times[times.len() / 2],
                max_s: times[times.len() - 1],
            });
        }
    }
    if json {
        println!("{}", to_json(&rows)?);
        return Ok(());
    }
    println!("| scene | case | chosen | judged by | feasible | median / plan | max / plan |");
    println!("|---|---|---|---|---|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.case,
            r.strategy,
            r.judged_by,
            r.feasible,
            human_time(r.median_s),
            human_time(r.max_s)
        );
    }
    println!("({} plans per row, release build)", repeats);
    Ok(())
}
