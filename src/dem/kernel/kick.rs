//! Velocity-Verlet kicks of a contiguous run of grains: the half kick, the drift with its
//! periodic wrap and rebuild-distance test, the two half kicks the lockstep fuses, and the
//! finish that turns a grain's complete contact sums into its force and torque first; the top
//! wall's rigid move of its grains. Branch-free over the grains (bit selects), so the loops
//! vectorise; the arithmetic of every form is that of the plain half kick.

use super::{Width, width};
use crate::dem::grains::{GrainKind, Rest, State};
use crate::dem::neighbours::min_image;
use crate::dem::walls::TopWall;

dispatch_wide!(kick_dispatch, kick_body, (s: &KickSettings, kind: Kick, offset: usize, a: KickArrays, sums: Option<Sums>) -> KickOut);

/// What one pass of [`kick_block`] over a block of grains does.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Kick {
    /// A half kick.
    Half,
    /// A half kick and the drift.
    HalfDrift,
    /// Two half kicks with the same forces, then the drift: the second half kick of a step and
    /// the first of the next, as the two-thread lockstep runs them (nothing reads the state
    /// between them there).
    TwoHalvesDrift,
}

/// [`kick_block`] for the [`Kick`] chosen at run time, finishing `sums` first if given.
#[inline(always)]
pub(crate) fn kick_body(
    s: &KickSettings,
    kind: Kick,
    offset: usize,
    a: KickArrays,
    sums: Option<Sums>,
) -> KickOut {
    match (kind, sums) {
        (Kick::Half, None) => kick_block::<false, false, false>(s, offset, a, Sums::none()),
        (Kick::HalfDrift, None) => kick_block::<true, false, false>(s, offset, a, Sums::none()),
        (Kick::TwoHalvesDrift, None) => kick_block::<true, true, false>(s, offset, a, Sums::none()),
        (Kick::Half, Some(f)) => kick_block::<false, false, true>(s, offset, a, f),
        (Kick::HalfDrift, Some(f)) => kick_block::<true, false, true>(s, offset, a, f),
        (Kick::TwoHalvesDrift, Some(f)) => kick_block::<true, true, true>(s, offset, a, f),
    }
}

/// x moved back into [0, l) by one period, for x in (−l, 2l) (a drift of less than a period
/// from a wrapped position). There it gives the bits of `x.rem_euclid(l)`, with which the
/// simulation wraps the positions it is given: for x ≥ l both compute x − l (exact by
/// Sterbenz), for x < 0 both compute x + l, and otherwise both return x
/// (`integrate::tests::wrap_once_is_rem_euclid`).
#[inline(always)]
pub(crate) fn wrap_once(x: f64, l: f64) -> f64 {
    if x >= l {
        x - l
    } else if x < 0.0 {
        x + l
    } else {
        x
    }
}

/// The constants of one kick.
#[derive(Clone, Copy)]
pub(crate) struct KickSettings {
    pub(crate) half_dt_s: f64,
    pub(crate) drift_dt_s: f64,
    /// A squared displacement since the last build above this asks for a rebuild (m²).
    pub(crate) rebuild_d2_m2: f64,
    pub(crate) gx: f64,
    pub(crate) gz: f64,
    pub(crate) gamma: f64,
    pub(crate) period: Option<f64>,
    /// With `DRIFT`, the top wall's grains are moved rigidly with the wall by the thread that
    /// owns their block (not serially by the caller: a serial loop over a row of wall grains
    /// spread over every block moved their cache lines between the cores every step).
    pub(crate) top_wall: Option<WallMove>,
}

/// One step's rigid move of the top wall's grains: the wall's velocity, and its shift.
#[derive(Clone, Copy)]
pub(crate) struct WallMove {
    pub(crate) v_m_s: [f64; 2],
    pub(crate) shift_m: [f64; 2],
    pub(crate) period_m: Option<f64>,
}

impl WallMove {
    /// The wall `w`'s half kick and drift over `drift_dt_s`, and the move of its grains that
    /// follows (x wrapped into `period_m`).
    pub(crate) fn kick_drift(
        w: &mut TopWall,
        half_dt_s: f64,
        drift_dt_s: f64,
        period_m: Option<f64>,
    ) -> WallMove {
        let shift_m = w.kick_drift(half_dt_s, drift_dt_s);
        WallMove {
            v_m_s: w.v_m_s,
            shift_m,
            period_m,
        }
    }

    /// Moves one top-wall grain (its position, x wrapped into the period, and velocity). The
    /// kick and the lockstep's copies of the other thread's wall grains both move them here,
    /// so both hold the same bits.
    #[inline(always)]
    pub(crate) fn apply(&self, x: &mut f64, z: &mut f64, vx: &mut f64, vz: &mut f64) {
        let nx = *x + self.shift_m[0];
        *x = match self.period_m {
            Some(l) => wrap_once(nx, l),
            None => nx,
        };
        *z += self.shift_m[1];
        *vx = self.v_m_s[0];
        *vz = self.v_m_s[1];
    }
}

/// All ones for a free grain, else zero: the mask of [`pick`].
#[inline(always)]
pub(crate) fn free_mask(free: bool) -> u64 {
    0u64.wrapping_sub(u64::from(free))
}

/// `a` where `mask` is all ones, `b` where it is zero, by bits.
///
/// Why not `if`: an `if` whose other arm is the value already in the array is compiled (on
/// AVX2) into a masked store, which is slow on AMD's cores and from which a later load of the
/// same entry cannot be forwarded. The kick read its new state back for the finiteness test
/// and stalled there; the test therefore uses the values in registers, and whole stores keep
/// the store-to-load forwarding.
#[inline(always)]
pub(crate) fn pick(mask: u64, a: f64, b: f64) -> f64 {
    f64::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask))
}

/// The grain arrays one kick reads and writes (a contiguous block of grains): `g.fx`, `g.fz`,
/// `g.tq` are read by the kick, and written first by a kick that finishes [`Sums`].
pub(crate) struct KickArrays<'a> {
    pub(crate) state: State<'a>,
    pub(crate) g: Rest<'a>,
    pub(crate) rx: &'a [f64],
    pub(crate) rz: &'a [f64],
    /// The block's top-wall grains (ascending absolute indices), which `top_wall` moves.
    pub(crate) top: &'a [u32],
}

/// One grain's finished sums `[Σfx, Σfz, Σ(tangential force), _]`: its force (plus the
/// external force `ext`) and torque, and whether one of them is not finite (x·0 is NaN exactly
/// when x is not finite: one or-flag, no branch per grain).
#[inline(always)]
pub(crate) fn finish_grain(sum: [f64; 4], r: f64, ext_x: f64, ext_z: f64) -> ([f64; 3], bool) {
    let [sx, sz, sc, _] = sum;
    let t = r * sc;
    let bad = ((sx * 0.0 + sz * 0.0) + t * 0.0).is_nan();
    ([sx + ext_x, sz + ext_z, t], bad)
}

/// The first grain whose finished sums are not finite (what [`finish_grain`] flags).
pub(crate) fn first_bad_sum(acc: &[[f64; 4]], r: &[f64]) -> Option<usize> {
    (0..acc.len()).find(|&k| {
        let [sx, sz, sc, _] = acc[k];
        !(sx.is_finite() && sz.is_finite() && (r[k] * sc).is_finite())
    })
}

/// The complete contact sums of a kick's grains, which a kick that finishes them turns into
/// their forces and torques (plus the external force), as [`Win::finish`] does, and resets to
/// zero.
pub(crate) struct Sums<'a> {
    pub(crate) acc: &'a mut [[f64; 4]],
    pub(crate) r: &'a [f64],
    pub(crate) ext_x: &'a [f64],
    pub(crate) ext_z: &'a [f64],
}

impl Sums<'_> {
    /// For a kick that finishes nothing.
    pub(crate) fn none() -> Sums<'static> {
        Sums {
            acc: &mut [],
            r: &[],
            ext_x: &[],
            ext_z: &[],
        }
    }
}

/// What one kick found: the first grain whose force or torque was not finite (a kick that
/// finished its sums; `usize::MAX`: none), the first whose state became non-finite, and whether
/// a free grain moved past the rebuild distance.
#[derive(Clone, Copy)]
pub(crate) struct KickOut {
    pub(crate) bad_force: usize,
    pub(crate) bad_state: usize,
    pub(crate) moved: bool,
}

/// Half kick (and with `DRIFT` the drift) of the free grains of one block whose first grain has
/// index `offset`, and with `DRIFT` and `top_wall` the rigid move of its top-wall grains
/// (see [`KickSettings`]): returns the first grain whose state became non-finite and whether a
/// free grain moved more than the rebuild distance since the last build (a NaN displacement
/// counts: it means "rebuild", and the finite check reports it), in a [`KickOut`].
///
/// Without branches on the grain: the wall grains are written back unchanged (bit selects,
/// [`pick`], instead of `continue`; the top wall's are moved after the loop, over the block's
/// members), and finiteness is tested once per block through x·0 (NaN exactly when x is not
/// finite), the offender looked up again only when there is one. The block's results are
/// or-reductions, not a running sum or maximum, so the compiler can evaluate several grains per
/// instruction. Every arithmetic expression is the one of the branching form.
///
/// With `TWICE`, the velocities take a first half kick with the same constants before the one
/// the drift uses, each the arithmetic of a half kick of its own (so the bits of two passes).
/// A free grain's state that is not finite after the first stays so after the second (a NaN
/// or infinite velocity or position does not become finite by a kick or a drift), so one test
/// at the end finds what two passes' tests would.
///
/// With `FINISH`, each grain's forces and torque are first made from its `sums`
/// ([`finish_grain`]) and stored, and the sums reset to zero after the loop, as
/// `Win::finish` without a kick does in a pass of its own (fused, the grains' arrays are read
/// once instead of twice).
#[inline(always)]
pub(crate) fn kick_block<const DRIFT: bool, const TWICE: bool, const FINISH: bool>(
    s: &KickSettings,
    offset: usize,
    a: KickArrays,
    sums: Sums,
) -> KickOut {
    let n = a.state.x.len();
    let (st, g) = (a.state, a.g);
    let (x, z, vx, vz, rot, om) = (
        &mut st.x[..n],
        &mut st.z[..n],
        &mut st.vx[..n],
        &mut st.vz[..n],
        &mut g.rot[..n],
        &mut st.om[..n],
    );
    let (fx, fz, tq) = (&mut g.fx[..n], &mut g.fz[..n], &mut g.tq[..n]);
    let m = if FINISH { n } else { 0 };
    let (acc, r, ext_x, ext_z) = (
        &mut sums.acc[..m],
        &sums.r[..m],
        &sums.ext_x[..m],
        &sums.ext_z[..m],
    );
    let (im, ii, kind, rx, rz) = (&g.im[..n], &g.ii[..n], &g.kind[..n], &a.rx[..n], &a.rz[..n]);
    let (h, gamma) = (s.half_dt_s, s.gamma);
    let (periodic, l) = match s.period {
        Some(l) => (true, l),
        None => (false, 0.0),
    };
    let wrap = |x: f64| if periodic { wrap_once(x, l) } else { x };
    let mut moved = false;
    let mut nonfinite = false;
    let mut bad_sum = false;
    for k in 0..n {
        let (fxk, fzk, tqk) = if FINISH {
            let (f, bad) = finish_grain(acc[k], r[k], ext_x[k], ext_z[k]);
            bad_sum |= bad;
            (fx[k], fz[k], tq[k]) = (f[0], f[1], f[2]);
            (f[0], f[1], f[2])
        } else {
            (fx[k], fz[k], tq[k])
        };
        let take_new = free_mask(kind[k] == GrainKind::Free);
        let free = take_new != 0;
        let (x0, z0, vx0, vz0, om0) = (x[k], z[k], vx[k], vz[k], om[k]);
        let mut nvx = vx0 + h * (fxk * im[k] + s.gx - gamma * vx0);
        let mut nvz = vz0 + h * (fzk * im[k] + s.gz - gamma * vz0);
        let mut nom = om0 + h * (tqk * ii[k] - gamma * om0);
        if TWICE {
            nvx = nvx + h * (fxk * im[k] + s.gx - gamma * nvx);
            nvz = nvz + h * (fzk * im[k] + s.gz - gamma * nvz);
            nom = nom + h * (tqk * ii[k] - gamma * nom);
        }
        let (vx1, vz1, om1) = (
            pick(take_new, nvx, vx0),
            pick(take_new, nvz, vz0),
            pick(take_new, nom, om0),
        );
        vx[k] = vx1;
        vz[k] = vz1;
        om[k] = om1;
        let (mut x1, mut z1) = (x0, z0);
        if DRIFT {
            let nx = wrap(x0 + s.drift_dt_s * nvx);
            let nz = z0 + s.drift_dt_s * nvz;
            let nrot = rot[k] + s.drift_dt_s * nom;
            (x1, z1) = (pick(take_new, nx, x0), pick(take_new, nz, z0));
            x[k] = x1;
            z[k] = z1;
            rot[k] = pick(take_new, nrot, rot[k]);
            let dx = if periodic {
                min_image(nx - rx[k], Some(l))
            } else {
                nx - rx[k]
            };
            let dz = nz - rz[k];
            let d2 = dx * dx + dz * dz;
            moved |= free & (d2 > s.rebuild_d2_m2 || d2.is_nan());
        }
        // From the values in registers, not read back from the arrays (see `pick`).
        let p = (x1 * 0.0 + z1 * 0.0) + (vx1 * 0.0 + vz1 * 0.0) + om1 * 0.0;
        nonfinite |= free & p.is_nan();
    }
    // The top wall's grains in a loop of their own: a third select per array in the loop above
    // cost more (on AVX2, 1.5 of its 7.7 ns per grain) than visiting the block's few members.
    if DRIFT && let Some(w) = &s.top_wall {
        for &g in a.top {
            let k = g as usize - offset;
            w.apply(&mut x[k], &mut z[k], &mut vx[k], &mut vz[k]);
        }
    }
    let mut bad = usize::MAX;
    if nonfinite {
        bad = (0..n)
            .find(|&k| {
                kind[k] == GrainKind::Free
                    && !(x[k].is_finite()
                        && z[k].is_finite()
                        && vx[k].is_finite()
                        && vz[k].is_finite()
                        && om[k].is_finite())
            })
            .map_or(usize::MAX, |k| offset + k);
    }
    let mut bad_force = usize::MAX;
    if FINISH {
        if bad_sum {
            bad_force = first_bad_sum(acc, r).map_or(usize::MAX, |k| offset + k);
        }
        acc.fill([0.0; 4]);
    }
    KickOut {
        bad_force,
        bad_state: bad,
        moved,
    }
}
