//! The binary as an operator meets it: exit codes, JSON keys, help text, SVG output.

mod cli_support;

use std::process::Command;

fn faultmargin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(args)
        .output()
        .expect("binary runs")
}

/// The rows of a successful `--json` run that prints one JSON object per line.
fn json_rows(out: &std::process::Output) -> Vec<serde_json::Value> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON row per line"))
        .collect()
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = faultmargin(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("valid JSON")
}

#[test]
fn pfail_json_has_the_documented_keys() {
    let v = json(&["pfail", "--json"]);
    for key in [
        "p_fail_pa",
        "t_fail_s",
        "model",
        "error_bound_pa",
        "compute_time_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["model"], "staircase");
    let v = json(&[
        "pfail",
        "--json",
        "--model",
        "closed-form",
        "--rate",
        "40kPa/min",
    ]);
    assert_eq!(v["model"], "closed-form");
    assert!((v["p_fail_pa"].as_f64().unwrap() - 38576.4618800888).abs() < 1e-6);
}

#[test]
fn profile_json_has_the_documented_keys() {
    let v = json(&[
        "profile",
        "--rate",
        "20kPa/min",
        "--boundary-pressure",
        "0.31sn",
        "--json",
        "--points",
        "5",
    ]);
    for key in [
        "x_m",
        "pressure_pa",
        "margin_pa",
        "fraction_above_threshold",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["x_m"].as_array().unwrap().len(), 5);
    let f = v["fraction_above_threshold"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&f));
}

#[test]
fn bad_input_exits_2_with_the_field_named() {
    for (args, needle) in [
        (
            vec!["pfail", "--set", "fault.friction=-1"],
            "fault.friction",
        ),
        (vec!["pfail", "--set", "fault.frction=0.3"], "frction"),
        (vec!["pfail", "--rate", "fast"], "rate"),
        (
            vec!["pfail", "--scene", "/nonexistent.toml"],
            "/nonexistent.toml",
        ),
        (
            vec!["pfail", "--set", "packing.k_beta=nan"],
            "packing.k_beta",
        ),
        (
            vec!["pfail", "--set", "fault.shear_stress_pa=1e5"],
            "already failed",
        ),
        (vec!["profile", "--boundary-pressure", "10 psi"], "psi"),
        (vec!["pfail", "--model", "magic"], "magic"),
    ] {
        let out = faultmargin(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn help_teaches_the_physics() {
    let out = faultmargin(&["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in ["P_c = σn − τ/μ", "eq:pfail", "Kβ", "margin"] {
        assert!(text.contains(needle), "--help lacks {needle}");
    }
}

#[test]
fn sweep_writes_an_svg() {
    let dir = std::env::temp_dir().join(format!("faultmargin-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("theory.svg");
    let out = faultmargin(&[
        "pfail",
        "--sweep-rates",
        "20,40,100,200kPa/min",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.starts_with("<svg") && text.contains("polyline"),
        "not an SVG chart"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The bench tests share the packing cache (`target/faultmargin-bench`): one at a time, so
/// that none reads a packing another is still writing.
static BENCH_CACHE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A short bench of the L = 72 d layer on one and two threads, as JSON rows.
const BENCH_ARGS: [&str; 11] = [
    "bench",
    "dem",
    "--json",
    "--lengths-d",
    "72",
    "--threads",
    "1,2",
    "--repeats",
    "3",
    "--steps",
    "100",
];

#[test]
fn bench_dem_json_gives_a_row_per_thread_count_with_paired_ratios() {
    let _cache = BENCH_CACHE.lock().unwrap_or_else(|e| e.into_inner());
    let out = faultmargin(&[&BENCH_ARGS[..], &["--no-lammps"]].concat());
    let rows = json_rows(&out);
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (row, threads) in rows.iter().zip([1, 2]) {
        for key in [
            "case",
            "threads",
            "grains",
            "particle_steps_per_s",
            "particle_steps_per_s_per_core",
            "mean_coordination",
        ] {
            assert!(row.get(key).is_some(), "missing {key}: {row}");
        }
        assert_eq!(row["case"], "L72d");
        assert_eq!(row["threads"], threads);
        let rate = row["particle_steps_per_s"].as_f64().expect("a rate");
        let per_core = row["particle_steps_per_s_per_core"]
            .as_f64()
            .expect("a rate");
        assert!(rate > 0.0 && (per_core - rate / threads as f64).abs() <= 1e-9 * rate);
        let (lo, hi) = (
            row["particle_steps_per_s_min"].as_f64().expect("min"),
            row["particle_steps_per_s_max"].as_f64().expect("max"),
        );
        assert!(
            lo <= rate && rate <= hi,
            "median {rate} outside [{lo}, {hi}]"
        );
    }
    // Each repeat's one-thread run is its own reference: the paired ratio is exactly 1.
    assert_eq!(rows[0]["parallel_efficiency"].as_f64(), Some(1.0));
    let eff = rows[1]["parallel_efficiency"]
        .as_f64()
        .expect("an efficiency");
    assert!(eff > 0.0 && eff.is_finite(), "{eff}");
    // No peer ran: no ratio to it.
    assert!(rows[1]["ratio_to_lammps_per_core"].is_null());
    assert!(rows[1]["ratio_to_lammps_same_count"].is_null());
    // Two one-thread copies at once give the two-thread row its machine ceiling; the
    // one-thread row has none.
    assert!(rows[0]["host_ceiling"].is_null());
    let ceiling = rows[1]["host_ceiling"].as_f64().expect("a ceiling");
    let of_ceiling = rows[1]["efficiency_of_ceiling"]
        .as_f64()
        .expect("a share of it");
    assert!(ceiling > 0.0 && ceiling.is_finite(), "{ceiling}");
    assert!(of_ceiling > 0.0 && of_ceiling.is_finite(), "{of_ceiling}");
    // Each repeat's efficiency, whose median is the row's; on two threads each repeat's round
    // trip between the two CPUs (CI and this project's machines have two), whose median is
    // the row's. The one-thread row has neither.
    assert!(rows[0]["repeat_parallel_efficiency"].is_null());
    assert!(rows[0]["core_round_trip_ns"].is_null());
    let effs: Vec<f64> = rows[1]["repeat_parallel_efficiency"]
        .as_array()
        .expect("each repeat's efficiency")
        .iter()
        .map(|e| e.as_f64().expect("a number"))
        .collect();
    assert_eq!(effs.len(), 3, "{effs:?}");
    let mut sorted = effs.clone();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(Some(sorted[1]), rows[1]["parallel_efficiency"].as_f64());
    if std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2) {
        let trips = rows[1]["repeat_core_round_trip_ns"]
            .as_array()
            .expect("each repeat's round trip");
        assert_eq!(trips.len(), 3, "{trips:?}");
        let ns = rows[1]["core_round_trip_ns"]
            .as_f64()
            .expect("a round trip");
        assert!(ns > 0.0 && ns < 1e9, "{ns} ns");
    }
    // Every repeat on each thread count ends in the one-thread runs' state, bit for bit (the
    // L = 72 d layer has four blocks, so two threads run in lockstep).
    for row in &rows {
        assert_eq!(row["same_bits_as_one_thread"], true, "{row}");
    }
    // The host and the DEM loops' vector width, which the speed depends on, are named.
    for row in &rows {
        assert!(
            row["host_cpu"].as_str().is_some_and(|s| !s.is_empty()),
            "{row}"
        );
        let width = row["dem_vector_width"].as_str().expect("a width");
        assert!(["avx512", "avx2", "scalar"].contains(&width), "{row}");
    }
}

/// A stand-in `lmp` for the bench tests below. It reads the steps and the data file from the
/// input the peer script writes, and logs, as LAMMPS does, a loop time of 1 µs per atom-step
/// on one process and 1/(0.8 n) of that on n (`STUB_NP`, which only the stub `mpirun` sets):
/// a parallel efficiency of exactly 0.8. The r-th run on a count (r = 0, 1, ...) is 1 + r/4
/// times faster, so that only runs paired within their repeat give 0.8. It fails on
/// `STUB_FAIL_NP` processes.
const STUB_LMP: &str = r#"#!/usr/bin/env bash
set -eu
while [ $# -gt 0 ]; do
    case $1 in -in) in=$2; shift 2 ;; -log) log=$2; shift 2 ;; *) shift ;; esac
done
procs=${STUB_NP:-1}
if [ "$procs" = "${STUB_FAIL_NP:-0}" ]; then
    echo "ERROR: stub lmp: no run on $procs processes" > "$log"
    exit 1
fi
steps=$(awk '$1 == "run" { s = $2 } END { print s }' "$in")
data=$(awk '$1 == "read_data" { print $2 }' "$in")
atoms=$(awk '$2 == "atoms" { print $1; exit }' "$data")
count="$STUB_DIR/runs_on_$procs"
r=$(cat "$count" 2>/dev/null || echo 0)
echo $((r + 1)) > "$count"
t=$(awk -v n="$atoms" -v s="$steps" -v p="$procs" -v r="$r" \
    'BEGIN { f = ((p == 1) ? 1 : 0.8 * p) * (1 + r / 4); printf "%.12g", n * s * 1e-6 / f }')
{
    echo "Step Atoms KinEng v_mtot"
    echo "0 $atoms 0 2.5"
    echo "Loop time of $t on $procs procs for $steps steps with $atoms atoms"
    echo "99.0% CPU use with $procs MPI tasks x 1 OpenMP threads"
} > "$log"
"#;

/// A stand-in `mpirun`: passes `-np N` on as `STUB_NP` and runs the command after it.
const STUB_MPIRUN: &str = r#"#!/usr/bin/env bash
while [ $# -gt 0 ] && [ "$1" != -np ]; do shift; done
export STUB_NP=$2
shift 2
exec "$@"
"#;

/// `faultmargin bench dem --json` (L = 72 d, 1 and 2 threads, 100 steps, `repeats` repeats)
/// with the stub `lmp` and `mpirun` first on the PATH and `env` set: the rows, and stderr.
fn bench_with_stub_peer(repeats: &str, env: &[(&str, &str)]) -> (Vec<serde_json::Value>, String) {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!(
        "faultmargin-stub-peer-{}-{repeats}-{}",
        std::process::id(),
        env.len()
    ));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).expect("a temp folder");
    for (name, text) in [("lmp", STUB_LMP), ("mpirun", STUB_MPIRUN)] {
        let path = dir.join(name);
        std::fs::write(&path, text).expect("stub written");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    }
    let path = format!(
        "{}:{}",
        dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut args = BENCH_ARGS.to_vec();
    let at = args
        .iter()
        .position(|&a| a == "--repeats")
        .expect("repeats")
        + 1;
    args[at] = repeats;
    let _cache = BENCH_CACHE.lock().unwrap_or_else(|e| e.into_inner());
    let out = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(&args)
        .env("PATH", path)
        .env("STUB_DIR", &dir)
        .envs(env.iter().copied())
        .output()
        .expect("binary runs");
    std::fs::remove_dir_all(&dir).ok();
    let rows = json_rows(&out);
    (rows, String::from_utf8_lossy(&out.stderr).into_owned())
}

/// The row of `engine` on `threads` threads or processes, if any.
fn bench_row<'a>(
    rows: &'a [serde_json::Value],
    engine: &str,
    threads: u64,
) -> Option<&'a serde_json::Value> {
    rows.iter()
        .find(|r| r["engine"] == engine && r["threads"] == threads)
}

/// `row[key]` as a number.
fn num(row: &serde_json::Value, key: &str) -> f64 {
    row[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no {key} in {row}"))
}

/// The slowest and fastest repeat's rate of a row.
fn rate_range(row: &serde_json::Value) -> (f64, f64) {
    (
        num(row, "particle_steps_per_s_min"),
        num(row, "particle_steps_per_s_max"),
    )
}

/// `row[key]` within the peer script's six printed digits of `want`.
fn check(row: &serde_json::Value, key: &str, want: f64) {
    let got = num(row, key);
    assert!(
        (got - want).abs() <= 1e-5 * want.abs(),
        "{key} {got} ≠ {want}: {row}"
    );
}

#[test]
fn bench_dem_times_the_lammps_peer_on_one_and_on_n_processes() {
    let (rows, stderr) = bench_with_stub_peer("4", &[]);
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let row = |engine: &str, threads: u64| {
        bench_row(&rows, engine, threads)
            .unwrap_or_else(|| panic!("no {engine} row on {threads}: {rows:?}"))
    };
    // One process: 1e6 particle-steps/s × (1, 1.25, 1.5, 1.75) over the four repeats.
    let l1 = row("lammps", 1);
    check(l1, "particle_steps_per_s", 1.375e6);
    check(l1, "particle_steps_per_s_min", 1e6);
    check(l1, "particle_steps_per_s_max", 1.75e6);
    assert!(l1["parallel_efficiency"].is_null(), "{l1}");
    let fm1 = row("faultmargin", 1);
    let (lo, hi) = rate_range(fm1);
    let ratio = num(fm1, "ratio_to_lammps_per_core");
    assert!(lo / 1.75e6 <= ratio && ratio <= hi / 1e6, "{fm1}");
    check(fm1, "ratio_to_lammps_same_count", ratio);
    if cores < 2 {
        // Two processes would share a core: no LAMMPS row on two, and the reason said.
        assert!(bench_row(&rows, "lammps", 2).is_none(), "{rows:?}");
        assert!(stderr.contains("not run on 2 processes"), "{stderr}");
        return;
    }
    let l2 = row("lammps", 2);
    check(l2, "particle_steps_per_s", 2.2e6);
    check(l2, "particle_steps_per_s_per_core", 1.1e6);
    // 0.8 in every repeat: paired any other way (the last repeat's two-process run with the
    // first's one-process run, ...) the median moves off it.
    check(l2, "parallel_efficiency", 0.8);
    // "% CPU use" is per process: two processes at 99 % use 1.98 CPU-s per second.
    check(l2, "cpu_utilisation", 1.98);
    check(l2, "particle_steps_per_cpu_s", 2.2e6 / 1.98);
    let fm2 = row("faultmargin", 2);
    let (lo, hi) = rate_range(fm2);
    let same = num(fm2, "ratio_to_lammps_same_count");
    assert!(lo / 2.8e6 <= same && same <= hi / 1.6e6, "{fm2}");
    let per_core = num(fm2, "ratio_to_lammps_per_core");
    assert!(
        lo / 2.0 / 1.75e6 <= per_core && per_core <= hi / 2.0 / 1e6,
        "{fm2}"
    );
}

#[test]
fn bench_dem_keeps_the_one_process_peer_when_the_two_process_run_fails() {
    if std::thread::available_parallelism().map_or(1, |c| c.get()) < 2 {
        return;
    }
    let (rows, stderr) = bench_with_stub_peer("2", &[("STUB_FAIL_NP", "2")]);
    assert!(bench_row(&rows, "lammps", 1).is_some(), "{rows:?}");
    assert!(bench_row(&rows, "lammps", 2).is_none(), "{rows:?}");
    let fm2 = bench_row(&rows, "faultmargin", 2).expect("a two-thread row");
    assert!(fm2["ratio_to_lammps_per_core"].as_f64().is_some(), "{fm2}");
    assert!(fm2["ratio_to_lammps_same_count"].is_null(), "{fm2}");
    assert!(
        stderr.contains("LAMMPS: L72d on 2 process(es)") && stderr.contains("no run on 2"),
        "{stderr}"
    );
}

/// The rows of one committed coupled-run file (`tests/data/`), as the binary wrote them.
fn docs_rows(name: &str) -> Vec<serde_json::Value> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("data")
        .join(name);
    std::fs::read_to_string(path)
        .expect("committed run file")
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON row"))
        .collect()
}

#[test]
fn calibrate_gives_the_p_c_range_the_rows_imply() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/coupled_L72_c1_seed2.jsonl"
    );
    let dir = std::env::temp_dir().join(format!("faultmargin-cal-{}", std::process::id()));
    let out = faultmargin(&[
        "calibrate",
        "--scene",
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml"),
        file,
        "--json",
        "--svg",
        dir.to_str().unwrap(),
    ]);
    let groups = json_rows(&out);
    assert_eq!(groups.len(), 1, "one packing, one compression");
    let g = &groups[0];
    // From the rows by another route than the binary's: each run's own eq:pfail lag at Kβ = 1
    // is 2g, so the band's ends are P − 21 g (Kβ = 0.05) and P − 2 g (Kβ = 1).
    let rows = docs_rows("coupled_L72_c1_seed2.jsonl");
    let wet: Vec<&serde_json::Value> = rows
        .iter()
        .filter(|r| r["drained"] == false && r["failed"] == true)
        .collect();
    assert_eq!(wet.len(), 4);
    let g_of = |r: &serde_json::Value| {
        0.5 * (r["eq_pfail_kbeta_1_pa"].as_f64().unwrap() - r["p_c_pa"].as_f64().unwrap())
    };
    let p_of = |r: &serde_json::Value| r["p_fail_ramp_pa"].as_f64().unwrap();
    let lo = wet
        .iter()
        .map(|r| p_of(r) - 21.0 * g_of(r))
        .fold(f64::NEG_INFINITY, f64::max);
    let hi = wet
        .iter()
        .map(|r| p_of(r) - 2.0 * g_of(r))
        .fold(f64::INFINITY, f64::min);
    let range = &g["p_c_range_pa"];
    assert!(
        (range[0].as_f64().unwrap() - lo).abs() < 1e-9 * lo,
        "{range} vs {lo}"
    );
    assert!(
        (range[1].as_f64().unwrap() - hi).abs() < 1e-9 * hi,
        "{range} vs {hi}"
    );
    assert_eq!(g["consistent"], lo <= hi);
    // μ = τ/(σn − P_c) at each end, with the scene's σn = 100 kPa and τ = 22 kPa.
    let mu_lo = g["friction_range"][0].as_f64().unwrap();
    assert!((mu_lo - 2.2e4 / (1e5 - lo)).abs() < 1e-12);
    // The drained ramp of the same packing and compression is shown as the measured P_c.
    let ramp = rows
        .iter()
        .find(|r| r["drained"] == true && r["protocol"] == "ramp")
        .expect("a drained ramp row");
    assert_eq!(g["drained"][0]["kind"], "ramp");
    assert_eq!(g["drained"][0]["p_c_pa"], ramp["p_fail_pa"]);
    let svg =
        std::fs::read_to_string(dir.join("fig_effective_seed2_c1_alpha0.596.svg")).expect("svg");
    assert!(svg.starts_with("<svg") && svg.contains("polyline"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrate_names_the_bad_row_the_wrong_scene_and_the_missing_rates() {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml");
    let rows = docs_rows("coupled_L72_c1_seed2.jsonl");
    let dir = std::env::temp_dir().join(format!("faultmargin-calbad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, lines: &[String]| {
        let p = dir.join(name);
        std::fs::write(&p, lines.join("\n")).unwrap();
        p.to_str().unwrap().to_string()
    };
    // A refused run: exit 2 and a message naming what is wrong.
    let refused = |args: &[&str], names: &str| {
        let out = faultmargin(args);
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(names), "{args:?}: {stderr}");
    };

    let garbage = write(
        "garbage.jsonl",
        &[rows[0].to_string(), "{\"p_fail_pa\": 1".into()],
    );
    refused(
        &["calibrate", "--scene", scene, &garbage],
        "garbage.jsonl, line 2",
    );

    // The rows were run with τ = 22 kPa; a scene with another τ has another P_c.
    let all = write(
        "all.jsonl",
        &rows.iter().map(|r| r.to_string()).collect::<Vec<_>>(),
    );
    refused(
        &[
            "calibrate",
            "--scene",
            scene,
            "--set",
            "fault.shear_stress_pa=2.5e4",
            &all,
        ],
        "P_c = σn − τ/μ",
    );

    let one_rate = write("one.jsonl", &[rows[0].to_string()]);
    refused(
        &["calibrate", "--scene", scene, &one_rate],
        "two or more rates",
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The subcommand names a `--help` lists (clap's "Commands:" block), without `help`.
fn subcommands(path: &[&str]) -> Vec<String> {
    let mut args = path.to_vec();
    args.push("--help");
    let out = faultmargin(&args);
    assert_eq!(out.status.code(), Some(0), "{args:?}");
    cli_support::listed_subcommands(&String::from_utf8_lossy(&out.stdout))
}

#[test]
fn every_subcommand_has_help_and_the_top_help_states_the_exit_codes() {
    let top = faultmargin(&["--help"]);
    let text = String::from_utf8_lossy(&top.stdout);
    for needle in [
        "Exit codes:",
        "0  success",
        "1  runtime failure",
        "2  bad usage",
    ] {
        assert!(text.contains(needle), "--help lacks {needle:?}: {text}");
    }
    let names = subcommands(&[]);
    for expected in [
        "pfail", "profile", "forecast", "plan", "scene", "replay", "bench",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} not in {names:?}"
        );
    }
    assert_eq!(names.iter().any(|n| n == "node"), cfg!(feature = "ros"));
    // Building each subcommand's parser runs clap's consistency checks on it.
    for name in &names {
        for sub in subcommands(&[name]) {
            assert_eq!(
                faultmargin(&[name, &sub, "--help"]).status.code(),
                Some(0),
                "{name} {sub} --help"
            );
        }
    }
}

#[test]
fn exit_codes_are_0_on_success_1_on_a_runtime_failure_and_2_on_bad_usage_or_input() {
    let code = |args: &[&str]| {
        let out = faultmargin(args);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        (out.status.code(), err)
    };
    assert_eq!(code(&["pfail", "--model", "closed-form"]).0, Some(0));
    // Usage: clap's own errors.
    for args in [
        vec!["no-such-subcommand"],
        vec!["pfail", "--no-such-flag"],
        vec!["profile"],
    ] {
        assert_eq!(code(&args).0, Some(2), "{args:?}");
    }
    // Input: parsed, then refused by the library.
    assert_eq!(code(&["scene", "--set", "fault.friction=abc"]).0, Some(2));
    // Run time: the input is well formed, the model cannot answer (the ramp has not started at
    // a boundary pressure below P0), and an audit log that is not one fails verification.
    let (c, err) = code(&["profile", "--boundary-pressure", "0"]);
    assert_eq!(c, Some(1), "{err}");
    assert!(err.contains("below the initial pressure"), "{err}");
    let not_a_log = std::env::temp_dir().join(format!("fm-not-a-log-{}.mcap", std::process::id()));
    std::fs::write(&not_a_log, b"not an MCAP file").unwrap();
    let (c, err) = code(&["audit", "verify", not_a_log.to_str().unwrap()]);
    let _ = std::fs::remove_file(&not_a_log);
    assert_eq!(c, Some(1), "{err}");
    assert!(err.contains("not an MCAP file"), "{err}");
}

#[test]
fn negative_numbers_reach_the_library_as_values() {
    // Each value is parsed, not taken for a flag (clap alone would say "unexpected argument
    // '-5'"); the library's own check then answers.
    // A negative margin is a study of the edge: planned, with a warning, to that margin.
    for (value, required_pa) in [("-5", -5.0), ("-5kPa", -5000.0)] {
        let args = [
            "plan",
            "--target",
            "0.25sn",
            "--min-margin",
            value,
            "--json",
        ];
        let out = faultmargin(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
        assert!(err.contains("--min-margin is negative"), "{args:?}: {err}");
        let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            plan["required_margin_pa"].as_f64(),
            Some(required_pa),
            "{plan}"
        );
    }
    let out = faultmargin(&["forecast", "--horizon-s", "-5"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("horizon_s = -5"), "{err}");
    // A negative pressure with a unit reaches the model, which says the ramp has not started.
    let out = faultmargin(&["profile", "--boundary-pressure", "-0.1sn"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("-10000 Pa is below the initial pressure"),
        "{err}"
    );
}

#[test]
fn replay_takes_the_built_in_scene_and_set_overrides() {
    let dir = std::env::temp_dir().join(format!("fm-cli-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let source = path("source.mcap");
    // A log of synthetic samples on the built-in scene; its last line names the last decision.
    let out = faultmargin(&[
        "audit",
        "crash-writer",
        &source,
        "--samples",
        "120",
        "--no-fsync",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let written = stdout
        .lines()
        .last()
        .and_then(|l| l.split_whitespace().last());
    // The last decision's digest of a verified replay with these overrides.
    let replay = |name: &str, sets: &[&str]| {
        let log = path(name);
        let mut args = vec!["replay", source.as_str(), "--out", log.as_str()];
        for s in sets {
            args.extend(["--set", s]);
        }
        let out = faultmargin(&args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        json(&["audit", "verify", &log, "--json"])["last_decision_sha256"].clone()
    };
    // No --scene: the built-in scene and the default settings give the writer's decisions.
    let plain = replay("plain.mcap", &[]);
    assert_eq!(plain.as_str(), written, "{stdout}");
    assert_ne!(replay("horizon.mcap", &["advisor.horizon_s=300"]), plain);
    assert_ne!(replay("friction.mcap", &["fault.friction=0.5"]), plain);
    // A bad advisor key or value is bad input, named.
    for (set, needle) in [
        ("advisor.horizn_s=3", "horizn_s"),
        ("advisor.horizon_s=-3", "horizon_s = -3"),
    ] {
        let out = faultmargin(&["replay", &source, "--out", &path("x.mcap"), "--set", set]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{set}: {err}");
        assert!(err.contains(needle), "{set}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_spike_in_a_cli_history_is_dropped_with_a_warning() {
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/history_staircase.csv"
    ))
    .unwrap();
    // Two glitches after the row at t = 0.2 s: 1 MPa (outside the scene's plausible band) and,
    // inside the band, 50 kPa above the staircase (a jump beyond what the pump can do).
    let spiked = shipped.replacen("0.2,21000\n", "0.2,21000\n0.25,1000000\n0.27,71000\n", 1);
    assert_ne!(
        spiked, shipped,
        "the sample file has the row the spike follows"
    );
    let dir = std::env::temp_dir().join(format!("fm-cli-spike-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (clean, dirty) = (dir.join("clean.csv"), dir.join("spiked.csv"));
    std::fs::write(&clean, &shipped).unwrap();
    std::fs::write(&dirty, &spiked).unwrap();
    let run = |p: &std::path::Path| {
        faultmargin(&["forecast", "--history", p.to_str().unwrap(), "--json"])
    };
    let (a, b) = (run(&clean), run(&dirty));
    let _ = std::fs::remove_dir_all(&dir);
    assert!(a.status.success() && b.status.success());
    let err = String::from_utf8_lossy(&b.stderr);
    assert!(
        err.contains("t = 0.25 s") && err.contains("plausible band"),
        "{err}"
    );
    assert!(
        err.contains("t = 0.27 s") && err.contains("beyond what the pump"),
        "{err}"
    );
    assert!(!String::from_utf8_lossy(&a.stderr).contains("sample dropped"));
    // The forecast from the spiked file is the forecast from the clean one.
    let (fa, fb): (serde_json::Value, serde_json::Value) = (
        serde_json::from_slice(&a.stdout).unwrap(),
        serde_json::from_slice(&b.stdout).unwrap(),
    );
    assert_eq!(fa["margin_pa"], fb["margin_pa"]);
    assert_eq!(fa["t_fail_s"], fb["t_fail_s"]);
}
