//! `faultmargin scene`: the resolved scene, every value in SI units, α and where it came from,
//! and P_c.

use super::{SceneArgs, kpa_min, output};
use faultmargin::Error;
use faultmargin::scene::{Scene, SceneFile};
use serde::Serialize;

/// Print the resolved scene: every value in SI units, α and where it came from, P_c.
#[derive(clap::Args)]
pub struct SceneCmdArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// The resolved scene as JSON on stdout (shape: docs/schemas/v1/scene.json).
    #[arg(long)]
    pub json: bool,
}

/// The resolved scene: the file's values (overrides applied) and what was derived from them.
#[derive(Serialize)]
struct SceneJson<'a> {
    name: &'a str,
    /// P_c = σn − τ/μ (Pa, excess).
    threshold_pa: f64,
    diffusivity_m2_s: f64,
    diffusivity_origin: &'a str,
    rate_pa_s: f64,
    hold_s: f64,
    sink_smoothing_s: f64,
    /// P0 (Pa, excess).
    initial_pressure_pa: f64,
    /// The hydrostatic reference that absolute pressures are converted with (Pa, absolute).
    reference_pressure_pa: f64,
    warnings: &'a [String],
    file: &'a SceneFile,
}

pub fn run(a: &SceneCmdArgs) -> Result<(), Error> {
    let scene = a.scene.load()?;
    if a.json {
        return output::json(&SceneJson {
            name: &scene.file.name,
            threshold_pa: scene.threshold_pa(),
            diffusivity_m2_s: scene.diffusivity_m2_s,
            diffusivity_origin: &scene.diffusivity_origin,
            rate_pa_s: scene.rate_pa_s,
            hold_s: scene.hold_s,
            sink_smoothing_s: scene.sink_smoothing_s,
            initial_pressure_pa: scene.initial_pressure_pa(),
            reference_pressure_pa: scene.file.fluid.reference_pressure_pa,
            warnings: &scene.warnings,
            file: &scene.file,
        });
    }
    print_scene(&scene);
    Ok(())
}

fn print_scene(scene: &Scene) {
    let f = &scene.file;
    let sn = f.fault.normal_stress_pa;
    println!("scene {}", f.name);
    println!(
        "  L = {} m, h = {} m",
        f.fault.length_m, f.fault.thickness_m
    );
    println!(
        "  σn = {} Pa, τ = {} Pa (τ/σn = {:.3}), μ = {}",
        sn,
        f.fault.shear_stress_pa,
        f.fault.shear_stress_pa / sn,
        f.fault.friction
    );
    println!(
        "  P_c = σn − τ/μ = {:.3} Pa ({:.4} σn)",
        scene.threshold_pa(),
        scene.threshold_pa() / sn
    );
    println!(
        "  α = {} m²/s from {}",
        scene.diffusivity_m2_s, scene.diffusivity_origin
    );
    println!("  Kβ = {}", f.packing.k_beta);
    println!(
        "  P0 = {} Pa excess, ΔP = {} Pa, rate = {:.4} Pa/s ({:.2} kPa/min), t_h = {:.5} s, {:?} protocol, {:?} sink",
        f.injection.initial_pressure_pa,
        f.injection.step_pa,
        scene.rate_pa_s,
        kpa_min(scene.rate_pa_s),
        scene.hold_s,
        f.injection.protocol,
        f.injection.staircase_sink
    );
    println!(
        "  reference (hydrostatic) pressure = {} Pa absolute",
        f.fluid.reference_pressure_pa
    );
}
