//! The check every DEM test runs its scenario through: the same scenario under every
//! [`Schedule`] on every thread count in [`CHECK_THREADS`], each run from its own copy of the
//! starting state, must end in the same state (by [`Simulation::state_hash`]) and give the same
//! result (an error included).

use super::Schedule;
use crate::dem::integrate::Simulation;
use thiserror::Error;

/// The rayon pool sizes every schedule is checked on: one, the two-thread team's count, an odd
/// count and more threads than this project's two-core machines have.
pub const CHECK_THREADS: [usize; 4] = [1, 2, 3, 4];

/// A run of the check: the schedule forced on it (None: the one [`Schedule::select`] picks),
/// the pool size and the hash of the state it ended in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckedRun {
    pub schedule: Option<Schedule>,
    pub threads: usize,
    pub state_hash: u64,
    /// Steps the two-thread lockstep ran (see [`crate::dem::integrate::StageTimers`]).
    pub lockstep_steps: u64,
}

/// Why the check failed.
#[derive(Debug, Error)]
pub enum CheckError {
    #[error("cannot build a rayon pool of {threads} threads: {message}")]
    Pool { threads: usize, message: String },
    #[error(
        "{} on {} threads differs from {} on {} threads: state hash {:016x} against {:016x}, \
         result {this} against {first}",
        run_name(.run.schedule),
        .run.threads,
        run_name(.reference.schedule),
        .reference.threads,
        .run.state_hash,
        .reference.state_hash
    )]
    Different {
        run: CheckedRun,
        reference: CheckedRun,
        this: String,
        first: String,
    },
}

fn run_name(s: Option<Schedule>) -> String {
    s.map_or("the selected schedule".to_string(), |s| {
        format!("schedule {}", s.name())
    })
}

/// What the check found: the result and end state of the first run (the selected schedule on
/// one thread) and every run made.
#[derive(Debug)]
pub struct Checked<T> {
    pub result: T,
    pub end: Simulation,
    pub runs: Vec<CheckedRun>,
}

/// Runs `scenario` on a copy of `start` under the selected schedule and then under each
/// [`Schedule`] forced, on each pool size of [`CHECK_THREADS`], and checks that every run gives
/// the first's result and end state.
pub fn over_every_schedule<T: PartialEq + std::fmt::Debug + Send>(
    start: &Simulation,
    scenario: impl Fn(&mut Simulation) -> T + Sync,
) -> Result<Checked<T>, CheckError> {
    let mut first: Option<(T, Simulation, CheckedRun)> = None;
    let mut runs = Vec::new();
    let forced = std::iter::once(None).chain(Schedule::ALL.map(Some));
    for schedule in forced {
        for threads in CHECK_THREADS {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| CheckError::Pool {
                    threads,
                    message: e.to_string(),
                })?;
            let mut sim = start.clone();
            sim.force_schedule(schedule);
            let result = pool.install(|| scenario(&mut sim));
            sim.force_schedule(None);
            let run = CheckedRun {
                schedule,
                threads,
                state_hash: sim.state_hash(),
                lockstep_steps: sim.timers.lockstep_steps,
            };
            runs.push(run.clone());
            match &first {
                None => first = Some((result, sim, run)),
                Some((r0, _, run0)) => {
                    if *r0 != result || run0.state_hash != run.state_hash {
                        return Err(CheckError::Different {
                            run,
                            reference: run0.clone(),
                            this: format!("{result:?}"),
                            first: format!("{r0:?}"),
                        });
                    }
                }
            }
        }
    }
    let (result, end, _) = first.expect("CHECK_THREADS is not empty");
    Ok(Checked { result, end, runs })
}
