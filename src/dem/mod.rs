//! The DEM engine: the solid phase of the coupled DEM–fluid surrogate (paper §2.1, Appendix B).
//!
//! This module owns the grains and their dynamics, and nothing else (the fluid and the coupled
//! step live elsewhere). One file per stage, each stage's state passed explicitly:
//!
//! | part | file | what |
//! |---|---|---|
//! | state | `grains.rs` | the per-grain fields, declared once (`declare_grains!`): the structure of arrays and every view of it the step uses; kinds (free, bottom wall, top wall) |
//! | kernels | `kernel/` | contact law (`kernel/contact.rs`), contact passes (`kernel/scatter.rs`), kicks and drift (`kernel/kick.rs`), vector width |
//! | schedules | `schedule/` | how a step's work is spread over threads (serial, blocks, team, lockstep), chosen in one place ([`Schedule::select`]); the every-schedule check the tests use (`schedule/check.rs`) |
//! | neighbours | `neighbours.rs` | cell list sorted by cell, half Verlet list with skin, contact history transfer, the block partition |
//! | walls | `walls.rs` | fixed bottom wall, rigid force- or velocity-driven top wall |
//! | simulation | `integrate.rs` | velocity Verlet for translation and rotation, stage by stage; quarantine |
//! | packing | `packing.rs` | generate, compact under σn, relax, save/load (JSON), LAMMPS export |
//! | benchmark | `bench.rs` | particle-steps per second per core on 1, 2 and all cores, the LAMMPS peer |
//!
//! # Model and the readings it takes (each a scene key in `[grains]`)
//! - Grains are 2D disks that carry the **mass and moment of inertia of spheres** of the same
//!   diameter (m = ρ_s π d³/6, I = 2/5 m r²), as the lineage code does.
//! - Diameters: Gaussian with mean d and standard deviation `size_spread`·d/2, **truncated**
//!   (redrawn) outside d (1 ± `size_spread`): ±20 % is two standard deviations.
//! - k_n is **N/m per contact** (the force per unit overlap between two sphere-mass grains).
//!   `grains.normal_stiffness_source = "derived"` (the paper scenes) takes k_n = E d, whose
//!   sqrt(m/k_n) for a mean grain is the paper's t0 and whose packings have the paper's Kβ
//!   (docs/guide/physics.md); `"given"` takes `normal_stiffness_pa_m` as §2.1 writes it (1e8).
//!   With θ_n = 1.35e5 1/s a contact is overdamped at k_n = E d (ζ ≈ 1.8) and under-damped at
//!   1e8 N/m (ζ ≈ 0.18, restitution e ≈ 0.57).
//! - The time step: `time_step_s`, else `time_step_of_limit` × [`packing_stability_limit_s`]
//!   (the paper scenes: 0.9, 2.13e-6 s at k_n = E d, where the overdamped contacts' damping
//!   rate z θ_n sets the bound), else `time_step_fraction`·t0·(d_min/d)^1.5 with
//!   `t0 = d sqrt(π ρ_s / (6E))` (3.7e-5 s for Table 1; `collision_time_s` overrides it). At
//!   1e8 N/m the fraction 0.05 (1.33e-6 s, ≈ 6 steps per collision) is measured stable in a dense
//!   layer and 0.1 (0.94 of the two-grain limit) unstable (contacts chatter, the layer never
//!   settles). Every dt is checked against [`stability_limit_s`] (an error above it).
//! - Stresses become wall forces through an out-of-plane depth: F = σ L·depth, depth = d unless
//!   `out_of_plane_depth_m` says otherwise (a monolayer of spheres).
//! - Normal force on i from j: (−k_n δ + θ_n m_eff u_n) n̂ with n̂ from i to j, δ the overlap,
//!   u_n the normal relative velocity, m_eff = m_i m_j/(m_i+m_j) (wall grains count with their
//!   own mass). It is not clipped at zero (as in the paper's law and LAMMPS' default), so the
//!   restitution is exactly e = exp(−πζ/sqrt(1−ζ²)).
//! - Tangential force k_t t with t the tangential displacement accumulated since the contact
//!   formed, rotated into the current tangent plane every step (its length kept), capped at
//!   μ_g |F_n| with t reset to the cap when sliding; θ_t = 0. A contact that opens forgets t.
//! - Velocity Verlet (kick–drift–force–kick); forces use the positions at the new step and the
//!   half-step velocities (as LAMMPS' `nve/sphere` with `gran/hooke/history`).
//! - Periodic in x; a bottom wall of glued grains that does not move and a top wall of glued
//!   grains that moves as one rigid body (no rotation): force-controlled in z (σn), and in x
//!   force-controlled (τ), velocity-controlled (shear tests) or fixed (compaction).
//!
//! # Quarantine
//! A step that produces a non-finite force, torque or wall state, or an overlap above
//! `max_overlap_fraction` (default 0.2) of the smaller radius, stops the run with a
//! [`DemError`] that names the step, the grain (by its stable id) and the likely cause. Input is
//! checked before the first step: non-finite numbers, a time step above the stability limit and
//! grains placed overlapping by more than [`PLACEMENT_OVERLAP_FRACTION`] of the smaller radius.
//!
//! # Determinism
//! Results are bitwise identical for any rayon thread count and any [`Schedule`]: forces are
//! computed per contact (each contact owns its history) and added to both grains of the
//! contact at once, in phases over a partition of the grains into blocks fixed by the neighbour
//! list alone (never by the thread count), so that every grain receives its terms in one fixed
//! sequence (`neighbours::Blocks`); the only parallel reductions are "or" and "first index".
//! They are also the same for every vector width the contact and kick loops are compiled for
//! (no contraction), and for a run continued from a [`SimulationState`] (`Simulation::snapshot`,
//! `Simulation::restore`: a checkpoint keeps the pair list as it is, since its order fixes the
//! sums). Run a simulation inside `ThreadPool::install` to pick the count;
//! `tests/dem_*.rs` check every scenario on every schedule and on 1 to 4 threads
//! (`schedule::check`).

pub mod bench;
pub mod grains;
pub mod integrate;
pub mod kernel;
pub mod neighbours;
pub mod packing;
pub mod schedule;
pub mod walls;

pub use grains::{GrainKind, Grains};
pub use integrate::{Simulation, SimulationOptions, SimulationState};
pub use kernel::contact::{self, ContactLaw};
pub use schedule::Schedule;
pub use walls::{TopWall, XDrive};

use crate::scene::{Scene, StiffnessSource};
use thiserror::Error;

/// Overlaps above this fraction of the smaller radius at placement (before the first step) are
/// reported as [`DemError::OverlappingPlacement`]. An equilibrated packing under σn = 0.1 MPa
/// overlaps by ~1e-5 d at k_n = 1e8 N/m, far below (see
/// [`DemParams::placement_overlap_fraction`] for softer contacts).
pub const PLACEMENT_OVERLAP_FRACTION: f64 = 0.01;

/// What went wrong in the DEM: bad input (exit code 2) or a run that failed (exit code 1).
#[derive(Debug, Clone, Error, PartialEq)]
pub enum DemError {
    #[error(
        "DEM input: grain {grain} has a non-finite {field} = {value}; every position, velocity, \
         radius and density must be a finite number"
    )]
    NonFiniteInput {
        grain: u32,
        field: &'static str,
        value: f64,
    },
    #[error("DEM input: {field} = {value}: {allowed}")]
    BadParameter {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    #[error(
        "DEM input: grains {a} and {b} are placed overlapping by {overlap_m:.3e} m \
         ({fraction:.3} of the smaller radius; at most {limit} is allowed at placement): move \
         them apart or regenerate the packing"
    )]
    OverlappingPlacement {
        a: u32,
        b: u32,
        overlap_m: f64,
        fraction: f64,
        limit: f64,
    },
    #[error(
        "DEM input: time step dt = {dt_s:.4e} s is above the stability limit {limit_s:.4e} s \
         ({ratio:.3} of it; two of the smallest grains, m = {mass_min_kg:.4e} kg, with \
         k_n = {normal_stiffness_n_m:.3e} N/m, k_t = {tangential_stiffness_n_m:.3e} N/m, \
         θ_n = {damping_1_s:.3e} 1/s): lower grains.time_step_s, grains.time_step_of_limit or \
         grains.time_step_fraction, or the stiffness"
    )]
    UnstableTimeStep {
        dt_s: f64,
        limit_s: f64,
        ratio: f64,
        mass_min_kg: f64,
        normal_stiffness_n_m: f64,
        tangential_stiffness_n_m: f64,
        damping_1_s: f64,
    },
    #[error(
        "DEM run stopped at step {step} (t = {time_s:.6e} s): grain {grain} has a non-finite \
         {field}; likely cause: {cause}"
    )]
    NonFinite {
        step: u64,
        time_s: f64,
        grain: u32,
        field: &'static str,
        cause: String,
    },
    #[error(
        "DEM run stopped at step {step} (t = {time_s:.6e} s): grains {a} and {b} overlap by \
         {overlap_m:.3e} m = {fraction:.3} of the smaller radius (limit {limit}); likely cause: \
         {cause}"
    )]
    RunawayOverlap {
        step: u64,
        time_s: f64,
        a: u32,
        b: u32,
        overlap_m: f64,
        fraction: f64,
        limit: f64,
        cause: String,
    },
    #[error("DEM packing {path}: {message}")]
    Packing { path: String, message: String },
    #[error("DEM setup: {0}")]
    Setup(String),
}

impl DemError {
    /// True for errors in what the user gave (scene, packing, placement): exit code 2.
    pub fn is_input_error(&self) -> bool {
        !matches!(
            self,
            DemError::NonFinite { .. } | DemError::RunawayOverlap { .. }
        )
    }
}

/// Sphere mass of a grain of radius `r` (kg).
pub fn sphere_mass_kg(density_kg_m3: f64, radius_m: f64) -> f64 {
    density_kg_m3 * 4.0 / 3.0 * std::f64::consts::PI * radius_m * radius_m * radius_m
}

/// The collision time scale of Appendix B, t0 = d sqrt(π ρ_s / (6 E)) (s).
pub fn collision_time_s(diameter_m: f64, density_kg_m3: f64, youngs_modulus_pa: f64) -> f64 {
    diameter_m * (std::f64::consts::PI * density_kg_m3 / (6.0 * youngs_modulus_pa)).sqrt()
}

/// The largest stable velocity-Verlet time step (s) for two grains of the smallest mass
/// `mass_min_kg` in contact: the smaller of the normal limit (2/ω)(sqrt(1+ζ²) − ζ) with
/// ω = sqrt(k_n/m_eff), m_eff = m/2, ζ = θ_n/(2ω), and the tangential limit 2/ω_t with
/// ω_t² = k_t · 2 (1/m + r²/I) = 7 k_t/m (sphere inertia: the contact points of two rolling and
/// sliding grains). A grain with several contacts has higher frequencies still, so a dt close
/// to this limit is not safe in a dense packing: see [`packing_stability_limit_s`].
pub fn stability_limit_s(law: &ContactLaw, mass_min_kg: f64) -> f64 {
    let m_eff = 0.5 * mass_min_kg;
    let omega = (law.normal_stiffness_n_m / m_eff).sqrt();
    let zeta = law.normal_damping_1_s / (2.0 * omega);
    let normal = 2.0 / omega * ((1.0 + zeta * zeta).sqrt() - zeta);
    let tangential = if law.tangential_stiffness_n_m > 0.0 {
        2.0 / (7.0 * law.tangential_stiffness_n_m / mass_min_kg).sqrt()
    } else {
        f64::INFINITY
    };
    normal.min(tangential)
}

/// A bound on the stable time step (s) of a dense packing in which a grain of the smallest mass
/// has `coordination` contacts: Gershgorin's bounds on the highest frequency,
/// ω² ≤ z max(2 k_n, 7 k_t)/m (normal springs, and tangential springs acting on translation and
/// sphere-inertia rotation of both grains), and on the highest damping rate, z θ_n (each
/// contact's dashpot θ_n m_eff acts on both grains, m_eff = m/2 for equal masses), give the
/// damped limit dt = (2/ω)(sqrt(1+ξ²) − ξ) with ξ = z θ_n/(2ω). Both are the equal-mass forms:
/// for the smallest grain against the largest (±20 % in diameter) m_eff is 0.77 m_min and the
/// strict bound about 0.7 of this one, so the margin of a step near it is a measured one (the
/// paper scenes settle and run at 0.9 of it). Above it a packing may be unstable although every
/// two-grain collision is not. At k_n = E d the damping sets it (ξ ≈ 2.4 at z = 6: the
/// packing's fastest mode is overdamped, and explicit damping limits the step to 2.4e-6 s for
/// Table 1's grains, where the two-grain limit is 1.3e-5 s); at k_n = 1e8 N/m the stiffness does.
pub fn packing_stability_limit_s(law: &ContactLaw, mass_min_kg: f64, coordination: f64) -> f64 {
    let k = (2.0 * law.normal_stiffness_n_m).max(7.0 * law.tangential_stiffness_n_m);
    let omega = (coordination * k / mass_min_kg).sqrt();
    let xi = coordination * law.normal_damping_1_s / (2.0 * omega);
    2.0 / omega * ((1.0 + xi * xi).sqrt() - xi)
}

/// The coordination [`packing_stability_limit_s`] is taken at for a scene's time step: the
/// densest contact count a disc has in a polydisperse packing under load.
pub const PACKING_COORDINATION_FOR_TIME_STEP: f64 = 6.0;

/// Everything the DEM takes from a scene, resolved to SI.
#[derive(Debug, Clone, PartialEq)]
pub struct DemParams {
    pub law: ContactLaw,
    pub density_kg_m3: f64,
    pub mean_diameter_m: f64,
    pub size_spread: f64,
    /// t0 (s), given or from d, ρ_s, E.
    pub collision_time_s: f64,
    /// The time step (s), given or 0.1 t0 (d_min/d)^1.5.
    pub dt_s: f64,
    /// Out-of-plane depth (m) for stress ↔ force.
    pub depth_m: f64,
    pub max_overlap_fraction: f64,
    pub skin_m: f64,
    pub compaction_friction: f64,
    pub seed: u64,
    pub length_m: f64,
    pub thickness_m: f64,
    pub normal_stress_pa: f64,
    pub shear_stress_pa: f64,
}

impl DemParams {
    /// The DEM parameters of a scene; needs its `[grains]` section.
    pub fn from_scene(scene: &Scene) -> Result<DemParams, DemError> {
        let g = scene.file.grains.as_ref().ok_or_else(|| {
            DemError::Setup(format!(
                "scene {} has no [grains] section; the DEM needs one (see configs/paper_L72.toml)",
                scene.file.name
            ))
        })?;
        let t0 = g.collision_time_s.unwrap_or_else(|| {
            collision_time_s(g.diameter_m, g.density_kg_m3, g.youngs_modulus_pa)
        });
        let d_min = g.diameter_m * (1.0 - g.size_spread);
        let normal_stiffness_n_m = match g.normal_stiffness_source {
            StiffnessSource::Given => g.normal_stiffness_pa_m,
            StiffnessSource::Derived => g.youngs_modulus_pa * g.diameter_m,
        };
        let law = ContactLaw {
            normal_stiffness_n_m,
            tangential_stiffness_n_m: g.tangential_stiffness_ratio * normal_stiffness_n_m,
            normal_damping_1_s: g.normal_damping_1_s,
            friction: g.friction,
        };
        let dt = match (g.time_step_s, g.time_step_of_limit) {
            (Some(dt), _) => dt,
            (None, Some(of_limit)) => {
                of_limit
                    * packing_stability_limit_s(
                        &law,
                        sphere_mass_kg(g.density_kg_m3, 0.5 * d_min),
                        PACKING_COORDINATION_FOR_TIME_STEP,
                    )
            }
            (None, None) => g.time_step_fraction * t0 * (d_min / g.diameter_m).powf(1.5),
        };
        let f = &scene.file.fault;
        Ok(DemParams {
            law,
            density_kg_m3: g.density_kg_m3,
            mean_diameter_m: g.diameter_m,
            size_spread: g.size_spread,
            collision_time_s: t0,
            dt_s: dt,
            depth_m: g.out_of_plane_depth_m.unwrap_or(g.diameter_m),
            max_overlap_fraction: g.max_overlap_fraction,
            skin_m: g.neighbour_skin_fraction * g.diameter_m,
            compaction_friction: g.compaction_friction,
            seed: g.seed,
            length_m: f.length_m,
            thickness_m: f.thickness_m,
            normal_stress_pa: f.normal_stress_pa,
            shear_stress_pa: f.shear_stress_pa,
        })
    }

    /// Sphere mass of the smallest grain the distribution allows (kg).
    pub fn mass_min_kg(&self) -> f64 {
        sphere_mass_kg(
            self.density_kg_m3,
            0.5 * self.mean_diameter_m * (1.0 - self.size_spread),
        )
    }

    /// The placement check's limit for a packing of these grains under σn (fraction of the
    /// smaller radius): [`PLACEMENT_OVERLAP_FRACTION`], or 20 times the overlap of a contact
    /// carrying one grain's share of σn (σn d depth / k_n) where the stiffness makes that
    /// larger. A soft contact (k_n = E d) overlaps ~100 times as far under the same load as
    /// the given 1e8 N/m, and its own compacted packing must load.
    pub fn placement_overlap_fraction(&self) -> f64 {
        let share_overlap_m = self.normal_stress_pa * self.mean_diameter_m * self.depth_m
            / self.law.normal_stiffness_n_m;
        let r_min = 0.5 * self.mean_diameter_m * (1.0 - self.size_spread);
        PLACEMENT_OVERLAP_FRACTION.max(20.0 * share_overlap_m / r_min)
    }

    /// The stability limit for these grains (s), see [`stability_limit_s`].
    pub fn stability_limit_s(&self) -> f64 {
        stability_limit_s(&self.law, self.mass_min_kg())
    }
}
