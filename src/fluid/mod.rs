//! The fluid phase of the coupled DEM–fluid surrogate (paper §2.2, `eq:pressure`, `eq:kozeny`,
//! and the drag of `eq:lin`).
//!
//! # Grid
//! A regular **cell-centred** finite-volume grid of `nx × nz` cells over the layer: x ∈ [0, L]
//! along the fault, z between the centre line of the bottom-wall grains (`z_bottom`) and that of
//! the top-wall grains (`z_top`, which moves with the top wall: the grid stretches with the layer
//! in z, a change of ~1e-3 of h before failure; the advective term the paper also neglects).
//! Spacing ≈ `grid_spacing_diameters` d (paper: 2 d). Unknowns are ordered z-fastest
//! (index `i nz + k`), so the five-point matrix is banded with half-bandwidth `nz`.
//!
//! # The grains' periodic x and the grid's x-boundaries
//! The grains are periodic in x; the fluid is not: the faces x = 0 and x = L are one line of the
//! grains' periodic domain, the injection line, where the pressure is the Dirichlet value
//! `P^b(t)` on both sides (the same value, so p is continuous across the seam and only its
//! gradient jumps there: the seam is the line source). A grain's periodic coordinate x ∈ [0, L)
//! places it; deposition and interpolation wrap cell nx−1 onto cell 0, so a grain straddling
//! the seam sees the mean of the two opposite gradients (zero exactly on the line). Walls
//! (z = z_bottom, z_top) are impermeable: zero flux.
//!
//! # Fields from the grains (bilinear, "tent" weights to cell centres)
//! - solid fraction `1 − φ` = Σ w_i A_i / (dx dz) with A_i = π r_i² (the 2D areal porosity of
//!   `eq:kozeny`); wall grains sit on the domain boundary and deposit **half** their area (the
//!   half inside the layer), as `Packing::porosity` counts them. Beyond the outermost centres a
//!   grain's weight goes wholly to the edge cell, so Σ over cells is exactly Σ A.
//! - solid velocity u_s = Σ w A v / Σ w A, with v the grain's mean velocity over the fluid step
//!   (displacement / Δt, given by the caller); the wall velocities are the boundary values of
//!   the normal component.
//! - ∇·u_s per cell from face velocities (mean of the two cells; the wall's velocity on the wall
//!   faces), so Σ_cells ∇·u_s dx dz = ḣ L exactly: the mean source is ḣ/h (`eq:diffusion_avg`).
//!
//! # Pressure (`eq:pressure`, advective term dropped as in the paper)
//! β_f φ ∂p/∂t − (1/η) ∇·(κ ∇p) + ∇·u_s = 0, backward Euler (unconditionally stable, so the fluid
//! may be stepped every few DEM steps), κ per cell from `eq:kozeny`
//! κ = κ_c (1+2φ)²/(1−φ)² with φ clamped to [`POROSITY_MIN`, `POROSITY_MAX`] (a cell that is
//! nearly empty of grains would otherwise have an unbounded κ), harmonic means on faces, the
//! Dirichlet faces at half a cell from the boundary centre. The system is solved by a direct
//! banded LU (no pivoting: the matrix is a diagonally dominant M-matrix), O(nx nz³).
//!
//! # Forces on the solid
//! - drag on grain i (`eq:lin`): F_i = −V_i/(1−φ) ∇p with ∇p and 1−φ interpolated bilinearly
//!   from the cell centres. **Volume reading:** V_i = A_i × depth, the disk's area times the
//!   out-of-plane depth that turns stresses into wall forces (d by default), so that the drag on
//!   the skeleton and the pressure on the walls use one depth and the total drag of a uniform
//!   gradient is exactly Darcy's ΔP × h × depth (a sphere volume 4/3 π r³ would make it 2/3 of
//!   that at depth d). Wall grains feel no drag.
//! - the pore pressure pushes the impermeable top wall up with Σ_i p(i, nz−1) dx × depth: this
//!   is where a *uniform* pore pressure acts (it exerts no drag) and lowers the effective normal
//!   stress σn − p (Terzaghi).

use crate::dem::GrainKind;
use thiserror::Error;

/// Lower clamp of the porosity used for κ and storage (–).
pub const POROSITY_MIN: f64 = 0.02;
/// Upper clamp of the porosity used for κ (`eq:kozeny` diverges at φ → 1) (–).
pub const POROSITY_MAX: f64 = 0.9;

/// What went wrong in the fluid solver.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum FluidError {
    #[error("fluid input: {field} = {value}: {allowed}")]
    BadParameter {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    #[error("fluid: non-finite pressure in cell ({i}, {k}) at step {step}; likely cause: {cause}")]
    NonFinite {
        i: usize,
        k: usize,
        step: u64,
        cause: String,
    },
    #[error("fluid setup: {0}")]
    Setup(String),
}

impl FluidError {
    /// Parameters and setup are what the user gave; a non-finite pressure is a run that failed.
    pub fn is_input_error(&self) -> bool {
        !matches!(self, FluidError::NonFinite { .. })
    }
}

/// The fluid's material parameters (SI).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FluidParams {
    /// κ_c of `eq:kozeny` (m²).
    pub kozeny_prefactor_m2: f64,
    /// η (Pa s).
    pub viscosity_pa_s: f64,
    /// β_f (1/Pa).
    pub compressibility_1_pa: f64,
    /// Out-of-plane depth (m) for drag volumes and wall forces.
    pub depth_m: f64,
}

/// The Carman–Kozeny relation `eq:kozeny`: κ = κ_c (1+2φ)²/(1−φ)² (m²), φ clamped.
pub fn kozeny_m2(kozeny_prefactor_m2: f64, porosity: f64) -> f64 {
    let phi = porosity.clamp(POROSITY_MIN, POROSITY_MAX);
    kozeny_prefactor_m2 * (1.0 + 2.0 * phi).powi(2) / (1.0 - phi).powi(2)
}

/// The κ_c that gives permeability `permeability_m2` at porosity `porosity`.
pub fn kozeny_prefactor_for(permeability_m2: f64, porosity: f64) -> f64 {
    permeability_m2 / kozeny_m2(1.0, porosity)
}

/// How the x = 0 and x = L faces behave.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum XBoundary {
    /// Dirichlet pressures at x = 0 and x = L (Pa); equal in the coupled runs.
    Pressure { left_pa: f64, right_pa: f64 },
    /// No flux (an undrained, closed cell).
    Closed,
}

/// The grains as the fluid sees them; velocities are the mean over the coming fluid step.
#[derive(Debug, Clone, Copy)]
pub struct SolidView<'a> {
    pub x_m: &'a [f64],
    pub z_m: &'a [f64],
    pub radius_m: &'a [f64],
    pub kind: &'a [GrainKind],
    pub vx_m_s: &'a [f64],
    pub vz_m_s: &'a [f64],
}

/// Pressure and porous-medium fields on the grid, and the solver's workspace. A checkpoint
/// serialises all of it, the workspace included, so a restart needs no deposition first.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Fluid {
    pub params: FluidParams,
    pub nx: usize,
    pub nz: usize,
    pub length_m: f64,
    pub z_bottom_m: f64,
    pub z_top_m: f64,
    /// Excess pressure per cell (Pa), index i nz + k.
    pub pressure_pa: Vec<f64>,
    /// Solid area fraction 1 − φ per cell.
    pub solid_fraction: Vec<f64>,
    /// ∇·u_s per cell (1/s).
    pub divergence_1_s: Vec<f64>,
    /// Cell-centred pressure gradient (Pa/m).
    pub grad_x_pa_m: Vec<f64>,
    pub grad_z_pa_m: Vec<f64>,
    pub boundary: XBoundary,
    /// Fluid steps taken.
    pub steps: u64,
    // Workspace.
    ux: Vec<f64>,
    uz: Vec<f64>,
    weight: Vec<f64>,
    band: Vec<f64>,
    rhs: Vec<f64>,
}

fn positive(field: &'static str, value: f64) -> Result<(), FluidError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(FluidError::BadParameter {
            field,
            value,
            allowed: "must be a finite number > 0".to_string(),
        })
    }
}

/// Tent weights of a coordinate to cell centres: (cell a, cell b, weight of b).
#[inline]
fn tent_periodic(x: f64, dx: f64, n: usize) -> (usize, usize, f64) {
    let s = x / dx - 0.5;
    let f = s.floor();
    let w = s - f;
    let a = (f as i64).rem_euclid(n as i64) as usize;
    (a, (a + 1) % n, w)
}

#[inline]
fn tent_clamped(z: f64, dz: f64, n: usize) -> (usize, usize, f64) {
    let s = z / dz - 0.5;
    if n == 1 || s <= 0.0 {
        return (0, 0, 0.0);
    }
    if s >= (n - 1) as f64 {
        return (n - 1, n - 1, 0.0);
    }
    let f = s.floor();
    let a = f as usize;
    (a, a + 1, s - f)
}

impl Fluid {
    /// A grid of `nx × nz` cells over [0, L] × [z_bottom, z_top], pressure `initial_pa`
    /// everywhere, solid fraction 0.8 until the first deposition.
    pub fn new(
        params: FluidParams,
        nx: usize,
        nz: usize,
        length_m: f64,
        z_bottom_m: f64,
        z_top_m: f64,
        initial_pa: f64,
    ) -> Result<Fluid, FluidError> {
        positive("kozeny_prefactor_m2", params.kozeny_prefactor_m2)?;
        positive("viscosity_pa_s", params.viscosity_pa_s)?;
        positive("compressibility_1_pa", params.compressibility_1_pa)?;
        positive("depth_m", params.depth_m)?;
        positive("length_m", length_m)?;
        positive("thickness (z_top − z_bottom)", z_top_m - z_bottom_m)?;
        if !initial_pa.is_finite() {
            return Err(FluidError::BadParameter {
                field: "initial pressure",
                value: initial_pa,
                allowed: "must be finite".to_string(),
            });
        }
        if nx < 2 || nz < 1 {
            return Err(FluidError::Setup(format!(
                "the grid needs at least 2 × 1 cells, got {nx} × {nz}"
            )));
        }
        let n = nx * nz;
        Ok(Fluid {
            params,
            nx,
            nz,
            length_m,
            z_bottom_m,
            z_top_m,
            pressure_pa: vec![initial_pa; n],
            solid_fraction: vec![0.8; n],
            divergence_1_s: vec![0.0; n],
            grad_x_pa_m: vec![0.0; n],
            grad_z_pa_m: vec![0.0; n],
            boundary: XBoundary::Pressure {
                left_pa: initial_pa,
                right_pa: initial_pa,
            },
            steps: 0,
            ux: vec![0.0; n],
            uz: vec![0.0; n],
            weight: vec![0.0; n],
            band: vec![0.0; n * (2 * nz + 1)],
            rhs: vec![0.0; n],
        })
    }

    /// Checks that a deserialised field has the arrays its grid needs (`Err` names the one
    /// that does not), so a damaged checkpoint is refused rather than indexed out of bounds.
    pub fn check_fits_grid(&self) -> Result<(), FluidError> {
        let n = self.nx * self.nz;
        let arrays = [
            ("pressure_pa", self.pressure_pa.len(), n),
            ("solid_fraction", self.solid_fraction.len(), n),
            ("divergence_1_s", self.divergence_1_s.len(), n),
            ("grad_x_pa_m", self.grad_x_pa_m.len(), n),
            ("grad_z_pa_m", self.grad_z_pa_m.len(), n),
            ("ux", self.ux.len(), n),
            ("uz", self.uz.len(), n),
            ("weight", self.weight.len(), n),
            ("band", self.band.len(), n * (2 * self.nz + 1)),
            ("rhs", self.rhs.len(), n),
        ];
        match arrays.iter().find(|(_, len, want)| len != want) {
            Some((name, len, want)) => Err(FluidError::Setup(format!(
                "checkpoint field {name} has {len} entries, the {}×{} grid needs {want}",
                self.nx, self.nz
            ))),
            None if self.nx < 2 || self.nz < 1 => Err(FluidError::Setup(format!(
                "checkpoint grid {}×{} is smaller than 2 × 1",
                self.nx, self.nz
            ))),
            None => Ok(()),
        }
    }

    /// An FNV-1a hash of the bits of the pressure field and the step count, for a run's
    /// final-state hash.
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for bits in std::iter::once(self.steps).chain(self.pressure_pa.iter().map(|p| p.to_bits()))
        {
            h = (h ^ bits).wrapping_mul(0x0100_0000_01b3);
        }
        h
    }

    pub fn dx_m(&self) -> f64 {
        self.length_m / self.nx as f64
    }

    pub fn dz_m(&self) -> f64 {
        (self.z_top_m - self.z_bottom_m) / self.nz as f64
    }

    /// Cell index.
    #[inline]
    pub fn at(&self, i: usize, k: usize) -> usize {
        i * self.nz + k
    }

    /// Porosity of a cell, clamped as κ and storage use it.
    #[inline]
    pub fn porosity(&self, c: usize) -> f64 {
        (1.0 - self.solid_fraction[c]).clamp(POROSITY_MIN, POROSITY_MAX)
    }

    /// Mean of the (clamped) porosity over the cells.
    pub fn mean_porosity(&self) -> f64 {
        (0..self.pressure_pa.len())
            .map(|c| self.porosity(c))
            .sum::<f64>()
            / self.pressure_pa.len() as f64
    }

    /// A rigid, uniform skeleton: solid fraction everywhere, zero divergence.
    pub fn set_uniform_solid(&mut self, solid_fraction: f64) {
        self.solid_fraction
            .iter_mut()
            .for_each(|s| *s = solid_fraction);
        self.divergence_1_s.iter_mut().for_each(|d| *d = 0.0);
    }

    /// Interpolates solid fraction, solid velocity and ∇·u_s from the grains, the walls at
    /// `z_bottom_m` (fixed) and `z_top_m` moving at `top_vz_m_s`.
    pub fn deposit(&mut self, s: &SolidView, z_bottom_m: f64, z_top_m: f64, top_vz_m_s: f64) {
        self.z_bottom_m = z_bottom_m;
        self.z_top_m = z_top_m;
        let (nx, nz) = (self.nx, self.nz);
        let (dx, dz) = (self.dx_m(), self.dz_m());
        for v in [&mut self.weight, &mut self.ux, &mut self.uz] {
            v.iter_mut().for_each(|x| *x = 0.0);
        }
        for g in 0..s.x_m.len() {
            let mut area = std::f64::consts::PI * s.radius_m[g] * s.radius_m[g];
            if s.kind[g] != GrainKind::Free {
                area *= 0.5;
            }
            let (ia, ib, wx) = tent_periodic(s.x_m[g], dx, nx);
            let (ka, kb, wz) = tent_clamped(s.z_m[g] - z_bottom_m, dz, nz);
            let (vx, vz) = (s.vx_m_s[g], s.vz_m_s[g]);
            for (i, fx) in [(ia, 1.0 - wx), (ib, wx)] {
                for (k, fz) in [(ka, 1.0 - wz), (kb, wz)] {
                    let w = fx * fz * area;
                    let c = i * nz + k;
                    self.weight[c] += w;
                    self.ux[c] += w * vx;
                    self.uz[c] += w * vz;
                }
            }
        }
        let cell_area = dx * dz;
        for c in 0..nx * nz {
            let w = self.weight[c];
            self.solid_fraction[c] = w / cell_area;
            if w > 0.0 {
                self.ux[c] /= w;
                self.uz[c] /= w;
            }
        }
        for i in 0..nx {
            let (iw, ie) = ((i + nx - 1) % nx, (i + 1) % nx);
            for k in 0..nz {
                let c = i * nz + k;
                let u_e = 0.5 * (self.ux[c] + self.ux[ie * nz + k]);
                let u_w = 0.5 * (self.ux[c] + self.ux[iw * nz + k]);
                let w_n = if k + 1 < nz {
                    0.5 * (self.uz[c] + self.uz[c + 1])
                } else {
                    top_vz_m_s
                };
                let w_s = if k > 0 {
                    0.5 * (self.uz[c] + self.uz[c - 1])
                } else {
                    0.0
                };
                self.divergence_1_s[c] = (u_e - u_w) / dx + (w_n - w_s) / dz;
            }
        }
    }

    fn kappa(&self, c: usize) -> f64 {
        kozeny_m2(
            self.params.kozeny_prefactor_m2,
            1.0 - self.solid_fraction[c],
        )
    }

    /// Hydraulic diffusivity α = κ/(η β_f φ) of a cell (m²/s).
    pub fn diffusivity_m2_s(&self, c: usize) -> f64 {
        self.kappa(c)
            / (self.params.viscosity_pa_s * self.params.compressibility_1_pa * self.porosity(c))
    }

    /// One backward-Euler step of `eq:pressure` over `dt_s`.
    pub fn step(&mut self, dt_s: f64) -> Result<(), FluidError> {
        positive("fluid dt_s", dt_s)?;
        let (nx, nz) = (self.nx, self.nz);
        let n = nx * nz;
        let b = nz; // half-bandwidth
        let w = 2 * b + 1;
        let (dx, dz) = (self.dx_m(), self.dz_m());
        let eta = self.params.viscosity_pa_s;
        let bf = self.params.compressibility_1_pa;
        let kap: Vec<f64> = (0..n).map(|c| self.kappa(c)).collect();
        let harm = |a: f64, b: f64| 2.0 * a * b / (a + b);
        self.band.iter_mut().for_each(|x| *x = 0.0);
        for i in 0..nx {
            for k in 0..nz {
                let c = i * nz + k;
                let storage = bf * self.porosity(c) / dt_s;
                let mut diag = storage;
                let mut rhs = storage * self.pressure_pa[c] - self.divergence_1_s[c];
                let row = c * w;
                // x neighbours
                for (di, nb) in [
                    (-1i64, i.checked_sub(1)),
                    (1, (i + 1 < nx).then_some(i + 1)),
                ] {
                    match nb {
                        Some(j) => {
                            let t = harm(kap[c], kap[j * nz + k]) / (eta * dx * dx);
                            diag += t;
                            let off = (di * nz as i64 + b as i64) as usize;
                            self.band[row + off] -= t;
                        }
                        None => {
                            if let XBoundary::Pressure { left_pa, right_pa } = self.boundary {
                                let t = 2.0 * kap[c] / (eta * dx * dx);
                                diag += t;
                                rhs += t * if di < 0 { left_pa } else { right_pa };
                            }
                        }
                    }
                }
                // z neighbours (walls: no flux)
                for (dk, nb) in [
                    (-1i64, k.checked_sub(1)),
                    (1, (k + 1 < nz).then_some(k + 1)),
                ] {
                    if let Some(kk) = nb {
                        let t = harm(kap[c], kap[i * nz + kk]) / (eta * dz * dz);
                        diag += t;
                        self.band[row + (dk + b as i64) as usize] -= t;
                    }
                }
                self.band[row + b] = diag;
                self.rhs[c] = rhs;
            }
        }
        // Banded LU without pivoting, in place; then the two triangular solves.
        for c in 0..n {
            let pivot = self.band[c * w + b];
            let last = (c + b).min(n - 1);
            for r in c + 1..=last {
                // element (r, c) sits at offset c − r + b in row r
                let off_rc = c + b - r;
                let f = self.band[r * w + off_rc] / pivot;
                if f == 0.0 {
                    continue;
                }
                self.band[r * w + off_rc] = 0.0;
                for col in c + 1..=(c + b).min(n - 1) {
                    let v = self.band[c * w + col + b - c];
                    self.band[r * w + col + b - r] -= f * v;
                }
                self.rhs[r] -= f * self.rhs[c];
            }
        }
        for c in (0..n).rev() {
            let mut s = self.rhs[c];
            for col in c + 1..=(c + b).min(n - 1) {
                s -= self.band[c * w + col + b - c] * self.pressure_pa[col];
            }
            self.pressure_pa[c] = s / self.band[c * w + b];
        }
        self.steps += 1;
        if let Some(c) = self.pressure_pa.iter().position(|p| !p.is_finite()) {
            return Err(FluidError::NonFinite {
                i: c / nz,
                k: c % nz,
                step: self.steps,
                cause: "a non-finite boundary pressure, porosity or solid velocity".to_string(),
            });
        }
        self.update_gradient();
        Ok(())
    }

    /// The drained limit: the pressure uniform at `pressure_pa` everywhere, boundaries included,
    /// so ∇p = 0 (no drag) and the top wall carries `pressure_pa` (the solve is skipped).
    pub fn hold_uniform(&mut self, pressure_pa: f64) {
        self.pressure_pa.iter_mut().for_each(|p| *p = pressure_pa);
        self.boundary = XBoundary::Pressure {
            left_pa: pressure_pa,
            right_pa: pressure_pa,
        };
        self.update_gradient();
    }

    /// Cell-centred ∇p from the face gradients (Dirichlet faces at half a cell; walls zero).
    pub fn update_gradient(&mut self) {
        let (nx, nz) = (self.nx, self.nz);
        let (dx, dz) = (self.dx_m(), self.dz_m());
        let (left, right) = match self.boundary {
            XBoundary::Pressure { left_pa, right_pa } => (Some(left_pa), Some(right_pa)),
            XBoundary::Closed => (None, None),
        };
        for i in 0..nx {
            for k in 0..nz {
                let c = i * nz + k;
                let p = self.pressure_pa[c];
                let gw = if i > 0 {
                    (p - self.pressure_pa[c - nz]) / dx
                } else {
                    left.map_or(0.0, |pl| (p - pl) / (0.5 * dx))
                };
                let ge = if i + 1 < nx {
                    (self.pressure_pa[c + nz] - p) / dx
                } else {
                    right.map_or(0.0, |pr| (pr - p) / (0.5 * dx))
                };
                let gs = if k > 0 {
                    (p - self.pressure_pa[c - 1]) / dz
                } else {
                    0.0
                };
                let gn = if k + 1 < nz {
                    (self.pressure_pa[c + 1] - p) / dz
                } else {
                    0.0
                };
                self.grad_x_pa_m[c] = 0.5 * (gw + ge);
                self.grad_z_pa_m[c] = 0.5 * (gs + gn);
            }
        }
    }

    /// Drag −V/(1−φ) ∇p on every free grain (N), written into `fx`, `fz` (zero for walls).
    pub fn drag(&self, s: &SolidView, fx: &mut [f64], fz: &mut [f64]) {
        let (nx, nz) = (self.nx, self.nz);
        let (dx, dz) = (self.dx_m(), self.dz_m());
        for g in 0..s.x_m.len() {
            if s.kind[g] != GrainKind::Free {
                fx[g] = 0.0;
                fz[g] = 0.0;
                continue;
            }
            let (ia, ib, wx) = tent_periodic(s.x_m[g], dx, nx);
            let (ka, kb, wz) = tent_clamped(s.z_m[g] - self.z_bottom_m, dz, nz);
            let (mut gx, mut gz, mut sf) = (0.0, 0.0, 0.0);
            for (i, ax) in [(ia, 1.0 - wx), (ib, wx)] {
                for (k, az) in [(ka, 1.0 - wz), (kb, wz)] {
                    let c = i * nz + k;
                    let a = ax * az;
                    gx += a * self.grad_x_pa_m[c];
                    gz += a * self.grad_z_pa_m[c];
                    sf += a * self.solid_fraction[c];
                }
            }
            let sf = sf.clamp(1.0 - POROSITY_MAX, 1.0 - POROSITY_MIN);
            let v = std::f64::consts::PI * s.radius_m[g] * s.radius_m[g] * self.params.depth_m;
            fx[g] = -v / sf * gx;
            fz[g] = -v / sf * gz;
        }
    }

    /// The pore pressure's push on the top wall, Σ_i p(i, nz−1) dx × depth (N, along +z).
    pub fn top_wall_force_n(&self) -> f64 {
        let k = self.nz - 1;
        (0..self.nx)
            .map(|i| self.pressure_pa[i * self.nz + k])
            .sum::<f64>()
            * self.dx_m()
            * self.params.depth_m
    }

    /// Mean pressure over the layer (Pa).
    pub fn mean_pressure_pa(&self) -> f64 {
        self.pressure_pa.iter().sum::<f64>() / self.pressure_pa.len() as f64
    }

    /// Depth-averaged pressure of the column containing x (Pa).
    pub fn column_pressure_pa(&self, x_m: f64) -> f64 {
        let i = ((x_m / self.dx_m()).floor() as i64).clamp(0, self.nx as i64 - 1) as usize;
        (0..self.nz)
            .map(|k| self.pressure_pa[i * self.nz + k])
            .sum::<f64>()
            / self.nz as f64
    }

    /// Depth-averaged pressure at x by linear interpolation between column centres, with the
    /// boundary value at the Dirichlet faces (Pa).
    pub fn depth_averaged_pa(&self, x_m: f64) -> f64 {
        let dx = self.dx_m();
        let col = |i: usize| {
            (0..self.nz)
                .map(|k| self.pressure_pa[i * self.nz + k])
                .sum::<f64>()
                / self.nz as f64
        };
        let s = x_m / dx - 0.5;
        if s <= 0.0 {
            let b = match self.boundary {
                XBoundary::Pressure { left_pa, .. } => left_pa,
                XBoundary::Closed => col(0),
            };
            let w = (s + 0.5) / 0.5;
            return b + w * (col(0) - b);
        }
        if s >= (self.nx - 1) as f64 {
            let b = match self.boundary {
                XBoundary::Pressure { right_pa, .. } => right_pa,
                XBoundary::Closed => col(self.nx - 1),
            };
            let w = (s - (self.nx - 1) as f64) / 0.5;
            return col(self.nx - 1) + w * (b - col(self.nx - 1));
        }
        let a = s.floor() as usize;
        let w = s - a as f64;
        col(a) * (1.0 - w) + col(a + 1) * w
    }
}
