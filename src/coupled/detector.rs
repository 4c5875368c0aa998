//! The failure detector: when the top wall's motion is the fault failing.
//!
//! The paper's failure is the top wall "starting to slide under the applied constant shear
//! stress": a runaway, not a distance. Before it the wall creeps (the layer dilates and
//! rearranges, and the wall moves with it at quasi-static speeds); at failure it accelerates
//! and keeps sliding. The detector ([`FailureDetector::Runaway`], the default) measures the
//! wall's sliding speed as the inertial number of the layer's shear,
//!
//!   I = (v_x / h) · d / sqrt(σ'n / ρ_s),
//!
//! with h the layer thickness, d the mean diameter and σ'n the effective normal stress the
//! grains carry (the wall's normal force per area, pore pressure subtracted). Creep and sliding
//! are orders of magnitude apart in I: on the L = 72 d layer (200 kPa/min, c = 15) the wall creeps
//! at I ≤ 1.5e-5 (the largest sample of every hold from 21 to 43 kPa) and, from the hold where it
//! starts to slide, at I ≈ 1e-4 (the hold's median) and faster, never falling back. The creep band
//! is I below `coupled.runaway_inertial_number` (default 3e-5, in that gap). The onset is the
//! first moment I leaves the band; it is a failure when I stays above the band for
//! `coupled.runaway_arrest_s` (not arrested), and the failure's time and pressure are the onset's.
//! An excursion that falls back into the band sooner (the loading transient when τ is applied, a
//! slip event the layer arrests) is recorded in the run's slip history, not a failure.
//!
//! [`FailureDetector::Slip`] keeps the distance criterion (top-wall slip since injection
//! started beyond `coupled.failure_slip_diameters` d) for comparison; the sensitivity of
//! P^b_fail to each detector's settings is computed from a run's time series by
//! [`failure_from_series`].

use serde::{Deserialize, Serialize};

/// Which criterion marks failure (`coupled.failure_detector`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureDetector {
    /// The wall leaves the quasi-static band and is not arrested (the paper's runaway).
    #[default]
    Runaway,
    /// The wall has slid a set distance since injection started.
    Slip,
}

/// The detector's settings, from the scene's `[coupled]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectorSettings {
    pub kind: FailureDetector,
    /// The creep band's upper edge as an inertial number (–).
    pub inertial_number: f64,
    /// How long the wall must stay out of the band to be a failure (s, simulated).
    pub arrest_s: f64,
    /// The slip criterion's distance (m).
    pub slip_m: f64,
}

/// What the detector reads at one moment.
#[derive(Debug, Clone, Copy)]
pub struct WallState {
    pub t_s: f64,
    /// The wall's x velocity (m/s).
    pub vx_m_s: f64,
    /// Slip since injection started (m).
    pub slip_m: f64,
    pub thickness_m: f64,
    /// Effective normal stress on the grains (Pa).
    pub effective_stress_pa: f64,
    /// The staircase level and the boundary pressure in force (Pa).
    pub level: u32,
    pub boundary_pa: f64,
}

/// The inertial number of the layer's shear at this wall state (see the module docs).
pub fn inertial_number(w: &WallState, mean_diameter_m: f64, density_kg_m3: f64) -> f64 {
    let sigma = w.effective_stress_pa.max(f64::MIN_POSITIVE);
    (w.vx_m_s.abs() / w.thickness_m.max(f64::MIN_POSITIVE)) * mean_diameter_m
        / (sigma / density_kg_m3).sqrt()
}

/// One excursion of the wall out of the creep band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SlipEvent {
    /// When the wall left the band (s, simulated) and at which staircase level and P^b (Pa).
    pub onset_s: f64,
    pub level: u32,
    pub boundary_pa: f64,
    /// When it fell back into the band (s); None while it is still out (a failure, if the run
    /// ended on it).
    pub arrested_s: Option<f64>,
    /// Slip since injection started at the onset (m).
    pub slip_at_onset_m: f64,
    /// The largest inertial number of the excursion (–).
    pub peak_inertial_number: f64,
}

/// A confirmed failure: the onset's time, level and boundary pressure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    pub t_s: f64,
    pub level: u32,
    pub boundary_pa: f64,
}

/// The detector's state through a run (kept in checkpoints).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Detector {
    /// The excursions so far, the open one last (the latest [`MAX_EVENTS`]).
    pub events: Vec<SlipEvent>,
    /// How many excursions there were in all.
    pub event_count: u64,
}

/// The most slip events a run keeps (the latest; `event_count` counts them all).
pub const MAX_EVENTS: usize = 1000;

impl Detector {
    /// Reads one wall state; returns the failure once it is confirmed.
    pub fn observe(
        &mut self,
        s: &DetectorSettings,
        w: &WallState,
        mean_diameter_m: f64,
        density_kg_m3: f64,
    ) -> Option<Failure> {
        match s.kind {
            FailureDetector::Slip => (w.slip_m > s.slip_m).then_some(Failure {
                t_s: w.t_s,
                level: w.level,
                boundary_pa: w.boundary_pa,
            }),
            FailureDetector::Runaway => {
                let i = inertial_number(w, mean_diameter_m, density_kg_m3);
                let out = i > s.inertial_number;
                let open = self.events.last_mut().filter(|e| e.arrested_s.is_none());
                match (open, out) {
                    (Some(e), true) => {
                        e.peak_inertial_number = e.peak_inertial_number.max(i);
                        (w.t_s - e.onset_s >= s.arrest_s).then_some(Failure {
                            t_s: e.onset_s,
                            level: e.level,
                            boundary_pa: e.boundary_pa,
                        })
                    }
                    (Some(e), false) => {
                        e.arrested_s = Some(w.t_s);
                        None
                    }
                    (None, true) => {
                        self.event_count += 1;
                        if self.events.len() >= MAX_EVENTS {
                            self.events.remove(0);
                        }
                        self.events.push(SlipEvent {
                            onset_s: w.t_s,
                            level: w.level,
                            boundary_pa: w.boundary_pa,
                            arrested_s: None,
                            slip_at_onset_m: w.slip_m,
                            peak_inertial_number: i,
                        });
                        (s.arrest_s <= 0.0).then_some(Failure {
                            t_s: w.t_s,
                            level: w.level,
                            boundary_pa: w.boundary_pa,
                        })
                    }
                    (None, false) => None,
                }
            }
        }
    }
}

/// The settings the sensitivity table of every run compares with the run's own: the runaway
/// detector at three band edges (I = 1e-5, 3e-5, 1e-4) × three arrest times (2, 5, 20 ms), and
/// the slip detector at 0.02, 0.05 and 0.1 d.
pub fn sensitivity_grid(mean_diameter_m: f64) -> Vec<DetectorSettings> {
    let mut grid = Vec::new();
    for inertial_number in [1e-5, 3e-5, 1e-4] {
        for arrest_s in [0.002, 0.005, 0.02] {
            grid.push(DetectorSettings {
                kind: FailureDetector::Runaway,
                inertial_number,
                arrest_s,
                slip_m: 0.0,
            });
        }
    }
    for slip_d in [0.02, 0.05, 0.1] {
        grid.push(DetectorSettings {
            kind: FailureDetector::Slip,
            inertial_number: 0.0,
            arrest_s: 0.0,
            slip_m: slip_d * mean_diameter_m,
        });
    }
    grid
}

/// One row of a run's detector sensitivity table: a detector's settings and the failure it
/// found during the run (None: not within the run).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SensitivityRow {
    pub settings: DetectorSettings,
    pub failure: Option<Failure>,
    detector: Detector,
}

impl SensitivityRow {
    pub fn new(settings: DetectorSettings) -> SensitivityRow {
        SensitivityRow {
            settings,
            failure: None,
            detector: Detector::default(),
        }
    }

    /// Reads one wall state (nothing once this row's detector has fired).
    pub fn observe(&mut self, w: &WallState, mean_diameter_m: f64, density_kg_m3: f64) {
        if self.failure.is_none() {
            self.failure = self
                .detector
                .observe(&self.settings, w, mean_diameter_m, density_kg_m3);
            // The table needs only the open excursion of each row, not its history.
            if self.detector.events.len() > 1 {
                self.detector.events.drain(..self.detector.events.len() - 1);
            }
        }
    }
}

/// The failure a detector with settings `s` finds in a recorded series of wall states (the
/// sensitivity table of a run's P^b_fail to the detector's settings), or None if it finds none
/// within the series.
pub fn failure_from_series(
    s: &DetectorSettings,
    series: &[WallState],
    mean_diameter_m: f64,
    density_kg_m3: f64,
) -> Option<Failure> {
    let mut d = Detector::default();
    series
        .iter()
        .find_map(|w| d.observe(s, w, mean_diameter_m, density_kg_m3))
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = 0.01;
    const RHO: f64 = 2640.0;

    fn settings(arrest_s: f64) -> DetectorSettings {
        DetectorSettings {
            kind: FailureDetector::Runaway,
            inertial_number: 1e-3,
            arrest_s,
            slip_m: 0.05 * D,
        }
    }

    /// A wall state whose inertial number is `i` (h = 0.2 m, σ'n = 80 kPa).
    fn at(t_s: f64, i: f64, level: u32) -> WallState {
        let (h, sigma) = (0.2, 8.0e4);
        WallState {
            t_s,
            vx_m_s: i * h * (sigma / RHO).sqrt() / D,
            slip_m: 0.0,
            thickness_m: h,
            effective_stress_pa: sigma,
            level,
            boundary_pa: 20_000.0 + 1_000.0 * level as f64,
        }
    }

    #[test]
    fn the_inertial_number_inverts_the_speed_it_was_made_from() {
        let w = at(0.0, 3.7e-4, 0);
        assert!((inertial_number(&w, D, RHO) - 3.7e-4).abs() < 1e-15);
    }

    #[test]
    fn creep_inside_the_band_never_fails() {
        let series: Vec<WallState> = (0..1000).map(|k| at(k as f64 * 1e-3, 9e-4, 3)).collect();
        assert_eq!(failure_from_series(&settings(0.01), &series, D, RHO), None);
    }

    #[test]
    fn an_arrested_excursion_is_an_event_and_a_sustained_one_fails_at_its_onset() {
        let mut series = Vec::new();
        // Out of the band for 4 ms at level 2 (arrested), then from t = 0.05 s at level 5 for good.
        for k in 0..100 {
            let t = k as f64 * 1e-3;
            let (i, level) = match k {
                10..=13 => (5e-3, 2),
                50.. => (2e-2, 5),
                _ => (1e-4, if k < 50 { 2 } else { 5 }),
            };
            series.push(at(t, i, level));
        }
        let s = settings(0.01);
        let mut d = Detector::default();
        let f = series.iter().find_map(|w| d.observe(&s, w, D, RHO));
        let f = f.expect("the sustained excursion is a failure");
        assert_eq!(f.level, 5);
        assert!((f.t_s - 0.05).abs() < 1e-12);
        assert_eq!(d.events.len(), 2);
        assert_eq!(d.events[0].arrested_s, Some(0.014));
        // A longer arrest window than the first excursion's 4 ms, shorter than the series'
        // tail: the same failure; a window longer than the tail: none.
        assert!(
            failure_from_series(&settings(0.003), &series, D, RHO).is_some_and(|f| f.level == 2)
        );
        assert!(failure_from_series(&settings(0.06), &series, D, RHO).is_none());
    }

    #[test]
    fn the_slip_detector_fires_at_its_distance() {
        let s = DetectorSettings {
            kind: FailureDetector::Slip,
            ..settings(0.01)
        };
        let mut w = at(0.0, 1e-4, 1);
        w.slip_m = 0.04 * D;
        assert_eq!(failure_from_series(&s, &[w], D, RHO), None);
        w.slip_m = 0.06 * D;
        assert!(failure_from_series(&s, &[w], D, RHO).is_some());
    }
}
