//! Packing preparation, save/load, determinism across thread counts, and the dry shear test.

use faultmargin::dem::grains::GrainKind;
use faultmargin::dem::packing::Packing;
use faultmargin::dem::{DemParams, Simulation, TopWall, XDrive};
use faultmargin::scene::{Override, Scene};

fn params(length_d: f64, thickness_d: f64) -> DemParams {
    let ov: Vec<Override> = vec![
        format!("fault.length_m={}", length_d * 0.01)
            .parse()
            .unwrap(),
        format!("fault.thickness_m={}", thickness_d * 0.01)
            .parse()
            .unwrap(),
    ];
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

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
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
    let mut a = loaded(&p, &back);
    let mut b = loaded(&p, &Packing::load(&path).unwrap());
    a.run(300).unwrap();
    b.run(300).unwrap();
    assert_eq!(a.grains, b.grains);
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
fn results_are_bitwise_identical_for_1_2_and_3_threads() {
    let p = params(24.0, 10.0);
    // The loose layer compacting: many collisions, list rebuilds and reorderings.
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let run = |threads: usize| {
        pool(threads).install(|| {
            let mut sim = sheared_loose_layer(&p, &loose);
            sim.run(3000).unwrap();
            sim
        })
    };
    let one = run(1);
    assert!(one.list().builds > 3, "the run must rebuild the list");
    for threads in [2, 3] {
        let other = run(threads);
        assert_eq!(one.grains, other.grains, "{threads} threads differ from 1");
        assert_eq!(one.top, other.top);
        assert_eq!(one.list().pairs, other.list().pairs);
    }
}

/// The contact pass's block partition on a system small enough to have 2 blocks by default,
/// forced to many small blocks: seam pairs (across the periodic x), leftover pairs (longer than
/// a block) and the phases on 1, 2 and 3 threads must still give the same bits.
#[test]
fn many_blocks_seam_and_leftover_pairs_are_bitwise_identical_for_1_2_and_3_threads() {
    let p = params(24.0, 10.0);
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    // 8 and 40: many blocks, leftover pairs (the three-phase path); 75 and 100: 8 or 6 blocks
    // without leftovers, where two threads take the path that keeps each block on the thread
    // that kicked it (blocks split 4 + 4 and 2 + 4).
    for pairs_per_block in [8, 40, 75, 100] {
        let run = |threads: usize| {
            pool(threads).install(|| {
                let mut sim = sheared_loose_layer(&p, &loose);
                sim.opts.pairs_per_block = pairs_per_block;
                // (blocks, seam pairs, leftover pairs, checkpoints with ≥ 4 blocks and no
                // leftover, those of them with B % 4 = 2, where the two threads' ranges differ
                // in size) seen at the checkpoints.
                let mut seen = (0usize, 0usize, 0usize, 0usize, 0usize);
                for _ in 0..30 {
                    sim.run(100).unwrap();
                    let b = &sim.list().blocks;
                    let nb = b.count();
                    let leftover = b.leftover(sim.list().pairs.len());
                    seen.0 = seen.0.max(nb);
                    seen.1 = seen.1.max(b.seam_pairs(nb - 1).len());
                    seen.2 = seen.2.max(leftover);
                    seen.3 += usize::from(nb >= 4 && leftover == 0);
                    seen.4 += usize::from(nb >= 6 && nb % 4 == 2 && leftover == 0);
                }
                (sim, seen)
            })
        };
        let (one, seen) = run(1);
        println!(
            "{pairs_per_block} pairs per block: (blocks, seam, leftover) up to {:?}, \
             {} of 30 checkpoints with ≥ 4 blocks and no leftover ({} with B % 4 = 2)",
            (seen.0, seen.1, seen.2),
            seen.3,
            seen.4
        );
        let fewest = if pairs_per_block >= 100 { 4 } else { 6 };
        assert!(seen.0 >= fewest, "several blocks: {seen:?}");
        assert!(seen.1 > 0, "seam pairs: {seen:?}");
        if pairs_per_block == 8 {
            assert!(seen.2 > 0, "leftover pairs: {seen:?}");
        }
        if pairs_per_block >= 75 {
            assert!(seen.3 > 0, "the owner-computes path must run: {seen:?}");
        }
        if pairs_per_block == 75 {
            assert!(seen.4 > 0, "an uneven split (B % 4 = 2) must run: {seen:?}");
        }
        for threads in [2, 3] {
            let (other, _) = run(threads);
            assert_eq!(one.grains, other.grains, "{threads} threads differ from 1");
            assert_eq!(one.top, other.top);
            assert_eq!(one.list().pairs, other.list().pairs);
            if threads == 2 && pairs_per_block >= 75 {
                println!(
                    "  2 threads: {} steps in lockstep",
                    other.timers.lockstep_steps
                );
                assert!(other.timers.lockstep_steps > 0, "the lockstep run must run");
            }
        }
    }
}

/// A run that fails on two threads fails with the error of one thread, whichever stage of the
/// lockstep run (`integrate/lockstep.rs`) stops it: a NaN velocity (found by the kick, which
/// stops lockstep after phase A) and a time step above the stability limit (a runaway overlap,
/// found by the overlap alarm after phase B). Both on the 6-block partition, where two threads
/// run in lockstep.
#[test]
fn errors_on_two_threads_are_those_of_one() {
    let p = params(24.0, 10.0);
    let loose = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let prepared = |threads: usize| {
        pool(threads).install(|| {
            let mut sim = sheared_loose_layer(&p, &loose);
            sim.opts.pairs_per_block = 75;
            sim.run(600).unwrap();
            sim
        })
    };
    let base = prepared(1);
    assert_eq!(base.grains, prepared(2).grains);
    let free = base
        .grains
        .kind
        .iter()
        .rposition(|k| *k == GrainKind::Free)
        .unwrap();
    // (what, how it spoils a copy of the layer given the last free grain's index)
    type Spoil = fn(&mut Simulation, usize);
    // A time step 1.36 × the two-grain limit: the overlaps grow for a thousand steps, the
    // two threads in lockstep, until the overlap alarm finds one past its limit.
    let cases: [(&str, Spoil); 2] = [
        ("NaN velocity", |s, free| s.grains.vx_m_s[free] = f64::NAN),
        ("time step 3 × the layer's", |s, _| s.opts.dt_s *= 3.0),
    ];
    for (what, spoil) in &cases {
        let fail = |threads: usize| {
            pool(threads).install(|| {
                let mut sim = base.clone();
                spoil(&mut sim, free);
                let err = sim.run(5000).expect_err("the run must fail");
                (format!("{err:?}"), sim.timers.lockstep_steps)
            })
        };
        let (one, _) = fail(1);
        let (two, lockstep) = fail(2);
        println!("{what}: {one} ({lockstep} steps in lockstep before it)");
        assert_eq!(one, two, "{what}");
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
