//! The contact passes: the law over a run of pairs in list order, each pair's force added to
//! both of its grains at once (Newton's third law), within one window of grains, across the
//! periodic seam between two windows, or to the owned grains only (the lockstep's boundary
//! pairs). What order the passes run in is the schedules' business; each pass adds its pairs in
//! list order.

use super::contact::{self, BATCH, Batch, GrainView, History, Pair, PassSettings};
use super::{Width, width};

dispatch_wide!(scatter_pass, scatter_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_defer_pass, scatter_defer_pass_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], side: &mut [History], acc: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_seam_pass, scatter_seam_pass_body, (s: &PassSettings, vi: &GrainView, vj: &GrainView, pairs: &mut [Pair], acc_i: &mut [[f64; 4]], acc_j: &mut [[f64; 4]]) -> bool);
dispatch_wide!(scatter_owned, scatter_owned_body, (s: &PassSettings, view: &GrainView, pairs: &mut [Pair], lo: usize, acc: &mut [[f64; 4]]) -> bool);

/// A pair's force (fx, fz) and tangential force ft added to the sums of its first grain …
#[inline(always)]
pub(crate) fn add_to_first(sum: &mut [f64; 4], f: [f64; 3]) {
    sum[0] += f[0];
    sum[1] += f[1];
    sum[2] += f[2];
}

/// … and to its second grain: the reaction (−fx, −fz); ft enters both grains' torque with the
/// same sign (each is later scaled by its own radius).
#[inline(always)]
pub(crate) fn add_to_second(sum: &mut [f64; 4], f: [f64; 3]) {
    sum[0] -= f[0];
    sum[1] -= f[1];
    sum[2] += f[2];
}

/// The contact pass over `pairs` (in list order), each pair's force added to both of its
/// grains at once. `acc` holds the sums of the grains of `view`'s window (grain k at
/// `k - view.lo`). Returns whether an overlap passed the quarantine alarm.
#[inline(always)]
pub(crate) fn scatter_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    acc: &mut [[f64; 4]],
) -> bool {
    scatter::<false>(s, view, pairs, &mut [], acc)
}

/// As [`scatter_pass_body`], the updated history held back in `side` (one entry per pair).
#[inline(always)]
pub(crate) fn scatter_defer_pass_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    side: &mut [History],
    acc: &mut [[f64; 4]],
) -> bool {
    scatter::<true>(s, view, pairs, side, acc)
}

#[inline(always)]
pub(crate) fn scatter<const DEFER: bool>(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    side: &mut [History],
    acc: &mut [[f64; 4]],
) -> bool {
    let mut batch = Batch::default();
    let lo = view.lo;
    let mut any_overlap = false;
    for (c, chunk) in pairs.chunks_mut(BATCH).enumerate() {
        contact::evaluate_batch(s, view, view, chunk, &mut batch);
        if DEFER {
            batch.defer_history(&mut side[c * BATCH..c * BATCH + chunk.len()]);
        } else {
            batch.write_history(chunk);
        }
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let (i, j) = (
                (p.i as usize).wrapping_sub(lo),
                (p.j as usize).wrapping_sub(lo),
            );
            let (fx, fz, ft) = (batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]);
            add_to_first(&mut acc[i], [fx, fz, ft]);
            add_to_second(&mut acc[j], [fx, fz, ft]);
        }
    }
    any_overlap
}

/// The contact pass over `pairs` (in list order) of one thread of the lockstep, whose grains
/// are `lo..lo + acc.len()` (their sums in `acc`), for pairs that may reach into the other
/// thread's grains: each pair's terms go only to those of its grains that are this thread's
/// (the other thread adds the rest, from its own copy of the pair). `view` holds every grain
/// the pairs read (from index 0).
#[inline(always)]
pub(crate) fn scatter_owned_body(
    s: &PassSettings,
    view: &GrainView,
    pairs: &mut [Pair],
    lo: usize,
    acc: &mut [[f64; 4]],
) -> bool {
    let mut batch = Batch::default();
    let mut any_overlap = false;
    let m = acc.len();
    for chunk in pairs.chunks_mut(BATCH) {
        contact::evaluate_batch(s, view, view, chunk, &mut batch);
        batch.write_history(chunk);
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let f = [batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]];
            let (i, j) = (
                (p.i as usize).wrapping_sub(lo),
                (p.j as usize).wrapping_sub(lo),
            );
            if i < m {
                add_to_first(&mut acc[i], f);
            }
            if j < m {
                add_to_second(&mut acc[j], f);
            }
        }
    }
    any_overlap
}

/// As [`scatter_pass_body`] for pairs whose first grain is in window `vi` (sums `acc_i`) and
/// second in window `vj` (sums `acc_j`): the pairs across the periodic seam.
#[inline(always)]
pub(crate) fn scatter_seam_pass_body(
    s: &PassSettings,
    vi: &GrainView,
    vj: &GrainView,
    pairs: &mut [Pair],
    acc_i: &mut [[f64; 4]],
    acc_j: &mut [[f64; 4]],
) -> bool {
    seam_pairs(s, vi, vj, pairs, acc_j, |p, f| {
        add_to_first(&mut acc_i[(p.i as usize).wrapping_sub(vi.lo)], f);
    })
}

/// The seam pairs' loop: each pair's terms go to its second grain's sum in `acc_j` (window
/// `vj`) and, through `first`, wherever the caller keeps its first grain's.
#[inline(always)]
pub(crate) fn seam_pairs(
    s: &PassSettings,
    vi: &GrainView,
    vj: &GrainView,
    pairs: &mut [Pair],
    acc_j: &mut [[f64; 4]],
    mut first: impl FnMut(&Pair, [f64; 3]),
) -> bool {
    let mut batch = Batch::default();
    let mut any_overlap = false;
    for chunk in pairs.chunks_mut(BATCH) {
        contact::evaluate_batch(s, vi, vj, chunk, &mut batch);
        batch.write_history(chunk);
        any_overlap |= batch.any_overlap;
        for (k, p) in chunk.iter().enumerate() {
            let f = [batch.fx_n[k], batch.fz_n[k], batch.ft_n[k]];
            first(p, f);
            add_to_second(&mut acc_j[(p.j as usize).wrapping_sub(vj.lo)], f);
        }
    }
    any_overlap
}
