//! The contact law of paper §2.1 and the per-contact history it needs.
//!
//! For a pair (i, j) with unit normal n̂ from i to j, overlap δ = r_i + r_j − |x_j − x_i| > 0 and
//! relative velocity u of j's contact point with respect to i's, the force on i is
//! F = (−k_n δ + θ_n m_eff u·n̂) n̂ + F_t, F_t = k_t t, where t is the tangential displacement
//! accumulated since the contact formed: rotated into the current tangent plane (length kept)
//! and incremented by the tangential relative velocity times dt each step, then capped so that
//! |k_t t| ≤ μ_g |F_n| (t is reset to the cap while sliding). The force on j is −F; the torque
//! is r_i n̂ × F on i and r_j n̂ × F on j. See `mod.rs` for how k_n is read.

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
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pair {
    pub i: u32,
    pub j: u32,
    /// Tangential displacement since contact formation, oriented as the motion of j's contact
    /// point relative to i's (m).
    pub tx_m: f64,
    pub tz_m: f64,
    /// Force on i (N); j receives the opposite.
    pub fx_n: f64,
    pub fz_n: f64,
    /// n̂ × F (N); the torque is r_i times this on i and r_j times this on j.
    pub cross_n: f64,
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
    pub mass_kg: f64,
}

/// Evaluates the contact law for one pair and updates its history in place. `dx_m` is the
/// x separation x_j − x_i already reduced to the minimum image.
#[inline(always)]
pub fn evaluate(law: &ContactLaw, pair: &mut Pair, a: &Side, b: &Side, dx_m: f64, dt_s: f64) {
    let dz = b.z_m - a.z_m;
    let rsum = a.radius_m + b.radius_m;
    let d2 = dx_m * dx_m + dz * dz;
    if d2 >= rsum * rsum {
        pair.tx_m = 0.0;
        pair.tz_m = 0.0;
        pair.fx_n = 0.0;
        pair.fz_n = 0.0;
        pair.cross_n = 0.0;
        pair.overlap_m = rsum - d2.sqrt();
        return;
    }
    let d = d2.sqrt();
    let inv = 1.0 / d;
    let nx = dx_m * inv;
    let nz = dz * inv;
    let overlap = rsum - d;
    // Relative velocity of j's contact point with respect to i's.
    let w = a.omega_rad_s * a.radius_m + b.omega_rad_s * b.radius_m;
    let vrx = b.vx_m_s - a.vx_m_s + w * nz;
    let vrz = b.vz_m_s - a.vz_m_s - w * nx;
    let vn = vrx * nx + vrz * nz;
    let vtx = vrx - vn * nx;
    let vtz = vrz - vn * nz;
    let m_eff = a.mass_kg * b.mass_kg / (a.mass_kg + b.mass_kg);
    let fn_scalar = -law.normal_stiffness_n_m * overlap + law.normal_damping_1_s * m_eff * vn;

    // Rotate the history into the current tangent plane, keeping its length.
    let mut tx = pair.tx_m;
    let mut tz = pair.tz_m;
    let old2 = tx * tx + tz * tz;
    if old2 > 0.0 {
        let tn = tx * nx + tz * nz;
        tx -= tn * nx;
        tz -= tn * nz;
        let new2 = tx * tx + tz * tz;
        if new2 > 0.0 {
            let s = (old2 / new2).sqrt();
            tx *= s;
            tz *= s;
        }
    }
    tx += vtx * dt_s;
    tz += vtz * dt_s;
    let kt = law.tangential_stiffness_n_m;
    let mut ftx = kt * tx;
    let mut ftz = kt * tz;
    let ft2 = ftx * ftx + ftz * ftz;
    let cap = law.friction * fn_scalar.abs();
    if ft2 > cap * cap {
        // Sliding: the spring is reset to the Coulomb cap along its own direction.
        let s = cap / ft2.sqrt();
        tx *= s;
        tz *= s;
        ftx *= s;
        ftz *= s;
    }
    pair.tx_m = tx;
    pair.tz_m = tz;
    pair.fx_n = fn_scalar * nx + ftx;
    pair.fz_n = fn_scalar * nz + ftz;
    pair.cross_n = nx * ftz - nz * ftx;
    pair.overlap_m = overlap;
}
