//! Packing preparation: generate a loose layer between two rough walls, compact it under σn to
//! a dense, equilibrated layer, and save/load it so that runs start from the same state.
//!
//! **Generation.** Diameters are Gaussian (mean d, standard deviation `size_spread`·d/2),
//! truncated at d (1 ± `size_spread`), drawn from a SplitMix64 stream seeded by `grains.seed`.
//! Each wall is one row of such grains with centres on a line, scaled to tile the periodic
//! length exactly (rough because of the size spread). Free grains fill the area
//! L × (h − d) at an area fraction of [`TARGET_AREA_FRACTION`] (the dense layer), placed on a
//! loose triangular lattice with small random velocities; the top wall is placed just above.
//!
//! **Compaction.** The top wall pushes with σn L·depth (x fixed) while the grains have friction
//! `compaction_friction` (default 0: a dense, over-consolidated layer) and a light background
//! drag (time scale 20 t0); then the grains get their friction μ_g and the layer relaxes, still
//! with the drag, and must then stay at rest for 2000 steps without it. Each phase
//! ends when the fastest free grain and the wall move slower than [`SETTLE_SPEED_FRACTION`] of
//! sqrt(σn/ρ_s), or after a step budget; the report says which.
//!
//! **Settled** ([`CompactionReport::unsettled`]) means every criterion holds at the end: the
//! speeds above (which bound the kinetic energy), a porosity that drifts by less than
//! [`SETTLE_POROSITY_DRIFT`] over the final rest without drag, and at least
//! [`SETTLE_MIN_COORDINATION`] contacts per load-bearing grain (rattlers left out; a frictional
//! disc packing below 3 is hypostatic: it cannot carry σn and τ as a solid). The coupled runs refuse a packing that is not
//! settled (`crate::coupled::prepare_packing`).
//!
//! **File format** (JSON, `format = "faultmargin-dem-packing"`, `version = 1`): the periodic
//! length, out-of-plane depth and grain density; one array per grain quantity (`id`, `kind` =
//! `free` | `bottom_wall` | `top_wall`, `x_m`, `z_m`, `radius_m`, `vx_m_s`, `vz_m_s`,
//! `rotation_rad`, `omega_rad_s`); the top wall's velocity; and the tangential contact history
//! as `[id_a, id_b, t_m]` rows (t along t̂ = (−n_z, n_x) of the pair, n̂ from a to b). Masses are recomputed from density and radius, and floats
//! round-trip exactly, so two runs loading the same file start from the same bits.

use super::grains::{GrainKind, Grains};
use super::integrate::{Simulation, SimulationOptions};
use super::walls::{TopWall, XDrive};
use super::{DemError, DemParams};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// Area fraction of the free grains in the generated layer (L × (h − d)).
pub const TARGET_AREA_FRACTION: f64 = 0.82;
/// A compaction phase ends when every speed is below this fraction of sqrt(σn/ρ_s).
pub const SETTLE_SPEED_FRACTION: f64 = 1e-4;
/// A settled packing's porosity changes by less than this (relative) over its final rest.
pub const SETTLE_POROSITY_DRIFT: f64 = 1e-4;
/// A settled packing has at least this many contacts per load-bearing free grain (rattlers,
/// grains with fewer than two contacts, left out).
pub const SETTLE_MIN_COORDINATION: f64 = 3.0;

/// SplitMix64: a small, fast, well-mixed generator, enough for placements and diameters.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    /// A diameter: Gaussian with mean d and sd spread·d/2, truncated at d (1 ± spread).
    pub fn diameter(&mut self, mean_m: f64, spread: f64) -> f64 {
        if spread == 0.0 {
            return mean_m;
        }
        loop {
            let x = self.normal() * 0.5 * spread;
            if x.abs() <= spread {
                return mean_m * (1.0 + x);
            }
        }
    }
}

/// A prepared layer.
#[derive(Debug, Clone, PartialEq)]
pub struct Packing {
    /// Periodic length L (m).
    pub length_m: f64,
    /// Out-of-plane depth (m) for stress ↔ force.
    pub depth_m: f64,
    pub density_kg_m3: f64,
    pub grains: Grains,
    pub top_wall_velocity_m_s: [f64; 2],
    /// Tangential contact history (id a < id b, t along t̂ (m)).
    pub history: Vec<(u32, u32, f64)>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PackingFile {
    format: String,
    version: u32,
    length_m: f64,
    depth_m: f64,
    density_kg_m3: f64,
    top_wall_velocity_m_s: [f64; 2],
    id: Vec<u32>,
    kind: Vec<GrainKind>,
    x_m: Vec<f64>,
    z_m: Vec<f64>,
    radius_m: Vec<f64>,
    vx_m_s: Vec<f64>,
    vz_m_s: Vec<f64>,
    rotation_rad: Vec<f64>,
    omega_rad_s: Vec<f64>,
    history: Vec<(u32, u32, f64)>,
}

const FORMAT: &str = "faultmargin-dem-packing";

/// What compaction did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompactionReport {
    pub steps: u64,
    /// The frictionless (compaction) phase ended by the speed criterion, not its budget.
    pub compaction_settled: bool,
    /// The final relaxation with μ_g ended by the speed criterion: the layer is at rest.
    pub settled: bool,
    /// Mean z of the top-wall grains minus mean z of the bottom-wall grains (m).
    pub thickness_m: f64,
    /// 1 − solid area fraction between the wall lines (wall grains count by half).
    pub porosity: f64,
    pub mean_coordination: f64,
    pub max_speed_m_s: f64,
    /// The top wall's speed at the end (m/s).
    #[serde(default)]
    pub wall_speed_m_s: f64,
    /// The speed limit of the criterion, SETTLE_SPEED_FRACTION sqrt(σn/ρ_s) (m/s).
    #[serde(default)]
    pub speed_limit_m_s: f64,
    /// |Δφ|/φ over the final rest without drag (–); None for a packing whose report was not
    /// saved.
    #[serde(default)]
    pub porosity_drift: Option<f64>,
    /// Contacts per load-bearing free grain (rattlers left out), the criterion's measure.
    #[serde(default)]
    pub backbone_coordination: f64,
}

impl CompactionReport {
    /// Each settling criterion the packing fails, in words with its figures (empty: settled).
    pub fn unsettled(&self) -> Vec<String> {
        // The frictionless phase may end on its budget (a frictionless layer under load
        // creeps for long); what counts is the state the relaxation with friction leaves.
        let mut why = Vec::new();
        if !self.settled {
            why.push(format!(
                "the relaxation with friction ran out of its step budget (fastest grain {:.2e} \
                 m/s, wall {:.2e} m/s, limit {:.2e} m/s)",
                self.max_speed_m_s, self.wall_speed_m_s, self.speed_limit_m_s
            ));
        }
        match self.porosity_drift {
            Some(drift) if drift >= SETTLE_POROSITY_DRIFT => why.push(format!(
                "the porosity still drifts ({drift:.1e} relative over the final rest, limit \
                 {SETTLE_POROSITY_DRIFT:.0e})"
            )),
            Some(_) => {}
            None => why.push("its compaction report is missing".to_string()),
        }
        if self.backbone_coordination < SETTLE_MIN_COORDINATION {
            why.push(format!(
                "{:.2} contacts per load-bearing grain, below the {SETTLE_MIN_COORDINATION:.1} a \
                 frictional disc packing needs to stand",
                self.backbone_coordination
            ));
        }
        why
    }
}

impl Packing {
    /// Generates a loose layer of length `length_m` for a compacted thickness of about
    /// `thickness_m` (see the module doc).
    pub fn generate(p: &DemParams, length_m: f64, thickness_m: f64) -> Result<Packing, DemError> {
        let d = p.mean_diameter_m;
        if !(length_m.is_finite() && length_m >= 8.0 * d) {
            return Err(DemError::BadParameter {
                field: "fault.length_m",
                value: length_m,
                allowed: format!(
                    "the DEM layer needs at least 8 grain diameters ({} m)",
                    8.0 * d
                ),
            });
        }
        if !(thickness_m.is_finite() && thickness_m >= 3.0 * d) {
            return Err(DemError::BadParameter {
                field: "fault.thickness_m",
                value: thickness_m,
                allowed: format!(
                    "the DEM layer needs at least 3 grain diameters ({} m)",
                    3.0 * d
                ),
            });
        }
        let mut rng = Rng::new(p.seed);
        let rho = p.density_kg_m3;
        let mut grains = Grains::new();
        let wall_row = |rng: &mut Rng| -> Vec<f64> {
            let n = ((length_m / d).round() as usize).max(3);
            let ds: Vec<f64> = (0..n).map(|_| rng.diameter(d, p.size_spread)).collect();
            let scale = length_m / ds.iter().sum::<f64>();
            ds.into_iter().map(|x| x * scale).collect()
        };
        let bottom = wall_row(&mut rng);
        let top = wall_row(&mut rng);
        let mut x = 0.0;
        for &dw in &bottom {
            grains.push(GrainKind::BottomWall, x + 0.5 * dw, 0.0, 0.5 * dw, rho);
            x += dw;
        }
        // Free grains: draw until the target area is filled.
        let target = TARGET_AREA_FRACTION * length_m * (thickness_m - d);
        let mut ds = Vec::new();
        let mut area = 0.0;
        while area < target {
            let di = rng.diameter(d, p.size_spread);
            area += 0.25 * std::f64::consts::PI * di * di;
            ds.push(di);
        }
        let d_max = ds.iter().cloned().fold(d, f64::max);
        let s = 1.02 * d_max;
        let cols = ((length_m / s).floor() as usize).max(1);
        let sx = length_m / cols as f64;
        let sz = s * 0.75f64.sqrt();
        let r_wall_max = bottom.iter().chain(&top).cloned().fold(0.0, f64::max) * 0.5;
        let z1 = r_wall_max + 0.5 * s;
        let v0 = 1e-3 * (p.normal_stress_pa / rho).sqrt();
        let mut z_last = z1;
        for (k, &di) in ds.iter().enumerate() {
            let row = k / cols;
            let col = k % cols;
            let shift = if row % 2 == 1 { 0.5 * sx } else { 0.0 };
            let xi = (col as f64 * sx + 0.5 * sx + shift).rem_euclid(length_m);
            let zi = z1 + row as f64 * sz;
            z_last = zi;
            let id = grains.push(GrainKind::Free, xi, zi, 0.5 * di, rho);
            let i = id as usize;
            grains.vx_m_s[i] = v0 * rng.normal();
            grains.vz_m_s[i] = v0 * rng.normal();
        }
        let z_top = z_last + 0.5 * d_max + r_wall_max + 0.01 * d;
        let mut x = 0.0;
        for &dw in &top {
            grains.push(GrainKind::TopWall, x + 0.5 * dw, z_top, 0.5 * dw, rho);
            x += dw;
        }
        Ok(Packing {
            length_m,
            depth_m: p.depth_m,
            density_kg_m3: rho,
            grains,
            top_wall_velocity_m_s: [0.0; 2],
            history: Vec::new(),
        })
    }

    /// A simulation of this packing with the given law, top-wall drive and time step.
    pub fn simulation(
        &self,
        p: &DemParams,
        law: super::ContactLaw,
        mut top: TopWall,
        background_damping_1_s: f64,
    ) -> Result<Simulation, DemError> {
        let mut opts = SimulationOptions::new(p.dt_s, p.skin_m);
        opts.period_m = Some(self.length_m);
        opts.max_overlap_fraction = p.max_overlap_fraction;
        opts.placement_overlap_fraction = p.placement_overlap_fraction();
        opts.background_damping_1_s = background_damping_1_s;
        top.v_m_s = self.top_wall_velocity_m_s;
        if let XDrive::Fixed = top.x_drive {
            top.v_m_s[0] = 0.0;
        }
        Simulation::new_with_history(self.grains.clone(), law, Some(top), opts, &self.history)
    }

    /// A simulation of this packing under the scene's stresses: the top wall pressed by σn and
    /// pulled by τ over the layer's length and depth (force-controlled), the scene's law, no
    /// background damping. The pre-stressed state the bench times and the coupled runs start
    /// from.
    pub fn under_stress(&self, p: &DemParams) -> Result<Simulation, DemError> {
        let top = TopWall::from_stresses(
            p.normal_stress_pa,
            p.shear_stress_pa,
            self.length_m,
            self.depth_m,
        );
        self.simulation(p, p.law, top, 0.0)
    }

    /// The packing of a simulation's current state (forces are not state: they are zeroed and
    /// recomputed when a simulation starts from the packing).
    pub fn from_simulation(sim: &Simulation, depth_m: f64, density_kg_m3: f64) -> Packing {
        let mut grains = sim.grains.clone();
        for f in [&mut grains.fx_n, &mut grains.fz_n, &mut grains.torque_n_m] {
            f.iter_mut().for_each(|v| *v = 0.0);
        }
        Packing {
            length_m: sim.opts.period_m.unwrap_or(0.0),
            depth_m,
            density_kg_m3,
            grains,
            top_wall_velocity_m_s: sim.top.as_ref().map_or([0.0; 2], |w| w.v_m_s),
            history: sim.list.history(),
        }
    }

    /// Compacts under σn and relaxes with μ_g (see the module doc), at most `max_steps` steps
    /// per phase (a frictionless layer under load may creep for long; the relaxation with
    /// friction then brings it to rest).
    pub fn compact(
        &self,
        p: &DemParams,
        max_steps: u64,
    ) -> Result<(Packing, CompactionReport), DemError> {
        let load = p.normal_stress_pa * self.length_m * p.depth_m;
        let v_tol = SETTLE_SPEED_FRACTION * (p.normal_stress_pa / p.density_kg_m3).sqrt();
        let mut law = p.law;
        law.friction = p.compaction_friction;
        // Drag with a time scale of 20 t0: gentle against the collision dynamics.
        let drag = 1.0 / (20.0 * p.collision_time_s);
        let mut sim = self.simulation(p, law, TopWall::new(load, XDrive::Fixed), drag)?;
        let mut steps = 0;
        let settled1 = settle(&mut sim, max_steps, v_tol, &mut steps)?;
        sim.law.friction = p.law.friction;
        let relaxed = settle(&mut sim, max_steps, v_tol, &mut steps)?;
        // At rest the drag does nothing; check that the layer stays at rest without it.
        sim.opts.background_damping_1_s = 0.0;
        let porosity_before = Packing::from_simulation(&sim, p.depth_m, p.density_kg_m3).porosity();
        let settled2 = relaxed && settle(&mut sim, 2000, v_tol, &mut steps)?;
        let packing = Packing::from_simulation(&sim, p.depth_m, p.density_kg_m3);
        let porosity = packing.porosity();
        let report = CompactionReport {
            steps,
            compaction_settled: settled1,
            settled: settled2,
            thickness_m: packing.thickness_m(),
            porosity,
            mean_coordination: sim.mean_coordination(),
            max_speed_m_s: sim.max_free_speed_m_s(),
            wall_speed_m_s: sim
                .top
                .as_ref()
                .map_or(0.0, |w| w.v_m_s[0].hypot(w.v_m_s[1])),
            speed_limit_m_s: v_tol,
            porosity_drift: Some((porosity - porosity_before).abs() / porosity.max(1e-12)),
            backbone_coordination: sim.backbone_coordination(),
        };
        Ok((packing, report))
    }

    /// Mean z of the top-wall grains minus that of the bottom-wall grains (m).
    pub fn thickness_m(&self) -> f64 {
        let g = &self.grains;
        let mean = |k: GrainKind| {
            let (s, n) = (0..g.len())
                .filter(|&i| g.kind[i] == k)
                .fold((0.0, 0usize), |(s, n), i| (s + g.z_m[i], n + 1));
            if n == 0 { 0.0 } else { s / n as f64 }
        };
        mean(GrainKind::TopWall) - mean(GrainKind::BottomWall)
    }

    /// 1 − solid area fraction between the wall lines, wall grains counted by half.
    pub fn porosity(&self) -> f64 {
        let g = &self.grains;
        let solid: f64 = (0..g.len())
            .map(|i| {
                let a = std::f64::consts::PI * g.radius_m[i] * g.radius_m[i];
                if g.kind[i] == GrainKind::Free {
                    a
                } else {
                    0.5 * a
                }
            })
            .sum();
        1.0 - solid / (self.length_m * self.thickness_m())
    }

    /// Writes the packing as JSON (see the module doc).
    pub fn save(&self, path: &Path) -> Result<(), DemError> {
        let g = &self.grains;
        let file = PackingFile {
            format: FORMAT.to_string(),
            version: 1,
            length_m: self.length_m,
            depth_m: self.depth_m,
            density_kg_m3: self.density_kg_m3,
            top_wall_velocity_m_s: self.top_wall_velocity_m_s,
            id: g.id.clone(),
            kind: g.kind.clone(),
            x_m: g.x_m.clone(),
            z_m: g.z_m.clone(),
            radius_m: g.radius_m.clone(),
            vx_m_s: g.vx_m_s.clone(),
            vz_m_s: g.vz_m_s.clone(),
            rotation_rad: g.rotation_rad.clone(),
            omega_rad_s: g.omega_rad_s.clone(),
            history: self.history.clone(),
        };
        let err = |e: String| DemError::Packing {
            path: path.display().to_string(),
            message: e,
        };
        let text = serde_json::to_string(&file).map_err(|e| err(e.to_string()))?;
        std::fs::write(path, text).map_err(|e| err(format!("cannot write: {e}")))
    }

    /// Reads a packing written by [`Packing::save`], checking it.
    pub fn load(path: &Path) -> Result<Packing, DemError> {
        let err = |e: String| DemError::Packing {
            path: path.display().to_string(),
            message: e,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        let f: PackingFile = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        if f.format != FORMAT || f.version != 1 {
            return Err(err(format!(
                "format {:?} version {}: expected {FORMAT:?} version 1",
                f.format, f.version
            )));
        }
        let n = f.id.len();
        let lens = [
            f.kind.len(),
            f.x_m.len(),
            f.z_m.len(),
            f.radius_m.len(),
            f.vx_m_s.len(),
            f.vz_m_s.len(),
            f.rotation_rad.len(),
            f.omega_rad_s.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(err(format!(
                "the per-grain arrays have different lengths: id {n}, others {lens:?}"
            )));
        }
        for (field, v) in [
            ("length_m", f.length_m),
            ("depth_m", f.depth_m),
            ("density_kg_m3", f.density_kg_m3),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("{field} = {v}: must be a finite number > 0")));
            }
        }
        let mut g = Grains::new();
        for i in 0..n {
            g.push_with_id(
                f.id[i],
                f.kind[i],
                f.x_m[i],
                f.z_m[i],
                f.radius_m[i],
                f.density_kg_m3,
            );
            g.vx_m_s[i] = f.vx_m_s[i];
            g.vz_m_s[i] = f.vz_m_s[i];
            g.rotation_rad[i] = f.rotation_rad[i];
            g.omega_rad_s[i] = f.omega_rad_s[i];
        }
        g.validate()?;
        Ok(Packing {
            length_m: f.length_m,
            depth_m: f.depth_m,
            density_kg_m3: f.density_kg_m3,
            grains: g,
            top_wall_velocity_m_s: f.top_wall_velocity_m_s,
            history: f.history,
        })
    }

    /// Writes the packing as a LAMMPS data file (`atom_style sphere`, 2D: our z is LAMMPS' y)
    /// with atom types 1 = free, 2 = bottom wall, 3 = top wall. `density_scale` multiplies the
    /// density column, for LAMMPS builds that read it as mass per area in 2D.
    pub fn write_lammps_data(&self, path: &Path, density_scale: f64) -> Result<(), DemError> {
        let err = |e: std::io::Error| DemError::Packing {
            path: path.display().to_string(),
            message: format!("cannot write: {e}"),
        };
        let g = &self.grains;
        let (zmin, zmax) = g
            .z_m
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &z| {
                (a.min(z), b.max(z))
            });
        let rmax = g.radius_m.iter().cloned().fold(0.0, f64::max);
        let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(err)?);
        let mut text = format!(
            "LAMMPS data file: faultmargin packing (2D, periodic in x; z is y here)\n\n{} atoms\n3 atom types\n\n\
             0 {:.17e} xlo xhi\n{:.17e} {:.17e} ylo yhi\n{:.17e} {:.17e} zlo zhi\n\nAtoms # sphere\n\n",
            g.len(),
            self.length_m,
            zmin - 2.0 * rmax,
            zmax + 2.0 * rmax,
            -rmax,
            rmax
        );
        for i in 0..g.len() {
            let t = match g.kind[i] {
                GrainKind::Free => 1,
                GrainKind::BottomWall => 2,
                GrainKind::TopWall => 3,
            };
            text.push_str(&format!(
                "{} {} {:.17e} {:.17e} {:.17e} {:.17e} 0\n",
                i + 1,
                t,
                2.0 * g.radius_m[i],
                self.density_kg_m3 * density_scale,
                g.x_m[i],
                g.z_m[i]
            ));
        }
        text.push_str("\nVelocities\n\n");
        for i in 0..g.len() {
            text.push_str(&format!(
                "{} {:.17e} {:.17e} 0 0 0 {:.17e}\n",
                i + 1,
                g.vx_m_s[i],
                g.vz_m_s[i],
                g.omega_rad_s[i]
            ));
        }
        out.write_all(text.as_bytes()).map_err(err)
    }
}

/// Runs until every free grain and the top wall are slower than `v_tol_m_s` (true) or the step
/// budget is spent (false).
fn settle(
    sim: &mut Simulation,
    max_steps: u64,
    v_tol_m_s: f64,
    steps: &mut u64,
) -> Result<bool, DemError> {
    const CHECK: u64 = 200;
    let mut done = 0;
    while done < max_steps {
        sim.run(CHECK)?;
        done += CHECK;
        *steps += CHECK;
        let wall = sim
            .top
            .as_ref()
            .map_or(0.0, |w| w.v_m_s[0].hypot(w.v_m_s[1]));
        if sim.max_free_speed_m_s() < v_tol_m_s && wall < v_tol_m_s {
            return Ok(true);
        }
    }
    Ok(false)
}
