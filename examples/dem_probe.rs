use faultmargin::dem::DemParams;
use faultmargin::dem::packing::Packing;
use faultmargin::scene::{Override, Scene};
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let ov: Vec<Override> = args.iter().map(|a| a.parse().unwrap()).collect();
    let scene = Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "x", &ov).unwrap();
    let p = DemParams::from_scene(&scene).unwrap();
    println!("dt {:.3e} limit {:.3e}", p.dt_s, p.stability_limit_s());
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let t = std::time::Instant::now();
    let mut law = p.law;
    law.friction = p.compaction_friction;
    let top = faultmargin::dem::TopWall::new(
        p.normal_stress_pa * loose.length_m * loose.depth_m,
        faultmargin::dem::XDrive::Fixed,
    );
    let mut sim = loose
        .simulation(&p, law, top, 1.0 / (20.0 * p.collision_time_s))
        .unwrap();
    for k in 0..40 {
        sim.run(5000).unwrap();
        if k == 20 {
            sim.law.friction = p.law.friction;
            sim.opts.background_damping_1_s = 0.0;
            println!("friction on");
        }
        let w = sim.top.as_ref().unwrap();
        println!(
            "{} vmax {:.3e} wall v {:.3e} z {:.4e} Z {:.3} KE {:.3e} builds {}",
            sim.step,
            sim.max_free_speed_m_s(),
            w.v_m_s[1],
            w.displacement_m[1],
            sim.mean_coordination(),
            sim.kinetic_energy_j(),
            sim.list.builds
        );
    }
    println!(
        "{} grains, {:.2} s",
        sim.grains.len(),
        t.elapsed().as_secs_f64()
    );
}
