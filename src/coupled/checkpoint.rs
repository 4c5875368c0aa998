//! Checkpoints of a coupled run: the whole state the injection loop of [`super::run`] carries
//! from one step to the next, written atomically, and read back so that the run continues with
//! the very bits it would have had if never stopped.
//!
//! # What is in one
//! - the DEM ([`crate::dem::SimulationState`]): grains in their current order, the top wall,
//!   the neighbour list with its pair order, blocks and contact history, the step count;
//! - the fluid ([`crate::fluid::Fluid`]): pressure, solid fraction, divergence, gradients and
//!   the solver's workspace, and the coupling's bookkeeping (positions at the last fluid step,
//!   the grains' mean velocities, the drag, the wall's unloaded normal force);
//! - the protocol and the detector (`DriverState`): the staircase level, whether a drained
//!   continuation has begun, the slip at the start of injection, the summaries and the samples
//!   of the hold in progress, the length of the time-series CSV, the time spent so far.
//!
//! A coupled run draws no random numbers (the packing's seed is used once, when the packing is
//! prepared, and the prepared packing is part of the state), so there is no generator to keep.
//!
//! # The file
//! A first line `faultmargin-checkpoint 1`, a second line of JSON, the [`Header`] (engine
//! version and commit, the run's identity: its resolved scene and options with their hash), and
//! then the state as zstd-compressed JSON (f64 round trip exact, frame checksum on). The header
//! is read and checked before the state is decoded, so a checkpoint of another engine is
//! refused by what differs, not by a decoding error. It is written to a temporary file in the
//! same folder, synced and renamed over the old one: a kill while writing leaves the previous
//! checkpoint intact.

use super::{Coupled, DriverState};
use crate::dem::{DemParams, Simulation, SimulationState};
use crate::fluid::Fluid;
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

/// The engine's version as checkpoints and campaign cases name it: the package version. A
/// change of the numerics that changes any result bumps it (see `CHANGELOG.md`), which makes
/// every campaign case new and refuses every older checkpoint.
pub const ENGINE_VERSION: &str = env!("CARGO_PKG_VERSION");

/// The git commit the binary was built from (`unknown` outside a git checkout), set by
/// `build.rs`: cited by campaign records, and compared when a checkpoint is resumed.
pub const ENGINE_COMMIT: &str = match option_env!("FAULTMARGIN_ENGINE_COMMIT") {
    Some(c) => c,
    None => "unknown",
};

const MAGIC: &str = "faultmargin-checkpoint 1";

/// Where and how often a run writes its checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointOptions {
    pub path: PathBuf,
    /// Write one every this many wall seconds (and always when stopped); None: only when
    /// stopped.
    pub every_wall_s: Option<f64>,
    /// Say on stderr when one is written (its size and the time it took).
    pub announce: bool,
}

/// What went wrong with a checkpoint.
#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: cannot read it: {message}")]
    Read { path: String, message: String },
    #[error("checkpoint {path}: not a faultmargin checkpoint, or damaged: {message}")]
    Damaged { path: String, message: String },
    #[error(
        "checkpoint {path} is of another {what}: {detail}; resume it with the binary, scene and \
         options it was written with, or start the run again without it"
    )]
    Mismatch {
        path: String,
        what: &'static str,
        detail: String,
    },
    #[error("cannot write checkpoint {path}: {message}")]
    Write { path: String, message: String },
}

impl CheckpointError {
    /// A checkpoint that cannot be read, is damaged or belongs to another run is what the user
    /// gave (exit code 2); one that cannot be written is a failure at run time.
    pub fn is_input_error(&self) -> bool {
        !matches!(self, CheckpointError::Write { .. })
    }

    /// Whether only the build differs (same engine version, scene and options, another
    /// commit): a campaign then starts the case again rather than fail it.
    pub fn is_other_build(&self) -> bool {
        matches!(
            self,
            CheckpointError::Mismatch {
                what: "engine build",
                ..
            }
        )
    }
}

/// SHA-256 of a text, in hex.
pub fn sha256_hex(text: &str) -> String {
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// What makes two runs the same run: the resolved scene (every key, defaults filled in) and the
/// options that change a result, with the SHA-256 of their JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    pub hash: String,
    pub resolved: serde_json::Value,
}

impl RunIdentity {
    /// The identity of `scene` run with `opts` at compression `c` and compressed hold `hold_s`
    /// (the effective ones, so that `--compression` and `--hold-s` naming the same run agree).
    pub fn of(scene: &Scene, opts: &super::RunOptions, c: f64, hold_s: f64) -> RunIdentity {
        RunIdentity::from_resolved(serde_json::json!({
            "scene": resolved_scene(scene),
            "run": {
                "time_compression": c,
                "compressed_hold_s": hold_s,
                "fluid": opts.fluid,
                "max_steps": opts.max_steps,
                "drained": opts.drained,
                "drain_from_pa": opts.drain_from_pa,
                "drain_ramp": opts.drain_ramp,
            },
        }))
    }

    fn from_resolved(resolved: serde_json::Value) -> RunIdentity {
        RunIdentity {
            hash: sha256_hex(&resolved.to_string()),
            resolved,
        }
    }
}

/// The scene file with the optional `[coupled]` section filled with its defaults, as JSON: two
/// scenes that run the same are the same value.
pub fn resolved_scene(scene: &Scene) -> serde_json::Value {
    let mut file = scene.file.clone();
    file.coupled.get_or_insert_with(Default::default);
    serde_json::to_value(&file)
        .unwrap_or_else(|e| serde_json::Value::String(format!("unserialisable scene: {e}")))
}

/// The checkpoint's first JSON line: who wrote it and for which run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub engine_version: String,
    pub engine_commit: String,
    pub run: RunIdentity,
    /// Steps taken and simulated time (s) at the checkpoint.
    pub step: u64,
    pub simulated_time_s: f64,
}

impl Header {
    /// Refuses a checkpoint of another engine version, another build, or another run, naming
    /// what differs (the scene keys and options, each with both values).
    pub fn check(&self, path: &Path, expected: &RunIdentity) -> Result<(), CheckpointError> {
        let mismatch = |what: &'static str, detail: String| {
            Err(CheckpointError::Mismatch {
                path: path.display().to_string(),
                what,
                detail,
            })
        };
        if self.engine_version != ENGINE_VERSION {
            return mismatch(
                "engine version",
                format!(
                    "written by faultmargin {}, this is {ENGINE_VERSION}",
                    self.engine_version
                ),
            );
        }
        if self.engine_commit != ENGINE_COMMIT
            && self.engine_commit != "unknown"
            && ENGINE_COMMIT != "unknown"
        {
            return mismatch(
                "engine build",
                format!(
                    "written by the build of commit {}, this binary is of {ENGINE_COMMIT}",
                    self.engine_commit
                ),
            );
        }
        if self.run.hash != expected.hash {
            return mismatch(
                "scene",
                format!(
                    "{} (run {} in the checkpoint, {} here)",
                    differences(&self.run.resolved, &expected.resolved),
                    short(&self.run.hash),
                    short(&expected.hash)
                ),
            );
        }
        Ok(())
    }
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

/// The keys (dotted paths) whose values differ between two JSON values, with both values: at
/// most six, then how many more.
pub fn differences(was: &serde_json::Value, now: &serde_json::Value) -> String {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    flatten("", was, &mut a);
    flatten("", now, &mut b);
    let lookup = |v: &[(String, String)], k: &str| {
        v.iter()
            .find(|(key, _)| key == k)
            .map_or("(absent)".to_string(), |(_, x)| x.clone())
    };
    let mut keys: Vec<&String> = a.iter().chain(&b).map(|(k, _)| k).collect();
    keys.sort();
    keys.dedup();
    let diffs: Vec<String> = keys
        .iter()
        .filter_map(|k| {
            let (x, y) = (lookup(&a, k), lookup(&b, k));
            (x != y).then(|| format!("{k} = {x} there, {y} here"))
        })
        .collect();
    match diffs.len() {
        0 => "the same keys, another hash".to_string(),
        n if n <= 6 => diffs.join("; "),
        n => format!("{}; and {} more", diffs[..6].join("; "), n - 6),
    }
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, x) in map {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

/// The coupled state a checkpoint keeps: the [`Coupled`] fields that are not read from the
/// scene again.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CoupledState {
    sim: SimulationState,
    fluid: Option<Fluid>,
    /// Whether the pore pressure is held drained (a `drain_from_pa` continuation turns it on).
    drained: bool,
    applied_normal_force_n: f64,
    z_bottom_m: f64,
    z_top0_m: f64,
    prev_x_m: Vec<f64>,
    prev_z_m: Vec<f64>,
    prev_wall_z_m: f64,
    vx: Vec<f64>,
    vz: Vec<f64>,
    fx: Vec<f64>,
    fz: Vec<f64>,
    porosity: f64,
    kozeny_prefactor_m2: f64,
    fluid_time_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    coupled: CoupledState,
    driver: DriverState,
}

/// A written checkpoint's size and the time writing it took.
#[derive(Debug, Clone, Copy)]
pub struct Written {
    pub bytes: u64,
    pub seconds: f64,
}

/// A checkpoint as read: its header, checked before its state is decoded.
pub struct Checkpoint {
    pub header: Header,
    path: PathBuf,
    body: Vec<u8>,
}

fn write_error(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes the checkpoint of `cp` and `driver` for the run `run` to `path`, atomically.
pub(crate) fn write(
    path: &Path,
    run: &RunIdentity,
    cp: &Coupled,
    driver: &DriverState,
) -> Result<Written, CheckpointError> {
    let started = Instant::now();
    let header = Header {
        engine_version: ENGINE_VERSION.to_string(),
        engine_commit: ENGINE_COMMIT.to_string(),
        run: run.clone(),
        step: cp.sim.step,
        simulated_time_s: cp.sim.time_s(),
    };
    let state = State {
        coupled: CoupledState {
            sim: cp.sim.snapshot(),
            fluid: cp.fluid.clone(),
            drained: cp.cfg.drained,
            applied_normal_force_n: cp.applied_normal_force_n,
            z_bottom_m: cp.z_bottom_m,
            z_top0_m: cp.z_top0_m,
            prev_x_m: cp.prev_x_m.clone(),
            prev_z_m: cp.prev_z_m.clone(),
            prev_wall_z_m: cp.prev_wall_z_m,
            vx: cp.vx.clone(),
            vz: cp.vz.clone(),
            fx: cp.fx.clone(),
            fz: cp.fz.clone(),
            porosity: cp.porosity,
            kozeny_prefactor_m2: cp.kozeny_prefactor_m2,
            fluid_time_s: cp.fluid_time_s,
        },
        driver: driver.clone(),
    };
    let mut buf = format!("{MAGIC}\n").into_bytes();
    serde_json::to_writer(&mut buf, &header).map_err(|e| write_error(path, e))?;
    buf.push(b'\n');
    let mut enc = zstd::Encoder::new(&mut buf, 3).map_err(|e| write_error(path, e))?;
    enc.include_checksum(true)
        .map_err(|e| write_error(path, e))?;
    serde_json::to_writer(&mut enc, &state).map_err(|e| write_error(path, e))?;
    enc.finish().map_err(|e| write_error(path, e))?;
    write_atomically(path, &buf).map_err(|e| write_error(path, e))?;
    Ok(Written {
        bytes: buf.len() as u64,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over `path`, so
/// that `path` holds either the old content or the new, whole.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map_or("checkpoint".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        std::fs::remove_file(&tmp).ok();
    }
    result
}

/// Reads a checkpoint's header (its state is decoded by `Checkpoint::restore`).
pub fn read(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let damaged = |message: String| CheckpointError::Damaged {
        path: path.display().to_string(),
        message,
    };
    let rest = bytes
        .strip_prefix(format!("{MAGIC}\n").as_bytes())
        .ok_or_else(|| damaged(format!("it does not start with `{MAGIC}`")))?;
    let end = rest
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| damaged("no header line".into()))?;
    let header: Header =
        serde_json::from_slice(&rest[..end]).map_err(|e| damaged(format!("header: {e}")))?;
    Ok(Checkpoint {
        header,
        path: path.to_path_buf(),
        body: rest[end + 1..].to_vec(),
    })
}

impl Checkpoint {
    /// The coupled state and the driver's, for `scene` (whose identity the caller has checked
    /// against the header). Arrays that do not fit together are refused.
    pub(crate) fn restore(
        self,
        scene: &Scene,
        opts: &super::RunOptions,
    ) -> Result<(Coupled, DriverState), super::CoupledError> {
        let damaged = |message: String| CheckpointError::Damaged {
            path: self.path.display().to_string(),
            message,
        };
        let dec = zstd::Decoder::new(&self.body[..]).map_err(|e| damaged(e.to_string()))?;
        let state: State =
            serde_json::from_reader(dec).map_err(|e| damaged(format!("state: {e}")))?;
        let s = state.coupled;
        let dem = DemParams::from_scene(scene)?;
        let mut cfg = scene.file.coupled.clone().unwrap_or_default();
        cfg.drained = s.drained || opts.drained;
        let sim = Simulation::restore(s.sim)?;
        let n = sim.grains.len();
        let per_grain = [
            ("prev_x_m", s.prev_x_m.len()),
            ("prev_z_m", s.prev_z_m.len()),
            ("vx", s.vx.len()),
            ("vz", s.vz.len()),
            ("fx", s.fx.len()),
            ("fz", s.fz.len()),
        ];
        if let Some((name, len)) = per_grain.iter().find(|(_, len)| *len != n) {
            return Err(damaged(format!("{name} has {len} entries for {n} grains")).into());
        }
        if sim.grains.id.iter().any(|&id| id as usize >= n) {
            return Err(damaged(format!("a grain id is not below the grain count {n}")).into());
        }
        if let Some(fl) = &s.fluid {
            fl.check_fits_grid()?;
        }
        let cp = Coupled {
            sim,
            fluid: s.fluid,
            dem,
            cfg,
            applied_normal_force_n: s.applied_normal_force_n,
            z_bottom_m: s.z_bottom_m,
            z_top0_m: s.z_top0_m,
            prev_x_m: s.prev_x_m,
            prev_z_m: s.prev_z_m,
            prev_wall_z_m: s.prev_wall_z_m,
            vx: s.vx,
            vz: s.vz,
            fx: s.fx,
            fz: s.fz,
            porosity: s.porosity,
            kozeny_prefactor_m2: s.kozeny_prefactor_m2,
            fluid_time_s: s.fluid_time_s,
        };
        Ok((cp, state.driver))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identity(length_m: f64) -> RunIdentity {
        RunIdentity::from_resolved(serde_json::json!({
            "scene": {"fault": {"length_m": length_m, "friction": 0.28}},
            "run": {"time_compression": 1.0},
        }))
    }

    fn header(engine_version: &str, engine_commit: &str, run: RunIdentity) -> Header {
        Header {
            engine_version: engine_version.into(),
            engine_commit: engine_commit.into(),
            run,
            step: 10,
            simulated_time_s: 1e-5,
        }
    }

    #[test]
    fn a_checkpoint_of_another_scene_is_refused_naming_the_key() {
        let h = header(ENGINE_VERSION, ENGINE_COMMIT, identity(0.16));
        let path = Path::new("run.ckpt");
        assert!(h.check(path, &identity(0.16)).is_ok());
        let err = h.check(path, &identity(0.2)).unwrap_err();
        let text = err.to_string();
        assert!(err.is_input_error() && !err.is_other_build(), "{text}");
        assert!(
            text.contains("scene.fault.length_m = 0.16 there, 0.2 here"),
            "{text}"
        );
        assert!(!text.contains("friction"), "{text}");
    }

    #[test]
    fn a_checkpoint_of_another_engine_is_refused() {
        let path = Path::new("run.ckpt");
        let err = header("0.0.0-other", ENGINE_COMMIT, identity(0.16))
            .check(path, &identity(0.16))
            .unwrap_err();
        assert!(err.to_string().contains("faultmargin 0.0.0-other"), "{err}");
        let other_build =
            header(ENGINE_VERSION, "0123abc", identity(0.16)).check(path, &identity(0.16));
        // A binary built outside git cannot tell builds apart; one built in git refuses.
        if ENGINE_COMMIT == "unknown" {
            assert!(other_build.is_ok());
        } else {
            let err = other_build.unwrap_err();
            assert!(
                err.is_other_build() && err.to_string().contains("0123abc"),
                "{err}"
            );
        }
    }

    #[test]
    fn an_atomic_write_replaces_the_file_whole() {
        let dir = std::env::temp_dir().join(format!("faultmargin-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.ckpt");
        write_atomically(&path, b"first").unwrap();
        write_atomically(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        // No temporary file is left beside it.
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_file_that_is_not_a_checkpoint_is_refused() {
        let dir = std::env::temp_dir().join(format!("faultmargin-notck-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.ckpt");
        std::fs::write(&path, "hello\n").unwrap();
        let err = read(&path).err().unwrap();
        assert!(matches!(err, CheckpointError::Damaged { .. }), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
