//! Checkpoint and restart of a coupled run, through the real binary: a run stopped by SIGTERM
//! and resumed from its checkpoint ends with the same record, time series and final-state hash
//! as the run left alone, on 1 and on 2 threads; a checkpoint resumed with another scene is
//! refused, naming the key that differs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The smallest layer that exercises the coupling (16 d × 6 d, 114 grains, an 8 × 3 fluid
/// grid), a 1 ms compressed hold: about 25 000 steps to failure.
const SCENE: &[&str] = &[
    "--scene",
    concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml"),
    "--set",
    "fault.length_m=0.16",
    "--set",
    "fault.thickness_m=0.06",
    "--set",
    "coupled.equilibration_s=0.0005",
    "--set",
    "coupled.sample_every_steps=20",
    "--set",
    "coupled.fluid_every_steps=5",
    "--hold-s",
    "0.001",
    "--no-progress",
    "--json",
];

/// Record keys that are timings of the process that ran it (or count its restarts), not
/// results.
const TIMINGS: &[&str] = &[
    "wall_time_s",
    "cpu_time_s",
    "particle_steps_per_s",
    "resumes",
];

struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("faultmargin-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }

    fn path(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

fn command(dir: &Dir, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_faultmargin"));
    c.arg("simulate")
        .args(SCENE)
        .args(["--cache-dir", &dir.path("cache")])
        .args(extra);
    c
}

fn record(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON record")
}

/// The record without its timings.
fn results(mut v: serde_json::Value) -> serde_json::Value {
    for k in TIMINGS {
        v.as_object_mut().unwrap().remove(*k);
    }
    v
}

fn lines(path: &Path) -> usize {
    std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

/// Starts the run, sends it SIGTERM once its time series has `rows` rows, and returns its
/// record (which says it was interrupted) and stderr.
fn interrupted(dir: &Dir, csv: &str, ckpt: &str, threads: &str, rows: usize) -> (Output, String) {
    let child = command(
        dir,
        &[
            "--out",
            csv,
            "--checkpoint",
            ckpt,
            "--checkpoint-every-s",
            "0.2",
            "--threads",
            threads,
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let started = Instant::now();
    while lines(Path::new(csv)) < rows {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the run wrote no rows"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = child.id() as libc::pid_t;
    // SAFETY: sending a signal to the child this test started and has not yet waited for.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out, stderr)
}

#[test]
fn a_run_stopped_by_sigterm_and_resumed_is_the_run_left_alone_on_1_and_2_threads() {
    let dir = Dir::new("checkpoint");
    let reference_csv = dir.path("reference.csv");
    let reference = record(&command(&dir, &["--out", &reference_csv]).output().unwrap());
    assert_eq!(reference["failed"], true, "the reference run fails");
    let steps = reference["steps"].as_u64().unwrap();
    // The same run on two threads, left alone, is the same bits.
    let two = record(
        &command(&dir, &["--threads", "2", "--out", &dir.path("two.csv")])
            .output()
            .unwrap(),
    );
    assert_eq!(results(two.clone()), results(reference.clone()));

    // Stopped half way through the reference's time series.
    let half = lines(Path::new(&reference_csv)) / 2;
    assert!(half >= 50, "the reference wrote {} rows", 2 * half);
    for threads in ["1", "2"] {
        let csv = dir.path(&format!("run{threads}.csv"));
        let ckpt = dir.path(&format!("run{threads}.ckpt"));
        let (out, stderr) = interrupted(&dir, &csv, &ckpt, threads, half);
        let stopped = record(&out);
        assert_eq!(stopped["interrupted"], true, "{stderr}");
        let at = stopped["steps"].as_u64().unwrap();
        assert!(at > 0 && at < steps, "stopped at step {at} of {steps}");
        assert!(stderr.contains("resume with --resume"), "{stderr}");
        let resumed = record(
            &command(
                &dir,
                &["--out", &csv, "--resume", &ckpt, "--threads", threads],
            )
            .output()
            .unwrap(),
        );
        println!(
            "{threads} thread(s): stopped at step {at} of {steps}, resumed: hash {} (reference {})",
            resumed["final_state_hash"], reference["final_state_hash"]
        );
        assert_eq!(resumed["resumes"], 1);
        assert_eq!(results(resumed), results(reference.clone()));
        assert_eq!(
            std::fs::read(&csv).unwrap(),
            std::fs::read(&reference_csv).unwrap(),
            "the resumed time series is the reference's, row for row"
        );
    }

    // A checkpoint resumed with another scene is refused (exit 2), naming the key.
    let ckpt = dir.path("run1.ckpt");
    let out = command(&dir, &["--resume", &ckpt, "--set", "fault.friction=0.28"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("scene.fault.friction = ") && stderr.contains("0.28 here"),
        "{stderr}"
    );
}

/// The DEM state alone: a simulation restored from its snapshot, through JSON, takes the same
/// steps as the one it was taken of (same state hash after 500 more steps on 1 and 2 threads).
#[test]
fn a_restored_simulation_takes_the_same_steps() {
    use faultmargin::coupled::{Coupled, RunOptions};
    use faultmargin::dem::{Simulation, SimulationState};
    use faultmargin::scene::Scene;
    let dir = Dir::new("dem-snapshot");
    let ov: Vec<_> = ["fault.length_m=0.16", "fault.thickness_m=0.06"]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    let scene =
        Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "small", &ov).unwrap();
    let opts = RunOptions {
        cache_dir: dir.0.join("cache"),
        compaction_steps: 40_000,
        ..RunOptions::default()
    };
    let mut c = Coupled::new(&scene, &opts, 1.0, 2e4).unwrap().0;
    for _ in 0..300 {
        c.step(2.1e4).unwrap();
    }
    let text = serde_json::to_string(&c.sim.snapshot()).unwrap();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let state: SimulationState = serde_json::from_str(&text).unwrap();
        let mut restored = Simulation::restore(state).unwrap();
        let mut original = c.sim.clone();
        pool.install(|| {
            original.run(500).unwrap();
            restored.run(500).unwrap();
        });
        assert_eq!(restored.step, original.step);
        assert_eq!(
            restored.state_hash(),
            original.state_hash(),
            "{threads} thread(s)"
        );
    }
}
