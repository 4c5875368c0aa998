//! Bad input and failing runs give a clear, typed error (naming grain, step and likely cause),
//! never garbage; a failing run fails with the same error on every schedule and thread count.

mod dem_common;
use dem_common::every_schedule;

use faultmargin::Error;
use faultmargin::dem::packing::Packing;
use faultmargin::dem::{
    ContactLaw, DemError, DemParams, GrainKind, Grains, Simulation, SimulationOptions, TopWall,
};
use faultmargin::scene::{Override, Scene, SceneError};

const RHO: f64 = 2640.0;
const R: f64 = 0.005;

fn law() -> ContactLaw {
    ContactLaw {
        normal_stiffness_n_m: 1e8,
        tangential_stiffness_n_m: 5e7,
        normal_damping_1_s: 1.35e5,
        friction: 0.5,
    }
}

fn scene(sets: &[&str]) -> Result<Scene, SceneError> {
    let ov: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    Scene::from_toml_str(include_str!("../configs/paper_L72.toml"), "paper_L72", &ov)
}

fn two(x1: f64, v: f64) -> Grains {
    two_of(R, x1, v)
}

fn two_of(r: f64, x1: f64, v: f64) -> Grains {
    let mut g = Grains::new();
    g.push(GrainKind::Free, 0.0, 0.0, r, RHO);
    g.push(GrainKind::Free, x1, 0.0, r, RHO);
    g.vx_m_s[0] = v;
    g.vx_m_s[1] = -v;
    g
}

#[test]
fn a_time_step_above_the_stability_limit_is_refused() {
    // The literal stiffness (k_n = 1e8 N/m) with an explicit step above its limit.
    const GIVEN: &str = "grains.normal_stiffness_source=\"given\"";
    let s = scene(&[GIVEN, "grains.time_step_s=5e-6"]).unwrap();
    let p = DemParams::from_scene(&s).unwrap();
    let packing = Packing::generate(&p, p.length_m, p.thickness_m).unwrap();
    let top = TopWall::from_stresses(1e5, 0.0, p.length_m, p.depth_m);
    let err = packing.simulation(&p, p.law, top, 0.0).unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    match &err {
        DemError::UnstableTimeStep { dt_s, limit_s, .. } => assert!(dt_s > limit_s),
        e => panic!("expected UnstableTimeStep, got {e:?}"),
    }
    assert!(msg.contains("stability limit") && msg.contains("grains.time_step_of_limit"));
    assert_eq!(Error::from(err).exit_code(), 2);
    // The default time step passes, with margin, and so does an explicit one below the limit.
    let p = DemParams::from_scene(&scene(&[]).unwrap()).unwrap();
    assert!(p.dt_s < 0.5 * p.stability_limit_s());
    let p = DemParams::from_scene(&scene(&[GIVEN]).unwrap()).unwrap();
    assert!(p.dt_s < 0.5 * p.stability_limit_s());
    let p = DemParams::from_scene(&scene(&[GIVEN, "grains.time_step_s=2.8e-6"]).unwrap()).unwrap();
    assert_eq!(p.dt_s, 2.8e-6);
    // Two of the smallest grains (d_min = 0.8 d) at k_n = 1e8 N/m: the limit is 2.844e-6 s.
    let g = two_of(0.8 * R, 0.02, 0.0);
    assert!(Simulation::new(g, p.law, None, SimulationOptions::new(2.8e-6, 1e-3)).is_ok());
    let g = two_of(0.8 * R, 0.02, 0.0);
    let err = Simulation::new(g, p.law, None, SimulationOptions::new(2.9e-6, 1e-3)).unwrap_err();
    assert!(matches!(err, DemError::UnstableTimeStep { .. }), "{err:?}");
}

#[test]
fn grains_placed_overlapping_are_named() {
    let g = two(1.5 * R, 0.0);
    let err = Simulation::new(g, law(), None, SimulationOptions::new(1e-7, 1e-3)).unwrap_err();
    println!("{err}");
    match err {
        DemError::OverlappingPlacement { a, b, fraction, .. } => {
            assert_eq!((a, b), (0, 1));
            assert!((fraction - 0.5).abs() < 1e-9);
        }
        e => panic!("expected OverlappingPlacement, got {e:?}"),
    }
}

#[test]
fn nan_input_is_refused_where_it_enters() {
    // In a grain.
    let mut g = two(0.02, 0.0);
    g.z_m[1] = f64::NAN;
    let err = Simulation::new(g, law(), None, SimulationOptions::new(1e-7, 1e-3)).unwrap_err();
    println!("{err}");
    assert!(
        matches!(
            err,
            DemError::NonFiniteInput {
                grain: 1,
                field: "z_m",
                ..
            }
        ),
        "{err:?}"
    );
    // In the contact law and the options.
    let mut l = law();
    l.friction = f64::NAN;
    let err =
        Simulation::new(two(0.02, 0.0), l, None, SimulationOptions::new(1e-7, 1e-3)).unwrap_err();
    assert!(
        matches!(
            err,
            DemError::BadParameter {
                field: "friction",
                ..
            }
        ),
        "{err:?}"
    );
    let mut o = SimulationOptions::new(1e-7, 1e-3);
    o.gravity_m_s2[1] = f64::INFINITY;
    let err = Simulation::new(two(0.02, 0.0), law(), None, o).unwrap_err();
    assert!(matches!(err, DemError::BadParameter { .. }), "{err:?}");
    // In the scene, for every DEM key.
    for key in [
        "grains.normal_stiffness_pa_m",
        "grains.time_step_s",
        "grains.collision_time_s",
        "grains.time_step_fraction",
        "grains.out_of_plane_depth_m",
        "grains.max_overlap_fraction",
        "grains.neighbour_skin_fraction",
        "grains.compaction_friction",
    ] {
        let err = scene(&[&format!("{key}=nan")]).unwrap_err();
        assert!(
            matches!(&err, SceneError::OutOfRange { field, .. } if *field == key),
            "{key}: {err:?}"
        );
    }
    // In a packing file.
    let dir = std::env::temp_dir().join(format!("faultmargin-dem-err-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.json");
    std::fs::write(&path, "{\"format\": \"faultmargin-dem-packing\"}").unwrap();
    let err = Packing::load(&path).unwrap_err();
    assert!(matches!(err, DemError::Packing { .. }), "{err:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_step_that_produces_nan_stops_the_run_naming_grain_and_step() {
    let mut sim = Simulation::new(
        two(0.0101, 0.1),
        law(),
        None,
        SimulationOptions::new(1e-7, 1e-3),
    )
    .unwrap();
    sim.run(10).unwrap();
    let i = sim.grains.index_of(1).unwrap();
    sim.grains.vz_m_s[i] = f64::NAN;
    let err = every_schedule(&sim, |s| s.step()).0.unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    assert!(
        matches!(
            err,
            DemError::NonFinite {
                step: 11,
                grain: 1,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(msg.contains("likely cause") && msg.contains("time step"));
    assert_eq!(Error::from(err).exit_code(), 1);
}

#[test]
fn a_runaway_overlap_stops_the_run_naming_the_pair() {
    // 2 × 500 m/s head-on: the overlap would reach ≈ 0.5 r.
    let sim = Simulation::new(
        two(0.0101, 500.0),
        law(),
        None,
        SimulationOptions::new(1e-8, 1e-3),
    )
    .unwrap();
    let err = every_schedule(&sim, |s| s.run(100_000)).0.unwrap_err();
    println!("{err}");
    match &err {
        DemError::RunawayOverlap {
            a,
            b,
            fraction,
            step,
            ..
        } => {
            assert_eq!((*a, *b), (0, 1));
            assert!(*fraction > 0.2 && *fraction < 0.25, "{fraction}");
            assert!(*step > 0);
        }
        e => panic!("expected RunawayOverlap, got {e:?}"),
    }
    assert_eq!(Error::from(err).exit_code(), 1);
}

#[test]
fn the_dem_needs_a_grains_section() {
    let text = include_str!("../configs/paper_L72.toml");
    let cut = &text[..text.find("[grains]").unwrap()];
    let s = Scene::from_toml_str(cut, "no grains", &[]).unwrap();
    let err = DemParams::from_scene(&s).unwrap_err();
    assert!(err.to_string().contains("[grains]"), "{err}");
}
