//! Grain state in structure-of-arrays layout. Grains are 2D disks in the (x, z) plane (x along
//! the fault, z across it) carrying the mass and inertia of spheres of the same diameter.
//! Indices change when the engine reorders grains for locality; `id` does not.

use super::{DemError, sphere_mass_kg};
use serde::{Deserialize, Serialize};

/// What a grain belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GrainKind {
    /// A mobile grain of the gouge layer.
    Free,
    /// Glued into the fixed bottom wall.
    BottomWall,
    /// Glued into the rigid top wall.
    TopWall,
}

/// All grains, one array per quantity. Angles and angular velocities are counter-clockwise in
/// the (x, z) plane.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Grains {
    /// Stable identity (survives reordering; names grains in errors and files).
    pub id: Vec<u32>,
    pub kind: Vec<GrainKind>,
    pub x_m: Vec<f64>,
    pub z_m: Vec<f64>,
    pub vx_m_s: Vec<f64>,
    pub vz_m_s: Vec<f64>,
    pub rotation_rad: Vec<f64>,
    pub omega_rad_s: Vec<f64>,
    pub radius_m: Vec<f64>,
    pub mass_kg: Vec<f64>,
    pub inv_mass_1_kg: Vec<f64>,
    pub inv_inertia_1_kg_m2: Vec<f64>,
    /// Sum of contact forces and torques of the last force evaluation.
    pub fx_n: Vec<f64>,
    pub fz_n: Vec<f64>,
    pub torque_n_m: Vec<f64>,
    /// External (non-contact) force on each grain, added when the contact sums are turned into
    /// forces (N): the fluid drag of the coupled surrogate. Zero unless a caller sets it; reordered with the grains.
    pub ext_fx_n: Vec<f64>,
    pub ext_fz_n: Vec<f64>,
}

impl Grains {
    pub fn new() -> Grains {
        Grains::default()
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Adds a grain at rest with sphere mass and inertia from `density_kg_m3`; returns its id.
    pub fn push(
        &mut self,
        kind: GrainKind,
        x_m: f64,
        z_m: f64,
        radius_m: f64,
        density_kg_m3: f64,
    ) -> u32 {
        let id = self.id.len() as u32;
        self.push_with_id(id, kind, x_m, z_m, radius_m, density_kg_m3);
        id
    }

    /// Adds a grain at rest with a given id (ids must stay unique; see [`Grains::validate`]).
    pub fn push_with_id(
        &mut self,
        id: u32,
        kind: GrainKind,
        x_m: f64,
        z_m: f64,
        radius_m: f64,
        density_kg_m3: f64,
    ) {
        let m = sphere_mass_kg(density_kg_m3, radius_m);
        let inertia = 0.4 * m * radius_m * radius_m;
        self.id.push(id);
        self.kind.push(kind);
        self.x_m.push(x_m);
        self.z_m.push(z_m);
        self.vx_m_s.push(0.0);
        self.vz_m_s.push(0.0);
        self.rotation_rad.push(0.0);
        self.omega_rad_s.push(0.0);
        self.radius_m.push(radius_m);
        self.mass_kg.push(m);
        self.inv_mass_1_kg.push(1.0 / m);
        self.inv_inertia_1_kg_m2.push(1.0 / inertia);
        self.fx_n.push(0.0);
        self.fz_n.push(0.0);
        self.torque_n_m.push(0.0);
        self.ext_fx_n.push(0.0);
        self.ext_fz_n.push(0.0);
    }

    /// The current index of the grain with this id.
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.id.iter().position(|&g| g == id)
    }

    /// Checks that every number a user can set is finite, radii and masses positive and ids
    /// unique.
    pub fn validate(&self) -> Result<(), DemError> {
        let mut ids = self.id.clone();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(DemError::Setup(format!("two grains share the id {}", w[0])));
        }
        for i in 0..self.len() {
            let fields: [(&'static str, f64); 7] = [
                ("x_m", self.x_m[i]),
                ("z_m", self.z_m[i]),
                ("vx_m_s", self.vx_m_s[i]),
                ("vz_m_s", self.vz_m_s[i]),
                ("rotation_rad", self.rotation_rad[i]),
                ("omega_rad_s", self.omega_rad_s[i]),
                ("radius_m", self.radius_m[i]),
            ];
            for (field, value) in fields {
                if !value.is_finite() {
                    return Err(DemError::NonFiniteInput {
                        grain: self.id[i],
                        field,
                        value,
                    });
                }
            }
            if !(self.mass_kg[i].is_finite() && self.mass_kg[i] > 0.0) {
                return Err(DemError::NonFiniteInput {
                    grain: self.id[i],
                    field: "mass_kg (from the density and radius)",
                    value: self.mass_kg[i],
                });
            }
            if self.radius_m[i] <= 0.0 {
                return Err(DemError::BadParameter {
                    field: "radius_m",
                    value: self.radius_m[i],
                    allowed: format!("grain {}: the radius must be > 0", self.id[i]),
                });
            }
        }
        Ok(())
    }

    /// Reorders every array so that new index k holds old index `order[k]`.
    pub fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[u32]) {
            let new: Vec<T> = order.iter().map(|&o| v[o as usize]).collect();
            *v = new;
        }
        apply(&mut self.id, order);
        apply(&mut self.kind, order);
        apply(&mut self.x_m, order);
        apply(&mut self.z_m, order);
        apply(&mut self.vx_m_s, order);
        apply(&mut self.vz_m_s, order);
        apply(&mut self.rotation_rad, order);
        apply(&mut self.omega_rad_s, order);
        apply(&mut self.radius_m, order);
        apply(&mut self.mass_kg, order);
        apply(&mut self.inv_mass_1_kg, order);
        apply(&mut self.inv_inertia_1_kg_m2, order);
        apply(&mut self.fx_n, order);
        apply(&mut self.fz_n, order);
        apply(&mut self.torque_n_m, order);
        apply(&mut self.ext_fx_n, order);
        apply(&mut self.ext_fz_n, order);
    }

    /// Kinetic energy, translational plus rotational, of the free grains (J).
    pub fn kinetic_energy_j(&self) -> f64 {
        (0..self.len())
            .filter(|&i| self.kind[i] == GrainKind::Free)
            .map(|i| {
                0.5 * self.mass_kg[i]
                    * (self.vx_m_s[i] * self.vx_m_s[i] + self.vz_m_s[i] * self.vz_m_s[i])
                    + 0.5 * self.omega_rad_s[i] * self.omega_rad_s[i] / self.inv_inertia_1_kg_m2[i]
            })
            .sum()
    }

    /// Total linear momentum of the free grains (kg m/s).
    pub fn momentum_kg_m_s(&self) -> [f64; 2] {
        let mut p = [0.0; 2];
        for i in 0..self.len() {
            if self.kind[i] == GrainKind::Free {
                p[0] += self.mass_kg[i] * self.vx_m_s[i];
                p[1] += self.mass_kg[i] * self.vz_m_s[i];
            }
        }
        p
    }

    /// Number of grains of each kind: (free, bottom wall, top wall).
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for k in &self.kind {
            match k {
                GrainKind::Free => c.0 += 1,
                GrainKind::BottomWall => c.1 += 1,
                GrainKind::TopWall => c.2 += 1,
            }
        }
        c
    }
}
