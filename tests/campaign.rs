//! Campaigns through the real binary: a finished campaign with one axis value edited runs only
//! the new case; a campaign stopped by SIGTERM and run again resumes its cases from their
//! checkpoints and merges to the same records as one run in one go; `submit --dry-run` writes
//! the job array.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("faultmargin-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

/// The smallest coupled layer (as `configs/campaigns/smoke.toml`), one packing, these rates.
fn campaign_file(dir: &Dir, name: &str, rates: &[&str]) -> PathBuf {
    let rates: Vec<String> = rates.iter().map(|r| format!("{r:?}")).collect();
    let text = format!(
        "name = {name:?}\nscene = {:?}\nset = [\"fault.length_m=0.16\", \
         \"fault.thickness_m=0.06\", \"coupled.equilibration_s=0.0005\", \
         \"coupled.sample_every_steps=20\", \"coupled.fluid_every_steps=5\", \
         \"coupled.compressed_hold_s=0.001\"]\nseeds = [1]\n[axes]\nrate = [{}]\n",
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml"),
        rates.join(", ")
    );
    let path = dir.path(&format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn faultmargin(dir: &Dir, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_faultmargin"));
    c.args(args)
        .args(["--cache-dir", dir.path("cache").to_str().unwrap()]);
    c
}

fn ok(out: Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    stderr
}

fn run(dir: &Dir, campaign: &Path, folder: &Path) -> String {
    ok(faultmargin(
        dir,
        &[
            "campaign",
            "run",
            campaign.to_str().unwrap(),
            "--dir",
            folder.to_str().unwrap(),
        ],
    )
    .output()
    .unwrap())
}

fn finished_at(folder: &Path, case: &str) -> f64 {
    let text = std::fs::read_to_string(folder.join(case).join("record.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["finished_unix_s"].as_f64().unwrap()
}

/// The merged records, each without what says when, where and how fast it ran.
fn merged(folder: &Path) -> Vec<serde_json::Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(["campaign", "merge", folder.to_str().unwrap(), "--out", "-"])
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let m = v.as_object_mut().unwrap();
            for k in [
                "host",
                "started_unix_s",
                "finished_unix_s",
                "wall_time_s",
                "cpu_time_s",
                "particle_steps_per_s",
                "resumes",
                "campaign",
            ] {
                m.remove(k);
            }
            v
        })
        .collect()
}

#[test]
fn editing_one_axis_value_reruns_only_the_new_case() {
    let dir = Dir::new("campaign-edit");
    let folder = dir.path("runs");
    let first = campaign_file(&dir, "edit", &["20kPa/min", "40kPa/min"]);
    let log = run(&dir, &first, &folder);
    assert!(log.contains("2 cases, 0 done, 2 to run"), "{log}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(folder.join("campaign.json")).unwrap())
            .unwrap();
    let cases: Vec<String> = index["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["case"].as_str().unwrap().to_string())
        .collect();
    let kept = &cases[0]; // 20 kPa/min
    let before = finished_at(&folder, kept);

    // 40 → 100 kPa/min: the 20 kPa/min case is the same case, only the new one runs.
    let edited = campaign_file(&dir, "edit", &["20kPa/min", "100kPa/min"]);
    let log = run(&dir, &edited, &folder);
    assert!(log.contains("2 cases, 1 done, 1 to run"), "{log}");
    assert_eq!(
        finished_at(&folder, kept),
        before,
        "the kept case did not run again"
    );
    // And once more: nothing to run.
    let log = run(&dir, &edited, &folder);
    assert!(log.contains("2 cases, 2 done, 0 to run"), "{log}");

    let rows = merged(&folder);
    assert_eq!(rows.len(), 2, "merge takes the campaign's current cases");
    let rates: Vec<&str> = rows
        .iter()
        .map(|r| r["axes"]["rate"].as_str().unwrap())
        .collect();
    assert_eq!(rates, ["20kPa/min", "100kPa/min"]);
    for r in &rows {
        assert_eq!(r["seed"], 1);
        assert!(r["engine_commit"].is_string() && r["case"].is_string());
        assert!(r["p_fail_pa"].as_f64().is_some());
    }
    // The case removed from the campaign is still in the folder, and in `merge --all`.
    let all = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args([
            "campaign",
            "merge",
            folder.to_str().unwrap(),
            "--all",
            "--out",
            "-",
        ])
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&all.stdout).lines().count(), 3);
}

#[test]
fn a_campaign_stopped_by_sigterm_resumes_and_merges_to_the_records_of_one_run() {
    let dir = Dir::new("campaign-stop");
    let campaign = campaign_file(&dir, "stop", &["20kPa/min", "40kPa/min"]);
    let whole = dir.path("whole");
    run(&dir, &campaign, &whole);

    let folder = dir.path("stopped");
    let child = faultmargin(
        &dir,
        &[
            "campaign",
            "run",
            campaign.to_str().unwrap(),
            "--dir",
            folder.to_str().unwrap(),
            "--jobs",
            "1",
        ],
    )
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    // Stop it inside its first case, once that case's series has half the rows the
    // uninterrupted case wrote.
    let index = whole.join("campaign.json");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(index).unwrap()).unwrap();
    let first = v["cases"][0]["case"].as_str().unwrap().to_string();
    let rows = |path: &std::path::Path| {
        std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
    };
    let half = rows(&whole.join(&first).join("series.csv")) / 2;
    assert!(half >= 20, "the uninterrupted case wrote {} rows", 2 * half);
    let series = folder.join(&first).join("series.csv");
    let started = Instant::now();
    while rows(&series) < half {
        assert!(started.elapsed() < Duration::from_secs(120), "no rows");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: a signal to the child this test started and has not waited for.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    let log = ok(child.wait_with_output().unwrap());
    assert!(log.contains("checkpointed at step"), "{log}");
    let status = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(["campaign", "status", folder.to_str().unwrap()])
        .output()
        .unwrap();
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.contains("1 interrupted") && status.contains("1 pending"),
        "{status}"
    );

    let log = run(&dir, &campaign, &folder);
    assert!(log.contains("2 to run (1 from checkpoints)"), "{log}");
    assert_eq!(merged(&folder), merged(&whole));
}

#[test]
fn submit_dry_run_writes_one_task_a_pending_case() {
    let dir = Dir::new("campaign-submit");
    let campaign = campaign_file(&dir, "submit", &["20kPa/min", "40kPa/min", "100kPa/min"]);
    let folder = dir.path("runs");
    let out = faultmargin(
        &dir,
        &[
            "campaign",
            "submit",
            campaign.to_str().unwrap(),
            "--dir",
            folder.to_str().unwrap(),
            "--slurm",
            "--dry-run",
            "--time",
            "01:00:00",
        ],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let script = String::from_utf8_lossy(&out.stdout);
    for line in [
        "#SBATCH --array=0-2",
        "#SBATCH --requeue",
        "#SBATCH --signal=B:TERM@60",
        "#SBATCH --time=01:00:00",
        "campaign run-case",
    ] {
        assert!(script.contains(line), "{line} missing:\n{script}");
    }
    let cases = std::fs::read_to_string(folder.join("slurm").join("cases.txt")).unwrap();
    assert_eq!(cases.lines().count(), 3);
    // Each listed case is a folder that run-case can run alone.
    for case in cases.lines() {
        assert!(folder.join(case).join("case.json").exists());
    }
}
