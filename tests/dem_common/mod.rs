//! What the DEM tests share: every scenario is run on every schedule and thread count.

use faultmargin::dem::Schedule;
use faultmargin::dem::Simulation;
use faultmargin::dem::schedule::check::{Checked, over_every_schedule};

/// `scenario` run on a copy of `start` under every schedule on every thread count of the
/// check (`dem::schedule::check`): every run must end in the same state with the same result.
pub fn on_every_schedule<T: PartialEq + std::fmt::Debug + Send>(
    start: &Simulation,
    scenario: impl Fn(&mut Simulation) -> T + Sync,
) -> Checked<T> {
    over_every_schedule(start, scenario).unwrap_or_else(|e| panic!("{e}"))
}

/// [`on_every_schedule`]'s result and end state.
#[allow(dead_code)] // not every test crate asks
pub fn every_schedule<T: PartialEq + std::fmt::Debug + Send>(
    start: &Simulation,
    scenario: impl Fn(&mut Simulation) -> T + Sync,
) -> (T, Simulation) {
    let c = on_every_schedule(start, scenario);
    (c.result, c.end)
}

/// Steps the two-thread lockstep ran in the check's forced-lockstep runs (the fewest of them).
#[allow(dead_code)] // not every test crate asks
pub fn fewest_lockstep_steps<T>(c: &Checked<T>) -> u64 {
    c.runs
        .iter()
        .filter(|r| r.schedule == Some(Schedule::Lockstep))
        .map(|r| r.lockstep_steps)
        .min()
        .unwrap_or(0)
}
