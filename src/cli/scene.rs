//! `faultmargin scene`: the resolved scene, every value in SI units, α and where it came from,
//! and P_c.

use super::{SceneArgs, kpa_min};
use faultmargin::Error;
use faultmargin::scene::Scene;

/// Print the resolved scene: every value in SI units, α and where it came from, P_c.
#[derive(clap::Args)]
pub struct SceneCmdArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
}

pub fn run(a: &SceneCmdArgs) -> Result<(), Error> {
    print_scene(&a.scene.load()?);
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
        "  P0 = {} Pa, ΔP = {} Pa, rate = {:.4} Pa/s ({:.2} kPa/min), t_h = {:.5} s, {:?} protocol, {:?} sink",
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
