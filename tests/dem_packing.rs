//! Packing preparation, save/load, determinism over every schedule and thread count, and the
//! dry shear test.

mod dem_common;
use dem_common::{fewest_lockstep_steps, on_every_schedule};

use faultmargin::dem::grains::GrainKind;
use faultmargin::dem::packing::Packing;
use faultmargin::dem::{DemParams, Simulation, TopWall, XDrive};
use faultmargin::scene::{Override, Scene};

fn params(length_d: f64, thickness_d: f64) -> DemParams {
    params_with(length_d, thickness_d, &[])
}

/// As [`params`], with more scene overrides.
fn params_with(length_d: f64, thickness_d: f64, extra: &[&str]) -> DemParams {
    let mut ov: Vec<Override> = vec![
        format!("fault.length_m={}", length_d * 0.01)
            .parse()
            .unwrap(),
        format!("fault.thickness_m={}", thickness_d * 0.01)
            .parse()
            .unwrap(),
    ];
    ov.extend(extra.iter().map(|s| s.parse::<Override>().unwrap()));
    let scene =
        Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "paper_L72", &ov).unwrap();
    DemParams::from_scene(&scene).unwrap()
}

fn small_packing() -> (DemParams, Packing) {
    let p = params(24.0, 10.0);
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let (packed, report) = loose.compact(&p, 80_000).unwrap();
    println!("compaction: {report:?}");
    assert!(report.settled, "{report:?}");
    (p, packed)
}

fn loaded(p: &DemParams, packing: &Packing) -> Simulation {
    packing.under_stress(p).unwrap()
}

#[test]
fn compacted_layer_is_dense_and_survives_save_and_load_bitwise() {
    let (p, packed) = small_packing();
    let thickness_d = packed.thickness_m() / p.mean_diameter_m;
    println!(
        "thickness {thickness_d:.3} d, porosity {:.4}",
        packed.porosity()
    );
    assert!(packed.porosity() < 0.2, "porosity {}", packed.porosity());
    let dir = std::env::temp_dir().join(format!("faultmargin-dem-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("packing.json");
    packed.save(&path).unwrap();
    let back = Packing::load(&path).unwrap();
    assert_eq!(back, packed, "save/load must round-trip exactly");
    // Two runs from the same file agree bit for bit.
    let a = on_every_schedule(&loaded(&p, &back), |s| s.run(300));
    let mut b = loaded(&p, &Packing::load(&path).unwrap());
    b.run(300).unwrap();
    a.result.unwrap();
    assert_eq!(a.end.grains, b.grains);
    std::fs::remove_dir_all(&dir).ok();
}

/// The loose layer under σn with a shear force of 0.3 σn on the top wall: many collisions,
/// list rebuilds and reorderings.
fn sheared_loose_layer(p: &DemParams, loose: &Packing) -> Simulation {
    let top = TopWall::new(
        p.normal_stress_pa * loose.length_m * loose.depth_m,
        XDrive::Force {
            force_n: 0.3 * p.normal_stress_pa * loose.length_m * loose.depth_m,
        },
    );
    loose.simulation(p, p.law, top, 0.0).unwrap()
}

#[test]
fn results_are_bitwise_identical_over_every_schedule_and_thread_count() {
    let p = params(24.0, 10.0);
    // The loose layer compacting: many collisions, list rebuilds and reorderings.
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let c = on_every_schedule(&sheared_loose_layer(&p, &loose), |s| s.run(3000));
    c.result.as_ref().unwrap();
    assert!(c.end.list().builds > 3, "the run must rebuild the list");
}

/// The contact pass's block partition on a system small enough to have 2 blocks by default,
/// forced to many small blocks: seam pairs (across the periodic x), leftover pairs (longer than
/// a block) and the phases must still give the same bits on every schedule and thread count.
#[test]
fn many_blocks_seam_and_leftover_pairs_are_bitwise_identical_over_every_schedule() {
    let p = params(24.0, 10.0);
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    // 8 and 40: many blocks, leftover pairs (the three-phase path); 75 and 100: 8 or 6 blocks
    // without leftovers, where two threads take the path that keeps each block on the thread
    // that kicked it (blocks split 4 + 4 and 2 + 4).
    for pairs_per_block in [8, 40, 75, 100] {
        let mut start = sheared_loose_layer(&p, &loose);
        start.opts.pairs_per_block = pairs_per_block;
        let c = on_every_schedule(&start, |sim| {
            // (blocks, seam pairs, leftover pairs, checkpoints with ≥ 4 blocks and no
            // leftover, those of them with B % 4 = 2, where the two threads' ranges differ
            // in size) seen at the checkpoints.
            let mut seen = (0usize, 0usize, 0usize, 0usize, 0usize);
            for _ in 0..30 {
                sim.run(100)?;
                let b = &sim.list().blocks;
                let nb = b.count();
                let leftover = b.leftover(sim.list().pairs.len());
                seen.0 = seen.0.max(nb);
                seen.1 = seen.1.max(b.seam_pairs(nb - 1).len());
                seen.2 = seen.2.max(leftover);
                seen.3 += usize::from(nb >= 4 && leftover == 0);
                seen.4 += usize::from(nb >= 6 && nb % 4 == 2 && leftover == 0);
            }
            Ok::<_, faultmargin::dem::DemError>(seen)
        });
        let seen = c.result.clone().unwrap();
        println!(
            "{pairs_per_block} pairs per block: (blocks, seam, leftover) up to {:?}, \
             {} of 30 checkpoints with ≥ 4 blocks and no leftover ({} with B % 4 = 2), \
             {} steps in lockstep",
            (seen.0, seen.1, seen.2),
            seen.3,
            seen.4,
            fewest_lockstep_steps(&c)
        );
        let fewest = if pairs_per_block >= 100 { 4 } else { 6 };
        assert!(seen.0 >= fewest, "several blocks: {seen:?}");
        assert!(seen.1 > 0, "seam pairs: {seen:?}");
        if pairs_per_block == 8 {
            assert!(seen.2 > 0, "leftover pairs: {seen:?}");
        }
        if pairs_per_block >= 75 {
            assert!(seen.3 > 0, "the owner-computes path must run: {seen:?}");
            assert!(fewest_lockstep_steps(&c) > 0, "the lockstep must run");
        }
        if pairs_per_block == 75 {
            assert!(seen.4 > 0, "an uneven split (B % 4 = 2) must run: {seen:?}");
        }
    }
}

/// A failing run fails with the same error and state on every schedule and thread count,
/// whichever stage of the lockstep run (`schedule/lockstep.rs`) stops it: a NaN velocity
/// (found by the kick, which stops the lockstep after phase A) and a time step above the
/// stability limit (a runaway overlap, found by the overlap alarm after phase B). Both on the
/// 6-block partition, where two threads run in lockstep. On the literal stiffness
/// (k_n = 1e8 N/m, under-damped contacts), where a step 3 × the layer's grows its overlaps.
#[test]
fn errors_are_the_same_on_every_schedule() {
    let p = params_with(
        24.0,
        10.0,
        &[
            "grains.normal_stiffness_source=\"given\"",
            "grains.time_step_s=1.3301672761355137e-6",
        ],
    );
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let mut start = sheared_loose_layer(&p, &loose);
    start.opts.pairs_per_block = 75;
    let prepared = on_every_schedule(&start, |s| s.run(600));
    prepared.result.unwrap();
    let base = prepared.end;
    let free = base
        .grains
        .kind
        .iter()
        .rposition(|k| *k == GrainKind::Free)
        .unwrap();
    // (what, how it spoils a copy of the layer given the last free grain's index)
    type Spoil = fn(&mut Simulation, usize);
    // A time step 3 × the layer's: the overlaps grow for a thousand steps, the two threads in
    // lockstep, until the overlap alarm finds one past its limit.
    let cases: [(&str, Spoil); 2] = [
        ("NaN velocity", |s, free| s.grains.vx_m_s[free] = f64::NAN),
        ("time step 3 × the layer's", |s, _| s.opts.dt_s *= 3.0),
    ];
    for (what, spoil) in &cases {
        let mut spoiled = base.clone();
        spoil(&mut spoiled, free);
        let c = on_every_schedule(&spoiled, |s| s.run(5000));
        let err = c.result.as_ref().expect_err("the run must fail");
        let lockstep = fewest_lockstep_steps(&c);
        println!("{what}: {err:?} ({lockstep} steps in lockstep before it)");
        if what.starts_with("time step") {
            assert!(
                lockstep > 100,
                "{lockstep} steps in lockstep before the error"
            );
        }
    }
}

/// Shears a prepared layer at constant top-wall velocity under σn; returns the macroscopic
/// friction τ/σn over the steady half of the run (mean, sd of 10 block means, sd of samples).
fn shear_friction(
    p: &DemParams,
    packing: &Packing,
    inertial_number: f64,
    strain: f64,
) -> (f64, f64, f64) {
    let h = packing.thickness_m();
    let v = inertial_number * (p.normal_stress_pa / p.density_kg_m3).sqrt() * h / p.mean_diameter_m;
    let normal_force = p.normal_stress_pa * packing.length_m * packing.depth_m;
    let top = TopWall::new(normal_force, XDrive::Velocity { v_m_s: v });
    let mut sim = packing.simulation(p, p.law, top, 0.0).unwrap();
    let steps = (strain * h / v / p.dt_s) as u64;
    let mut samples = Vec::new();
    sim.run_recording(steps, 50, &mut samples).unwrap();
    let steady: Vec<f64> = samples[samples.len() / 2..]
        .iter()
        .map(|s| -s.contact_force_n[0] / normal_force)
        .collect();
    let mean = steady.iter().sum::<f64>() / steady.len() as f64;
    let sd = (steady.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / steady.len() as f64).sqrt();
    let blocks: Vec<f64> = steady
        .chunks(steady.len() / 10)
        .take(10)
        .map(|c| c.iter().sum::<f64>() / c.len() as f64)
        .collect();
    let bm = blocks.iter().sum::<f64>() / blocks.len() as f64;
    let block_sd =
        (blocks.iter().map(|x| (x - bm).powi(2)).sum::<f64>() / blocks.len() as f64).sqrt();
    let w = sim.top.as_ref().unwrap();
    println!(
        "shear at I = {inertial_number}: v = {v:.4} m/s, {steps} steps, wall slip {:.4} m, \
         dilation {:.3e} m; τ/σn = {mean:.4} (sd of 10 block means {block_sd:.4}, sd of samples \
         {sd:.4}), coordination {:.3}",
        w.displacement_m[0],
        w.displacement_m[1],
        sim.mean_coordination()
    );
    (mean, block_sd, sd)
}

#[test]
fn dry_shear_of_a_prepared_layer_gives_a_steady_macroscopic_friction() {
    let (p, packed) = small_packing();
    let (mu, block_sd, _) = shear_friction(&p, &packed, 1e-2, 2.0);
    // 2D disks with μ_g = 0.5 slide at a macroscopic friction well below μ_g (paper: 0.21–0.27).
    // A 24 d × 10 d layer fluctuates strongly; the standard error of the mean is what is bounded.
    let standard_error = block_sd / 10f64.sqrt();
    println!("τ/σn = {mu:.4} ± {standard_error:.4} (standard error of 10 blocks)");
    assert!((0.15..0.45).contains(&mu), "macroscopic friction {mu}");
    assert!(standard_error < 0.03, "standard error {standard_error}");
}
