//! faultmargin: forecasts how far a fluid-injected, gouge-filled fault is from failure, after
//! Sarma, Parez, Toussaint & Aharonov, *Injection-rate effects on failure in a fluid-saturated
//! granular fault gouge*.
//!
//! The data flow, one module per stage:
//! - [`units`]: quantities typed by an operator, converted to SI at the edge;
//! - [`scene`]: the scene file, overrides, validation;
//! - [`protocol`]: measured boundary histories and proposed schedules;
//! - [`model`]: the fidelity ladder of failure models, each with an error bound;
//! - [`dem`]: the DEM engine, the solid phase of the coupled surrogate;
//! - [`fluid`]: the pore-pressure solver on a grid over the grains (its fluid phase);
//! - [`coupled`]: the coupled DEM–fluid step, injection driver, failure detector, observables;
//! - [`campaign`]: many coupled runs kept in a folder: cases, checkpoints, records, Slurm;
//! - [`forecast`]: margin now, over a horizon and after shut-in, by the cheapest adequate rung;
//! - [`planner`]: stepwise schedules under a safety envelope;
//! - [`plot`]: the paper's figures as SVG;
//! - [`msgs`]: the ROS 2 wire types and their CDR encoding;
//! - [`advisor`]: the decision loop shared by the live node and replay;
//! - [`audit`]: the MCAP audit log;
//! - [`bench`](mod@bench): speed-against-error and other benchmarks;
//! - `ros` (with the default `ros` feature): the live ROS 2 node (`faultmargin node`), its
//!   settings and benchmarks; everything that needs DDS is behind that feature.
//!
//! # From a scene to an audited decision
//!
//! Load a scene, forecast its margin, plan a schedule under an envelope, let the advisor decide
//! on a measured sample, and verify an audit log:
//!
//! ```no_run
//! use faultmargin::advisor::{Advisor, AdvisorSettings};
//! use faultmargin::forecast::{ForecastRequest, forecast};
//! use faultmargin::msgs::{FluidPressure, Header, Time};
//! use faultmargin::planner::{Constraints, plan};
//! use faultmargin::scene::Scene;
//!
//! # fn main() -> Result<(), faultmargin::Error> {
//! let scene = Scene::from_path(std::path::Path::new("configs/paper_L72.toml"), &[])?;
//!
//! let request = ForecastRequest { history: None, schedule: None, horizon_s: 300.0, tolerance_pa: 10.0 };
//! let f = forecast(&scene, &request)?;
//! println!("margin now {:.1} Pa ± {:.1e} Pa by {:?}", f.margin_pa, f.error_bound_pa, f.model);
//!
//! let constraints = Constraints::for_scene(&scene, 0.3 * scene.normal_stress_pa());
//! let p = plan(&scene, None, &constraints)?;
//! println!("{:?}: {}", p.action, p.reason);
//!
//! let mut advisor = Advisor::new(scene.clone(), AdvisorSettings::default());
//! let sample = FluidPressure {
//!     header: Header { stamp: Time { sec: 1_700_000_000, nanosec: 0 }, frame_id: "p0".into() },
//!     fluid_pressure: scene.file.fluid.reference_pressure_pa + 20_000.0, // absolute Pa
//!     variance: 0.0,
//! };
//! let step = advisor.on_sample(&sample)?;
//! println!("{:?}, decision: {:?}", step.outcome, step.decision.map(|d| d.action));
//!
//! let report = faultmargin::audit::verify::verify_file(std::path::Path::new("node.mcap"))?;
//! println!("{} decisions verified", report.decisions);
//! # Ok(())
//! # }
//! ```

pub mod advisor;
pub mod audit;
pub mod bench;
pub mod calibration;
pub mod campaign;
pub mod coupled;
pub mod dem;
pub mod fluid;
pub mod forecast;
pub mod model;
pub mod msgs;
pub mod planner;
pub mod plot;
pub mod protocol;
#[cfg(feature = "ros")]
pub mod ros;
pub mod scene;
pub mod units;
pub mod validity;

use thiserror::Error;

/// Any error the library reports; `main` turns it into a message and an exit code.
#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Scene(#[from] scene::SceneError),
    #[error(transparent)]
    Units(#[from] units::UnitError),
    #[error(transparent)]
    Model(#[from] model::ModelError),
    #[error(transparent)]
    Advisor(#[from] advisor::AdvisorError),
    #[error(transparent)]
    Forecast(#[from] forecast::ForecastError),
    #[error(transparent)]
    Protocol(#[from] protocol::ProtocolError),
    #[error(transparent)]
    Plan(#[from] planner::PlanError),
    #[error(transparent)]
    Msg(#[from] msgs::MsgError),
    #[error(transparent)]
    Audit(#[from] audit::AuditError),
    #[cfg(feature = "ros")]
    #[error(transparent)]
    NodeSettings(#[from] ros::settings::SettingsError),
    #[cfg(feature = "ros")]
    #[error(transparent)]
    Node(#[from] ros::node::NodeError),
    #[error("cannot read {path}: {message}")]
    Input { path: String, message: String },
    #[error(transparent)]
    Dem(#[from] dem::DemError),
    #[error(transparent)]
    Fluid(#[from] fluid::FluidError),
    #[error(transparent)]
    Coupled(#[from] coupled::CoupledError),
    #[error(transparent)]
    Campaign(#[from] campaign::CampaignError),
    #[error(transparent)]
    Calibration(#[from] calibration::CalibrationError),
    #[error("cannot write {path}: {message}")]
    Output { path: String, message: String },
}

impl Error {
    /// Whether the user can fix this by changing what they gave (a file, a flag, a value).
    pub fn is_input_error(&self) -> bool {
        match self {
            Error::Scene(e) => e.is_input_error(),
            Error::Units(e) => e.is_input_error(),
            Error::Model(e) => e.is_input_error(),
            Error::Advisor(e) => e.is_input_error(),
            Error::Forecast(e) => e.is_input_error(),
            Error::Protocol(e) => e.is_input_error(),
            Error::Plan(e) => e.is_input_error(),
            Error::Msg(e) => e.is_input_error(),
            Error::Audit(e) => e.is_input_error(),
            #[cfg(feature = "ros")]
            Error::NodeSettings(e) => e.is_input_error(),
            #[cfg(feature = "ros")]
            Error::Node(e) => e.is_input_error(),
            Error::Input { .. } => true,
            Error::Dem(e) => e.is_input_error(),
            Error::Fluid(e) => e.is_input_error(),
            Error::Coupled(e) => e.is_input_error(),
            Error::Campaign(e) => e.is_input_error(),
            Error::Calibration(e) => e.is_input_error(),
            Error::Output { .. } => false,
        }
    }

    /// The process exit code: 2 for bad input, 1 for a failure at run time (a model that could
    /// not answer, a DEM run that failed, an audit log that failed verification, an output
    /// that could not be written).
    pub fn exit_code(&self) -> u8 {
        if self.is_input_error() { 2 } else { 1 }
    }
}
