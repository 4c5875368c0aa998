//! faultmargin: forecasts how far a fluid-injected, gouge-filled fault is from failure, after
//! Sarma, Parez, Toussaint & Aharonov, *Injection-rate effects on failure in a fluid-saturated
//! granular fault gouge*.
//!
//! The data flow, one module per stage:
//! - [`units`]: quantities typed by an operator, converted to SI at the edge;
//! - [`scene`]: the scene file, overrides, validation;
//! - [`model`]: the fidelity ladder of failure models, each with an error bound;
//! - [`dem`]: the DEM engine, the solid phase of the coupled surrogate;
//! - [`plot`]: the paper's figures as SVG.

pub mod dem;
pub mod model;
pub mod plot;
pub mod scene;
pub mod units;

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
    Dem(#[from] dem::DemError),
    #[error("cannot write {path}: {message}")]
    Output { path: String, message: String },
}

impl Error {
    /// 2 for bad input (scene, units, DEM input), 1 for a model that could not answer, a DEM
    /// run that failed, or an output error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Scene(_) | Error::Units(_) => 2,
            Error::Dem(e) if e.is_input_error() => 2,
            Error::Dem(_) => 1,
            Error::Model(_) | Error::Output { .. } => 1,
        }
    }
}
