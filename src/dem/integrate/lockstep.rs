//! The lockstep run of the two-thread team: both threads stay inside one [`Team::join`] for
//! many steps, each doing its half of every stage of every step, and hand each other three
//! messages per step through [`Post`]s instead of ending a parallel region twice a step.
//!
//! Why: a TSC probe of `Team::join` (session 11) timed the L = 72 d two-thread step of
//! [`Simulation::step_with`] at ≈ 56 µs on a slow hour of the host; each of its two regions
//! cost ≈ 0.5 µs to wake the helper and ≈ 1.1–1.7 µs to see it finish, the helper's halves
//! ran ≈ 1–1.4 µs longer than the caller's, and the caller's serial code between and around
//! them (the wall's sums and kicks, the regions' set-up) took ≈ 3 µs a step while the helper
//! idled: together about a sixth of the step. Here each thread computes the top wall's few
//! scalars itself, from the same sums in the same order (so both hold the same bits), and
//! waits only where it needs the other's grains.
//!
//! The step is that of `step_with` on the team, to the bit: the same units (the caller owns
//! blocks 0..2m, the helper 2m..B, 2m as in `run_units`), the same kick, drift and phase A
//! (history held back), the same phase B with the two borrowed blocks of
//! [`Simulation::force_phases_two`], the same finish. Per step k, in order:
//!
//! 1. both: the top wall's half kick and drift; kick, drift and phase A of their own units;
//!    then each posts its region's flags (`region_a`) and waits for the other's. After that
//!    exchange the caller may touch block 2m (the helper's) and the helper block 0.
//! 2. If a grain moved past the rebuild distance, the wall did, or a state is not finite, both
//!    stop here; the caller ends the step on the usual path (`step_after_phase_a`).
//! 3. Phase B and the finish as in `force_phases_two`: the caller, after adding block 2m − 1's
//!    pairs, posts `lent_back` (block 2m is the helper's again); the helper, after block
//!    B − 1's seam pairs, posts its `lent_back` (block 0 is the caller's again). Each waits
//!    for the other's before finishing that block.
//! 4. Each posts its flags (`region_b`) and waits for the other's; then both read the top
//!    wall's row (its grains' forces, copied there by both threads' finish) and sum it in
//!    member order, set the wall's acceleration and give it its second half kick. A step with
//!    an overlap alarm, a non-finite force or state, or a non-finite wall acceleration stops
//!    here instead, before the wall's update, and the caller ends it on the usual path
//!    (`forces_checked`, `step_end`).
//!
//! Grain data is reached through [`Shared`], raw pointers to the step's arrays from which
//! each thread makes the windows it owns at each moment; the posts are what order those
//! moments (Release / Acquire), as the borrows of `force_phases_two`'s relays did there.
//!
//! Each post of step k is read before its sender's next one (k + 1): `region_a` and
//! `lent_back` of k + 1 are sent after the sender has received the other's `region_b` of k,
//! which the other sends after reading them; `region_b` of k + 1 is sent after the sender has
//! received the other's `region_a` of k + 1, which the other sends after reading `region_b`
//! of k. The top wall's row is read by both threads after `region_b`; the phase-A windows of
//! the next step tap scratch copies of the rows, so no reference into them is alive then.

use std::sync::atomic::AtomicBool;

use super::super::team::{AbortOnPanic, Post, Team};
use super::{
    Blocks, Exec, GrainKind, Grains, History, Job, KickSettings, Pair, PassSettings, RegionOut,
    Simulation, Tap, Taps, TopWall, Units, WallGrains, Win, contact, run_units, scatter_pass,
    scatter_seam_pass,
};

/// Where a lockstep run stopped.
pub(super) enum Stopped {
    /// Every step asked for ran to its end.
    Done,
    /// The next step stopped after its kick, drift and phase A (the flags merged from both
    /// threads): a list rebuild, or a non-finite state.
    AfterPhaseA(RegionOut),
    /// The next step stopped after its contact pass and fused kick, before the wall's update
    /// (the flags merged, phase A's overlap included): an overlap alarm, a non-finite force or
    /// state, or a non-finite wall acceleration from the wall's sum.
    AfterForces(RegionOut),
}

/// The posts of one lockstep run: one of each kind per thread (index 0 the caller's).
struct Posts {
    region_a: [Post<RegionOut>; 2],
    lent_back: [Post<()>; 2],
    region_b: [Post<RegionOut>; 2],
    abort: AtomicBool,
}

/// Raw access to the arrays a step writes, shared by both threads of a lockstep run; each
/// makes from it only the windows the protocol of the module gives it at that moment.
struct Shared<'a> {
    n: usize,
    x: *mut f64,
    z: *mut f64,
    vx: *mut f64,
    vz: *mut f64,
    rot: *mut f64,
    om: *mut f64,
    fx: *mut f64,
    fz: *mut f64,
    tq: *mut f64,
    acc: *mut [f64; 4],
    r: &'a [f64],
    im: &'a [f64],
    ii: &'a [f64],
    ext_x: &'a [f64],
    ext_z: &'a [f64],
    rx: &'a [f64],
    rz: &'a [f64],
    kind: &'a [GrainKind],
    pairs: *mut Pair,
    n_pairs: usize,
    side: *mut History,
    rows: [RawRow<'a>; 2],
    _borrow: std::marker::PhantomData<&'a mut ()>,
}

/// One wall's row ([`super::WallRow`]) with its forces behind a raw pointer.
struct RawRow<'a> {
    members: &'a [u32],
    rank: &'a [u32],
    force_n: *mut [f64; 2],
}

// SAFETY: the pointers come from exclusive borrows held for the whole run (`_borrow`), and the
// two threads touch disjoint parts of them at any moment, ordered by the posts (module docs).
unsafe impl Sync for Shared<'_> {}

impl<'a> Shared<'a> {
    fn new(
        g: &'a mut Grains,
        acc: &'a mut [[f64; 4]],
        pairs: &'a mut [Pair],
        side: &'a mut [History],
        (rx, rz): (&'a [f64], &'a [f64]),
        walls: &'a mut WallGrains,
    ) -> Shared<'a> {
        let row = |w: &'a mut super::WallRow| RawRow {
            members: &w.members,
            rank: &w.rank,
            force_n: w.force_n.as_mut_ptr(),
        };
        let WallGrains { top, bottom } = walls;
        Shared {
            n: g.x_m.len(),
            x: g.x_m.as_mut_ptr(),
            z: g.z_m.as_mut_ptr(),
            vx: g.vx_m_s.as_mut_ptr(),
            vz: g.vz_m_s.as_mut_ptr(),
            rot: g.rotation_rad.as_mut_ptr(),
            om: g.omega_rad_s.as_mut_ptr(),
            fx: g.fx_n.as_mut_ptr(),
            fz: g.fz_n.as_mut_ptr(),
            tq: g.torque_n_m.as_mut_ptr(),
            acc: acc.as_mut_ptr(),
            r: &g.radius_m,
            im: &g.inv_mass_1_kg,
            ii: &g.inv_inertia_1_kg_m2,
            ext_x: &g.ext_fx_n,
            ext_z: &g.ext_fz_n,
            rx,
            rz,
            kind: &g.kind,
            n_pairs: pairs.len(),
            pairs: pairs.as_mut_ptr(),
            side: side.as_mut_ptr(),
            rows: [row(top), row(bottom)],
            _borrow: std::marker::PhantomData,
        }
    }

    /// The window of grains `lo..hi`.
    ///
    /// # Safety
    /// No other live window (on either thread) overlaps `lo..hi` until this one is dropped.
    unsafe fn win(&self, lo: usize, hi: usize) -> Win<'_> {
        let rows = [self.rows[0].force_n, self.rows[1].force_n];
        // SAFETY: the caller's guarantee; the rows' entries are the window's grains'.
        unsafe { self.win_over(lo, hi, rows) }
    }

    /// The window of grains `lo..hi` whose wall taps point into `scratch` (one vector per
    /// row, each the row's length) instead of the rows: for phase A, which never writes the
    /// taps, so that a thread in phase A of step k + 1 holds no reference into the rows while
    /// the other, still in step k, reads the top row's sum ([`Self::top_force_n`]).
    ///
    /// # Safety
    /// As [`Self::win`].
    unsafe fn win_scratch<'s>(
        &'s self,
        lo: usize,
        hi: usize,
        scratch: &'s mut [Vec<[f64; 2]>; 2],
    ) -> Win<'s> {
        assert!(
            scratch[0].len() == self.rows[0].members.len()
                && scratch[1].len() == self.rows[1].members.len()
        );
        let rows = [scratch[0].as_mut_ptr(), scratch[1].as_mut_ptr()];
        // SAFETY: the caller's guarantee for the grains; `scratch` is this thread's alone.
        unsafe { self.win_over(lo, hi, rows) }
    }

    /// The window of grains `lo..hi`, its taps writing the rows' forces at `force_n`.
    ///
    /// # Safety
    /// As [`Self::win`], and `force_n[r]` points to an array as long as row r, valid and
    /// not otherwise referenced while the window lives.
    unsafe fn win_over(&self, lo: usize, hi: usize, force_n: [*mut [f64; 2]; 2]) -> Win<'_> {
        assert!(lo <= hi && hi <= self.n);
        let m = hi - lo;
        // SAFETY: in bounds (above), and exclusive by the caller's guarantee.
        let mut_slice = |p: *mut f64| unsafe { std::slice::from_raw_parts_mut(p.add(lo), m) };
        let tap = |row: &RawRow<'a>, force_n: *mut [f64; 2]| {
            let (c0, c1) = (row.rank[lo] as usize, row.rank[hi] as usize);
            Tap {
                members: &row.members[c0..c1],
                // SAFETY: a window's members are its own grains', exclusive as they are.
                force_n: unsafe { std::slice::from_raw_parts_mut(force_n.add(c0), c1 - c0) },
                rank: row.rank,
                first: c0 as u32,
            }
        };
        Win {
            lo,
            x: mut_slice(self.x),
            z: mut_slice(self.z),
            vx: mut_slice(self.vx),
            vz: mut_slice(self.vz),
            rot: mut_slice(self.rot),
            om: mut_slice(self.om),
            fx: mut_slice(self.fx),
            fz: mut_slice(self.fz),
            tq: mut_slice(self.tq),
            // SAFETY: as the grain arrays.
            acc: unsafe { std::slice::from_raw_parts_mut(self.acc.add(lo), m) },
            r: &self.r[lo..hi],
            im: &self.im[lo..hi],
            ii: &self.ii[lo..hi],
            ext_x: &self.ext_x[lo..hi],
            ext_z: &self.ext_z[lo..hi],
            rx: &self.rx[lo..hi],
            rz: &self.rz[lo..hi],
            kind: &self.kind[lo..hi],
            taps: Taps {
                top: tap(&self.rows[0], force_n[0]),
                bottom: tap(&self.rows[1], force_n[1]),
            },
        }
    }

    /// Pairs `lo..hi` and their side buffer.
    ///
    /// # Safety
    /// As [`Self::win`], for pairs.
    // Mutable slices from a shared `Shared` are its purpose: the exclusivity is the protocol's.
    #[allow(clippy::mut_from_ref)]
    unsafe fn pairs(&self, lo: usize, hi: usize) -> (&mut [Pair], &mut [History]) {
        assert!(lo <= hi && hi <= self.n_pairs);
        // SAFETY: in bounds, and exclusive by the caller's guarantee.
        unsafe {
            (
                std::slice::from_raw_parts_mut(self.pairs.add(lo), hi - lo),
                std::slice::from_raw_parts_mut(self.side.add(lo), hi - lo),
            )
        }
    }

    /// The top wall's contact force: its row in member order, as [`super::WallRow::sum_n`].
    ///
    /// # Safety
    /// No thread holds a window over the rows now: both have posted `region_b` of this step
    /// (so their phase-B windows are gone), and the phase-A windows of the next step tap
    /// scratch copies ([`Self::win_scratch`]); the next write of the rows (a phase-B finish)
    /// follows the other's `region_a` of the next step, which comes after this read.
    unsafe fn top_force_n(&self) -> [f64; 2] {
        let row = &self.rows[0];
        let mut s = [0.0; 2];
        for k in 0..row.members.len() {
            // SAFETY: in bounds; no thread writes the row now (the caller's guarantee).
            let f = unsafe { *row.force_n.add(k) };
            s[0] += f[0];
            s[1] += f[1];
        }
        s
    }
}

/// What one thread of a lockstep run needs besides the grain data.
struct Plan<'p> {
    blocks: &'p Blocks,
    n: usize,
    /// First block of the helper (2m).
    m2: usize,
    pass: PassSettings,
    /// The first kick of a step, without the wall's velocity and shift.
    first: KickSettings,
    /// The second (fused) kick of a step.
    second: KickSettings,
    half_dt_s: f64,
    dt_s: f64,
    rebuild_d2_m2: f64,
    gravity_m_s2: [f64; 2],
    wall_at_build_m: [f64; 2],
    steps: u64,
}

/// One thread's result: the steps it completed, where it stopped, and its copy of the wall.
struct SideOut {
    done: u64,
    stopped: Stopped,
    top: Option<TopWall>,
}

impl Simulation {
    /// Whether [`Self::lockstep`] can take the next steps: a list built for these grains
    /// (its reference positions), with at least four blocks and no leftover pairs, as
    /// `force_phases_two` needs.
    pub(super) fn lockstep_fits(&self) -> bool {
        let b = &self.list.blocks;
        let nb = b.count();
        nb >= 4
            && b.leftover(self.list.pairs.len()) == 0
            && self.list.reference_positions().0.len() == self.grains.len()
    }

    /// Up to `steps` steps in lockstep on the team (module docs): returns the steps completed
    /// and where it stopped; a stopped step is left for the caller to end (see [`Stopped`]).
    /// Call only inside the team's run (its helper serving) and when [`Self::lockstep_fits`].
    pub(super) fn lockstep(&mut self, team: &Team, steps: u64) -> (u64, Stopped) {
        self.size_scratch();
        let dt = self.opts.dt_s;
        let h = 0.5 * dt;
        let rebuild_d2 = 0.25 * self.opts.skin_m * self.opts.skin_m;
        let pass = self.pass_settings(dt);
        let first = self.kick_settings(h, dt, rebuild_d2, None);
        let second = self.kick_settings(h, 0.0, rebuild_d2, None);
        let gravity = self.opts.gravity_m_s2;
        let wall_at_build = self.wall_at_build_m;
        let top = self.top.clone();
        let (pairs, blocks, rx, rz) = self.list.parts();
        let nb = blocks.count();
        let plan = Plan {
            blocks,
            n: self.grains.len(),
            m2: 2 * ((nb / 2) / 2),
            pass,
            first,
            second,
            half_dt_s: h,
            dt_s: dt,
            rebuild_d2_m2: rebuild_d2,
            gravity_m_s2: gravity,
            wall_at_build_m: wall_at_build,
            steps,
        };
        let shared = Shared::new(
            &mut self.grains,
            &mut self.grain_sums,
            pairs,
            &mut self.side,
            (rx, rz),
            &mut self.walls,
        );
        let posts = Posts {
            region_a: [Post::new(RegionOut::NONE), Post::new(RegionOut::NONE)],
            lent_back: [Post::new(()), Post::new(())],
            region_b: [Post::new(RegionOut::NONE), Post::new(RegionOut::NONE)],
            abort: AtomicBool::new(false),
        };
        let helper_top = top.clone();
        let (caller, helper) = team.join(
            || {
                let _abort = AbortOnPanic(&posts.abort);
                team.wait_for_helper();
                run_side(0, &plan, &shared, &posts, top)
            },
            || {
                let _abort = AbortOnPanic(&posts.abort);
                run_side(1, &plan, &shared, &posts, helper_top)
            },
        );
        debug_assert_eq!(caller.done, helper.done);
        debug_assert_eq!(caller.top, helper.top);
        self.top = caller.top;
        (caller.done, caller.stopped)
    }
}

/// One thread's steps of a lockstep run; `me`: 0 the caller, 1 the helper.
fn run_side(
    me: usize,
    plan: &Plan,
    shared: &Shared,
    posts: &Posts,
    mut top: Option<TopWall>,
) -> SideOut {
    let other = 1 - me;
    let blocks = plan.blocks;
    let nb = blocks.count();
    let m2 = plan.m2;
    let at = |b: usize| blocks.grain_start[b] as usize;
    let geo = Units { blocks, n: plan.n };
    let split_pair = blocks.seg[2 * m2] as usize;
    let n_pairs = shared.n_pairs;
    let half_units = (nb / 2) / 2;
    let abort = &posts.abort;
    let stop = |done: u64, stopped: Stopped, top: Option<TopWall>| SideOut { done, stopped, top };
    let mut scratch = [
        vec![[0.0; 2]; shared.rows[0].members.len()],
        vec![[0.0; 2]; shared.rows[1].members.len()],
    ];
    for k in 1..=plan.steps {
        // The wall's first half kick and drift, on each thread's copy.
        let mut kick = plan.first;
        if let Some(w) = top.as_mut() {
            let shift = w.kick_drift(plan.half_dt_s, plan.dt_s);
            kick.move_top_wall = true;
            kick.wall_v_m_s = w.v_m_s;
            kick.wall_shift_m = shift;
        }
        // 1. Kick, drift and phase A of this thread's units.
        let job = Job::KickDriftPhaseA(&kick, &plan.pass);
        let own_a = {
            let (units, grains, pair_range) = if me == 0 {
                (0..half_units, 0..at(m2), 0..split_pair)
            } else {
                (half_units..nb / 2, at(m2)..plan.n, split_pair..n_pairs)
            };
            // SAFETY: this thread's units, disjoint from the other's; the other thread's last
            // touch of them (step k − 1's phase B) was before its `region_b` of k − 1. Taps
            // into `scratch`: see `win_scratch`.
            let w = unsafe { shared.win_scratch(grains.start, grains.end, &mut scratch) };
            let (p, s) = unsafe { shared.pairs(pair_range.start, pair_range.end) };
            run_units(&geo, job, 0, units, w, p, s, None, Exec::Serial)
        };
        // SAFETY: each post has one sender, and the reader took step k − 1's message before
        // posting its `region_b` of k − 1, which this thread has received.
        unsafe { posts.region_a[me].send(k, own_a) };
        let Some(theirs_a) = posts.region_a[other].recv(k, abort) else {
            return stop(k - 1, Stopped::Done, top);
        };
        let a = own_a.merge(theirs_a);
        // 2. A rebuild or a bad state: the caller ends the step on the usual path.
        let d2_wall = top
            .as_ref()
            .map_or(0.0, |w| w.moved_d2_m2(plan.wall_at_build_m));
        if a.bad_state != usize::MAX || a.moved || d2_wall.is_nan() || d2_wall > plan.rebuild_d2_m2
        {
            return stop(k - 1, Stopped::AfterPhaseA(a), top);
        }
        // 3. Phase B and the finish (as `force_phases_two`).
        let s = &plan.pass;
        let fin = Some(&plan.second);
        let mut o = RegionOut::NONE;
        if me == 0 {
            // Blocks 1..=2m, block 2m lent by the helper for block 2m − 1's pairs.
            // SAFETY (these windows): blocks 1..2m are this thread's; block 2m is lent to it
            // from the helper's `region_a` until it posts `lent_back`, after dropping `near`.
            let (pairs_l, _) = unsafe { shared.pairs(0, split_pair) };
            {
                let mut near = unsafe { shared.win(at(1), at(m2 + 1)) };
                let (view, acc) = near.view_acc();
                let r = blocks.normal_pairs(m2 - 1);
                o.any_overlap |= scatter_pass(s, &view, &mut pairs_l[r], acc);
            }
            // SAFETY: as for `region_a`.
            unsafe { posts.lent_back[0].send(k, ()) };
            let (pairs_l, side_l) = unsafe { shared.pairs(0, split_pair) };
            {
                let mut own = unsafe { shared.win(at(1), at(m2)) };
                {
                    let (view, acc) = own.view_acc();
                    for b in (1..m2 - 1).step_by(2) {
                        let r = blocks.normal_pairs(b);
                        o.any_overlap |= scatter_pass(s, &view, &mut pairs_l[r], acc);
                    }
                }
                for e in (0..m2).step_by(2) {
                    let r = blocks.normal_pairs(e);
                    contact::commit_history(&mut pairs_l[r.clone()], &side_l[r]);
                }
                o = o.finished(own.finish(fin));
            }
            if posts.lent_back[1].recv(k, abort).is_none() {
                return stop(k - 1, Stopped::Done, top);
            }
            // SAFETY: block 0 is this thread's again (the helper's `lent_back`).
            let mut head = unsafe { shared.win(0, at(1)) };
            o = o.finished(head.finish(fin));
        } else {
            let local = |r: std::ops::Range<usize>| r.start - split_pair..r.end - split_pair;
            // SAFETY (these windows): blocks 2m + 1..B are this thread's; block 0 the caller's
            // lent after its `region_a`, until this thread posts `lent_back`.
            let (pairs_r, side_r) = unsafe { shared.pairs(split_pair, n_pairs) };
            {
                let mut far = unsafe { shared.win(at(m2 + 1), plan.n) };
                {
                    let mut head = unsafe { shared.win(0, at(1)) };
                    let (vj, acc_j) = far.view_acc();
                    let r = local(blocks.normal_pairs(nb - 1));
                    o.any_overlap |= scatter_pass(s, &vj, &mut pairs_r[r], acc_j);
                    let (vi, acc_i) = head.view_acc();
                    let r = local(blocks.seam_pairs(nb - 1));
                    o.any_overlap |= scatter_seam_pass(s, &vi, &vj, &mut pairs_r[r], acc_i, acc_j);
                }
                // SAFETY: as for `region_a`; `head` is gone.
                unsafe { posts.lent_back[1].send(k, ()) };
                {
                    let (view, acc) = far.view_acc();
                    for b in (m2 + 1..nb - 1).step_by(2) {
                        let r = local(blocks.normal_pairs(b));
                        o.any_overlap |= scatter_pass(s, &view, &mut pairs_r[r], acc);
                    }
                }
                for e in (m2..nb).step_by(2) {
                    let r = local(blocks.normal_pairs(e));
                    contact::commit_history(&mut pairs_r[r.clone()], &side_r[r]);
                }
                o = o.finished(far.finish(fin));
            }
            if posts.lent_back[0].recv(k, abort).is_none() {
                return stop(k - 1, Stopped::Done, top);
            }
            // SAFETY: block 2m is this thread's again (the caller's `lent_back`).
            let mut lent = unsafe { shared.win(at(m2), at(m2 + 1)) };
            o = o.finished(lent.finish(fin));
        }
        // 4. Both threads' flags, then the wall's update on each copy.
        // SAFETY: one sender; the reader took step k − 1's message before posting its
        // `region_a` of k, which this thread has received (module docs).
        unsafe { posts.region_b[me].send(k, o) };
        let Some(theirs_b) = posts.region_b[other].recv(k, abort) else {
            return stop(k - 1, Stopped::Done, top);
        };
        let mut out = o.merge(theirs_b);
        out.any_overlap |= a.any_overlap;
        if out.any_overlap || out.bad_force != usize::MAX || out.bad_state != usize::MAX {
            return stop(k - 1, Stopped::AfterForces(out), top);
        }
        if let Some(w) = top.as_mut() {
            // SAFETY: see `top_force_n`: both threads have posted `region_b` of step k, a
            // phase-A window of k + 1 taps scratch, and neither writes the row before the
            // other's `region_a` of k + 1.
            let f = unsafe { shared.top_force_n() };
            let mut next = w.clone();
            next.set_forces(f, plan.gravity_m_s2);
            if !(next.accel_m_s2[0].is_finite() && next.accel_m_s2[1].is_finite()) {
                return stop(k - 1, Stopped::AfterForces(out), top);
            }
            next.kick(plan.half_dt_s);
            *w = next;
        }
    }
    stop(plan.steps, Stopped::Done, top)
}
