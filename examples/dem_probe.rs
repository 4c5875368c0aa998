//! Stage timings and the end state's hash of the bench workload:
//! `cargo run --release --example dem_probe -- PACKING.json [STEPS [THREADS [SCHEDULE]]]`,
//! SCHEDULE one of serial, blocks, team, lockstep (default: the one `Schedule::select` picks).
//! `faultmargin bench dem` prepares the packing (under its `--cache-dir`).
use faultmargin::dem::packing::Packing;
use faultmargin::dem::{DemParams, Schedule};
use faultmargin::scene::Scene;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let packing = Packing::load(std::path::Path::new(&args[0]))?;
    let steps: u64 = args.get(1).map_or(Ok(3000), |s| s.parse())?;
    let p = DemParams::from_scene(&Scene::builtin_default())?;
    let threads: usize = args.get(2).map_or(Ok(1), |s| s.parse())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let mut sim = packing.under_stress(&p)?;
    if let Some(name) = args.get(3) {
        let schedule = Schedule::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| format!("unknown schedule {name}: serial, blocks, team or lockstep"))?;
        sim.force_schedule(Some(schedule));
    }
    let schedule = pool.install(|| sim.schedule(steps));
    let cpu0 = faultmargin::dem::bench::process_cpu_s();
    let t = std::time::Instant::now();
    pool.install(|| sim.run(steps))?;
    let s = t.elapsed().as_secs_f64();
    // CPU seconds of this process over the run: on a shared machine the wall clock also counts
    // the time other processes held the core.
    let cpu = match (cpu0, faultmargin::dem::bench::process_cpu_s()) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };
    let n = sim.grains.len() as f64;
    println!(
        "{} grains, {} pairs ({:.2}/grain), {} builds: {:.3e} p-steps/s, {:.3e} p-steps/CPU-s",
        n,
        sim.list().pairs.len(),
        sim.list().pairs.len() as f64 / n,
        sim.list().builds,
        n * steps as f64 / s,
        n * steps as f64 / cpu
    );
    // A hash of the final state's bits: equal across thread counts and vector widths
    // (`FAULTMARGIN_DEM_WIDTH=scalar|avx2`) when the engine is deterministic.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let g = &sim.grains;
    for v in [
        &g.x_m,
        &g.z_m,
        &g.vx_m_s,
        &g.vz_m_s,
        &g.omega_rad_s,
        &g.fx_n,
        &g.torque_n_m,
    ] {
        for x in v.iter() {
            h = (h ^ x.to_bits()).wrapping_mul(0x0100_0000_01b3);
        }
    }
    println!("state hash {h:016x}");
    println!(
        "schedule {}, full state hash {:016x}, {} steps in lockstep",
        schedule.name(),
        sim.state_hash(),
        sim.timers.lockstep_steps
    );
    let per = |x: f64| 1e9 * x / (n * steps as f64);
    let tm = sim.timers;
    println!(
        "ns per grain-step: integrate {:.1}, neighbours {:.1}, contacts {:.1}, gather {:.1}, total {:.1}",
        per(tm.integrate_s),
        per(tm.neighbours_s),
        per(tm.contacts_s),
        per(tm.gather_s),
        per(s)
    );
    Ok(())
}
