//! A campaign on a real Slurm: submitted as a job array, one task requeued mid-run (Slurm stops
//! it with SIGTERM and queues it again), which resumes from its checkpoint; the merged records
//! are those of the same campaign run locally. Needs a running Slurm whose node sees this
//! machine's /tmp (`scripts/slurm-single-node.sh` starts one here), so it runs only with
//! FAULTMARGIN_SLURM_TEST=1 (and FAULTMARGIN_BIN, if set, names the binary to test).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn enabled() -> bool {
    std::env::var("FAULTMARGIN_SLURM_TEST").is_ok_and(|v| v == "1")
}

/// The binary under test: $FAULTMARGIN_BIN if set (a build the Slurm tasks can run while this
/// tree is rebuilt), else this build's.
fn bin() -> Command {
    Command::new(
        std::env::var_os("FAULTMARGIN_BIN")
            .unwrap_or_else(|| env!("CARGO_BIN_EXE_faultmargin").into()),
    )
}

fn ok(c: &mut Command) -> String {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{:?}: {}",
        c,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The merged records without what says where, when and how fast each ran.
fn merged(folder: &Path) -> Vec<serde_json::Value> {
    ok(bin().args(["campaign", "merge", folder.to_str().unwrap(), "--out", "-"]))
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            for k in [
                "host",
                "started_unix_s",
                "finished_unix_s",
                "wall_time_s",
                "cpu_time_s",
                "particle_steps_per_s",
                "resumes",
            ] {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        })
        .collect()
}

fn rows(path: &Path) -> usize {
    std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

#[test]
fn a_campaign_on_slurm_with_a_task_requeued_mid_run_merges_to_the_local_records() {
    if !enabled() {
        println!("skipped: set FAULTMARGIN_SLURM_TEST=1 with Slurm running");
        return;
    }
    let root: PathBuf =
        std::env::temp_dir().join(format!("faultmargin-slurm-{}", std::process::id()));
    std::fs::remove_dir_all(&root).ok();
    std::fs::create_dir_all(&root).unwrap();
    let campaign = root.join("slurm.toml");
    std::fs::write(
        &campaign,
        format!(
            "name = \"slurm-test\"\nscene = {:?}\nset = [\"fault.length_m=0.16\", \
             \"fault.thickness_m=0.06\", \"coupled.equilibration_s=0.0005\", \
             \"coupled.sample_every_steps=20\", \"coupled.fluid_every_steps=5\", \
             \"coupled.compressed_hold_s=0.012\"]\nseeds = [1]\n[axes]\n\
             rate = [\"20kPa/min\", \"40kPa/min\"]\n",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml")
        ),
    )
    .unwrap();
    let cache = root.join("cache");
    let (local, cluster) = (root.join("local"), root.join("cluster"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    ok(bin().args([
        "campaign",
        "run",
        &s(&campaign),
        "--dir",
        &s(&local),
        "--cache-dir",
        &s(&cache),
    ]));
    let submitted = ok(bin().args([
        "campaign",
        "submit",
        &s(&campaign),
        "--dir",
        &s(&cluster),
        "--slurm",
        "--cache-dir",
        &s(&cache),
        "--time",
        "00:20:00",
        "--mem",
        "500M",
    ]));
    println!("{submitted}");
    let job = std::fs::read_to_string(cluster.join("slurm/job_id"))
        .unwrap()
        .trim()
        .to_string();
    let first = std::fs::read_to_string(cluster.join("slurm/cases.txt"))
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_string();
    // Requeue task 0 once its case is a quarter into its run (the local run's rows of the case).
    let quarter = rows(&local.join(&first).join("series.csv")) / 4;
    assert!(quarter >= 20, "the local case wrote {} rows", 4 * quarter);
    let series = cluster.join(&first).join("series.csv");
    let started = Instant::now();
    while rows(&series) < quarter {
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "task 0 did not start: {}",
            ok(bin().args(["campaign", "status", &s(&cluster)]))
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    ok(Command::new("scontrol").args(["requeue", &format!("{job}_0")]));
    println!("requeued {job}_0 at {} rows", rows(&series));
    let started = Instant::now();
    loop {
        let status = ok(bin().args(["campaign", "status", &s(&cluster)]));
        if status.contains("2 done") {
            println!("{status}");
            break;
        }
        assert!(
            !status.contains("1 failed") && started.elapsed() < Duration::from_secs(600),
            "{status}"
        );
        std::thread::sleep(Duration::from_secs(1));
    }
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(cluster.join(&first).join("record.json")).unwrap(),
    )
    .unwrap();
    assert!(
        record["resumes"].as_u64().unwrap() >= 1,
        "the requeued task resumed from its checkpoint"
    );
    assert_eq!(merged(&cluster), merged(&local));
    std::fs::remove_dir_all(&root).ok();
}
