//! `faultmargin bench dem`: DEM speed in particle-steps per second per core, on the prepared
//! L = 72 d and L = 384 d layers (thickness from the scene), on 1, 2 and all-core thread counts
//! by default ([`default_thread_counts`]; each count's schedule from `Schedule::select`), with the
//! LAMMPS peer (`benches/peers/lammps.sh`, Debian's `lmp`, `pair_style gran/hooke/history`,
//! 2D) run on the same packing in the same run when `lmp` is installed: on one process, and on
//! n MPI processes beside faultmargin's n threads (when `mpirun` is there and n fits the
//! cores), so that each code's parallel efficiency is measured on as many cores, seconds apart
//! in the same repeat (LAMMPS's processes bound to cores; faultmargin's two-thread team pinned
//! to two CPUs, see `schedule::team::Pinning`).
//!
//! Workload: the prepared layer under σn and τ (force-controlled top wall), i.e. the
//! pre-stressed state the injection runs spend their time in. Every grain counts as a particle
//! (walls included, as LAMMPS counts its atoms). Each rate is the median of `repeats` timed
//! runs of `steps` steps, each from the same state after a short warm-up. The repeats
//! interleave the engines and thread counts (LAMMPS on each process count, faultmargin on each
//! thread count, LAMMPS, ...), and each ratio (parallel efficiency, × LAMMPS per core) is the
//! median over the repeats of the ratio of the runs within one repeat, seconds apart, so a
//! host whose speed drifts between repeats moves both sides of a ratio alike.
//!
//! Each repeat also runs n independent one-thread copies at once for each thread count n > 1
//! (`host_ceiling`, from the slowest copy): a core of a shared virtual machine is slower while
//! the other cores are busy, whatever the code does, so the parallel efficiency is read beside
//! that ceiling.
//!
//! Prepared packings are cached as JSON under the cache folder, keyed by a hash of every DEM
//! parameter and the length, so repeated benches do not compact again.

use super::packing::{CompactionReport, Packing};
use super::schedule::team::core_round_trip_ns;
use super::{DemError, DemParams, Simulation};
use crate::scene::Scene;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// Round trips per measurement of the cores' round trip (about a millisecond in all).
const ROUND_TRIPS: usize = 2000;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Layer lengths in mean diameters.
    pub lengths_d: Vec<f64>,
    pub threads: Vec<usize>,
    pub steps: u64,
    pub repeats: usize,
    /// Where prepared packings and LAMMPS inputs are kept.
    pub cache_dir: PathBuf,
    /// The LAMMPS peer script, run when `lmp` is on the PATH (None: skip LAMMPS).
    pub lammps_script: Option<PathBuf>,
    /// Step budget per compaction phase.
    pub compaction_steps: u64,
}

impl Default for BenchOptions {
    fn default() -> BenchOptions {
        BenchOptions {
            lengths_d: vec![72.0, 384.0],
            threads: default_thread_counts(),
            steps: 2000,
            repeats: 3,
            cache_dir: PathBuf::from("target/faultmargin-bench"),
            lammps_script: Some(PathBuf::from("benches/peers/lammps.sh")),
            compaction_steps: 150_000,
        }
    }
}

/// The thread counts the bench runs by default: 1, 2 and every core this process may use
/// (`available_parallelism`), without repeats (so [1, 2] on two cores).
pub fn default_thread_counts() -> Vec<usize> {
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    distinct_thread_counts(&[1, 2, cores])
}

/// `threads` in their order without repeats and without 0: one row per count.
pub fn distinct_thread_counts(threads: &[usize]) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::with_capacity(threads.len());
    for &t in threads {
        if t > 0 && !out.contains(&t) {
            out.push(t);
        }
    }
    out
}

/// One case × engine × thread count.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    /// "faultmargin" or "lammps".
    pub engine: String,
    /// e.g. "L72d".
    pub case: String,
    pub threads: usize,
    pub grains: usize,
    pub steps: u64,
    /// Median over the repeats.
    pub particle_steps_per_s: f64,
    pub particle_steps_per_s_per_core: f64,
    /// Slowest and fastest repeat.
    pub particle_steps_per_s_min: f64,
    pub particle_steps_per_s_max: f64,
    pub mean_coordination: f64,
    /// CPU seconds per wall second during the timed runs (median): below the thread count
    /// when the machine is shared. LAMMPS: its own "% CPU use" (a mean per process) / 100 ×
    /// the processes.
    pub cpu_utilisation: Option<f64>,
    /// Particle-steps per CPU second (median rate / CPU utilisation): the per-core speed with
    /// the time other processes took out.
    pub particle_steps_per_cpu_s: Option<f64>,
    /// Rate on n threads (LAMMPS: processes) / (n × rate on 1) within each repeat, the median
    /// over the repeats.
    pub parallel_efficiency: Option<f64>,
    /// faultmargin per core / LAMMPS per core (1 process), wall clock, within each repeat, the
    /// median over the repeats, on faultmargin rows.
    pub ratio_to_lammps_per_core: Option<f64>,
    /// faultmargin on n threads / LAMMPS on n MPI processes (as many cores), wall clock,
    /// within each repeat, the median over the repeats, on faultmargin rows; for n = 1 the
    /// same as [`Self::ratio_to_lammps_per_core`]. None where LAMMPS did not run on n.
    pub ratio_to_lammps_same_count: Option<f64>,
    /// Median particle-steps per CPU second over LAMMPS's (both medians over the repeats).
    pub ratio_to_lammps_per_cpu_s: Option<f64>,
    /// On n > 1 threads (at most the machine's cores, and with a one-thread row): the rate of
    /// the slowest of n independent one-thread runs at once over one run alone, within each
    /// repeat, the median over the repeats. What a core keeps of its speed while every core
    /// is busy (shared caches, power, other tenants of a virtual machine): the efficiency
    /// this machine allows a split step with no hand-overs between cores. The n copies hold n
    /// times the data of one n-thread run, so on a case whose data outgrows a core's cache
    /// the ceiling is pessimistic.
    pub host_ceiling: Option<f64>,
    /// On n > 1 threads: parallel efficiency / host ceiling within each repeat, the median
    /// over the repeats (not the ratio of the two medians): how much of the machine's ceiling
    /// the n-thread step reaches.
    pub efficiency_of_ceiling: Option<f64>,
    /// faultmargin rows on 2 threads: the round trip of a cache line between the first two
    /// CPUs this process may run on (on a two-CPU machine, the two the team pins to;
    /// [`super::schedule::team::core_round_trip_ns`]), measured just before and just
    /// after each repeat's run (their mean), the median over the repeats (ns). A split step
    /// hands strips of grains across every step, so its efficiency moves with this.
    pub core_round_trip_ns: Option<f64>,
    /// faultmargin rows on n > 1 threads, with a one-thread row: each repeat's parallel
    /// efficiency, in repeat order (`parallel_efficiency` is their median).
    pub repeat_parallel_efficiency: Option<Vec<f64>>,
    /// faultmargin rows on 2 threads: each repeat's round trip (ns), in repeat order.
    pub repeat_core_round_trip_ns: Option<Vec<f64>>,
    /// faultmargin rows, with a one-thread row: whether every repeat on this thread count
    /// ended in the same state as the one-thread runs, bit for bit (grains and top wall).
    pub same_bits_as_one_thread: Option<bool>,
    /// The CPU the row ran on (`/proc/cpuinfo`'s model name, family and model), and the vector
    /// width of the DEM loops there ([`super::kernel::vector_width_name`]).
    pub host_cpu: String,
    pub dem_vector_width: &'static str,
    /// faultmargin rows: the schedule the timed runs took on this thread count
    /// ([`super::Schedule::select`]: "serial", "lockstep", "blocks", ...).
    pub schedule: Option<&'static str>,
}

/// The whole bench.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub dt_s: f64,
    /// As [`BenchRow::host_cpu`] and [`BenchRow::dem_vector_width`].
    pub host_cpu: String,
    pub dem_vector_width: &'static str,
    pub rows: Vec<BenchRow>,
    pub packings: Vec<(String, CompactionReport)>,
    /// Why LAMMPS did not run, if it did not.
    pub lammps_note: Option<String>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The CPU as `/proc/cpuinfo` names it: "model name (family F model M)", or "unknown".
pub fn host_cpu() -> String {
    let Ok(text) = std::fs::read_to_string("/proc/cpuinfo") else {
        return "unknown".into();
    };
    let field = |key: &str| {
        text.lines()
            .find(|l| l.split(':').next().map(str::trim) == Some(key))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    match (field("model name"), field("cpu family"), field("model")) {
        (Some(name), Some(family), Some(model)) => {
            format!("{name} (family {family} model {model})")
        }
        (Some(name), _, _) => name,
        _ => "unknown".into(),
    }
}

/// FNV-1a: a stable hash for cache keys.
fn fnv1a(text: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Part of every packing's cache key: raised whenever the engine's arithmetic changes (a
/// different summation order is enough), so that a cached packing is always the one this
/// engine compacts on a fresh machine, and figures measured here are reproducible there.
/// 2: the block-coloured Newton-3 scatter. 3, 4: the settling criteria in the saved report.
pub const PACKING_ENGINE_VERSION: u32 = 4;

/// The prepared packing of one case, from the cache or freshly compacted (shared with the
/// coupled surrogate, so `bench dem` and `simulate` compact a layer once).
pub fn prepared(
    p: &DemParams,
    cache_dir: &Path,
    max_steps: u64,
) -> Result<(Packing, CompactionReport, PathBuf), DemError> {
    let key = fnv1a(&format!("{p:?} {max_steps} v{PACKING_ENGINE_VERSION}"));
    let path = cache_dir.join(format!(
        "packing_L{:.0}d_{key:016x}.json",
        p.length_m / p.mean_diameter_m
    ));
    let report_path = path.with_extension("report.json");
    // The compaction report saved with the packing: a packing without a readable one (a
    // preparation stopped between the two writes) is prepared again, never trusted.
    let saved: Option<CompactionReport> = std::fs::read_to_string(&report_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if let (true, Some(saved)) = (path.exists(), saved) {
        let packing = Packing::load(&path)?;
        // The packing loads under the scene's stresses (a placement check).
        packing.under_stress(p)?;
        let report = CompactionReport {
            thickness_m: packing.thickness_m(),
            porosity: packing.porosity(),
            ..saved
        };
        return Ok((packing, report, path));
    }
    let loose = Packing::generate(p, p.length_m, p.thickness_m)?;
    let (packing, report) = loose.compact(p, max_steps)?;
    std::fs::create_dir_all(cache_dir).map_err(|e| DemError::Packing {
        path: cache_dir.display().to_string(),
        message: format!("cannot create the cache folder: {e}"),
    })?;
    // The report first, the packing last, each written whole (a temporary file renamed): a
    // packing file in the cache always has its report.
    let write = |to: &Path, text: &str| -> Result<(), DemError> {
        let tmp = to.with_extension("tmp");
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, to))
            .map_err(|e| DemError::Packing {
                path: to.display().to_string(),
                message: format!("cannot write the prepared packing's report: {e}"),
            })
    };
    let text = serde_json::to_string(&report).map_err(|e| DemError::Packing {
        path: report_path.display().to_string(),
        message: e.to_string(),
    })?;
    write(&report_path, &text)?;
    let tmp_packing = path.with_extension("packing.tmp");
    packing.save(&tmp_packing)?;
    std::fs::rename(&tmp_packing, &path).map_err(|e| DemError::Packing {
        path: path.display().to_string(),
        message: format!("cannot move the prepared packing into place: {e}"),
    })?;
    Ok((packing, report, path))
}

/// CPU time (user + system) of this process so far, all threads, exited ones included (s),
/// from `/proc/self/stat` in clock ticks of 1/100 s (Linux' USER_HZ); None where that is not
/// available. Timed runs last ≥ 0.1 s, so the tick is a few per cent at worst.
pub fn process_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = &text[text.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// CPU seconds used so far by the calling thread (user + system), if the clock is readable.
/// Unlike [`process_cpu_s`] it stays the run's own when other runs share the process.
#[cfg(unix)]
pub fn thread_cpu_s() -> Option<f64> {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec; the call only writes it.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    (rc == 0).then_some(t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64)
}

/// No per-thread CPU clock here.
#[cfg(not(unix))]
pub fn thread_cpu_s() -> Option<f64> {
    None
}

/// A rayon pool of `threads` threads for one timed run.
fn pool_of(threads: usize) -> Result<rayon::ThreadPool, DemError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| DemError::Setup(format!("cannot start {threads} bench thread(s): {e}")))
}

/// (particle-steps per wall-clock second, CPU seconds used / wall seconds), and the state
/// the run ended in.
fn time_run(
    base: &Simulation,
    steps: u64,
    threads: usize,
) -> Result<((f64, Option<f64>), Simulation), DemError> {
    let pool = pool_of(threads)?;
    pool.install(|| {
        let mut sim = base.clone();
        sim.run(20)?;
        let cpu0 = process_cpu_s();
        let t = Instant::now();
        sim.run(steps)?;
        let s = t.elapsed().as_secs_f64();
        let cpu = match (cpu0, process_cpu_s()) {
            (Some(a), Some(b)) => Some((b - a) / s),
            _ => None,
        };
        Ok(((sim.grains.len() as f64 * steps as f64 / s, cpu), sim))
    })
}

/// `copies` independent one-thread runs of `steps` steps at once, one per OS thread: the
/// particle-steps per second of the slowest (a split step waits for its slower core every
/// step). Each copy goes on stepping after its timed steps until every copy has finished its
/// own, so each was timed with all copies busy throughout. A copy that fails or panics
/// releases the others (`Arrivals::abort`), so the bench ends with its error, never hangs.
fn time_concurrent(base: &Simulation, steps: u64, copies: usize) -> Result<f64, DemError> {
    let arrivals = Arrivals::default();
    let rates: Vec<Result<f64, DemError>> = std::thread::scope(|scope| {
        let mut handles = Vec::with_capacity(copies);
        for _ in 0..copies {
            let spawned = std::thread::Builder::new()
                .spawn_scoped(scope, || time_run_busy(base, steps, &arrivals, copies));
            match spawned {
                Ok(h) => handles.push(h),
                Err(e) => {
                    arrivals.abort.store(true, Ordering::SeqCst);
                    handles.clear();
                    return vec![Err(DemError::Setup(format!(
                        "cannot start a bench thread: {e}"
                    )))];
                }
            }
        }
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(DemError::Setup("a concurrent bench copy panicked".into()))
                })
            })
            .collect()
    });
    let mut slowest = f64::INFINITY;
    for r in rates {
        slowest = slowest.min(r?);
    }
    Ok(slowest)
}

/// How far the copies of [`time_concurrent`] are: warmed up, timed, or one of them gone.
#[derive(Default)]
struct Arrivals {
    warm: AtomicUsize,
    timed: AtomicUsize,
    abort: AtomicBool,
}

impl Arrivals {
    /// Waits until `count` reaches `copies`; false if a copy failed meanwhile.
    fn wait_for(&self, count: &AtomicUsize, copies: usize) -> bool {
        while count.load(Ordering::SeqCst) < copies {
            if self.abort.load(Ordering::SeqCst) {
                return false;
            }
            std::thread::yield_now();
        }
        true
    }
}

/// Sets `abort` unless disarmed: a copy that returns early or panics releases the others.
struct AbortOnDrop<'a>(&'a AtomicBool, bool);

impl Drop for AbortOnDrop<'_> {
    fn drop(&mut self) {
        if self.1 {
            self.0.store(true, Ordering::SeqCst);
        }
    }
}

/// One copy of [`time_concurrent`] on a one-thread pool.
fn time_run_busy(
    base: &Simulation,
    steps: u64,
    arrivals: &Arrivals,
    copies: usize,
) -> Result<f64, DemError> {
    let mut guard = AbortOnDrop(&arrivals.abort, true);
    let released = || DemError::Setup("another concurrent bench copy failed".into());
    let pool = pool_of(1)?;
    let rate = pool.install(|| {
        let mut sim = base.clone();
        sim.run(20)?;
        arrivals.warm.fetch_add(1, Ordering::SeqCst);
        if !arrivals.wait_for(&arrivals.warm, copies) {
            return Err(released());
        }
        let t = Instant::now();
        sim.run(steps)?;
        let s = t.elapsed().as_secs_f64();
        arrivals.timed.fetch_add(1, Ordering::SeqCst);
        // Keep this core busy for the others; a failure now (the layer running away after
        // its timed steps) only ends the extra load, the timed rate stands.
        while arrivals.timed.load(Ordering::SeqCst) < copies
            && !arrivals.abort.load(Ordering::SeqCst)
        {
            if sim.run(10).is_err() {
                break;
            }
        }
        Ok(sim.grains.len() as f64 * steps as f64 / s)
    });
    if rate.is_ok() {
        guard.1 = false;
    }
    rate
}

/// The LAMMPS peer on one packing: its data file written, the run's arguments ready.
struct LammpsPeer<'a> {
    script: &'a Path,
    p: &'a DemParams,
    data_path: &'a Path,
    steps: u64,
    fx: f64,
    fz: f64,
}

impl<'a> LammpsPeer<'a> {
    /// Writes the packing as a LAMMPS data file; or why it could not.
    fn prepare(
        script: &'a Path,
        p: &'a DemParams,
        packing: &Packing,
        data_path: &'a Path,
        steps: u64,
    ) -> Result<LammpsPeer<'a>, String> {
        let (_, _, n_top) = packing.grains.counts();
        // fix aveforce adds this to every top-wall atom: the applied load over the wall.
        let fx = p.shear_stress_pa * packing.length_m * packing.depth_m / n_top as f64;
        let fz = -p.normal_stress_pa * packing.length_m * packing.depth_m / n_top as f64;
        packing
            .write_lammps_data(data_path, 1.0)
            .map_err(|e| e.to_string())?;
        Ok(LammpsPeer {
            script,
            p,
            data_path,
            steps,
            fx,
            fz,
        })
    }

    /// One timed LAMMPS run on `procs` MPI processes: (particle-steps per second, CPU use /
    /// 100 if it said), or why it failed.
    fn time_once(&self, procs: usize) -> Result<(f64, Option<f64>), String> {
        let LammpsPeer {
            script,
            p,
            data_path,
            steps,
            fx,
            fz,
        } = self;
        let out = std::process::Command::new("bash")
            .env("LAMMPS_PROCS", procs.to_string())
            .arg(script)
            .arg("run")
            .arg(data_path)
            .arg(steps.to_string())
            .arg(format!("{:e}", p.law.normal_stiffness_n_m))
            .arg(format!("{:e}", p.law.tangential_stiffness_n_m))
            .arg(format!("{:e}", p.law.normal_damping_1_s))
            .arg(format!("{}", p.law.friction))
            .arg(format!("{:e}", p.dt_s))
            .arg(format!("{:e}", p.skin_m))
            .arg(format!("{fx:e}"))
            .arg(format!("{fz:e}"))
            .output()
            .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
        let stdout = String::from_utf8_lossy(&out.stdout);
        if !out.status.success() {
            return Err(format!(
                "{} failed: {}{}",
                script.display(),
                stdout.lines().last().unwrap_or(""),
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            ));
        }
        let line = stdout
            .lines()
            .rev()
            .find(|l| l.trim_start().starts_with('{'))
            .ok_or_else(|| format!("{} printed no JSON line", script.display()))?;
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
        let rate = v["particle_steps_per_s"]
            .as_f64()
            .ok_or_else(|| format!("no particle_steps_per_s in {line}"))?;
        // `mpirun -np N` of a serial `lmp`, or of one built for another MPI, runs N separate
        // one-process copies: refuse the run rather than record it as N processes.
        match v["mpi_tasks"].as_u64() {
            Some(n) if n == procs as u64 => {}
            Some(n) => {
                return Err(format!(
                    "asked for {procs} MPI processes, LAMMPS ran on {n} (is `lmp` built for the MPI that `mpirun` starts?)"
                ));
            }
            None if procs > 1 => {
                return Err(format!(
                    "LAMMPS's log does not say how many MPI processes ran (asked for {procs})"
                ));
            }
            None => {}
        }
        Ok((rate, v["cpu_use_percent"].as_f64().map(|c| c / 100.0)))
    }
}

/// Whether two runs ended in the same state, bit for bit: the step, every grain array (f64
/// compared by its bits, so a NaN matches itself), the contacts' history and the top wall.
fn same_state(a: &Simulation, b: &Simulation) -> bool {
    let pairs = |s: &Simulation| {
        s.list
            .pairs
            .iter()
            .map(|p| (p.i, p.j, p.t_m.to_bits(), p.overlap_m.to_bits()))
            .collect::<Vec<_>>()
    };
    let bits = |s: &Simulation| {
        let g = &s.grains;
        [
            &g.x_m,
            &g.z_m,
            &g.vx_m_s,
            &g.vz_m_s,
            &g.rotation_rad,
            &g.omega_rad_s,
            &g.fx_n,
            &g.fz_n,
            &g.torque_n_m,
        ]
        .into_iter()
        .flat_map(|v| v.iter().map(|x| x.to_bits()))
        .collect::<Vec<u64>>()
    };
    let wall = |s: &Simulation| {
        s.top.as_ref().map(|w| {
            [w.v_m_s, w.displacement_m, w.contact_force_n, w.accel_m_s2]
                .map(|p| p.map(f64::to_bits))
        })
    };
    a.step == b.step
        && a.grains.id == b.grains.id
        && bits(a) == bits(b)
        && pairs(a) == pairs(b)
        && wall(a) == wall(b)
}

/// Whether `lmp` is on the PATH.
pub fn lammps_available() -> bool {
    on_path("lmp")
}

/// Whether `program` is on the PATH.
fn on_path(program: &str) -> bool {
    std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {program}"))
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// Runs the bench for the scene's grains and thickness at each length in `opts.lengths_d`.
///
/// One row per engine, case and distinct count of `opts.threads` (see
/// [`distinct_thread_counts`]); each multi-thread row says whether its runs ended in the
/// one-thread runs' state (`same_bits_as_one_thread`), on any count, more threads than cores
/// included.
pub fn bench_dem(scene: &Scene, opts: &BenchOptions) -> Result<BenchReport, crate::Error> {
    let threads = distinct_thread_counts(&opts.threads);
    let opts = &BenchOptions {
        threads,
        ..opts.clone()
    };
    let base = DemParams::from_scene(scene)?;
    let mut rows = Vec::new();
    let (host, width) = (host_cpu(), super::kernel::vector_width_name());
    let mut packings = Vec::new();
    let lammps = match &opts.lammps_script {
        None => Err("LAMMPS skipped (--no-lammps)".to_string()),
        Some(s) if !s.exists() => Err(format!("LAMMPS script {} not found", s.display())),
        Some(_) if !lammps_available() => Err(
            "LAMMPS not installed (no `lmp` on the PATH): run benches/peers/lammps.sh install"
                .to_string(),
        ),
        Some(s) => Ok(s.clone()),
    };
    let mut lammps_notes: Vec<String> = lammps.as_ref().err().cloned().into_iter().collect();
    for &ld in &opts.lengths_d {
        let mut p = base.clone();
        p.length_m = ld * p.mean_diameter_m;
        let case = format!("L{ld:.0}d");
        let (packing, report, path) = prepared(&p, &opts.cache_dir, opts.compaction_steps)?;
        packings.push((case.clone(), report));
        let sim = packing.under_stress(&p)?;
        let z = sim.mean_coordination();
        let n = sim.grains.len();
        // The repeats interleave the engines and counts (LAMMPS on each process count,
        // faultmargin on each thread count, LAMMPS, ...), and each ratio is the median of the
        // ratios within a repeat: on a shared machine whose speed drifts over minutes, a ratio
        // of medians taken minutes apart measures the drift as much as the code.
        let data = path.with_extension("lammps.data");
        let peer = match &lammps {
            Ok(script) => LammpsPeer::prepare(script, &p, &packing, &data, opts.steps)
                .map_err(|e| lammps_notes.push(format!("{case}: {e}")))
                .ok(),
            Err(_) => None,
        };
        // Per thread count n: LAMMPS on n MPI processes, where n fits the cores (and mpirun is
        // there for n > 1): the peer on as many cores as faultmargin's n threads.
        let mut lammps_runs: Vec<Vec<(f64, Option<f64>)>> = vec![Vec::new(); opts.threads.len()];
        let mut runs: Vec<Vec<(f64, Option<f64>)>> = vec![Vec::new(); opts.threads.len()];
        // Per thread count n > 1: n one-thread runs at once (the slowest's rate), where there
        // is a one-thread run to compare with and a core for each copy.
        let mut busy: Vec<Vec<f64>> = vec![Vec::new(); opts.threads.len()];
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let one_thread = opts.threads.iter().position(|&t| t == 1);
        let mpirun = on_path("mpirun");
        // Why LAMMPS is not run on t processes, if it is not.
        let skip = |t: usize| {
            if t > 1 && t > cores {
                Some(format!(
                    "not run on {t} processes: more than the {cores} cores"
                ))
            } else if t > 1 && !mpirun {
                Some(format!(
                    "not run on {t} processes: no `mpirun` on the PATH (benches/peers/lammps.sh install)"
                ))
            } else {
                None
            }
        };
        let skips: Vec<Option<String>> = opts.threads.iter().map(|&t| skip(t)).collect();
        let mut lammps_off: Vec<bool> = skips.iter().map(Option::is_some).collect();
        if peer.is_some() {
            lammps_notes.extend(skips.iter().flatten().map(|w| format!("{case}: {w}")));
            if one_thread.is_none() {
                lammps_notes.push(format!(
                    "{case}: no one-thread row (--threads 1,...), so no ratio to LAMMPS on one process"
                ));
            }
        }
        // Per thread count: whether each run ended in the one-thread runs' state (the first
        // one-thread run's, compared once all are in).
        let mut ends: Vec<Vec<Simulation>> = vec![Vec::new(); opts.threads.len()];
        // Per thread count (2 only): each repeat's core round trip, ns.
        let mut trips: Vec<Vec<f64>> = vec![Vec::new(); opts.threads.len()];
        for _ in 0..opts.repeats.max(1) {
            for (k, &t) in opts.threads.iter().enumerate() {
                let Some(l) = &peer else { break };
                if lammps_off[k] {
                    continue;
                }
                match l.time_once(t) {
                    Ok(r) => lammps_runs[k].push(r),
                    Err(e) => {
                        // A count that fails once is not timed again and its row is left out;
                        // the other counts go on (one run per repeat, so they stay paired).
                        lammps_notes.push(format!("{case} on {t} process(es): {e}"));
                        lammps_runs[k].clear();
                        lammps_off[k] = true;
                    }
                }
            }
            for (k, &t) in opts.threads.iter().enumerate() {
                let trip_before = (t == 2).then(|| core_round_trip_ns(ROUND_TRIPS)).flatten();
                let (rate, end) = time_run(&sim, opts.steps, t)?;
                runs[k].push(rate);
                let trip_after = (t == 2).then(|| core_round_trip_ns(ROUND_TRIPS)).flatten();
                if let (Some(a), Some(b)) = (trip_before, trip_after) {
                    trips[k].push(0.5 * (a + b));
                }
                // Keep one end state per thread count, and drop the others once compared.
                match ends[k].first() {
                    Some(first) if same_state(first, &end) => {}
                    Some(_) => ends[k].push(end),
                    None => ends[k].push(end),
                }
                if t > 1 && t <= cores && one_thread.is_some() {
                    busy[k].push(time_concurrent(&sim, opts.steps, t)?);
                }
            }
        }
        let summary = |r: &[(f64, Option<f64>)]| {
            let rates: Vec<f64> = r.iter().map(|x| x.0).collect();
            let cpus: Vec<f64> = r.iter().filter_map(|x| x.1).collect();
            let lo = rates.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = rates.iter().cloned().fold(0.0, f64::max);
            (
                median(rates),
                lo,
                hi,
                (!cpus.is_empty()).then(|| median(cpus)),
            )
        };
        // The median over the repeats of a ratio of two runs of the same repeat.
        let paired =
            |a: &[(f64, Option<f64>)], b: &[(f64, Option<f64>)], f: &dyn Fn(f64, f64) -> f64| {
                (!a.is_empty() && a.len() == b.len())
                    .then(|| median(a.iter().zip(b).map(|(x, y)| f(x.0, y.0)).collect()))
            };
        // The one-process LAMMPS runs: the per-core reference of every faultmargin row.
        let lammps_one: &[(f64, Option<f64>)] = one_thread.map_or(&[], |k1| &lammps_runs[k1]);
        let (lammps_rate, _, _, lammps_cpu) = summary(lammps_one);
        let lammps_cpu_rate = lammps_cpu.map(|c| lammps_rate / c);
        for (k, &t) in opts.threads.iter().enumerate() {
            if lammps_runs[k].is_empty() {
                continue;
            }
            let (rate, lo, hi, cpu) = summary(&lammps_runs[k]);
            let tf = t as f64;
            rows.push(BenchRow {
                engine: "lammps".to_string(),
                case: case.clone(),
                threads: t,
                grains: n,
                steps: opts.steps,
                particle_steps_per_s: rate,
                particle_steps_per_s_per_core: rate / tf,
                particle_steps_per_s_min: lo,
                particle_steps_per_s_max: hi,
                mean_coordination: z,
                // LAMMPS's "% CPU use" is per process.
                cpu_utilisation: cpu.map(|c| c * tf),
                particle_steps_per_cpu_s: cpu.map(|c| rate / (c * tf)),
                // `paired` is None without one-process runs to pair with.
                parallel_efficiency: (t > 1)
                    .then(|| paired(&lammps_runs[k], lammps_one, &|x, y| x / tf / y))
                    .flatten(),
                ratio_to_lammps_per_core: None,
                ratio_to_lammps_same_count: None,
                ratio_to_lammps_per_cpu_s: None,
                host_ceiling: None,
                efficiency_of_ceiling: None,
                core_round_trip_ns: None,
                repeat_parallel_efficiency: None,
                repeat_core_round_trip_ns: None,
                same_bits_as_one_thread: None,
                host_cpu: host.clone(),
                dem_vector_width: width,
                schedule: None,
            });
        }
        for (k, &t) in opts.threads.iter().enumerate() {
            let (rate, lo, hi, cpu) = summary(&runs[k]);
            let tf = t as f64;
            // Within each repeat: (busy one-thread rate / alone, efficiency / that).
            let ceilings: Vec<(f64, f64)> = match one_thread {
                Some(k1) if t > 1 && busy[k].len() == runs[k1].len() => busy[k]
                    .iter()
                    .zip(&runs[k1])
                    .zip(&runs[k])
                    .map(|((b, alone), par)| (b / alone.0, par.0 / tf / b))
                    .collect(),
                _ => Vec::new(),
            };
            let (host_ceiling, efficiency_of_ceiling) = if ceilings.is_empty() {
                (None, None)
            } else {
                (
                    Some(median(ceilings.iter().map(|c| c.0).collect())),
                    Some(median(ceilings.iter().map(|c| c.1).collect())),
                )
            };
            // Each repeat's efficiency against its own one-thread run; the row's is their median.
            let repeat_efficiency: Option<Vec<f64>> = one_thread
                .filter(|&k1| !runs[k].is_empty() && runs[k1].len() == runs[k].len())
                .map(|k1| {
                    runs[k]
                        .iter()
                        .zip(&runs[k1])
                        .map(|(x, y)| x.0 / tf / y.0)
                        .collect()
                });
            let repeat_core_round_trip_ns =
                (trips[k].len() == runs[k].len() && !trips[k].is_empty()).then(|| trips[k].clone());
            let same_bits_as_one_thread = one_thread.map(|k1| {
                ends[k].len() == 1 && ends[k1].len() == 1 && same_state(&ends[k][0], &ends[k1][0])
            });
            rows.push(BenchRow {
                engine: "faultmargin".to_string(),
                case: case.clone(),
                threads: t,
                grains: n,
                steps: opts.steps,
                particle_steps_per_s: rate,
                particle_steps_per_s_per_core: rate / tf,
                particle_steps_per_s_min: lo,
                particle_steps_per_s_max: hi,
                mean_coordination: z,
                cpu_utilisation: cpu,
                particle_steps_per_cpu_s: cpu.map(|c| rate / c),
                parallel_efficiency: repeat_efficiency.clone().map(median),
                ratio_to_lammps_per_core: paired(&runs[k], lammps_one, &|x, y| x / tf / y),
                ratio_to_lammps_same_count: paired(&runs[k], &lammps_runs[k], &|x, y| x / y),
                ratio_to_lammps_per_cpu_s: match (lammps_cpu_rate, cpu) {
                    (Some(l), Some(c)) => Some(rate / c / l),
                    _ => None,
                },
                host_ceiling,
                efficiency_of_ceiling,
                core_round_trip_ns: repeat_core_round_trip_ns.clone().map(median),
                repeat_parallel_efficiency: repeat_efficiency.filter(|_| t > 1),
                repeat_core_round_trip_ns,
                same_bits_as_one_thread,
                host_cpu: host.clone(),
                dem_vector_width: width,
                schedule: Some(super::Schedule::select(t, opts.steps).name()),
            });
        }
    }
    Ok(BenchReport {
        dt_s: base.dt_s,
        host_cpu: host,
        dem_vector_width: width,
        rows,
        packings,
        lammps_note: (!lammps_notes.is_empty()).then(|| lammps_notes.join("; ")),
    })
}

#[cfg(test)]
mod tests {
    use super::{default_thread_counts, distinct_thread_counts};

    #[test]
    fn thread_counts_are_distinct_in_order_and_include_every_core() {
        assert_eq!(distinct_thread_counts(&[1, 2, 2]), vec![1, 2]);
        assert_eq!(distinct_thread_counts(&[4, 0, 1, 4, 2]), vec![4, 1, 2]);
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let d = default_thread_counts();
        assert_eq!(&d[..2], &[1, 2]);
        assert!(d.contains(&cores), "{d:?} on {cores} cores");
    }
}
