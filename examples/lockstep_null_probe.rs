//! What a per-step lockstep costs on this machine when the two threads share nothing but the
//! barrier, and what reading a strip of the other core's data each step adds:
//! `cargo run --release --example lockstep_null_probe -- HALF.json [STEPS [ROUNDS [CASE.json]]]`
//! (`FM_STRIP=16,32,64` for the strip runs).
//!
//! Each of two threads, pinned to CPUs 0 and 1, runs its own one-thread copy of the packing
//! (no grain, pair or wall data in common). Per round, interleaved: each copy alone (the other
//! CPU idle), both at once free-running, and both at once with a spin barrier after every step
//! (the two threads in lockstep, as the engine's two-thread run is). The coupled rate per
//! thread over the copy's rate alone is the efficiency a two-thread split with a step of that
//! copy's size, perfectly even work and no data between the cores can reach here: what the
//! per-step wait for the slower core costs, on its own. Give it a packing with about half the
//! grains of the case to judge (L = 36 d for the L = 72 d case) so that each copy's step is
//! the size of one half of that case's step. With a second packing (the case itself), each
//! round also runs the engine's own one- and two-thread runs of it, so the two efficiencies
//! are read under the same host conditions. With `FM_STRIP`, each round also runs the copies
//! with two barriers a step, between which each thread reads the first S grains of eight of the
//! other copy's arrays (S lines in all) for each S listed, and with no reads: the paired ratio
//! is what S lines crossing between the cores each step cost, with nothing else shared.
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use faultmargin::dem::packing::Packing;
use faultmargin::dem::schedule::team::core_round_trip_ns;
use faultmargin::dem::{DemParams, Simulation};
use faultmargin::scene::Scene;

fn pin(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the calls only read and write it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Pins the calling thread to `cpu` and gives it a one-thread pool (whose worker inherits the
/// pin), so that the copy's steps run serially on that CPU.
fn pinned_pool(cpu: usize) -> rayon::ThreadPool {
    pin(cpu);
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool")
}

fn simulation(packing: &Packing, p: &DemParams) -> Simulation {
    packing.under_stress(p).expect("packing loads")
}

/// How two copies run at once.
#[derive(Clone, Copy, PartialEq)]
enum Coupling {
    /// Free-running.
    Free,
    /// A spin barrier after each step.
    Lockstep,
    /// Two barriers after each step, and between them each thread reads the first `strip`
    /// grains of eight of the other copy's state and force arrays (0: no reads), as a split
    /// layer's thread reads the other's boundary strip; the owner's next step then writes
    /// those lines while the other core holds them.
    Strip(usize),
}

/// The arrays of a copy that `Coupling::Strip` reads.
fn strip_arrays(sim: &Simulation) -> [usize; 8] {
    let g = &sim.grains;
    [
        g.x_m.as_ptr() as usize,
        g.z_m.as_ptr() as usize,
        g.vx_m_s.as_ptr() as usize,
        g.vz_m_s.as_ptr() as usize,
        g.omega_rad_s.as_ptr() as usize,
        g.fx_n.as_ptr() as usize,
        g.fz_n.as_ptr() as usize,
        g.torque_n_m.as_ptr() as usize,
    ]
}

fn wait_for(flag: &AtomicU64, k: u64) {
    while flag.load(Ordering::Acquire) < k {
        std::hint::spin_loop();
    }
}

/// Two copies at once, each on its CPU, coupled as `coupling` says. Returns each copy's
/// particle-steps per second.
fn both(packing: &Packing, p: &DemParams, steps: u64, coupling: Coupling) -> [f64; 2] {
    let done = [AtomicU64::new(0), AtomicU64::new(0)];
    let read = [AtomicU64::new(0), AtomicU64::new(0)];
    let arrays: [[AtomicU64; 8]; 2] = Default::default();
    let start = AtomicU64::new(0);
    let mut rates = [0.0; 2];
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..2)
            .map(|me| {
                let (done, read, arrays, start) = (&done, &read, &arrays, &start);
                s.spawn(move || {
                    pinned_pool(me).install(|| {
                        let mut sim = simulation(packing, p);
                        for (slot, a) in arrays[me].iter().zip(strip_arrays(&sim)) {
                            slot.store(a as u64, Ordering::Relaxed);
                        }
                        start.fetch_add(1, Ordering::AcqRel);
                        wait_for(start, 2);
                        let theirs: Vec<*const f64> = arrays[1 - me]
                            .iter()
                            .map(|a| a.load(Ordering::Relaxed) as usize as *const f64)
                            .collect();
                        let mut sink = 0.0;
                        let t = Instant::now();
                        for k in 1..=steps {
                            sim.step().expect("step");
                            if coupling == Coupling::Free {
                                continue;
                            }
                            done[me].store(k, Ordering::Release);
                            wait_for(&done[1 - me], k);
                            if let Coupling::Strip(strip) = coupling {
                                let n = strip.min(sim.grains.len());
                                for &a in &theirs {
                                    for i in 0..n {
                                        // SAFETY: the other copy's array has at least n
                                        // elements and is not written between the two
                                        // barriers (it waits at the second one).
                                        sink += unsafe { a.add(i).read_volatile() };
                                    }
                                }
                                read[me].store(k, Ordering::Release);
                                wait_for(&read[1 - me], k);
                            }
                        }
                        std::hint::black_box(sink);
                        sim.grains.len() as f64 * steps as f64 / t.elapsed().as_secs_f64()
                    })
                })
            })
            .collect();
        for (me, h) in hs.into_iter().enumerate() {
            rates[me] = h.join().expect("thread");
        }
    });
    rates
}

fn alone(packing: &Packing, p: &DemParams, steps: u64, cpu: usize) -> f64 {
    std::thread::scope(|s| {
        s.spawn(|| {
            pinned_pool(cpu).install(|| {
                let mut sim = simulation(packing, p);
                let t = Instant::now();
                for _ in 0..steps {
                    sim.step().expect("step");
                }
                sim.grains.len() as f64 * steps as f64 / t.elapsed().as_secs_f64()
            })
        })
        .join()
        .expect("thread")
    })
}

/// The engine's own run of `packing` on `threads` threads (unpinned, as `bench dem` runs it).
fn engine(packing: &Packing, p: &DemParams, steps: u64, threads: usize) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let mut sim = simulation(packing, p);
    let t = Instant::now();
    pool.install(|| sim.run(steps)).expect("run");
    sim.grains.len() as f64 * steps as f64 / t.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let packing = Packing::load(std::path::Path::new(&args[0]))?;
    let steps: u64 = args.get(1).map_or(Ok(4000), |s| s.parse())?;
    // With FM_STRIP=S1,S2,…, each round also runs the two-barrier lockstep without reads and
    // with reading the other copy's first S grains, for each S (see `Coupling::Strip`).
    let strip_grains: Vec<usize> = match std::env::var("FM_STRIP") {
        Ok(s) => s.split(',').map(str::parse).collect::<Result<_, _>>()?,
        Err(_) => vec![],
    };
    let rounds: usize = args.get(2).map_or(Ok(10), |s| s.parse())?;
    let case = match args.get(3) {
        Some(path) => Some(Packing::load(std::path::Path::new(path))?),
        None => None,
    };
    let p = DemParams::from_scene(&Scene::builtin_default())?;
    println!(
        "{} grains per copy, {steps} steps, {rounds} rounds",
        simulation(&packing, &p).grains.len()
    );
    let (mut free_eff, mut coupled_eff, mut engine_eff) = (vec![], vec![], vec![]);
    let mut strip_eff: Vec<Vec<f64>> = vec![];
    for r in 0..rounds {
        let a = [alone(&packing, &p, steps, 0), alone(&packing, &p, steps, 1)];
        let mean_alone = 0.5 * (a[0] + a[1]);
        let f = both(&packing, &p, steps, Coupling::Free);
        let c = both(&packing, &p, steps, Coupling::Lockstep);
        let strip: Vec<f64> = if strip_grains.is_empty() {
            vec![]
        } else {
            std::iter::once(0)
                .chain(strip_grains.iter().copied())
                .map(|s| {
                    let r = both(&packing, &p, steps, Coupling::Strip(s));
                    r[0].min(r[1]) / mean_alone
                })
                .collect()
        };
        let fe = f[0].min(f[1]) / mean_alone;
        let ce = c[0].min(c[1]) / mean_alone;
        free_eff.push(fe);
        coupled_eff.push(ce);
        // Between the first two CPUs this process may run on (0 and 1 on a two-CPU machine).
        let rtt_ns = core_round_trip_ns(2000).unwrap_or(f64::NAN);
        let mut line = format!("; round trip {rtt_ns:.0} ns");
        if !strip.is_empty() {
            line += &format!("; two barriers, reading 0,{:?} grains: ", strip_grains);
            for e in &strip {
                line += &format!("{:.0} % ", 100.0 * e);
            }
            strip_eff.push(strip);
        }
        if let Some(case) = &case {
            let one = engine(case, &p, steps, 1);
            let two = engine(case, &p, steps, 2);
            let e = two / (2.0 * one);
            engine_eff.push(e);
            line += &format!("; engine {:.3e} / {:.3e} ({:.0} %)", one, two, 100.0 * e);
        }
        println!(
            "round {r}: alone {:.3e} / {:.3e}, free {:.3e} / {:.3e} ({:.0} %), lockstep {:.3e} ({:.0} %){line}",
            a[0],
            a[1],
            f[0],
            f[1],
            100.0 * fe,
            c[0].min(c[1]),
            100.0 * ce
        );
    }
    println!(
        "median over rounds, against the mean of the two copies alone: free (slower copy) {:.0} %, lockstep {:.0} %",
        100.0 * median(free_eff),
        100.0 * median(coupled_eff)
    );
    if !strip_eff.is_empty() {
        for (k, s) in std::iter::once(0)
            .chain(strip_grains.iter().copied())
            .enumerate()
        {
            // Paired: this size's efficiency over the no-read run's in the same round.
            let paired: Vec<f64> = strip_eff.iter().map(|e| e[k] / e[0]).collect();
            println!(
                "two barriers a step, reading {s} grains of 8 arrays (≈ {} lines): median {:.0} %, {:.2} of the no-read run in the same round (median), lower in {} of {}",
                (s * 8).div_ceil(8),
                100.0 * median(strip_eff.iter().map(|e| e[k]).collect()),
                median(paired.clone()),
                paired.iter().filter(|&&q| q < 1.0).count(),
                paired.len()
            );
        }
    }
    if !engine_eff.is_empty() {
        println!(
            "engine's two-thread efficiency on the case, median over the same rounds: {:.0} %",
            100.0 * median(engine_eff)
        );
    }
    Ok(())
}
