//! Scene files: the shipped configs load, every validation error names the field, the value and
//! the allowed range, and overrides work on every key.

mod common;

use common::scene_with;
use faultmargin::scene::{Override, Scene, SceneError};
use std::path::Path;

#[test]
fn shipped_paper_scenes_load_with_table_values() {
    for (file, l, tau_frac) in [
        ("paper_L72", 0.72, 0.22),
        ("paper_L192", 1.92, 0.25),
        ("paper_L384", 3.84, 0.20),
    ] {
        let s = Scene::from_path(Path::new(&format!("configs/{file}.toml")), &[]).unwrap();
        let f = &s.file;
        assert_eq!(f.fault.length_m, l);
        assert_eq!(f.fault.normal_stress_pa, 1e5);
        let ratio = f.fault.shear_stress_pa / f.fault.normal_stress_pa;
        assert!((0.20..=0.25).contains(&ratio) && (ratio - tau_frac).abs() < 1e-12);
        assert_eq!(s.diffusivity_m2_s, 1.351);
        assert!(
            s.diffusivity_origin.contains("0.5000"),
            "{}",
            s.diffusivity_origin
        );
        assert_eq!(f.injection.initial_pressure_pa, 0.2 * 1e5);
        assert_eq!(f.injection.step_pa, 0.01 * 1e5);
        let g = f.grains.as_ref().unwrap();
        // t0 = d sqrt(π ρ_s / (6E)) = 3.7e-5 s (Table 1).
        let t0 = g.diameter_m
            * (std::f64::consts::PI * g.density_kg_m3 / (6.0 * g.youngs_modulus_pa)).sqrt();
        assert!((t0 - 3.7e-5).abs() < 0.05e-5);
        // α = 0.5 d²/t0 to the table's rounding.
        assert!((0.5 * g.diameter_m.powi(2) / t0 - s.diffusivity_m2_s).abs() < 0.01);
    }
}

fn error_of(key: &str, value: &str) -> String {
    scene_with(&[(key, value.to_string())])
        .unwrap_err()
        .to_string()
}

#[test]
fn range_errors_name_field_value_and_range() {
    for (key, value, must) in [
        ("fault.friction", "0.0", "0 < μ ≤ 10"),
        ("fault.friction", "-0.3", "allowed"),
        ("fault.length_m", "-1.0", "> 0"),
        ("fault.thickness_m", "0.0", "> 0"),
        ("packing.k_beta", "-0.1", "> 0"),
        ("fluid.diffusivity_m2_s", "0.0", "α > 0"),
        ("injection.step_pa", "0.0", "> 0"),
    ] {
        let msg = error_of(key, value);
        assert!(msg.contains(key), "{key}: {msg}");
        assert!(
            msg.contains(&value.trim_start_matches('-').replace(".0", "")),
            "{key}: {msg}"
        );
        assert!(msg.contains(must), "{key}: {msg}");
    }
}

#[test]
fn unknown_keys_are_rejected_with_their_name() {
    let msg = error_of("fault.frction", "0.3");
    assert!(msg.contains("frction"), "{msg}");
    let msg = error_of("bogus.key", "1");
    assert!(msg.contains("bogus"), "{msg}");
}

#[test]
fn wrong_types_are_rejected() {
    let msg = error_of("fault.friction", "\"high\"");
    assert!(msg.contains("friction") || msg.contains("float"), "{msg}");
}

#[test]
fn ambiguous_diffusivity_must_be_resolved_explicitly() {
    // Both α and κ, η, β_f, φ present without diffusivity_source: an error naming both values.
    let toml = faultmargin::scene::DEFAULT_SCENE_TOML.replace("diffusivity_source = \"given\"", "");
    let err = Scene::from_toml_str(&toml, "test", &[]).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("diffusivity_source") && msg.contains("1.351") && msg.contains("0.5"),
        "{msg}"
    );
    // Choosing "derived" gives κ/(η β_f φ) = 1e-11/(1e-3 · 1e-7 · 0.2) = 0.5 m²/s.
    let s = scene_with(&[("fluid.diffusivity_source", "\"derived\"".into())]).unwrap();
    assert!((s.diffusivity_m2_s - 0.5).abs() < 1e-12);
}

#[test]
fn rate_or_hold_but_not_both() {
    let s = scene_with(&[("injection.rate_pa_s", "1000.0".into())]).unwrap();
    assert!((s.hold_s - 1.0).abs() < 1e-15);
    let toml = faultmargin::scene::DEFAULT_SCENE_TOML
        .replace("rate_pa_s = 666.6666666666666", "hold_s = 3.0");
    let s = Scene::from_toml_str(&toml, "test", &[]).unwrap();
    assert!((s.rate_pa_s - 1000.0 / 3.0).abs() < 1e-12);
    let err = scene_with(&[("injection.hold_s", "2.0".into())]).unwrap_err();
    assert!(matches!(err, SceneError::Inconsistent(_)), "{err}");
}

#[test]
fn overrides_cannot_descend_through_values() {
    let o: Override = "fault.length_m.x=1".parse().unwrap();
    let err = Scene::from_toml_str(faultmargin::scene::DEFAULT_SCENE_TOML, "t", &[o]).unwrap_err();
    assert!(err.to_string().contains("fault.length_m"), "{err}");
}

#[test]
fn integer_overrides_of_float_fields_work() {
    let s = scene_with(&[("fault.length_m", "4".into())]).unwrap();
    assert_eq!(s.length_m(), 4.0);
}

#[test]
fn absolute_sensor_pressure_converts_with_the_reference() {
    let s = Scene::builtin_default();
    assert_eq!(s.excess_from_absolute_pa(101325.0 + 2e4), 2e4);
}
