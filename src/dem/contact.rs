//! The contact law of paper §2.1 and the per-contact history it needs.
//!
//! For a pair (i, j) with unit normal n̂ from i to j, overlap δ = r_i + r_j − |x_j − x_i| > 0 and
//! relative velocity u of j's contact point with respect to i's, the force on i is
//! F = (−k_n δ + θ_n m_eff u·n̂) n̂ + k_t t t̂, where t̂ = (−n_z, n_x) and t is the tangential
//! displacement accumulated since the contact formed (a signed length along t̂, so it turns
//! with the contact frame), incremented by the tangential relative velocity times dt each step
//! and capped so that |k_t t| ≤ μ_g |F_n| (t is reset to the cap while sliding). The force on j
//! is −F; the torque is r_i n̂ × F on i and r_j n̂ × F on j. See `mod.rs` for how k_n is read.

/// Contact-law coefficients, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactLaw {
    /// k_n (N/m per contact).
    pub normal_stiffness_n_m: f64,
    /// k_t (N/m per contact).
    pub tangential_stiffness_n_m: f64,
    /// θ_n (1/s): the normal damping force is θ_n m_eff u_n.
    pub normal_damping_1_s: f64,
    /// μ_g (–).
    pub friction: f64,
}

impl ContactLaw {
    /// Damping ratio ζ = θ_n / (2 sqrt(k_n/m_eff)) of a contact with effective mass `m_eff_kg`.
    pub fn damping_ratio(&self, m_eff_kg: f64) -> f64 {
        self.normal_damping_1_s / (2.0 * (self.normal_stiffness_n_m / m_eff_kg).sqrt())
    }

    /// The exact restitution coefficient e = exp(−πζ/sqrt(1−ζ²)) of a normal collision (ζ < 1).
    pub fn restitution(&self, m_eff_kg: f64) -> f64 {
        let z = self.damping_ratio(m_eff_kg);
        (-std::f64::consts::PI * z / (1.0 - z * z).sqrt()).exp()
    }

    /// The exact duration π / (ω sqrt(1−ζ²)) of a normal collision (s), ζ < 1.
    pub fn contact_duration_s(&self, m_eff_kg: f64) -> f64 {
        let omega = (self.normal_stiffness_n_m / m_eff_kg).sqrt();
        let z = self.damping_ratio(m_eff_kg);
        std::f64::consts::PI / (omega * (1.0 - z * z).sqrt())
    }
}

/// One candidate pair of the half neighbour list (i < j in the current order) with its
/// contact history and the force of the last evaluation.
///
/// In 2D the tangent plane is the line along t̂ = (−n_z, n_x), so the tangential displacement
/// since contact formation is one signed length `t_m` along t̂: it turns with the contact
/// frame by construction and keeps its length. The same number describes the contact seen from
/// j (both n̂ and t̂ flip), so it is stored once per pair of grain ids.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pair {
    pub i: u32,
    pub j: u32,
    /// m_i m_j / (m_i + m_j) (kg), set when the list is built.
    pub m_eff_kg: f64,
    /// Tangential displacement along t̂ since the contact formed (m).
    pub t_m: f64,
    /// Force on i (N); j receives the opposite.
    pub fx_n: f64,
    pub fz_n: f64,
    /// The tangential force along t̂, n̂ × F (N): the torque is r_i times this on i and r_j
    /// times this on j.
    pub ft_n: f64,
    /// Overlap δ (m), ≤ 0 when the pair does not touch.
    pub overlap_m: f64,
}

/// The kinematic state of one grain that the contact law reads.
#[derive(Debug, Clone, Copy)]
pub struct Side {
    pub x_m: f64,
    pub z_m: f64,
    pub vx_m_s: f64,
    pub vz_m_s: f64,
    pub omega_rad_s: f64,
    pub radius_m: f64,
}

/// Evaluates the contact law for one pair and updates its history in place. `dx_m` is the
/// x separation x_j − x_i already reduced to the minimum image; `inv_kt` is 1/k_t (0 if k_t = 0).
#[inline(always)]
pub fn evaluate(
    law: &ContactLaw,
    inv_kt: f64,
    pair: &mut Pair,
    a: &Side,
    b: &Side,
    dx_m: f64,
    dt_s: f64,
) {
    let dz = b.z_m - a.z_m;
    let rsum = a.radius_m + b.radius_m;
    let d2 = dx_m * dx_m + dz * dz;
    if d2 >= rsum * rsum {
        pair.t_m = 0.0;
        pair.fx_n = 0.0;
        pair.fz_n = 0.0;
        pair.ft_n = 0.0;
        pair.overlap_m = rsum - d2.sqrt();
        return;
    }
    let d = d2.sqrt();
    let inv = 1.0 / d;
    let nx = dx_m * inv;
    let nz = dz * inv;
    let overlap = rsum - d;
    // Relative velocity of j's contact point with respect to i's: normal part, and tangential
    // part along t̂ = (−n_z, n_x) (the grains' spins move the contact points along −t̂).
    let dvx = b.vx_m_s - a.vx_m_s;
    let dvz = b.vz_m_s - a.vz_m_s;
    let vn = dvx * nx + dvz * nz;
    let vt = dvz * nx - dvx * nz - (a.omega_rad_s * a.radius_m + b.omega_rad_s * b.radius_m);
    let fn_scalar =
        -law.normal_stiffness_n_m * overlap + law.normal_damping_1_s * pair.m_eff_kg * vn;
    let mut t = pair.t_m + vt * dt_s;
    let mut ft = law.tangential_stiffness_n_m * t;
    let cap = law.friction * fn_scalar.abs();
    if ft.abs() > cap {
        // Sliding: the spring is reset to the Coulomb cap.
        ft = cap.copysign(ft);
        t = ft * inv_kt;
    }
    pair.t_m = t;
    pair.fx_n = fn_scalar * nx - ft * nz;
    pair.fz_n = fn_scalar * nz + ft * nx;
    pair.ft_n = ft;
    pair.overlap_m = overlap;
}
