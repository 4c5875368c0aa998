//! A second thread kept awake for the length of one [`crate::dem::Simulation::run`], so the
//! parallel regions of a DEM step (two without a list rebuild) each cost a microsecond or two
//! of synchronisation, and one-value hand-overs ([`Relay`]) between the two halves of a region,
//! which let a thread pass the other a block it has finished with without ending the region.
//!
//! Why not `rayon::join` alone: a step of the L = 72 d layer is about 40 µs on one thread, so
//! each region's half is 10 µs of work. Rayon's idle worker spins for a few µs and then sleeps;
//! waking it (a futex) took longer than 10 µs on this project's VM, so the thread that forked
//! finished its own half, found the other half not yet stolen, ran it too, and the woken worker
//! went back to sleep: each region ran serially (measured: one extra µs per join when the worker
//! is busy, 14 µs after a 17 µs serial gap). The helper here never sleeps during a run: it spins
//! (with `spin_loop`, then `yield_now` so another process on a shared core still gets to run)
//! on a sequence number.
//!
//! Protocol (one job in flight, one producer, one consumer): the caller writes the job, then
//! publishes its sequence number (`Release`) and runs its own half. Whoever is first to move
//! `claimed` from the previous number to this one (a compare-exchange) runs the posted half:
//! the helper if it is awake, else the caller itself once its own half is done, so a helper
//! that the OS has not scheduled (a loaded machine) costs no waiting, only the parallelism.
//! The helper touches the job only after winning the claim, and publishes it finished
//! (`Release`); the caller, if it lost the claim, waits for that (`Acquire`) before it
//! returns, so the job (which lives on the caller's stack and may borrow anything there)
//! outlives its use. A panic on either side is carried over to the caller after both halves
//! are done.

use std::cell::UnsafeCell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Busy-wait iterations (`spin_loop`, tens of ns each) before a wait also yields the core.
const SPIN_BEFORE_YIELD: u32 = 1 << 10;

/// A type-erased pointer to a job on the caller's stack, and the function that runs it.
#[derive(Clone, Copy)]
struct JobRef {
    data: *const (),
    run: unsafe fn(*const ()),
}

/// The shared state of the caller and its helper, in two cache lines by writer: what the
/// caller writes to post a job (`posted`, `job`, `stop`) and what the helper writes when it
/// takes and ends one (`claimed`, `finished`). In one line, the helper's writes leave the line
/// in its core, so each post must fetch it back first (the reasoning; the gain is below the
/// bench's noise).
pub struct Team {
    caller: CallerLine,
    helper: HelperLine,
}

#[repr(align(64))]
struct CallerLine {
    posted: AtomicU64,
    stop: AtomicBool,
    /// Written by the caller only while no job is in flight, read by the helper only after
    /// winning the claim of the job and before publishing `finished`.
    job: UnsafeCell<Option<JobRef>>,
}

#[repr(align(64))]
struct HelperLine {
    claimed: AtomicU64,
    finished: AtomicU64,
}

// SAFETY: `job` is accessed by one side at a time, as the protocol in the module documentation
// orders it through `posted` and `finished`; the jobs it points to are `Send` closures (see
// `join`).
unsafe impl Sync for Team {}

impl Default for Team {
    fn default() -> Team {
        Team {
            caller: CallerLine {
                posted: AtomicU64::new(0),
                stop: AtomicBool::new(false),
                job: UnsafeCell::new(None),
            },
            helper: HelperLine {
                claimed: AtomicU64::new(0),
                finished: AtomicU64::new(0),
            },
        }
    }
}

/// A closure and the place for its result, on the caller's stack.
struct StackJob<F, R> {
    f: UnsafeCell<Option<F>>,
    result: UnsafeCell<Option<std::thread::Result<R>>>,
}

/// Runs the `StackJob<F, R>` at `data`.
///
/// # Safety
/// `data` points to a live `StackJob<F, R>` that nobody else touches until the run is
/// published finished.
unsafe fn run_stack_job<F: FnOnce() -> R, R>(data: *const ()) {
    // SAFETY: the caller guarantees the job is alive and ours alone.
    let job = unsafe { &*(data as *const StackJob<F, R>) };
    // SAFETY: as above.
    let f = unsafe { (*job.f.get()).take() };
    if let Some(f) = f {
        let r = catch_unwind(AssertUnwindSafe(f));
        // SAFETY: as above.
        unsafe { *job.result.get() = Some(r) };
    }
}

fn wait_until(cond: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !cond() {
        if spins < SPIN_BEFORE_YIELD {
            spins += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

impl Team {
    /// The helper's loop: runs posted jobs until [`Team::stop`].
    pub fn serve(&self) {
        let mut seen = 0u64;
        let mut spins = 0u32;
        loop {
            let p = self.caller.posted.load(Ordering::Acquire);
            if p != seen {
                seen = p;
                spins = 0;
                if self.claim(p) {
                    // SAFETY: the caller wrote the job before publishing `p`, and having lost
                    // the claim it does not touch the job until `finished` says `p`.
                    let job = unsafe { *self.caller.job.get() };
                    if let Some(j) = job {
                        // SAFETY: the job is alive until we publish `finished` (see `join`).
                        unsafe { (j.run)(j.data) };
                    }
                    self.helper.finished.store(p, Ordering::Release);
                }
            } else if self.caller.stop.load(Ordering::Acquire) {
                return;
            } else if spins < SPIN_BEFORE_YIELD {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    /// Claims job `seq` (posted after `seq - 1`): true for exactly one of the two threads.
    fn claim(&self, seq: u64) -> bool {
        self.helper
            .claimed
            .compare_exchange(seq - 1, seq, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }

    /// Whether the helper has taken the second half of the [`Team::join`] in progress. Call it
    /// only inside that join's first half: the caller claims the second half only after its
    /// first returns, so a claim seen there is the helper's (elsewhere, e.g. inside the second
    /// half run by the caller, "claimed" does not say who claimed it).
    pub(crate) fn helper_runs_posted(&self) -> bool {
        self.helper.claimed.load(Ordering::Acquire) == self.caller.posted.load(Ordering::Relaxed)
    }

    /// Waits until the helper has taken the second half of the [`Team::join`] in progress
    /// (call it only inside that join's first half). A first half that then waits for messages
    /// from the second must call this first: the caller runs the second half itself only after
    /// the first returns, so without a helper it would wait for ever. The helper's loop never
    /// stops claiming while it serves, so this returns once it is scheduled.
    pub(crate) fn wait_for_helper(&self) {
        wait_until(|| self.helper_runs_posted());
    }

    /// Tells the helper to return from [`Team::serve`] once idle.
    pub fn stop(&self) {
        self.caller.stop.store(true, Ordering::Release);
    }

    /// Runs `a` on this thread and `b` on the helper, and returns both results. Call it from one
    /// thread only (the one that owns the run), never from inside `a` or `b`.
    pub fn join<A, B, RA, RB>(&self, a: A, b: B) -> (RA, RB)
    where
        A: FnOnce() -> RA,
        B: FnOnce() -> RB + Send,
        RB: Send,
    {
        let job = StackJob {
            f: UnsafeCell::new(Some(b)),
            result: UnsafeCell::new(None),
        };
        let seq = self.caller.posted.load(Ordering::Relaxed) + 1;
        // SAFETY: no job is in flight (the previous `join` waited for `finished`), so the
        // helper does not read `job` now.
        unsafe {
            *self.caller.job.get() = Some(JobRef {
                data: &job as *const StackJob<B, RB> as *const (),
                run: run_stack_job::<B, RB>,
            });
        }
        self.caller.posted.store(seq, Ordering::Release);
        let ra = catch_unwind(AssertUnwindSafe(a));
        if self.claim(seq) {
            // The helper did not take it (asleep or not scheduled): run it here.
            // SAFETY: the job is alive, and the helper, having lost the claim, never touches it.
            unsafe { run_stack_job::<B, RB>(&job as *const StackJob<B, RB> as *const ()) };
        } else {
            // `job` must outlive the helper's use of it, panic or not: wait before anything
            // else.
            wait_until(|| self.helper.finished.load(Ordering::Acquire) == seq);
        }
        let rb = job.result.into_inner();
        match (ra, rb) {
            (Ok(ra), Some(Ok(rb))) => (ra, rb),
            (Err(p), _) | (_, Some(Err(p))) => resume_unwind(p),
            (Ok(_), None) => unreachable!("the helper publishes a job finished after running it"),
        }
    }
}

/// The calling thread pinned to one CPU of the set it may run on, and a second CPU of that set
/// (not an SMT sibling of the first where sysfs lists the siblings and the set has another)
/// for the helper; dropping it gives the calling thread its set back.
///
/// Why: the lockstep run splits each step's work between the two threads once, by the pair
/// list, and each thread's half lives in its core's cache; a thread the OS moves to the other
/// core (or both swapped) finds its half in the wrong cache. LAMMPS's processes, the bench's
/// peer, are bound to cores the same way.
///
/// When: by default only where the set is exactly two CPUs, so the two threads have the
/// machine's CPUs to themselves and there is no placement for the OS to choose better; on a
/// larger set (where several runs would pile onto the same pair) only with
/// `FAULTMARGIN_DEM_PIN=1`; never with `FAULTMARGIN_DEM_PIN=0`. Linux only.
pub struct Pinning {
    #[cfg(target_os = "linux")]
    saved: libc::cpu_set_t,
    helper: HelperPin,
    /// Dropped on the thread it pinned: the restore is that thread's.
    _not_send: std::marker::PhantomData<*const ()>,
}

/// Where the helper pins itself, and the set it falls back to if the OS refuses: it is spawned
/// after the caller is pinned, so it starts on the caller's one CPU.
#[derive(Clone, Copy)]
pub struct HelperPin {
    #[cfg(target_os = "linux")]
    cpu: usize,
    #[cfg(target_os = "linux")]
    fallback: libc::cpu_set_t,
}

/// What `FAULTMARGIN_DEM_PIN` asks for: `Some(true)` for 1, `Some(false)` for 0, else `None`
/// (the default: pin on a set of exactly two CPUs).
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn pin_requested() -> Option<bool> {
    match std::env::var("FAULTMARGIN_DEM_PIN").ok()?.trim() {
        "1" => Some(true),
        "0" => Some(false),
        _ => None,
    }
}

/// The caller's CPU and the helper's from the allowed set (ascending), the CPU the caller runs
/// on now (if known) and that CPU's SMT siblings: the caller stays where it is, the helper
/// takes the first other CPU that is not a sibling, else the first other CPU.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn choose_cpus(
    allowed: &[usize],
    now: Option<usize>,
    siblings: &[usize],
) -> Option<(usize, usize)> {
    let mine = now
        .filter(|c| allowed.contains(c))
        .or_else(|| allowed.first().copied())?;
    let mut others = allowed.iter().copied().filter(|&c| c != mine);
    let helper = others
        .clone()
        .find(|c| !siblings.contains(c))
        .or_else(|| others.next())?;
    Some((mine, helper))
}

#[cfg(target_os = "linux")]
impl Pinning {
    /// `None` where pinning is not asked for (see the type's docs), where the calling thread
    /// may run on fewer than two CPUs, or where the OS refuses: the run then goes on unpinned.
    pub fn new() -> Option<Pinning> {
        let saved = thread_cpu_set()?;
        let allowed = cpus_of(&saved);
        let asked = pin_requested();
        if asked == Some(false) || (asked.is_none() && allowed.len() != 2) {
            return None;
        }
        // SAFETY: no arguments; returns the CPU this thread runs on now, or −1.
        let now = usize::try_from(unsafe { libc::sched_getcpu() }).ok();
        // Only a choice among several other CPUs needs the siblings (the default, two CPUs,
        // has one other): skip the sysfs read on a run's set-up otherwise.
        let siblings = now
            .filter(|_| allowed.len() > 2)
            .and_then(|c| {
                std::fs::read_to_string(format!(
                    "/sys/devices/system/cpu/cpu{c}/topology/thread_siblings_list"
                ))
                .ok()
            })
            .and_then(|s| parse_cpu_list(&s))
            .unwrap_or_default();
        let (mine, helper_cpu) = choose_cpus(&allowed, now, &siblings)?;
        if !pin_this_thread(mine) {
            return None;
        }
        Some(Pinning {
            saved,
            helper: HelperPin {
                cpu: helper_cpu,
                fallback: saved,
            },
            _not_send: std::marker::PhantomData,
        })
    }
}

#[cfg(not(target_os = "linux"))]
impl Pinning {
    /// Never pinned off Linux.
    pub fn new() -> Option<Pinning> {
        None
    }
}

impl Pinning {
    /// Where the helper pins itself ([`HelperPin::apply`] on the helper's thread).
    pub fn helper(&self) -> HelperPin {
        self.helper
    }
}

#[cfg(target_os = "linux")]
impl HelperPin {
    /// Pins the calling thread (the helper) to its CPU, or gives it the caller's whole set
    /// back if the OS refuses: two spinning threads left on one CPU would take turns through
    /// `yield_now` at every wait, far slower than no pinning.
    pub fn apply(&self) {
        if !pin_this_thread(self.cpu) {
            set_thread_cpus(&self.fallback);
        }
    }
}

#[cfg(not(target_os = "linux"))]
impl HelperPin {
    pub fn apply(&self) {}
}

#[cfg(target_os = "linux")]
impl Drop for Pinning {
    fn drop(&mut self) {
        // A refused restore would leave this thread (a rayon worker, say) on one CPU for the
        // rest of the process; then ask for every CPU, which the kernel cuts to the allowed.
        if !set_thread_cpus(&self.saved) {
            // SAFETY: `cpu_set_t` is plain bits; all ones is a valid set.
            let all: libc::cpu_set_t = unsafe { std::mem::transmute([u8::MAX; CPU_SET_BYTES]) };
            set_thread_cpus(&all);
        }
    }
}

#[cfg(target_os = "linux")]
const CPU_SET_BYTES: usize = std::mem::size_of::<libc::cpu_set_t>();

/// The calling thread's CPU set, or `None` if the OS does not say.
#[cfg(target_os = "linux")]
fn thread_cpu_set() -> Option<libc::cpu_set_t> {
    // SAFETY: `cpu_set_t` is plain bits, valid zeroed; the call writes only into it, and 0 is
    // the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, CPU_SET_BYTES, &mut set) == 0).then_some(set)
    }
}

/// The CPUs in `set`, ascending.
#[cfg(target_os = "linux")]
fn cpus_of(set: &libc::cpu_set_t) -> Vec<usize> {
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: `c` is below CPU_SETSIZE, the set's size in bits.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, set) })
        .collect()
}

/// Gives the calling thread `set`; false if the OS refuses.
#[cfg(target_os = "linux")]
fn set_thread_cpus(set: &libc::cpu_set_t) -> bool {
    // SAFETY: a valid set of the size passed; 0 is the calling thread.
    unsafe { libc::sched_setaffinity(0, CPU_SET_BYTES, set) == 0 }
}

/// Pins the calling thread to `cpu`; false if the OS refuses (or `cpu` is out of range).
#[cfg(target_os = "linux")]
#[must_use]
fn pin_this_thread(cpu: usize) -> bool {
    if cpu >= libc::CPU_SETSIZE as usize {
        return false;
    }
    // SAFETY: `cpu_set_t` is plain bits, valid zeroed; `cpu` is in range (above).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    set_thread_cpus(&set)
}

/// The CPUs the calling thread may run on (Linux; `None` elsewhere or if the OS does not say).
pub fn thread_cpus() -> Option<Vec<usize>> {
    #[cfg(target_os = "linux")]
    {
        thread_cpu_set().map(|s| cpus_of(&s))
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

/// The median time for one cache line to go from one CPU to another and back (ns), between
/// the first two CPUs the calling thread may run on (the pair a two-thread team pins to when
/// the set is exactly two CPUs), from `trips` round trips of a counter that two pinned threads
/// bump in turn. `None` off Linux, with fewer than two CPUs, or if the OS will not pin.
///
/// Why the bench measures it: on this project's virtual machines the host moves the two
/// vCPUs between cores that share a cache and cores that do not, minute to minute, and a
/// two-thread DEM step hands a strip of grains across at each of its two block boundaries
/// every step: the round trip sets what those strips cost.
pub fn core_round_trip_ns(trips: usize) -> Option<f64> {
    #[cfg(target_os = "linux")]
    {
        let cpus = thread_cpus()?;
        let (a, b) = (*cpus.first()?, *cpus.get(1)?);
        let ball = PaddedCounter::default();
        let refused = AtomicBool::new(false);
        let mut trips_ns: Vec<f64> = Vec::with_capacity(trips);
        let give_up = |k: u64| {
            wait_until(|| ball.0.load(Ordering::Acquire) >= k || refused.load(Ordering::Acquire));
            !refused.load(Ordering::Acquire)
        };
        std::thread::scope(|scope| {
            scope.spawn(|| {
                if !pin_this_thread(b) {
                    refused.store(true, Ordering::Release);
                    return;
                }
                for k in 0..trips as u64 {
                    if !give_up(2 * k + 1) {
                        return;
                    }
                    ball.0.store(2 * k + 2, Ordering::Release);
                }
            });
            scope.spawn(|| {
                if !pin_this_thread(a) {
                    refused.store(true, Ordering::Release);
                    return;
                }
                for k in 0..trips as u64 {
                    let t = std::time::Instant::now();
                    ball.0.store(2 * k + 1, Ordering::Release);
                    if !give_up(2 * k + 2) {
                        return;
                    }
                    trips_ns.push(t.elapsed().as_nanos() as f64);
                }
            });
        });
        if refused.load(Ordering::Acquire) || trips_ns.is_empty() {
            return None;
        }
        trips_ns.sort_by(f64::total_cmp);
        Some(trips_ns[trips_ns.len() / 2])
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = trips;
        None
    }
}

/// A counter alone in its cache line.
#[repr(align(64))]
#[derive(Default)]
struct PaddedCounter(AtomicU64);

/// A Linux CPU list (`0-3,8,10-11`, as in `thread_siblings_list`); `None` if malformed.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((lo, hi)) => {
                let (lo, hi): (usize, usize) = (lo.parse().ok()?, hi.parse().ok()?);
                if hi < lo {
                    return None;
                }
                cpus.extend(lo..=hi);
            }
            None => cpus.push(part.parse().ok()?),
        }
    }
    Some(cpus)
}

/// Sets [`Team::stop`] when dropped, so a panicking caller does not leave the helper spinning.
pub struct StopOnDrop<'t>(pub &'t Team);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.stop();
    }
}

/// A one-value hand-over between the two halves of one [`Team::join`]: one half sends, the
/// other waits for it, without ending the region (a join costs several cache-line round trips
/// between the cores; a hand-over costs the value's lines and one flag's).
///
/// [`Relay::split`] borrows the slot mutably for the region and gives one [`RelaySender`] and
/// one [`RelayReceiver`], so there is one writer, once, and one reader. A sender dropped without
/// sending (its half panicked) sends `None`, so a waiting receiver is released.
///
/// Deadlock: a half may wait only for values the other half sends before it waits for
/// anything. And the caller's half (the first closure of `join`) must not wait unconditionally:
/// the helper may not have taken the second half yet, and the caller runs it only after its
/// own half returns. The caller therefore waits with [`RelayReceiver::recv_while`] and
/// `Team::helper_runs_posted`, and takes the value after the join if it gave up; the helper's
/// half may use [`RelayReceiver::recv`], since the caller's half is running or already done.
pub struct Relay<T> {
    ready: AtomicBool,
    value: UnsafeCell<Option<T>>,
}

// SAFETY: while split, `value` is written by the one `RelaySender` only before it sets `ready`
// (`Release`), and never again, and read and taken by the one `RelayReceiver` only after it
// sees `ready` (`Acquire`); `split` resets both through `&mut self`, before any end exists, and
// borrows the relay mutably for as long as the ends live, so nothing else touches it.
unsafe impl<T: Send> Sync for Relay<T> {}

impl<T> Default for Relay<T> {
    fn default() -> Relay<T> {
        Relay {
            ready: AtomicBool::new(false),
            value: UnsafeCell::new(None),
        }
    }
}

impl<T: Send> Relay<T> {
    /// The two ends, for one hand-over.
    pub fn split(&mut self) -> (RelaySender<'_, T>, RelayReceiver<'_, T>) {
        *self.ready.get_mut() = false;
        *self.value.get_mut() = None;
        let relay: &Relay<T> = self;
        (RelaySender { relay, sent: false }, RelayReceiver { relay })
    }
}

/// The sending end of a [`Relay`].
pub struct RelaySender<'r, T> {
    relay: &'r Relay<T>,
    sent: bool,
}

impl<T> RelaySender<'_, T> {
    /// Hands `value` over.
    pub fn send(mut self, value: T) {
        // SAFETY: this sender is the only writer and writes once (it is consumed); the
        // receiver reads only after `ready`, stored below with `Release`.
        unsafe { *self.relay.value.get() = Some(value) };
        self.relay.ready.store(true, Ordering::Release);
        self.sent = true;
    }
}

impl<T> Drop for RelaySender<'_, T> {
    fn drop(&mut self) {
        if !self.sent {
            // Nothing was written: `None` stays in the slot; release the receiver.
            self.relay.ready.store(true, Ordering::Release);
        }
    }
}

/// The receiving end of a [`Relay`].
pub struct RelayReceiver<'r, T> {
    relay: &'r Relay<T>,
}

impl<T> RelayReceiver<'_, T> {
    /// Waits for the sender while `keep_waiting()` holds: the value (`None` if the sender was
    /// dropped without sending), or this receiver back once `keep_waiting()` fails first.
    pub fn recv_while(self, keep_waiting: impl Fn() -> bool) -> Result<Option<T>, Self> {
        let mut spins = 0u32;
        while !self.relay.ready.load(Ordering::Acquire) {
            if !keep_waiting() {
                return Err(self);
            }
            if spins < SPIN_BEFORE_YIELD {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        // SAFETY: as in `recv`.
        Ok(unsafe { (*self.relay.value.get()).take() })
    }

    /// Waits for the sender; `None` if it was dropped without sending.
    pub fn recv(self) -> Option<T> {
        wait_until(|| self.relay.ready.load(Ordering::Acquire));
        // SAFETY: `ready` was set after the sender's last write to the slot (or by a sender
        // that never wrote), and nobody writes it again while the relay is split.
        unsafe { (*self.relay.value.get()).take() }
    }
}

/// A one-value mailbox numbered by step, for the lockstep run (`schedule::lockstep`), where
/// both threads stay inside one [`Team::join`] for many steps and hand each other one message
/// of each kind per step: message `seq` is the one of step `seq`.
///
/// One writer and one reader per post, and the protocol that uses it must guarantee that the
/// reader has taken message `seq` before the writer sends `seq + 1` (each post's next message
/// is sent only after a reply that the reader sends after reading this one). `abort` is
/// shared by both threads: set when either panics, it releases a waiting reader.
#[repr(align(64))]
pub struct Post<T: Copy> {
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

// SAFETY: the value is written by one thread and read by the other only in the order that
// `seq` (Release / Acquire) publishes, as the type's documentation requires of its users.
unsafe impl<T: Copy + Send> Sync for Post<T> {}

impl<T: Copy> Post<T> {
    pub fn new(value: T) -> Post<T> {
        Post {
            seq: AtomicU64::new(0),
            value: UnsafeCell::new(value),
        }
    }

    /// Publishes `value` as message `seq`.
    ///
    /// # Safety
    /// Only one thread sends on a post, and the reader has already taken message `seq − 1`
    /// (see the type's documentation).
    pub unsafe fn send(&self, seq: u64, value: T) {
        debug_assert_eq!(self.seq.load(Ordering::Relaxed) + 1, seq);
        // SAFETY: the reader is not reading (it took the last message, the caller says).
        unsafe { *self.value.get() = value };
        self.seq.store(seq, Ordering::Release);
    }

    /// Whether message `seq` has been sent.
    fn ready(&self, seq: u64) -> bool {
        self.seq.load(Ordering::Acquire) >= seq
    }

    /// Waits for message `seq`; `None` if `abort` was set first.
    pub fn recv(&self, seq: u64, abort: &AtomicBool) -> Option<T> {
        wait_until(|| self.ready(seq) || abort.load(Ordering::Relaxed));
        if !self.ready(seq) {
            return None;
        }
        // SAFETY: the writer published `seq` after writing it, and does not write again
        // until this thread has replied (see the type's documentation).
        Some(unsafe { *self.value.get() })
    }
}

/// Sets the flag if dropped while its thread panics, so that the other thread of a lockstep
/// run, waiting on a [`Post`], is released instead of waiting for ever.
pub struct AbortOnPanic<'a>(pub &'a AtomicBool);

impl Drop for AbortOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A helper serving `team` for the length of `f`.
    fn with_helper<R>(f: impl FnOnce(&Team) -> R) -> R {
        let team = Team::default();
        std::thread::scope(|scope| {
            scope.spawn(|| team.serve());
            let _stop = StopOnDrop(&team);
            f(&team)
        })
    }

    /// Two CPUs: a finite, positive round trip (under a second: a counter bumped in turn);
    /// one CPU (this thread confined to it for the call): none, rather than two spinning
    /// threads taking turns on one core.
    #[cfg(target_os = "linux")]
    #[test]
    fn the_round_trip_needs_two_cpus_and_is_a_time() {
        let Some(cpus) = thread_cpus() else { return };
        if cpus.len() >= 2 {
            let ns = core_round_trip_ns(200).expect("two CPUs allowed");
            assert!(ns.is_finite() && ns > 0.0 && ns < 1e9, "{ns} ns");
        }
        let saved = thread_cpu_set().expect("this thread's set");
        assert!(pin_this_thread(cpus[0]));
        let one = core_round_trip_ns(200);
        assert!(set_thread_cpus(&saved));
        assert_eq!(one, None);
    }

    #[test]
    fn cpu_lists_parse_as_linux_writes_them() {
        assert_eq!(parse_cpu_list("0\n"), Some(vec![0]));
        assert_eq!(parse_cpu_list("0,8"), Some(vec![0, 8]));
        assert_eq!(
            parse_cpu_list("0-2,8,10-11"),
            Some(vec![0, 1, 2, 8, 10, 11])
        );
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("a"), None);
    }

    #[test]
    fn the_helper_takes_another_cpu_and_not_a_sibling_where_there_is_one() {
        // The caller stays where it runs.
        assert_eq!(choose_cpus(&[0, 1], Some(1), &[1]), Some((1, 0)));
        assert_eq!(choose_cpus(&[0, 1], Some(0), &[0]), Some((0, 1)));
        // CPU 1 is 0's SMT sibling: the helper skips it.
        assert_eq!(choose_cpus(&[0, 1, 2, 3], Some(0), &[0, 1]), Some((0, 2)));
        // Only siblings left: take one rather than none.
        assert_eq!(choose_cpus(&[4, 5], Some(4), &[4, 5]), Some((4, 5)));
        // Running outside the set (or unknown): the caller takes the set's first CPU.
        assert_eq!(choose_cpus(&[2, 3], Some(7), &[]), Some((2, 3)));
        assert_eq!(choose_cpus(&[2, 3], None, &[]), Some((2, 3)));
        assert_eq!(choose_cpus(&[2], Some(2), &[]), None);
        assert_eq!(choose_cpus(&[], None, &[]), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn pinning_holds_the_thread_on_one_cpu_and_gives_its_set_back() {
        // On a thread of its own: the test harness's threads must keep their sets.
        std::thread::spawn(|| {
            let before = thread_cpus().expect("the OS tells a thread its CPUs");
            match Pinning::new() {
                Some(p) => {
                    let during = thread_cpus().expect("the CPUs");
                    assert_eq!(during.len(), 1, "pinned to {during:?}");
                    assert!(before.contains(&during[0]) && before.contains(&p.helper().cpu));
                    assert_ne!(during[0], p.helper().cpu);
                    drop(p);
                    assert_eq!(thread_cpus().expect("the CPUs"), before);
                }
                None => {
                    let asked = pin_requested();
                    let refused = before.len() >= 2 && !pin_this_thread(before[0]);
                    assert!(
                        asked == Some(false)
                            || before.len() < 2
                            || (asked.is_none() && before.len() != 2)
                            || refused,
                        "not pinned on {before:?} with FAULTMARGIN_DEM_PIN {asked:?}"
                    );
                }
            }
        })
        .join()
        .expect("the pinning thread");
    }

    #[test]
    fn relay_hands_a_value_from_the_caller_to_the_helper_and_back() {
        with_helper(|team| {
            for k in 0..1000u64 {
                let (mut up, mut down) = (Relay::default(), Relay::default());
                let (up_tx, up_rx) = up.split();
                let (down_tx, down_rx) = down.split();
                let (a, b) = team.join(
                    || {
                        up_tx.send(k);
                        down_rx.recv_while(|| team.helper_runs_posted())
                    },
                    || {
                        down_tx.send(2 * k);
                        up_rx.recv()
                    },
                );
                assert_eq!(b, Some(k));
                // Given up on (the helper had not taken its half yet): the value is there now.
                let a = a.unwrap_or_else(|rx| rx.recv());
                assert_eq!(a, Some(2 * k));
            }
        });
    }

    #[test]
    fn a_caller_without_helper_is_not_kept_waiting() {
        // No helper thread: the caller runs both halves, the second after the first, so the
        // first must give up waiting for the second's value.
        let team = Team::default();
        let mut relay = Relay::default();
        let (tx, rx) = relay.split();
        let (a, b) = team.join(
            || rx.recv_while(|| team.helper_runs_posted()),
            || tx.send(7u32),
        );
        let rx = a.expect_err("no helper ran the second half");
        let () = b;
        assert_eq!(rx.recv(), Some(7));
    }

    #[test]
    fn a_sender_dropped_unsent_releases_the_receiver_with_none() {
        let mut relay: Relay<u32> = Relay::default();
        let (tx, rx) = relay.split();
        drop(tx);
        assert_eq!(rx.recv(), None);
    }
}
