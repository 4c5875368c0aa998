//! The binary as an operator meets it: exit codes, JSON keys, help text, SVG output.

use std::process::Command;

fn faultmargin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(args)
        .output()
        .expect("binary runs")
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

#[test]
fn bench_dem_json_gives_a_row_per_thread_count_with_paired_ratios() {
    let out = faultmargin(&[
        "bench",
        "dem",
        "--json",
        "--no-lammps",
        "--lengths-d",
        "72",
        "--threads",
        "1,2",
        "--repeats",
        "3",
        "--steps",
        "100",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON row per line"))
        .collect();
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
    // Two one-thread copies at once give the two-thread row its machine ceiling; the
    // one-thread row has none.
    assert!(rows[0]["host_ceiling"].is_null());
    let ceiling = rows[1]["host_ceiling"].as_f64().expect("a ceiling");
    let of_ceiling = rows[1]["efficiency_of_ceiling"]
        .as_f64()
        .expect("a share of it");
    assert!(ceiling > 0.0 && ceiling.is_finite(), "{ceiling}");
    assert!(of_ceiling > 0.0 && of_ceiling.is_finite(), "{of_ceiling}");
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
