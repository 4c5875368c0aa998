//! A run folder of rotated audit logs: a few simulated seconds at 1 kHz through the advisor and
//! the node's writer path, rotated at 64 kB into several files. `audit verify DIR` passes across
//! the files; a missing, reordered, cut or foreign middle file is reported by name; the Python
//! `mcap` reader and `rosbags` read each file and the folder as a bag; `replay DIR` reproduces
//! every decision byte for byte. `FM_AUDIT_ROTATION_SAMPLES=N` feeds N samples instead of 12 000
//! (the hour at 1 kHz of docs/runs/2026-12-24-audit-rotation/ is the same path at 3.6 × 10⁶).

mod common;

use faultmargin::advisor::AdvisorSettings;
use faultmargin::audit::folder::{Rotation, SimulatedRun, Simulation, run_files, simulate_run};
use faultmargin::audit::replay::{ReplayConfig, replay};
use faultmargin::audit::verify::verify_folder;
use faultmargin::audit::{AuditError, AuditOptions, FsyncPolicy};
use faultmargin::scene::Scene;
use std::path::{Path, PathBuf};

/// The binary under test: `$FAULTMARGIN_BIN` when set, else the one cargo built.
fn bin() -> PathBuf {
    std::env::var_os("FAULTMARGIN_BIN")
        .map(Into::into)
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_faultmargin").into())
}
const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml");

fn samples() -> u64 {
    std::env::var("FM_AUDIT_ROTATION_SAMPLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12_000)
}

fn scene() -> (Scene, String) {
    (
        Scene::from_path(Path::new(SCENE), &[]).unwrap(),
        std::fs::read_to_string(SCENE).unwrap(),
    )
}

fn simulate(dir: &Path, samples: u64, rotate_bytes: u64) -> SimulatedRun {
    let (scene, scene_toml) = scene();
    simulate_run(
        dir,
        Simulation {
            scene,
            scene_toml,
            settings: AdvisorSettings::default(),
            samples,
            rate_hz: 1000.0,
            rotation: Rotation {
                rotate_bytes,
                rotate_s: 0.0,
            },
            options: AuditOptions {
                fsync: FsyncPolicy::Never,
                ..AuditOptions::default()
            },
        },
    )
    .unwrap()
}

fn fresh(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fm-audit-rotation-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A copy of a run folder (its files and metadata.yaml) under `to`.
fn copy_run(from: &Path, to: &Path) -> PathBuf {
    let run = to.join(from.file_name().unwrap());
    std::fs::create_dir_all(&run).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, run.join(p.file_name().unwrap())).unwrap();
    }
    run
}

fn message(e: AuditError) -> String {
    e.to_string()
}

#[test]
fn a_rotated_run_verifies_across_files_reads_in_python_and_replays_byte_for_byte() {
    let dir = fresh("whole");
    let n = samples();
    let run = simulate(&dir, n, 64 * 1024);
    assert!(
        run.files.len() >= 3,
        "rotation at 64 kB gave {:?}",
        run.file_bytes
    );
    // Rotation happens at the first decision past the limit: no file grows far beyond it.
    for bytes in &run.file_bytes[..run.file_bytes.len() - 1] {
        assert!(
            *bytes >= 64 * 1024 && *bytes < 4 * 64 * 1024,
            "{:?}",
            run.file_bytes
        );
    }
    let folder = PathBuf::from(&run.folder);

    let report = verify_folder(&dir).unwrap();
    assert_eq!(report.runs.len(), 1);
    let r = &report.runs[0];
    assert_eq!(r.files.len(), run.files.len());
    assert_eq!(r.decisions, run.decisions);
    assert!(r.complete);
    let inputs: u64 = r
        .files
        .iter()
        .map(|f| f.messages[faultmargin::audit::TOPIC_INPUT])
        .sum();
    assert_eq!(inputs, n);

    // The CLI says so, naming each file and the links.
    let out = std::process::Command::new(bin())
        .args(["audit", "verify"])
        .arg(&folder)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains(&format!(
            "{} file(s), {} decisions",
            run.files.len(),
            run.decisions
        )),
        "{text}"
    );

    // Independent readers: each file with mcap and rosbags, the folder as a rosbag2 bag.
    let python = common::interop_python();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/audit_py/read_folder.py");
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(&folder)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let files = py["files"].as_array().unwrap();
    assert_eq!(files.len(), run.files.len());
    for (f, v) in r.files.iter().zip(files) {
        let total: u64 = f.messages.values().sum();
        assert_eq!(v["mcap_messages"].as_u64(), Some(total), "{v}");
        assert_eq!(v["rosbags_messages"].as_u64(), Some(total), "{v}");
        assert_eq!(v["decisions_decoded"].as_u64(), Some(f.decisions), "{v}");
    }
    let all: u64 = r
        .files
        .iter()
        .map(|f| f.messages.values().sum::<u64>())
        .sum();
    assert_eq!(py["bag_messages"].as_u64(), Some(all), "{py}");

    // Replay of the folder: the same advisor, every decision byte for byte.
    let (scene, scene_toml) = scene();
    let replayed = replay(
        &folder,
        None,
        &dir.join("replayed.mcap"),
        ReplayConfig {
            scene,
            scene_toml,
            settings: AdvisorSettings::default(),
            options: AuditOptions {
                fsync: FsyncPolicy::Never,
                ..AuditOptions::default()
            },
            run_id: None,
        },
    )
    .unwrap();
    let c = replayed.comparison.unwrap();
    assert!(c.reproduces(), "{}", c.sentence());
    assert_eq!(c.identical, run.decisions);
    assert_eq!(
        c.sentence(),
        format!(
            "{0} of {0} decisions identical to the recorded ones",
            run.decisions
        )
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_reordered_cut_or_foreign_middle_file_is_named() {
    let dir = fresh("tamper");
    let run = simulate(&dir.join("orig"), 4500, 32 * 1024);
    let folder = PathBuf::from(&run.folder);
    let files = run_files(&folder).unwrap();
    assert!(files.len() >= 3, "{:?}", run.file_bytes);
    let name = |p: &Path| p.file_name().unwrap().to_string_lossy().to_string();

    // Missing: the next file names it.
    let t = copy_run(&folder, &dir.join("missing"));
    std::fs::remove_file(t.join(name(&files[1]))).unwrap();
    let e = message(verify_folder(&t).unwrap_err());
    assert!(e.contains(&name(&files[1])) && e.contains("missing"), "{e}");

    // Reordered: the first two files swap names.
    let t = copy_run(&folder, &dir.join("reordered"));
    let (a, b) = (t.join(name(&files[0])), t.join(name(&files[1])));
    let swap = t.join("swap");
    std::fs::rename(&a, &swap).unwrap();
    std::fs::rename(&b, &a).unwrap();
    std::fs::rename(&swap, &b).unwrap();
    let e = message(verify_folder(&t).unwrap_err());
    assert!(e.contains(&name(&files[0])), "{e}");

    // Cut: the middle file loses its tail.
    let t = copy_run(&folder, &dir.join("cut"));
    let middle = t.join(name(&files[1]));
    let len = std::fs::metadata(&middle).unwrap().len();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&middle)
        .unwrap();
    f.set_len(len / 2).unwrap();
    let e = message(verify_folder(&t).unwrap_err());
    assert!(e.contains(&name(&files[1])), "{e}");

    // Foreign: the middle file replaced by the same part of another run (same scene and
    // advisor, other rotation points): it does not continue the file before it.
    let other = simulate(&dir.join("other"), 3000, 16 * 1024);
    let other_files = run_files(Path::new(&other.folder)).unwrap();
    let t = copy_run(&folder, &dir.join("foreign"));
    let foreign = std::fs::read(&other_files[1]).unwrap();
    std::fs::write(t.join(name(&files[1])), &foreign).unwrap();
    let e = message(verify_folder(&t).unwrap_err());
    assert!(e.contains(&name(&files[1])), "{e}");

    let _ = std::fs::remove_dir_all(&dir);
}
