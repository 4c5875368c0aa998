//! The subcommands' front ends, one file each: each turns parsed arguments into library calls
//! and prints the answer through [`output`] (aligned tables with units, or JSON). This module
//! owns what they share: the scene arguments (`--scene`, repeatable `--set`, `--rate`), loading
//! the scene from them, and the parser setup every subcommand gets (negative numbers as values).

pub mod audit;
pub mod bench;
pub mod calibrate;
pub mod campaign;
pub mod forecast;
#[cfg(feature = "ros")]
pub mod node;
pub mod output;
pub mod pfail;
pub mod plan;
pub mod profile;
pub mod progress;
pub mod replay;
pub mod scene;
pub mod simulate;
pub mod sweep;

use clap::{Args, CommandFactory, FromArgMatches};
use faultmargin::Error;
use faultmargin::scene::{DEFAULT_SCENE_TOML, Override, Scene, SceneError};
use faultmargin::units::parse_rate_pa_s;
use std::path::{Path, PathBuf};

/// The top command's long help: the physics an operator needs to read the answers.
pub const PHYSICS: &str = "\
Physics (Sarma, Parez, Toussaint & Aharonov): fluid enters a gouge layer of length L at both ends
at the boundary pressure P^b(t). The depth-averaged excess pore pressure obeys
    ∂P/∂t = α ∂²P/∂x² − Ṗ^b/(Kβ)            (diffusion with a dilative sink)
so the centre x = L/2 lags the boundary. The fault fails as a whole when the centre reaches the
Mohr–Coulomb threshold P_c = σn − τ/μ. For a ramp at rate Ṗ^b, to first order
    P^b_fail = P_c + L² Ṗ^b (1 + 1/(Kβ)) / (8α)       (eq:pfail)
faster injection fails at a higher boundary pressure, but sooner. The margin P_c − min_x P (Pa)
says how far the fault is from failure now; positive is stable.
Pressures are excess over the scene's hydrostatic reference, in Pa. With no --scene the built-in
L = 384 d paper scene is used.";

/// The exit codes, as `--help` states them; [`faultmargin::Error::exit_code`] picks 1 or 2.
pub const EXIT_CODES: &str = "\
Exit codes:
  0  success
  1  runtime failure: a model could not answer, a run failed, an audit log failed verification,
     an output could not be written
  2  bad usage or bad input: unknown flag or missing value, unreadable or invalid scene, --set,
     history, schedule, settings or unit";

/// Parses the command line. Every option that takes a value accepts a negative number
/// (`--min-margin -5`): clap would otherwise read `-5` as a short flag.
pub fn parse<T: CommandFactory + FromArgMatches>() -> Result<T, clap::Error> {
    let mut command = negative_numbers(T::command());
    let matches = command.try_get_matches_from_mut(std::env::args_os())?;
    T::from_arg_matches(&matches).map_err(|e| e.format(&mut command))
}

fn negative_numbers(command: clap::Command) -> clap::Command {
    let command = command.mut_args(|arg| {
        if arg.get_action().takes_values() {
            arg.allow_negative_numbers(true)
        } else {
            arg
        }
    });
    let names: Vec<String> = command
        .get_subcommands()
        .map(|s| s.get_name().to_string())
        .collect();
    names
        .iter()
        .fold(command, |c, name| c.mut_subcommand(name, negative_numbers))
}

/// The scene every scene-loading subcommand takes.
#[derive(Args, Clone, Debug, Default)]
pub struct SceneArgs {
    /// Scene file (TOML, see configs/). Default: the built-in L = 384 d paper scene.
    #[arg(long, value_name = "FILE")]
    pub scene: Option<PathBuf>,
    /// Override a scene key, repeatable: --set fault.friction=0.3 --set packing.k_beta=0.2
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Mean injection rate ΔP/t_h: Pa/s, or with units: 40kPa/min, 0.5kPa/s. Overrides the scene.
    #[arg(long, value_name = "RATE", allow_hyphen_values = true)]
    pub rate: Option<String>,
}

impl SceneArgs {
    /// The scene file (or the built-in one) with the overrides applied, validated.
    pub fn load(&self) -> Result<Scene, Error> {
        let overrides = self
            .set
            .iter()
            .map(|s| s.parse::<Override>())
            .collect::<Result<Vec<_>, SceneError>>()?;
        let scene = match &self.scene {
            Some(path) => Scene::from_path(path, &overrides)?,
            None if overrides.is_empty() => Scene::builtin_default(),
            None => Scene::from_toml_str(
                DEFAULT_SCENE_TOML,
                "built-in default (paper_L384)",
                &overrides,
            )?,
        };
        // Values outside the plausible physical range but not absurd are run, and said.
        for warning in &scene.warnings {
            eprintln!("warning: scene {}: {warning}", scene.file.name);
        }
        match &self.rate {
            Some(r) => Ok(scene.with_rate(parse_rate_pa_s(r)?)?),
            None => Ok(scene),
        }
    }

    /// Splits off the `--set` keys under `prefix` (`node.`, `advisor.`): those, with the
    /// prefix removed when `strip`, and these arguments without them.
    pub fn split_sets(
        &self,
        prefix: &str,
        strip: bool,
    ) -> Result<(SceneArgs, Vec<Override>), Error> {
        let mut scene = self.clone();
        scene.set.clear();
        let mut taken = Vec::new();
        for s in &self.set {
            match s.strip_prefix(prefix) {
                Some(rest) => {
                    taken.push(if strip { rest } else { s.as_str() }.parse::<Override>()?)
                }
                None => scene.set.push(s.clone()),
            }
        }
        Ok((scene, taken))
    }

    /// The scene's text for an audit log: the file (or the built-in one), then the overrides
    /// as comments, so the log says exactly what the run was given.
    pub fn text(&self) -> Result<String, Error> {
        let mut text = match &self.scene {
            Some(path) => read_input(path)?,
            None => DEFAULT_SCENE_TOML.to_string(),
        };
        for s in &self.set {
            text.push_str(&format!("\n# --set {s}"));
        }
        if let Some(r) = &self.rate {
            text.push_str(&format!("\n# --rate {r}"));
        }
        Ok(text)
    }
}

/// Reads a file the user named; a failure is bad input (exit 2).
pub fn read_input(path: &Path) -> Result<String, Error> {
    std::fs::read_to_string(path).map_err(|e| Error::Input {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// kPa/min from Pa/s: the unit operators quote rates in.
pub fn kpa_min(rate_pa_s: f64) -> f64 {
    rate_pa_s * 60.0 / 1e3
}
