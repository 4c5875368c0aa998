//! The contact law of paper §2.1 and the per-contact history it needs.
//!
//! For a pair (i, j) with unit normal n̂ from i to j, overlap δ = r_i + r_j − |x_j − x_i| > 0 and
//! relative velocity u of j's contact point with respect to i's, the force on i is
//! F = (−k_n δ + θ_n m_eff u·n̂) n̂ + k_t t t̂, where t̂ = (−n_z, n_x) and t is the tangential
//! displacement accumulated since the contact formed (a signed length along t̂, so it turns
//! with the contact frame), incremented by the tangential relative velocity times dt each step
//! and capped so that |k_t t| ≤ μ_g |F_n| (t is reset to the cap while sliding). The force on j
//! is −F; the torque is r_i n̂ × F on i and r_j n̂ × F on j. See `mod.rs` for how k_n is read.

use crate::dem::neighbours::{image_period, min_image_in};

/// Contact-law coefficients, SI.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
/// contact history.
///
/// In 2D the tangent plane is the line along t̂ = (−n_z, n_x), so the tangential displacement
/// since contact formation is one signed length `t_m` along t̂: it turns with the contact
/// frame by construction and keeps its length. The same number describes the contact seen from
/// j (both n̂ and t̂ flip), so it is stored once per pair of grain ids.
///
/// The pair's force is not stored here: the contact loop streams over every pair each step, and
/// 32 bytes per pair instead of 56 is half the memory traffic (the force goes straight into the
/// grains' sums, on any thread count, see `integrate.rs`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pair {
    pub i: u32,
    pub j: u32,
    /// m_i m_j / (m_i + m_j) (kg), set when the list is built.
    pub m_eff_kg: f64,
    /// Tangential displacement along t̂ since the contact formed (m).
    pub t_m: f64,
    /// Overlap δ (m), ≤ 0 when the pair does not touch.
    pub overlap_m: f64,
}

/// The grain arrays the contact law reads, over a window of consecutive grains: grain k is at
/// `k - lo` (the contact pass on several threads hands each task only the grains it may touch).
#[derive(Debug, Clone, Copy)]
pub struct GrainView<'a> {
    /// Index of the window's first grain.
    pub lo: usize,
    pub x_m: &'a [f64],
    pub z_m: &'a [f64],
    pub vx_m_s: &'a [f64],
    pub vz_m_s: &'a [f64],
    pub omega_rad_s: &'a [f64],
    pub radius_m: &'a [f64],
}

type Six<'a> = (
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
);

impl<'a> GrainView<'a> {
    /// The view of the grains from index `lo` on (a view that starts at 0 cut at `lo`).
    pub fn from(&self, lo: usize) -> GrainView<'a> {
        let at = lo - self.lo;
        GrainView {
            lo,
            x_m: &self.x_m[at..],
            z_m: &self.z_m[at..],
            vx_m_s: &self.vx_m_s[at..],
            vz_m_s: &self.vz_m_s[at..],
            omega_rad_s: &self.omega_rad_s[at..],
            radius_m: &self.radius_m[at..],
        }
    }

    /// The six arrays cut to the length of the first.
    #[inline(always)]
    fn cut(&self) -> Six<'a> {
        let len = self.x_m.len();
        (
            &self.x_m[..len],
            &self.z_m[..len],
            &self.vx_m_s[..len],
            &self.vz_m_s[..len],
            &self.omega_rad_s[..len],
            &self.radius_m[..len],
        )
    }
}

/// Pairs evaluated together by [`evaluate_batch`].
pub const BATCH: usize = 32;

/// The result of [`evaluate_batch`]: the force of each pair of the batch, in batch order, and
/// whether an overlap passed the quarantine limit.
#[derive(Debug, Clone)]
pub struct Batch {
    pub fx_n: [f64; BATCH],
    pub fz_n: [f64; BATCH],
    pub ft_n: [f64; BATCH],
    pub any_overlap: bool,
    // Inputs of the law, gathered from the grain arrays.
    dx: [f64; BATCH],
    dz: [f64; BATCH],
    dvx: [f64; BATCH],
    dvz: [f64; BATCH],
    spin: [f64; BATCH],
    rsum: [f64; BATCH],
    m_eff: [f64; BATCH],
    t: [f64; BATCH],
    overlap: [f64; BATCH],
    // The pairs' geometry, from the first of the law's two loops: d², d and 1/d.
    d2: [f64; BATCH],
    d: [f64; BATCH],
    inv_d: [f64; BATCH],
}

impl Default for Batch {
    fn default() -> Batch {
        Batch {
            fx_n: [0.0; BATCH],
            fz_n: [0.0; BATCH],
            ft_n: [0.0; BATCH],
            any_overlap: false,
            dx: [0.0; BATCH],
            dz: [0.0; BATCH],
            dvx: [0.0; BATCH],
            dvz: [0.0; BATCH],
            spin: [0.0; BATCH],
            rsum: [0.0; BATCH],
            m_eff: [0.0; BATCH],
            t: [0.0; BATCH],
            overlap: [0.0; BATCH],
            d2: [0.0; BATCH],
            d: [0.0; BATCH],
            inv_d: [0.0; BATCH],
        }
    }
}

/// Settings of the contact pass that do not change from pair to pair.
#[derive(Debug, Clone, Copy)]
pub struct PassSettings {
    pub law: ContactLaw,
    /// 1/k_t (0 if k_t = 0).
    pub inv_kt: f64,
    /// Time over which the tangential history is incremented (s).
    pub dt_s: f64,
    pub period_m: Option<f64>,
    /// An overlap above this may pass the quarantine limit (m): the limit (a fraction of the
    /// smaller radius of the pair) times the smallest radius of all grains, which no pair's
    /// limit is below. The pass only flags such an overlap; the caller checks the pair's own
    /// limit, which keeps the per-pair radius minimum out of the hot loop.
    pub overlap_alarm_m: f64,
}

/// Evaluates the contact law for up to [`BATCH`] pairs; the forces and the updated history are
/// left in `out` (the caller writes the history with [`Batch::write_history`] or holds it back
/// with [`Batch::defer_history`]), and `out.any_overlap` says whether an overlap passed
/// `overlap_alarm_m`. Each pair's first grain is read from `gi`, its second from `gj` (the same
/// window except for the pairs across the periodic seam, see `neighbours::Blocks`).
///
/// In passes, for speed: the indexed loads of the grain state first, then the law on plain
/// arrays (no indexing, no branches, so the compiler evaluates several pairs per instruction),
/// in two loops: the minimum image and the separation's sqrt and reciprocal, then the rest, so
/// that the long sqrt–divide chain of one pair overlaps the others'. One pair at a time, or the
/// whole law in one loop, is bound by that chain's latency. The history is written back by the
/// caller. Every expression is the one of the single-pair law, so the results are the same to
/// the bit.
#[inline(always)]
pub fn evaluate_batch(
    s: &PassSettings,
    gi: &GrainView,
    gj: &GrainView,
    pairs: &[Pair],
    out: &mut Batch,
) {
    let n = pairs.len().min(BATCH);
    let pairs = &pairs[..n];
    // All six arrays of a view cut to one length, so one bounds check per grain index covers
    // them all.
    let (xi, zi, vxi, vzi, omi, ri_) = gi.cut();
    let (xj, zj, vxj, vzj, omj, rj_) = gj.cut();
    let (loi, loj) = (gi.lo, gj.lo);
    for (k, p) in pairs.iter().enumerate() {
        // An index below the window's start wraps to a huge number: a bounds-check panic,
        // never a wrong grain.
        let i = (p.i as usize).wrapping_sub(loi);
        let j = (p.j as usize).wrapping_sub(loj);
        out.dx[k] = xj[j] - xi[i];
        out.dz[k] = zj[j] - zi[i];
        out.dvx[k] = vxj[j] - vxi[i];
        out.dvz[k] = vzj[j] - vzi[i];
        let (ri, rj) = (ri_[i], rj_[j]);
        out.spin[k] = omi[i] * ri + omj[j] * rj;
        out.rsum[k] = ri + rj;
        out.m_eff[k] = p.m_eff_kg;
        out.t[k] = p.t_m;
    }
    // The minimum image here on plain arrays, which the compiler turns into selects, rather than
    // in the indexed loop above, where its two compares were branches on every pair.
    let (l, half_l) = image_period(s.period_m);
    // The law in two loops: the separation's square root and reciprocal first, a short loop
    // the compiler overlaps across iterations, then the rest, whose chain without them is short.
    // One loop of the whole law was bound by that chain's latency.
    for k in 0..n {
        let dx = min_image_in(out.dx[k], l, half_l);
        out.dx[k] = dx;
        let (d2, d, inv_d) = separation(dx, out.dz[k]);
        out.d2[k] = d2;
        out.d[k] = d;
        out.inv_d[k] = inv_d;
    }
    let mut any = false;
    for k in 0..n {
        let f = law(
            &s.law,
            s.inv_kt,
            s.dt_s,
            LawInput {
                dx_m: out.dx[k],
                dz_m: out.dz[k],
                dvx_m_s: out.dvx[k],
                dvz_m_s: out.dvz[k],
                spin_m_s: out.spin[k],
                rsum_m: out.rsum[k],
                m_eff_kg: out.m_eff[k],
                t_m: out.t[k],
            },
            (out.d2[k], out.d[k], out.inv_d[k]),
        );
        out.fx_n[k] = f.fx_n;
        out.fz_n[k] = f.fz_n;
        out.ft_n[k] = f.ft_n;
        out.t[k] = f.t_m;
        out.overlap[k] = f.overlap_m;
        any |= f.overlap_m > s.overlap_alarm_m;
    }
    out.any_overlap = any;
}

/// A pair's updated history as the pass may hold it back: (t, overlap) (m).
pub type History = [f64; 2];

impl Batch {
    /// Writes the batch's updated history into its pairs (those given to [`evaluate_batch`]).
    #[inline(always)]
    pub fn write_history(&self, pairs: &mut [Pair]) {
        for (k, p) in pairs.iter_mut().take(BATCH).enumerate() {
            p.t_m = self.t[k];
            p.overlap_m = self.overlap[k];
        }
    }

    /// Writes the batch's updated history into `side` instead (one entry per pair), to be
    /// committed later with [`commit_history`] or dropped.
    #[inline(always)]
    pub fn defer_history(&self, side: &mut [History]) {
        for (k, h) in side.iter_mut().take(BATCH).enumerate() {
            *h = [self.t[k], self.overlap[k]];
        }
    }
}

/// Writes history held back by [`Batch::defer_history`] into the pairs.
pub fn commit_history(pairs: &mut [Pair], side: &[History]) {
    for (p, h) in pairs.iter_mut().zip(side) {
        p.t_m = h[0];
        p.overlap_m = h[1];
    }
}

/// What the law reads of one pair: separation x_j − x_i (minimum image), relative velocity of
/// j with respect to i, ω_i r_i + ω_j r_j, r_i + r_j, m_eff and the tangential history.
#[derive(Debug, Clone, Copy)]
pub struct LawInput {
    pub dx_m: f64,
    pub dz_m: f64,
    pub dvx_m_s: f64,
    pub dvz_m_s: f64,
    pub spin_m_s: f64,
    pub rsum_m: f64,
    pub m_eff_kg: f64,
    pub t_m: f64,
}

/// What the law gives for one pair: the force on i (j receives the opposite), the tangential
/// force along t̂ (n̂ × F), the new history and the overlap.
#[derive(Debug, Clone, Copy)]
pub struct LawOutput {
    pub fx_n: f64,
    pub fz_n: f64,
    pub ft_n: f64,
    pub t_m: f64,
    pub overlap_m: f64,
}

/// The squared distance d² between two centres (dx, dz) apart, d and 1/d: what [`law`] needs
/// of the pair's geometry.
#[inline(always)]
fn separation(dx_m: f64, dz_m: f64) -> (f64, f64, f64) {
    let d2 = dx_m * dx_m + dz_m * dz_m;
    let d = d2.sqrt();
    (d2, d, 1.0 / d)
}

/// The contact law of one pair (see the module documentation), given its [`separation`]
/// (computed apart so that a batch can take all its pairs' square roots in a loop of their
/// own, see [`evaluate_batch`]).
///
/// Written without branches: whether a candidate pair touches changes from pair to pair in no
/// pattern a branch predictor can learn (about half of the list touches), so both outcomes are
/// computed and the result selected. On a pair that does not touch d² ≥ (r_i + r_j)² > 0, so
/// the discarded division is finite.
#[inline(always)]
fn law(
    law: &ContactLaw,
    inv_kt: f64,
    dt_s: f64,
    p: LawInput,
    (d2, d, inv): (f64, f64, f64),
) -> LawOutput {
    let rsum = p.rsum_m;
    let touching = d2 < rsum * rsum;
    let nx = p.dx_m * inv;
    let nz = p.dz_m * inv;
    let overlap = rsum - d;
    // Relative velocity of j's contact point with respect to i's: normal part, and tangential
    // part along t̂ = (−n_z, n_x) (the grains' spins move the contact points along −t̂).
    let vn = p.dvx_m_s * nx + p.dvz_m_s * nz;
    let vt = p.dvz_m_s * nx - p.dvx_m_s * nz - p.spin_m_s;
    let fn_scalar = -law.normal_stiffness_n_m * overlap + law.normal_damping_1_s * p.m_eff_kg * vn;
    let t = p.t_m + vt * dt_s;
    let ft = law.tangential_stiffness_n_m * t;
    let cap = law.friction * fn_scalar.abs();
    // Sliding: the spring is reset to the Coulomb cap.
    let sliding = ft.abs() > cap;
    let ft = if sliding { cap.copysign(ft) } else { ft };
    let t = if sliding { ft * inv_kt } else { t };
    // A contact that opens forgets its history and exerts no force.
    let keep = |v: f64| if touching { v } else { 0.0 };
    LawOutput {
        fx_n: keep(fn_scalar * nx - ft * nz),
        fz_n: keep(fn_scalar * nz + ft * nx),
        ft_n: keep(ft),
        t_m: keep(t),
        overlap_m: overlap,
    }
}
