//! `faultmargin profile`: the pressure profile P(x) along the fault when the ramp reaches a
//! boundary pressure, its margin, and the fig:cartoon chart.

use super::output::{self, Align, Table};
use super::{SceneArgs, kpa_min};
use faultmargin::Error;
use faultmargin::model::profile::Profile;
use faultmargin::model::series::{SeriesRamp, ramp_pressure};
use faultmargin::model::{self, ModelError, Problem};
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::Scene;
use faultmargin::units::{parse_pressure, parse_rate_list_pa_s};
use std::path::PathBuf;

/// Pressure profile P(x) along the fault when the ramp reaches a boundary pressure.
///
/// Uses the exact ramp series (eq:P_series) at t = (P^b − P0)/Ṗ and reports the margin
/// P_c − P(L/2) and the fraction of the layer above P_c.
#[derive(clap::Args)]
pub struct ProfileArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Boundary pressure P^b (excess): Pa, 31kPa, or 0.31sn (fraction of σn).
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    boundary_pressure: String,
    /// Number of points on 0 ≤ x ≤ L, both ends included (at least 2).
    #[arg(long, default_value_t = 11)]
    points: usize,
    /// The profile as JSON on stdout (x, P, margin) instead of the table (shape:
    /// docs/schemas/v1/profile.json).
    #[arg(long, conflicts_with = "svg")]
    json: bool,
    /// Write the fig:cartoon chart (profiles at --svg-rates, threshold, crossings) as SVG.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
    /// Rates drawn in the SVG.
    #[arg(long, default_value = "20,40,100,200kPa/min")]
    svg_rates: String,
}

pub fn run(a: &ProfileArgs) -> Result<(), Error> {
    let scene = a.scene.load()?;
    profile_cmd(
        &scene,
        &a.boundary_pressure,
        a.points,
        a.json,
        a.svg.as_ref(),
        &a.svg_rates,
    )
}

fn ramp_profile(scene: &Scene, boundary_pa: f64, points: usize) -> Result<Profile, Error> {
    let problem = Problem::from_scene(scene);
    let p0 = scene.initial_pressure_pa();
    if boundary_pa.is_nan() || boundary_pa < p0 {
        return Err(Error::Model(ModelError::NotApplicable {
            rung: "series",
            reason: format!(
                "--boundary-pressure {boundary_pa} Pa is below the initial pressure P0 = {p0} Pa: \
                 the ramp has not started"
            ),
        }));
    }
    let t = (boundary_pa - p0) / scene.rate_pa_s;
    let settings = SeriesRamp::default();
    Ok(model::profile::profile(
        &problem,
        t,
        boundary_pa,
        points,
        |x| ramp_pressure(&problem, &settings, x, t),
    )?)
}

fn profile_cmd(
    scene: &Scene,
    boundary: &str,
    points: usize,
    json: bool,
    svg: Option<&PathBuf>,
    svg_rates: &str,
) -> Result<(), Error> {
    if points < 2 {
        return Err(Error::Input {
            path: format!("--points {points}"),
            message: "a profile needs at least 2 points (x = 0 and x = L)".into(),
        });
    }
    let sn = scene.normal_stress_pa();
    let boundary_pa = parse_pressure(boundary)?.to_pa(sn);
    let prof = ramp_profile(scene, boundary_pa, points)?;
    if json {
        output::json(&prof)?;
    } else {
        println!(
            "scene {}, ramp {:.1} kPa/min, P^b = {:.1} Pa ({:.4} σn) at t = {:.4} s; P_c = {:.1} Pa ({:.4} σn)",
            scene.file.name,
            kpa_min(scene.rate_pa_s),
            boundary_pa,
            boundary_pa / sn,
            prof.t_s,
            scene.threshold_pa(),
            scene.threshold_pa() / sn
        );
        let mut table = Table::new(&[
            ("x (m)", Align::Right),
            ("x/L", Align::Right),
            ("P (Pa)", Align::Right),
            ("P/σn", Align::Right),
        ]);
        for (x, p) in prof.x_m.iter().zip(&prof.pressure_pa) {
            table.row(vec![
                format!("{x:.4}"),
                format!("{:.3}", x / scene.length_m()),
                format!("{p:.3}"),
                format!("{:.5}", p / sn),
            ]);
        }
        table.print();
        let verdict = if prof.margin_pa > 0.0 {
            "stable"
        } else {
            "FAILED: the whole layer is above P_c"
        };
        println!(
            "margin P_c − P(L/2) = {:.3} Pa ({:.5} σn) ± {:.1e} Pa: {}",
            prof.margin_pa,
            prof.margin_pa / sn,
            prof.margin_error_bound_pa,
            verdict
        );
        println!(
            "fraction of the layer above P_c = {:.4} ± {:.1e}",
            prof.fraction_above_threshold, prof.fraction_error_bound
        );
    }
    if let Some(path) = svg {
        let rates = parse_rate_list_pa_s(svg_rates)?;
        let mut curves = Vec::new();
        for r in rates {
            let s = scene.with_rate(r)?;
            let pr = ramp_profile(&s, boundary_pa, 201)?;
            let half: Vec<(f64, f64)> = pr
                .x_m
                .iter()
                .zip(&pr.pressure_pa)
                .filter(|(x, _)| **x <= 0.5 * s.length_m() + 1e-12)
                .map(|(x, p)| (x / s.length_m(), p / sn))
                .collect();
            let crossing = pr.fraction_above_threshold;
            let markers = if crossing > 0.0 && crossing < 1.0 {
                vec![(0.5 * crossing, s.threshold_pa() / sn)]
            } else {
                vec![]
            };
            curves.push(Curve {
                label: format!("{:.0} kPa/min", kpa_min(r)),
                points: half,
                markers,
                markers_only: false,
            });
        }
        write_svg(
            path,
            &Chart {
                title: format!(
                    "fig:cartoon — P(x) at P^b = {:.3} σn, {} (Kβ = {})",
                    boundary_pa / sn,
                    scene.file.name,
                    scene.k_beta()
                ),
                x_label: "x / L".into(),
                y_label: "P / σn".into(),
                curves,
                hlines: vec![HLine {
                    label: "P_c = σn − τ/μ".into(),
                    y: scene.threshold_pa() / sn,
                }],
            },
        )?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
