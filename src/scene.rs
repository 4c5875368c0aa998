//! The scene: fault, fluid, packing, grains and injection protocol, read from TOML, overridden
//! with `--set KEY=VALUE`, validated, and resolved into the SI quantities the models use.
//!
//! Everything downstream takes a [`Scene`], which is only built through [`Scene::from_toml_str`]
//! (or [`Scene::builtin_default`]) and so is always valid: finite, in range, not already failed.
//! Pressures in a scene are *excess* pore pressures above the hydrostatic reference
//! `fluid.reference_pressure_pa`; sensors report absolute pressure and are converted with
//! [`Scene::excess_from_absolute_pa`].

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The built-in default scene: the paper's L = 384 d layer (`configs/paper_L384.toml`).
pub const DEFAULT_SCENE_TOML: &str = include_str!("../configs/paper_L384.toml");

/// A scene that could not be read or is not physical.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("cannot read scene file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("scene {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("--set `{0}`: expected KEY=VALUE, e.g. --set fault.friction=0.28")]
    BadOverride(String),
    #[error("--set {key}: `{segment}` is a value, not a section, so `{key}` cannot be set")]
    OverrideThroughValue { key: String, segment: String },
    #[error("{field} = {}: {allowed}", readable(*.value))]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    #[error("{0}")]
    Inconsistent(String),
    #[error(
        "the fault has already failed: τ = {shear_stress_pa} Pa ≥ μ σn = {strength_pa} Pa \
         (fault.shear_stress_pa ≥ fault.friction × fault.normal_stress_pa); lower \
         fault.shear_stress_pa or raise fault.friction"
    )]
    AlreadyFailed {
        shear_stress_pa: f64,
        strength_pa: f64,
    },
    #[error(
        "the fault fails before injection starts: injection.initial_pressure_pa = {p0_pa} Pa ≥ \
         the Mohr–Coulomb threshold P_c = σn − τ/μ = {p_c_pa} Pa; lower the initial pressure or \
         the shear stress"
    )]
    FailsAtInitialPressure { p0_pa: f64, p_c_pa: f64 },
}

impl SceneError {
    /// Every scene error is in what the user gave: the file, a `--set`, a value.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// A number as an operator reads it: plain in the everyday range, in exponent form beyond (a
/// value of 10³⁰⁰ printed in full is a screen of zeros).
fn readable(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e7).contains(&v.abs()) {
        v.to_string()
    } else {
        format!("{v:e}")
    }
}

/// `[fault]`: geometry and stress state of the gouge layer.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FaultSection {
    /// Layer length L along the fault, between the two injection boundaries (m). Paper: 72–384 d.
    pub length_m: f64,
    /// Layer thickness h between the walls (m). Not given in the paper; used by the DEM only.
    pub thickness_m: f64,
    /// Applied normal stress σn (Pa). Paper Table 1: 0.1 MPa.
    pub normal_stress_pa: f64,
    /// Applied shear stress τ (Pa). Paper Table 1: 0.20–0.25 σn.
    pub shear_stress_pa: f64,
    /// Macroscopic friction coefficient μ (–) of the Mohr–Coulomb threshold (`eq:MC`).
    pub friction: f64,
}

/// `[fluid]`: pore fluid and hydraulic diffusivity α.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FluidSection {
    /// Hydraulic diffusivity α (m²/s), given directly. Paper Table 1: α = 0.5 d²/t0.
    pub diffusivity_m2_s: Option<f64>,
    /// Mean permeability κ (m²). Paper Table 1: 1e-11 m².
    pub permeability_m2: Option<f64>,
    /// Dynamic viscosity η (Pa·s). Paper Table 1: 1e-3 Pa·s.
    pub viscosity_pa_s: Option<f64>,
    /// Fluid compressibility β_f (1/Pa). Paper Table 1: 1e-7 1/Pa.
    pub compressibility_1_pa: Option<f64>,
    /// Porosity φ (–) in the storage β = β_f φ. Not in the paper's table.
    pub porosity: Option<f64>,
    /// Fluid density ρ_f (kg/m³). Paper Table 1: 1000 kg/m³. Used by the DEM–fluid surrogate.
    #[serde(default = "default_fluid_density")]
    pub density_kg_m3: f64,
    /// Hydrostatic reference pressure (Pa, absolute): sensors report absolute pressure and the
    /// models use excess pressure above this reference.
    pub reference_pressure_pa: f64,
    /// The fluid's vapour pressure (Pa, absolute). Default 2339 Pa, water at 20 °C. A pore
    /// pressure below it would cavitate: the linear model knows no such limit, so outputs that
    /// reach it are flagged as outside the model's validity.
    #[serde(default = "default_vapour_pressure_pa")]
    pub vapour_pressure_pa: f64,
    /// Which α to use when both `diffusivity_m2_s` and κ, η, β_f, φ are given: `"given"` or
    /// `"derived"` (α = κ/(η β_f φ)). Required in that case, so no choice is silent.
    pub diffusivity_source: Option<DiffusivitySource>,
    /// A heterogeneous α(x) along the fault, for the finite-difference rung (the analytic rungs
    /// assume a uniform α and refuse a scene that has this table).
    pub diffusivity_table: Option<DiffusivityTable>,
}

/// `[fluid.diffusivity_table]`: α(x), piecewise linear in x, constant beyond the ends.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DiffusivityTable {
    /// Positions along the fault (m), increasing, within [0, L].
    pub x_m: Vec<f64>,
    /// α at each position (m²/s), > 0.
    pub diffusivity_m2_s: Vec<f64>,
}

impl DiffusivityTable {
    /// α(x) (m²/s).
    pub fn at(&self, x_m: f64) -> f64 {
        let (xs, ys) = (&self.x_m, &self.diffusivity_m2_s);
        let i = xs.partition_point(|&xi| xi <= x_m);
        if i == 0 {
            ys[0]
        } else if i == xs.len() {
            ys[xs.len() - 1]
        } else {
            let w = (x_m - xs[i - 1]) / (xs[i] - xs[i - 1]);
            ys[i - 1] + w * (ys[i] - ys[i - 1])
        }
    }
}

fn default_fluid_density() -> f64 {
    1000.0
}

fn default_vapour_pressure_pa() -> f64 {
    2339.0
}

/// Where the DEM's normal contact stiffness comes from (`grains.normal_stiffness_source`).
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum StiffnessSource {
    /// `grains.normal_stiffness_pa_m` as written (the paper's k_n = 1e8, read as N/m).
    #[default]
    Given,
    /// k_n = E d (N/m), so that sqrt(m/k_n) = t0 for a mean grain.
    Derived,
}

/// Where α comes from when a scene gives both forms.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum DiffusivitySource {
    Given,
    Derived,
}

/// `[packing.table]`: μ and Kβ as functions of the dilation Δh/h (for `eq:pfail_phi`),
/// piecewise linear in the dilation, constant beyond the ends.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PackingTable {
    /// Dilation Δh/h0 (–), strictly increasing.
    pub dilation: Vec<f64>,
    /// Macroscopic friction μ at each dilation (–).
    pub friction: Vec<f64>,
    /// Kβ at each dilation (–).
    pub k_beta: Vec<f64>,
}

/// `[packing.dilation_law]`: Δh/h0 = coefficient × (ΔP^b/σn)^exponent (paper `fig:dilation` B).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DilationLaw {
    /// Prefactor (–); fitted from simulations (not given in the paper).
    pub coefficient: f64,
    /// Exponent (–); the paper reports ≈ 3/2.
    #[serde(default = "default_dilation_exponent")]
    pub exponent: f64,
}

fn default_dilation_exponent() -> f64 {
    1.5
}

/// `[packing]`: the effective rigidity of the grain packing.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PackingSection {
    /// Kβ (–): effective packing modulus K (`eq:Kdot`) times storage β. Paper: 0.05–1.
    pub k_beta: f64,
    pub table: Option<PackingTable>,
    pub dilation_law: Option<DilationLaw>,
}

/// The injection protocol's shape.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ProtocolKind {
    /// Steps of `step_pa` every `hold_s`, the first at t = 0 (the paper's protocol).
    Staircase,
    /// A constant-rate ramp, the paper's analytic proxy.
    Ramp,
}

/// How the dilative sink `ḣ/(βh)` acts under a staircase (see `model::staircase`).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum StaircaseSink {
    /// The sink runs at the mean rate ΔP/(t_h Kβ) throughout: the layer thickness grows
    /// linearly in time (paper `fig:dilation` A) and no transient pressure drop occurs.
    Uniform,
    /// `K ḣ/h = Ṗ^b` taken literally: each step dilates the layer at once, dropping the
    /// interior pressure by ΔP/(Kβ) in an instant.
    Impulsive,
}

/// `[injection]`: the boundary pressure protocol, as excess pressures.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InjectionSection {
    /// Equilibrated boundary (and layer) pressure before injection, P^b_0 (Pa). Paper: 0.2 σn.
    pub initial_pressure_pa: f64,
    /// Pressure step ΔP (Pa). Paper: 0.01 σn.
    pub step_pa: f64,
    /// Mean rate ΔP/t_h (Pa/s). Paper: 20–200 kPa/min. Give this or `hold_s`.
    pub rate_pa_s: Option<f64>,
    /// Hold time t_h of each step (s). Give this or `rate_pa_s`.
    pub hold_s: Option<f64>,
    #[serde(default = "default_protocol")]
    pub protocol: ProtocolKind,
    #[serde(default = "default_sink")]
    pub staircase_sink: StaircaseSink,
    /// Refused when given: a history or schedule CSV names its pressure's kind in its header
    /// and ROS samples (`sensor_msgs/msg/FluidPressure`) are absolute, so a scene-wide switch
    /// would only be a second, silent answer to the same question.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured_pressure: Option<MeasuredPressure>,
    /// Width (s) of the trailing moving average of P^b that drives the dilative sink
    /// Ṡ/(Kβ) under a measured history (measured Ṗ^b is noisy). Default: `hold_s` for the
    /// uniform sink (a staircase then gives exactly its mean-rate sink), 0 for the impulsive one.
    pub sink_smoothing_s: Option<f64>,
}

/// How a measured pressure series is referenced.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum MeasuredPressure {
    /// Absolute pressure (Pa), converted with `fluid.reference_pressure_pa`.
    Absolute,
    /// Excess pressure above the hydrostatic reference (Pa).
    Excess,
}

fn default_protocol() -> ProtocolKind {
    ProtocolKind::Staircase
}
fn default_sink() -> StaircaseSink {
    StaircaseSink::Uniform
}

/// `[grains]`: the DEM solid phase (paper §2.1, Table 1, Appendix B).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GrainsSection {
    /// Mean grain diameter d (m). Paper Table 1: 0.01 m.
    pub diameter_m: f64,
    /// Half-width of the diameter distribution as a fraction of d (–). Paper: ±20 %.
    pub size_spread: f64,
    /// Grain density ρ_s (kg/m³). Paper Table 1: 2640.
    pub density_kg_m3: f64,
    /// Grain Young's modulus E (Pa). Paper Table 1: 1e8 Pa.
    pub youngs_modulus_pa: f64,
    /// Grain friction coefficient μ_g (–). Paper Table 1: 0.5.
    pub friction: f64,
    /// Normal stiffness k_n (Pa·m = N/m). Paper §2.1: 1e8. Read as the force per unit overlap
    /// of one contact between two grains that carry the mass of spheres (a point-contact
    /// stiffness, N/m), *not* per metre of disk thickness: this is the reading under which the
    /// paper's θ_n = 1.35e5 1/s gives an under-damped collision (ζ ≈ 0.18, e ≈ 0.57) and
    /// k_n = 100 m/t0², θ_n = 5/t0 in the lineage code's reduced units.
    pub normal_stiffness_pa_m: f64,
    /// Which k_n the DEM uses: `"given"` (`normal_stiffness_pa_m` as written) or `"derived"`
    /// (k_n = E d: the stiffness whose collision time sqrt(m/k_n) is the paper's t0 =
    /// d sqrt(π ρ_s/(6E)); see docs/guide/physics.md for why the paper's own numbers favour
    /// it). Absent: `"given"`.
    #[serde(default)]
    pub normal_stiffness_source: StiffnessSource,
    /// k_t / k_n (–). Paper §2.1: 0.5.
    pub tangential_stiffness_ratio: f64,
    /// Normal damping θ_n (1/s). Paper §2.1: 1.35e5.
    pub normal_damping_1_s: f64,
    /// The collision time scale t0 (s). Absent: t0 = d sqrt(π ρ_s / (6 E)) (Appendix B; 3.7e-5 s
    /// for Table 1), i.e. sqrt(m/(E d)) for the sphere mass m of a mean grain. t0 is the unit of
    /// time the time step is chosen in; the actual contact duration is set by k_n.
    #[serde(default)]
    pub collision_time_s: Option<f64>,
    /// The DEM time step dt (s). Absent: `time_step_of_limit` × the damped packing stability
    /// bound where that is given, else dt = time_step_fraction × t0 × (d_min/d)^1.5.
    /// Either way it is checked against the stability limit (see `dem::stability_limit_s`).
    #[serde(default)]
    pub time_step_s: Option<f64>,
    /// dt / (t0 (d_min/d)^1.5) when `time_step_s` is absent (–). Default 0.05: the 0.1 often
    /// quoted for the lineage code is below the two-grain stability limit but measured unstable
    /// in a dense packing at k_n = 1e8 N/m (contacts chatter and the layer never settles; see
    /// `dem::packing_stability_limit_s`).
    #[serde(default = "default_time_step_fraction")]
    pub time_step_fraction: f64,
    /// dt as a fraction of the damped stability bound of a packing whose smallest grains have
    /// 6 contacts, with the scene's k_n, k_t and θ_n (`dem::packing_stability_limit_s`) (–): a
    /// time step that follows the stiffness and the damping. At k_n = E d, 0.9 of it (2.1e-6 s)
    /// settles the paper's layers; at k_n = 1e8 N/m the bound is conservative (the 1.33e-6 s
    /// of `time_step_fraction` = 0.05, 1.45 times the bound, is measured stable).
    #[serde(default)]
    pub time_step_of_limit: Option<f64>,
    /// Out-of-plane depth (m) that turns the applied stresses into wall forces,
    /// F = σ × L × depth. Absent: one mean diameter d (a monolayer of spheres).
    #[serde(default)]
    pub out_of_plane_depth_m: Option<f64>,
    /// Quarantine: a contact overlap above this fraction of the smaller radius stops the run
    /// (–). Default 0.2; the static overlap under σn is ~1e-5 d, so this only trips on a
    /// blow-up (time step, stiffness) or a placement error.
    #[serde(default = "default_max_overlap_fraction")]
    pub max_overlap_fraction: f64,
    /// Verlet-list skin as a fraction of d (–). Default 0.25. The list is rebuilt when a grain
    /// has moved more than half the skin since the last build.
    #[serde(default = "default_skin_fraction")]
    pub neighbour_skin_fraction: f64,
    /// Grain friction used while compacting a new packing (–). Default 0 (frictionless
    /// compaction gives the dense, over-consolidated layer the paper starts from); the packing
    /// is then relaxed with `friction`.
    #[serde(default)]
    pub compaction_friction: f64,
    /// Step budget of each phase of packing preparation (compaction, relaxation with friction)
    /// (–). A packing that has not settled within it is refused by the coupled runs. Absent:
    /// 150000 (enough at L = 72 d; longer layers need more).
    #[serde(default, deserialize_with = "whole_number_opt")]
    pub compaction_max_steps: Option<u64>,
    /// Seed of the packing generator (diameters and placement). Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_time_step_fraction() -> f64 {
    0.05
}
fn default_max_overlap_fraction() -> f64 {
    0.2
}
fn default_skin_fraction() -> f64 {
    0.25
}
fn default_seed() -> u64 {
    1
}

/// `[coupled]`: the coupled DEM–fluid surrogate (`faultmargin simulate`; `src/coupled/`).
/// Every key is optional; the defaults are shown in configs/paper_L72.toml.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CoupledSection {
    /// Fluid grid spacing in mean grain diameters (–). Paper §2.2: 2.
    #[serde(default = "default_grid_spacing")]
    pub grid_spacing_diameters: f64,
    /// κ_c of `eq:kozeny` (m²). Absent: chosen so that κ at the prepared packing's mean
    /// porosity equals `fluid.permeability_m2` (the scene's mean permeability).
    #[serde(default)]
    pub kozeny_prefactor_m2: Option<f64>,
    /// The fluid is solved every this many DEM steps (backward Euler, stable for any step),
    /// with the grains' mean velocity over the interval and the drag held in between (–).
    #[serde(default = "default_fluid_every", deserialize_with = "whole_number")]
    pub fluid_every_steps: u64,
    /// Time-scale compression c ≥ 1 (–): t_h → t_h / c and κ → c κ (so α → c α), keeping
    /// α t_h / L² and hence `eq:pfail` unchanged; valid while the compressed hold is still much
    /// longer than the layer's mechanical relaxation. 1 = uncompressed.
    #[serde(default = "default_compression")]
    pub time_compression: f64,
    /// If given, the compression is chosen per rate as c = max(1, t_h / compressed_hold_s)
    /// (s), overriding `time_compression`.
    #[serde(default)]
    pub compressed_hold_s: Option<f64>,
    /// Time at P^b_0 with σn and τ applied before the first step (s, simulated, not
    /// compressed).
    #[serde(default = "default_equilibration")]
    pub equilibration_s: f64,
    /// Failure: the top wall has slid more than this many mean diameters since injection
    /// started (–). Not given in the paper. Default 0.05: on the L = 72 d layer the creep
    /// before the onset of sliding stays below ~0.007 d, and once sliding starts (with
    /// dilatant hardening slowing it) the wall slides ~0.03 d per pressure step.
    #[serde(default = "default_failure_slip")]
    pub failure_slip_diameters: f64,
    /// What marks failure: `"runaway"` (the paper's: the top wall leaves the quasi-static
    /// creep band and is not arrested, see `coupled::detector`) or `"slip"` (the wall has slid
    /// `failure_slip_diameters` since injection started). Default `"runaway"`.
    #[serde(default)]
    pub failure_detector: crate::coupled::detector::FailureDetector,
    /// The creep band's upper edge as an inertial number I = (v_x/h) d / sqrt(σ'n/ρ_s) (–).
    /// Default 3e-5: between the creep (I ≤ 1.5e-5) and the sliding (I ≈ 1e-4) measured on the
    /// L = 72 d layer (see `coupled::detector`).
    #[serde(default = "default_runaway_inertial_number")]
    pub runaway_inertial_number: f64,
    /// How long the wall must stay out of the creep band to be a failure, not an arrested
    /// slip event (s, simulated). Default 0.005 s.
    #[serde(default = "default_runaway_arrest")]
    pub runaway_arrest_s: f64,
    /// Keep running this long after failure (s, simulated), so that the detector sensitivity
    /// table of the run sees the later-firing settings too. Default 0: stop at failure.
    #[serde(default)]
    pub run_on_after_failure_s: f64,
    /// Stop a run that has not failed after this boundary pressure, as a fraction of σn (–).
    #[serde(default = "default_max_pressure_fraction")]
    pub max_pressure_fraction: f64,
    /// Write a time-series row every this many DEM steps (–).
    #[serde(default = "default_sample_every", deserialize_with = "whole_number")]
    pub sample_every_steps: u64,
    /// The drained limit (α → ∞): the pore pressure is held uniform at P^b, so there is no drag
    /// and the top wall carries σn − P^b. A drained run fails at the packing's uniform-pressure
    /// critical value P_c = σn − τ/μ, which calibrates the μ of the analytic rungs.
    #[serde(default)]
    pub drained: bool,
}

/// An optional [`whole_number`] (absent or null: None).
fn whole_number_opt<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
    match Option::<f64>::deserialize(d)? {
        None => Ok(None),
        Some(v) if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 1e15 => Ok(Some(v as u64)),
        Some(v) => Err(serde::de::Error::custom(format!(
            "expected a whole number ≥ 0, got {v}"
        ))),
    }
}

/// A count that may arrive as a float (`--set` turns an integer for an absent key into one).
fn whole_number<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    let v = f64::deserialize(d)?;
    if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 1e15 {
        Ok(v as u64)
    } else {
        Err(serde::de::Error::custom(format!(
            "expected a whole number ≥ 0, got {v}"
        )))
    }
}

fn default_grid_spacing() -> f64 {
    2.0
}
fn default_fluid_every() -> u64 {
    10
}
fn default_compression() -> f64 {
    1.0
}
fn default_equilibration() -> f64 {
    0.01
}
fn default_failure_slip() -> f64 {
    0.05
}
fn default_runaway_inertial_number() -> f64 {
    3e-5
}
fn default_runaway_arrest() -> f64 {
    0.005
}
fn default_max_pressure_fraction() -> f64 {
    0.9
}
fn default_sample_every() -> u64 {
    200
}

impl Default for CoupledSection {
    fn default() -> CoupledSection {
        CoupledSection {
            grid_spacing_diameters: default_grid_spacing(),
            kozeny_prefactor_m2: None,
            fluid_every_steps: default_fluid_every(),
            time_compression: default_compression(),
            compressed_hold_s: None,
            equilibration_s: default_equilibration(),
            failure_slip_diameters: default_failure_slip(),
            failure_detector: Default::default(),
            runaway_inertial_number: default_runaway_inertial_number(),
            runaway_arrest_s: default_runaway_arrest(),
            run_on_after_failure_s: 0.0,
            max_pressure_fraction: default_max_pressure_fraction(),
            sample_every_steps: default_sample_every(),
            drained: false,
        }
    }
}

/// The scene file as written.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// A short name, shown in reports.
    pub name: String,
    pub fault: FaultSection,
    pub fluid: FluidSection,
    pub packing: PackingSection,
    pub injection: InjectionSection,
    pub grains: Option<GrainsSection>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coupled: Option<CoupledSection>,
    /// A calibration of μ and Kβ on the coupled surrogate (`crate::calibration`): in the file
    /// either `calibration = "FILE"` (TOML, relative to the scene file), loaded when the scene
    /// is read, or an inline `[calibration]` table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibration::Calibration>,
}

/// A validated scene, with derived quantities resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub file: SceneFile,
    /// α (m²/s) after resolving `fluid.diffusivity_source`.
    pub diffusivity_m2_s: f64,
    /// Where α came from, for reports.
    pub diffusivity_origin: String,
    /// Mean rate ΔP/t_h (Pa/s).
    pub rate_pa_s: f64,
    /// Hold per step t_h (s).
    pub hold_s: f64,
    /// Width of the moving average driving the sink under measured histories (s).
    pub sink_smoothing_s: f64,
    /// Values outside the plausible range of a lab or field fault but not beyond it
    /// ([`PLAUSIBLE`]): accepted, to be shown to the operator.
    pub warnings: Vec<String>,
}

/// One quantity's plausible range: warned outside `warn`, refused outside `refuse`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plausible {
    pub field: &'static str,
    pub unit: &'static str,
    pub warn: (f64, f64),
    pub refuse: (f64, f64),
}

impl Plausible {
    const fn new(
        field: &'static str,
        unit: &'static str,
        warn: (f64, f64),
        refuse: (f64, f64),
    ) -> Plausible {
        Plausible {
            field,
            unit,
            warn,
            refuse,
        }
    }
}

/// Plausible physical ranges, lab to field. The warn band spans grain-scale lab cells to
/// kilometre faults, clays to open fractures, shallow to deep crust; the refusal band is orders
/// of magnitude past it (a value there is a typo or a unit slip, and would overflow the
/// derived quantities or the work of every rung).
pub const PLAUSIBLE: [Plausible; 8] = [
    Plausible::new("fault.length_m", "m", (1e-3, 1e4), (1e-9, 1e6)),
    Plausible::new("fault.thickness_m", "m", (1e-5, 1e3), (1e-12, 1e6)),
    Plausible::new("fault.normal_stress_pa", "Pa", (1e3, 1e9), (1e-3, 1e12)),
    Plausible::new("fluid.diffusivity_m2_s", "m²/s", (1e-9, 1e3), (1e-18, 1e9)),
    Plausible::new("packing.k_beta", "–", (1e-3, 1e3), (1e-9, 1e9)),
    Plausible::new("fluid.reference_pressure_pa", "Pa", (0.0, 1e9), (0.0, 1e12)),
    Plausible::new("injection.step_pa", "Pa", (1e-3, 1e8), (1e-12, 1e12)),
    Plausible::new("fluid.density_kg_m3", "kg/m³", (1.0, 1e4), (1e-6, 1e6)),
];

/// Checks `value` of `field` against [`PLAUSIBLE`]: an error beyond the refusal band, a warning
/// pushed outside the warn band.
fn plausible(
    field: &'static str,
    value: f64,
    warnings: &mut Vec<String>,
) -> Result<(), SceneError> {
    let Some(r) = PLAUSIBLE.iter().find(|r| r.field == field) else {
        return Ok(());
    };
    let (lo, hi) = r.refuse;
    check(
        field,
        value,
        |v| (lo..=hi).contains(&v),
        &format!(
            "{lo:e} – {hi:e} {} (plausible: {:e} – {:e} {})",
            r.unit, r.warn.0, r.warn.1, r.unit
        ),
    )?;
    if !(r.warn.0..=r.warn.1).contains(&value) {
        warnings.push(format!(
            "{field} = {value:e} {} is outside the plausible range {:e} – {:e} {}",
            r.unit, r.warn.0, r.warn.1, r.unit
        ));
    }
    Ok(())
}

/// One `--set KEY=VALUE` override, applied to the TOML tree before it is read.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub key: String,
    pub value: toml::Value,
}

impl std::str::FromStr for Override {
    type Err = SceneError;
    fn from_str(s: &str) -> Result<Self, SceneError> {
        let (key, raw) = s
            .split_once('=')
            .ok_or_else(|| SceneError::BadOverride(s.to_string()))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(SceneError::BadOverride(s.to_string()));
        }
        // A TOML literal if it is one (numbers, nan, inf, booleans, arrays), else a string.
        let value = toml::from_str::<toml::Table>(&format!("v = {}", raw.trim()))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.trim().to_string()));
        Ok(Override {
            key: key.to_string(),
            value,
        })
    }
}

impl Override {
    /// Sets this dotted key in a TOML table, creating the sections it names. An integer typed
    /// where a float is stored (`--set fault.length_m=4`) becomes a float, and also where nothing
    /// is stored when `float_if_absent`. `Err(segment)` names a segment that is a value, not a
    /// section. The scene and the node settings both apply `--set` through this.
    pub fn apply_to(&self, root: &mut toml::Table, float_if_absent: bool) -> Result<(), String> {
        let parts: Vec<&str> = self.key.split('.').collect();
        let Some((last, sections)) = parts.split_last() else {
            return Ok(());
        };
        let mut table = root;
        for seg in sections {
            let entry = table
                .entry(seg.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            table = entry.as_table_mut().ok_or_else(|| seg.to_string())?;
        }
        let value = match (&self.value, table.get(*last)) {
            (toml::Value::Integer(i), Some(toml::Value::Float(_))) => toml::Value::Float(*i as f64),
            (toml::Value::Integer(i), None) if float_if_absent => toml::Value::Float(*i as f64),
            (v, _) => v.clone(),
        };
        table.insert(last.to_string(), value);
        Ok(())
    }
}

fn apply_override(root: &mut toml::Table, ov: &Override) -> Result<(), SceneError> {
    ov.apply_to(root, true)
        .map_err(|segment| SceneError::OverrideThroughValue {
            key: ov.key.clone(),
            segment,
        })
}

/// Parses TOML text into a table, naming `origin` in the error.
fn parse_table(text: &str, origin: &str) -> Result<toml::Table, SceneError> {
    text.parse::<toml::Table>().map_err(|e| SceneError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })
}

fn check(
    field: &'static str,
    value: f64,
    ok: impl Fn(f64) -> bool,
    allowed: &str,
) -> Result<(), SceneError> {
    if value.is_finite() && ok(value) {
        Ok(())
    } else {
        Err(SceneError::OutOfRange {
            field,
            value,
            allowed: if value.is_finite() {
                format!("allowed: {allowed}")
            } else {
                format!("must be a finite number; allowed: {allowed}")
            },
        })
    }
}

fn positive(field: &'static str, value: f64, what: &str) -> Result<(), SceneError> {
    check(field, value, |v| v > 0.0, &format!("> 0 ({what})"))
}

impl Scene {
    /// The paper's L = 384 d scene, compiled in.
    pub fn builtin_default() -> Scene {
        Scene::from_toml_str(DEFAULT_SCENE_TOML, "built-in default (paper_L384)", &[])
            .expect("the built-in scene is valid (checked by tests)")
    }

    /// Reads a scene file, applies overrides, validates.
    ///
    /// ```no_run
    /// use faultmargin::scene::{Override, Scene};
    /// let overrides: [Override; 1] = ["fault.friction=0.3".parse()?];
    /// let scene = Scene::from_path(std::path::Path::new("configs/paper_L72.toml"), &overrides)?;
    /// println!("P_c = {:.1} Pa", scene.threshold_pa());
    /// # Ok::<(), faultmargin::scene::SceneError>(())
    /// ```
    pub fn from_path(path: &std::path::Path, overrides: &[Override]) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let base = path.parent().unwrap_or(std::path::Path::new("."));
        Scene::parse(&text, &path.display().to_string(), overrides, base)
    }

    /// Reads a scene from TOML text; `origin` names it in errors. A `calibration = "FILE"` is
    /// read relative to the working directory.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        overrides: &[Override],
    ) -> Result<Scene, SceneError> {
        Scene::parse(text, origin, overrides, std::path::Path::new("."))
    }

    fn parse(
        text: &str,
        origin: &str,
        overrides: &[Override],
        base: &std::path::Path,
    ) -> Result<Scene, SceneError> {
        let mut table = parse_table(text, origin)?;
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        if let Some(toml::Value::String(file)) = table.get("calibration") {
            let path = base.join(file);
            let text = std::fs::read_to_string(&path).map_err(|source| SceneError::Io {
                path: path.display().to_string(),
                source,
            })?;
            let calibration = parse_table(&text, &path.display().to_string())?;
            table.insert("calibration".into(), toml::Value::Table(calibration));
        }
        let file: SceneFile =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| SceneError::Parse {
                    origin: origin.to_string(),
                    message: e.to_string(),
                })?;
        Scene::validate(file)
    }

    /// Checks ranges and consistency and resolves α, the rate and the hold.
    pub fn validate(file: SceneFile) -> Result<Scene, SceneError> {
        if file.injection.measured_pressure.is_some() {
            return Err(SceneError::Inconsistent(
                "injection.measured_pressure is not read: a history or schedule CSV names the \
                 pressure's kind in its header (`time_s,absolute_pressure_pa` or \
                 `time_s,excess_pressure_pa`), and ROS samples are absolute; remove the key"
                    .into(),
            ));
        }
        let f = &file.fault;
        positive(
            "fault.length_m",
            f.length_m,
            "the layer length between injection boundaries",
        )?;
        positive("fault.thickness_m", f.thickness_m, "the layer thickness")?;
        positive(
            "fault.normal_stress_pa",
            f.normal_stress_pa,
            "compressive normal stress",
        )?;
        check(
            "fault.shear_stress_pa",
            f.shear_stress_pa,
            |v| v >= 0.0,
            "≥ 0 (a pre-stress; paper: 0.20–0.25 σn)",
        )?;
        check(
            "fault.friction",
            f.friction,
            |v| v > 0.0 && v <= 10.0,
            "0 < μ ≤ 10 (macroscopic friction; paper: 0.21–0.28)",
        )?;

        let fl = &file.fluid;
        check(
            "fluid.reference_pressure_pa",
            fl.reference_pressure_pa,
            |v| v >= 0.0,
            "≥ 0 Pa absolute (hydrostatic pressure; 101325 at a lab bench)",
        )?;
        positive("fluid.density_kg_m3", fl.density_kg_m3, "fluid density")?;
        check(
            "fluid.vapour_pressure_pa",
            fl.vapour_pressure_pa,
            |v| v >= 0.0 && v.is_finite(),
            "≥ 0 Pa absolute (water: 2339 Pa at 20 °C, 101325 Pa at 100 °C)",
        )?;
        let derived = match (
            fl.permeability_m2,
            fl.viscosity_pa_s,
            fl.compressibility_1_pa,
            fl.porosity,
        ) {
            (Some(k), Some(eta), Some(bf), Some(phi)) => {
                positive("fluid.permeability_m2", k, "permeability")?;
                positive("fluid.viscosity_pa_s", eta, "dynamic viscosity")?;
                positive("fluid.compressibility_1_pa", bf, "fluid compressibility")?;
                check("fluid.porosity", phi, |v| v > 0.0 && v < 1.0, "0 < φ < 1")?;
                Some(k / (eta * bf * phi))
            }
            // A partial set is reported below if no α is given either.
            _ => None,
        };
        let (alpha, origin) = match (fl.diffusivity_m2_s, derived, fl.diffusivity_source) {
            (Some(a), None, None | Some(DiffusivitySource::Given)) => {
                (a, "fluid.diffusivity_m2_s".to_string())
            }
            (None, Some(d), None | Some(DiffusivitySource::Derived)) => {
                (d, "κ/(η β_f φ) from fluid.permeability_m2, viscosity_pa_s, compressibility_1_pa, porosity".to_string())
            }
            (Some(a), Some(d), Some(DiffusivitySource::Given)) => (
                a,
                format!("fluid.diffusivity_m2_s (κ/(η β_f φ) would give {d:.4} m²/s)"),
            ),
            (Some(a), Some(d), Some(DiffusivitySource::Derived)) => (
                d,
                format!("κ/(η β_f φ) (fluid.diffusivity_m2_s would give {a:.4} m²/s)"),
            ),
            (Some(a), Some(d), None) => {
                return Err(SceneError::Inconsistent(format!(
                    "fluid gives both diffusivity_m2_s = {a} m²/s and κ, η, β_f, φ (α = κ/(η β_f φ) \
                     = {d:.6} m²/s): set fluid.diffusivity_source = \"given\" or \"derived\""
                )));
            }
            (None, None, _) => {
                let partial = if fl.permeability_m2.is_some()
                    || fl.viscosity_pa_s.is_some()
                    || fl.compressibility_1_pa.is_some()
                    || fl.porosity.is_some()
                {
                    " (α = κ/(η β_f φ) needs all four of permeability_m2, viscosity_pa_s, \
                     compressibility_1_pa, porosity)"
                } else {
                    ""
                };
                return Err(SceneError::Inconsistent(format!(
                    "fluid: no hydraulic diffusivity: give fluid.diffusivity_m2_s, or \
                     permeability_m2, viscosity_pa_s, compressibility_1_pa and porosity{partial}"
                )));
            }
            (None, Some(_), Some(DiffusivitySource::Given)) => {
                return Err(SceneError::Inconsistent(
                    "fluid.diffusivity_source = \"given\" but fluid.diffusivity_m2_s is missing"
                        .to_string(),
                ));
            }
            (Some(_), None, Some(DiffusivitySource::Derived)) => {
                return Err(SceneError::Inconsistent(
                    "fluid.diffusivity_source = \"derived\" needs permeability_m2, viscosity_pa_s, \
                     compressibility_1_pa and porosity"
                        .to_string(),
                ));
            }
        };
        check(
            if origin.starts_with("fluid.diffusivity_m2_s") {
                "fluid.diffusivity_m2_s"
            } else {
                "fluid.permeability_m2"
            },
            alpha,
            |v| v > 0.0,
            "α > 0 m²/s",
        )?;

        let p = &file.packing;
        check(
            "packing.k_beta",
            p.k_beta,
            |v| v > 0.0,
            "> 0 (Kβ → 0 means an infinitely soft packing: no finite failure pressure)",
        )?;
        if let Some(t) = &p.table {
            validate_table(t)?;
        }
        if let Some(law) = &p.dilation_law {
            positive(
                "packing.dilation_law.coefficient",
                law.coefficient,
                "dilation prefactor",
            )?;
            positive(
                "packing.dilation_law.exponent",
                law.exponent,
                "dilation exponent, ≈ 1.5",
            )?;
        }

        let inj = &file.injection;
        check(
            "injection.initial_pressure_pa",
            inj.initial_pressure_pa,
            |v| v >= 0.0,
            "≥ 0 Pa (excess over hydrostatic; paper: 0.2 σn)",
        )?;
        positive(
            "injection.step_pa",
            inj.step_pa,
            "the pressure step ΔP; paper: 0.01 σn",
        )?;
        let (rate, hold) = match (inj.rate_pa_s, inj.hold_s) {
            (Some(r), None) => {
                positive(
                    "injection.rate_pa_s",
                    r,
                    "mean rate ΔP/t_h; paper: 333–3333 Pa/s",
                )?;
                (r, inj.step_pa / r)
            }
            (None, Some(h)) => {
                positive("injection.hold_s", h, "hold per step")?;
                (inj.step_pa / h, h)
            }
            (Some(_), Some(_)) => {
                return Err(SceneError::Inconsistent(
                    "injection gives both rate_pa_s and hold_s; give one (rate = step_pa / hold_s)"
                        .to_string(),
                ));
            }
            (None, None) => {
                return Err(SceneError::Inconsistent(
                    "injection needs rate_pa_s or hold_s (or pass --rate)".to_string(),
                ));
            }
        };
        if !(rate.is_finite() && hold.is_finite() && rate > 0.0 && hold > 0.0) {
            return Err(SceneError::Inconsistent(format!(
                "injection.rate_pa_s = {} Pa/s with injection.step_pa = {} Pa gives a hold of {} \
                 s: out of range (both must be positive and finite)",
                readable(rate),
                readable(inj.step_pa),
                readable(hold)
            )));
        }

        let sink_smoothing_s = match (inj.sink_smoothing_s, inj.staircase_sink) {
            (Some(w), _) => {
                check(
                    "injection.sink_smoothing_s",
                    w,
                    |v| v >= 0.0,
                    "≥ 0 s (0 = no smoothing)",
                )?;
                w
            }
            (None, StaircaseSink::Uniform) => hold,
            (None, StaircaseSink::Impulsive) => 0.0,
        };
        if let Some(table) = &file.fluid.diffusivity_table {
            let (xs, ys) = (&table.x_m, &table.diffusivity_m2_s);
            if xs.is_empty() || xs.len() != ys.len() {
                return Err(SceneError::Inconsistent(format!(
                    "fluid.diffusivity_table: x_m has {} entries and diffusivity_m2_s {}; give \
                     the same number, at least one",
                    xs.len(),
                    ys.len()
                )));
            }
            for (i, (&x, &a)) in xs.iter().zip(ys).enumerate() {
                check(
                    "fluid.diffusivity_table.x_m",
                    x,
                    |v| (0.0..=f.length_m).contains(&v) && (i == 0 || v > xs[i - 1]),
                    "increasing positions within [0, fault.length_m] (m)",
                )?;
                positive(
                    "fluid.diffusivity_table.diffusivity_m2_s",
                    a,
                    "α along the fault (m²/s)",
                )?;
            }
        }

        if let Some(g) = &file.grains {
            positive("grains.diameter_m", g.diameter_m, "mean grain diameter")?;
            check(
                "grains.size_spread",
                g.size_spread,
                |v| (0.0..1.0).contains(&v),
                "0 ≤ spread < 1",
            )?;
            positive("grains.density_kg_m3", g.density_kg_m3, "grain density")?;
            positive(
                "grains.youngs_modulus_pa",
                g.youngs_modulus_pa,
                "Young's modulus",
            )?;
            check("grains.friction", g.friction, |v| v >= 0.0, "≥ 0")?;
            positive(
                "grains.normal_stiffness_pa_m",
                g.normal_stiffness_pa_m,
                "k_n",
            )?;
            check(
                "grains.tangential_stiffness_ratio",
                g.tangential_stiffness_ratio,
                |v| v >= 0.0,
                "≥ 0",
            )?;
            check(
                "grains.normal_damping_1_s",
                g.normal_damping_1_s,
                |v| v >= 0.0,
                "≥ 0",
            )?;
            if let Some(t0) = g.collision_time_s {
                positive("grains.collision_time_s", t0, "the collision time scale t0")?;
            }
            if let Some(dt) = g.time_step_s {
                positive("grains.time_step_s", dt, "the DEM time step")?;
            }
            check(
                "grains.time_step_fraction",
                g.time_step_fraction,
                |v| v > 0.0 && v <= 1.0,
                "0 < fraction ≤ 1 (dt in units of t0 (d_min/d)^1.5; paper ≈ 0.1)",
            )?;
            if let Some(of_limit) = g.time_step_of_limit {
                check(
                    "grains.time_step_of_limit",
                    of_limit,
                    |v| v > 0.0 && v <= 1.0,
                    "0 < fraction ≤ 1 of the packing's damped stability bound (0.9 settles the \
                     paper's layers at k_n = E d)",
                )?;
            }
            if let Some(depth) = g.out_of_plane_depth_m {
                positive("grains.out_of_plane_depth_m", depth, "out-of-plane depth")?;
            }
            check(
                "grains.max_overlap_fraction",
                g.max_overlap_fraction,
                |v| v > 0.0 && v <= 1.0,
                "0 < fraction ≤ 1 of the smaller radius",
            )?;
            check(
                "grains.neighbour_skin_fraction",
                g.neighbour_skin_fraction,
                |v| v > 0.0 && v <= 2.0,
                "0 < skin ≤ 2 diameters",
            )?;
            check(
                "grains.compaction_friction",
                g.compaction_friction,
                |v| v >= 0.0,
                "≥ 0",
            )?;
            if let Some(n) = g.compaction_max_steps {
                check(
                    "grains.compaction_max_steps",
                    n as f64,
                    |v| v >= 2000.0,
                    "at least 2000 steps per phase",
                )?;
            }
        }

        if let Some(c) = &file.coupled {
            check(
                "coupled.grid_spacing_diameters",
                c.grid_spacing_diameters,
                |v| (0.5..=50.0).contains(&v),
                "0.5 ≤ spacing ≤ 50 mean diameters (paper: 2)",
            )?;
            if let Some(k) = c.kozeny_prefactor_m2 {
                positive("coupled.kozeny_prefactor_m2", k, "κ_c of eq:kozeny")?;
            }
            check(
                "coupled.fluid_every_steps",
                c.fluid_every_steps as f64,
                |v| (1.0..=10_000.0).contains(&v),
                "1 ≤ steps ≤ 10000",
            )?;
            check(
                "coupled.time_compression",
                c.time_compression,
                |v| (1.0..=1e6).contains(&v),
                "1 ≤ c ≤ 1e6 (1 = uncompressed)",
            )?;
            if let Some(h) = c.compressed_hold_s {
                positive(
                    "coupled.compressed_hold_s",
                    h,
                    "the compressed hold per step",
                )?;
            }
            check(
                "coupled.equilibration_s",
                c.equilibration_s,
                |v| v >= 0.0,
                "≥ 0 s",
            )?;
            positive(
                "coupled.failure_slip_diameters",
                c.failure_slip_diameters,
                "the slip that marks failure",
            )?;
            positive(
                "coupled.runaway_inertial_number",
                c.runaway_inertial_number,
                "the creep band's edge as an inertial number (default 3e-5)",
            )?;
            check(
                "coupled.runaway_arrest_s",
                c.runaway_arrest_s,
                |v| v >= 0.0,
                "≥ 0 s (how long the wall must keep sliding to be a failure)",
            )?;
            check(
                "coupled.run_on_after_failure_s",
                c.run_on_after_failure_s,
                |v| (0.0..=10.0).contains(&v),
                "0–10 s (simulated time to keep running after failure)",
            )?;
            check(
                "coupled.max_pressure_fraction",
                c.max_pressure_fraction,
                |v| v > 0.0 && v < 1.0,
                "0 < fraction < 1 of σn",
            )?;
            check(
                "coupled.sample_every_steps",
                c.sample_every_steps as f64,
                |v| v >= 1.0,
                "≥ 1",
            )?;
        }

        // Mohr–Coulomb: the fault must stand at the applied stresses and at the initial pressure.
        let strength = f.friction * f.normal_stress_pa;
        if f.shear_stress_pa >= strength {
            return Err(SceneError::AlreadyFailed {
                shear_stress_pa: f.shear_stress_pa,
                strength_pa: strength,
            });
        }
        let p_c = f.normal_stress_pa - f.shear_stress_pa / f.friction;
        if inj.initial_pressure_pa >= p_c {
            return Err(SceneError::FailsAtInitialPressure {
                p0_pa: inj.initial_pressure_pa,
                p_c_pa: p_c,
            });
        }

        let mut warnings = Vec::new();
        for (field, value) in [
            ("fault.length_m", f.length_m),
            ("fault.thickness_m", f.thickness_m),
            ("fault.normal_stress_pa", f.normal_stress_pa),
            ("fluid.diffusivity_m2_s", alpha),
            ("packing.k_beta", file.packing.k_beta),
            ("fluid.reference_pressure_pa", fl.reference_pressure_pa),
            ("injection.step_pa", inj.step_pa),
            ("fluid.density_kg_m3", fl.density_kg_m3),
        ] {
            plausible(field, value, &mut warnings)?;
        }
        if let Some(table) = &fl.diffusivity_table {
            for &a in &table.diffusivity_m2_s {
                plausible("fluid.diffusivity_m2_s", a, &mut warnings)?;
            }
        }
        // Derived quantities every rung uses: each must be a finite number.
        let lag_pa =
            rate * (1.0 + 1.0 / file.packing.k_beta) * f.length_m * f.length_m / (8.0 * alpha);
        for (what, v) in [
            ("P_c = σn − τ/μ (Pa)", p_c),
            (
                "the diffusion time L²/α (s)",
                f.length_m * f.length_m / alpha,
            ),
            ("the steady centre lag L² Ṗ (1 + 1/Kβ)/(8α) (Pa)", lag_pa),
            ("the rate ΔP/t_h (Pa/s)", rate),
            ("the hold t_h (s)", hold),
        ] {
            if !v.is_finite() {
                return Err(SceneError::Inconsistent(format!(
                    "{what} = {v}: not a finite number; check the scene's magnitudes"
                )));
            }
        }

        if let Some(cal) = &file.calibration {
            cal.validate()
                .map_err(|e| SceneError::Inconsistent(e.to_string()))?;
        }
        Ok(Scene {
            file,
            diffusivity_m2_s: alpha,
            diffusivity_origin: origin,
            rate_pa_s: rate,
            hold_s: hold,
            sink_smoothing_s,
            warnings,
        })
    }

    /// The same scene at another mean rate (the step is kept, the hold changes).
    pub fn with_rate(&self, rate_pa_s: f64) -> Result<Scene, SceneError> {
        let mut file = self.file.clone();
        file.injection.rate_pa_s = Some(rate_pa_s);
        file.injection.hold_s = None;
        Scene::validate(file)
    }

    /// The same scene with `KEY=VALUE` overrides applied (as `--set` would).
    pub fn with_overrides(&self, overrides: &[&str]) -> Result<Scene, SceneError> {
        let overrides = overrides
            .iter()
            .map(|s| s.parse::<Override>())
            .collect::<Result<Vec<_>, _>>()?;
        let text = toml::to_string(&self.file).map_err(|e| SceneError::Parse {
            origin: self.file.name.clone(),
            message: e.to_string(),
        })?;
        Scene::from_toml_str(&text, &self.file.name, &overrides)
    }

    /// The same scene with another Kβ.
    pub fn with_k_beta(&self, k_beta: f64) -> Result<Scene, SceneError> {
        let mut file = self.file.clone();
        file.packing.k_beta = k_beta;
        Scene::validate(file)
    }

    /// Mohr–Coulomb threshold on the excess pore pressure, P_c = σn − τ/μ (Pa, `eq:MC`).
    pub fn threshold_pa(&self) -> f64 {
        let f = &self.file.fault;
        f.normal_stress_pa - f.shear_stress_pa / f.friction
    }

    /// Excess pressure (Pa) from an absolute sensor reading (Pa).
    pub fn excess_from_absolute_pa(&self, absolute_pa: f64) -> f64 {
        absolute_pa - self.file.fluid.reference_pressure_pa
    }

    pub fn length_m(&self) -> f64 {
        self.file.fault.length_m
    }
    pub fn normal_stress_pa(&self) -> f64 {
        self.file.fault.normal_stress_pa
    }
    pub fn initial_pressure_pa(&self) -> f64 {
        self.file.injection.initial_pressure_pa
    }
    pub fn k_beta(&self) -> f64 {
        self.file.packing.k_beta
    }
    pub fn step_pa(&self) -> f64 {
        self.file.injection.step_pa
    }
}

fn validate_table(t: &PackingTable) -> Result<(), SceneError> {
    let n = t.dilation.len();
    if n < 2 || t.friction.len() != n || t.k_beta.len() != n {
        return Err(SceneError::Inconsistent(format!(
            "packing.table: dilation, friction and k_beta must have the same length ≥ 2 \
             (got {}, {}, {})",
            n,
            t.friction.len(),
            t.k_beta.len()
        )));
    }
    for (i, w) in t.dilation.windows(2).enumerate() {
        if !(w[0].is_finite() && w[1].is_finite() && w[1] > w[0] && w[0] >= 0.0) {
            return Err(SceneError::Inconsistent(format!(
                "packing.table.dilation must be finite, ≥ 0 and strictly increasing (entries {i} \
                 and {}: {} then {})",
                i + 1,
                w[0],
                w[1]
            )));
        }
    }
    for &m in &t.friction {
        check(
            "packing.table.friction",
            m,
            |v| v > 0.0 && v <= 10.0,
            "0 < μ ≤ 10",
        )?;
    }
    for &k in &t.k_beta {
        check("packing.table.k_beta", k, |v| v > 0.0, "> 0")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_default_is_valid() {
        let s = Scene::builtin_default();
        assert_eq!(s.length_m(), 3.84);
        assert!(s.threshold_pa() > s.initial_pressure_pa());
    }

    #[test]
    fn overrides_parse_values() {
        let o: Override = "fault.friction=0.3".parse().unwrap();
        assert_eq!(o.value, toml::Value::Float(0.3));
        let o: Override = "injection.protocol=ramp".parse().unwrap();
        assert_eq!(o.value, toml::Value::String("ramp".into()));
        let o: Override = "fault.friction=nan".parse().unwrap();
        assert!(matches!(o.value, toml::Value::Float(v) if v.is_nan()));
        assert!("fault.friction".parse::<Override>().is_err());
        assert!("=3".parse::<Override>().is_err());
        assert!("a..b=3".parse::<Override>().is_err());
    }
}
