//! Campaigns: many coupled runs of one base scene, kept in a folder that survives
//! interruptions, edits of the campaign and a move to a Slurm cluster.
//!
//! This module owns the campaign file (`configs/campaigns/*.toml`), its expansion into cases,
//! each case's identity, the campaign folder's layout, running one case (resuming it from its
//! checkpoint), the merged records, and the `sbatch` job array. `faultmargin campaign` is its
//! front end (`src/cli/campaign.rs`).
//!
//! # The campaign file
//! ```toml
//! name = "smoke"
//! scene = "../paper_L72.toml"          # relative to this file
//! set = ["fault.length_m=0.16"]        # applied to every case, as --set
//! seeds = [1, 2]                       # grains.seed of the cases (default: the scene's)
//! repeats = 1                          # runs of each case (deterministic: timings only differ)
//!
//! [axes]                               # every combination of one value per axis
//! rate = ["20kPa/min", "40kPa/min"]    # `rate` takes units, as --rate does
//! "fault.shear_stress_pa" = [2.0e4, 2.2e4]   # any --set path
//! ```
//!
//! # Cases and their identity
//! A case is the base scene with the fixed `set`, one value of every axis and one seed. Its
//! hash (16 hex digits) is the SHA-256 of its [`RunIdentity`] (the fully resolved scene and the
//! run options, as a checkpoint states them), the engine version and, for repeats after the
//! first, the repeat index. Editing a campaign therefore leaves every unchanged case where it
//! is, and two campaigns with the same case share it.
//!
//! # The folder
//! ```text
//! DIR/campaign.json        the campaign's name and its cases (hashes, axis values), in order
//! DIR/<case>/case.json     the case: axis values, seed, repeat, engine version, resolved run
//! DIR/<case>/scene.toml    its resolved scene, for reading
//! DIR/<case>/status.json   pending | running | interrupted | failed | done, host, pid, message
//! DIR/<case>/checkpoint.ckpt   while it is not done (removed when the record is written)
//! DIR/<case>/series.csv    the time series
//! DIR/<case>/record.json   the result with its provenance (written last: a case is done
//!                          exactly when it exists)
//! DIR/slurm/               job.sh, cases.txt (one case per array task), job_id
//! ```

use crate::coupled::checkpoint::{RunIdentity, sha256_hex, write_atomically};
use crate::coupled::{
    self, CheckpointOptions, CoupledError, ENGINE_COMMIT, ENGINE_VERSION, RunOptions, RunResult,
    compression_for,
};
use crate::scene::{Override, Scene, SceneError, SceneFile};
use crate::units::{UnitError, parse_rate_pa_s};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use thiserror::Error;

/// What went wrong with a campaign.
#[derive(Debug, Error)]
pub enum CampaignError {
    #[error("campaign {path}: {message}")]
    Input { path: String, message: String },
    #[error("campaign folder {path}: {message}")]
    Folder { path: String, message: String },
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Units(#[from] UnitError),
    #[error(transparent)]
    Coupled(#[from] CoupledError),
    #[error("slurm: {0}")]
    Slurm(String),
}

impl CampaignError {
    /// A bad campaign file, scene or unit, or a folder that is not a campaign's, is what the
    /// user gave (exit code 2); a run or a write that failed is not.
    pub fn is_input_error(&self) -> bool {
        match self {
            CampaignError::Input { .. } => true,
            CampaignError::Folder { .. } => false,
            CampaignError::Scene(e) => e.is_input_error(),
            CampaignError::Units(e) => e.is_input_error(),
            CampaignError::Coupled(e) => e.is_input_error(),
            CampaignError::Slurm(_) => false,
        }
    }
}

fn folder_error(path: &Path, e: impl std::fmt::Display) -> CampaignError {
    CampaignError::Folder {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The campaign file as written.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    pub name: String,
    /// The base scene, relative to the campaign file.
    pub scene: PathBuf,
    /// `KEY=VALUE` overrides applied to every case.
    #[serde(default)]
    pub set: Vec<String>,
    /// `grains.seed` of the cases; empty: the scene's own.
    #[serde(default)]
    pub seeds: Vec<u64>,
    /// Runs of each case (≥ 1).
    #[serde(default = "one")]
    pub repeats: u32,
    /// Each axis: a `--set` path (or `rate`, with units) and its values.
    #[serde(default)]
    pub axes: toml::Table,
}

fn one() -> u32 {
    1
}

/// One case of a campaign.
#[derive(Debug, Clone)]
pub struct Case {
    /// 16 hex digits (see the module docs).
    pub hash: String,
    /// The value of every axis, in the campaign's axis order.
    pub axes: Vec<(String, toml::Value)>,
    pub seed: Option<u64>,
    pub repeat: u32,
    pub scene: Scene,
    pub identity: RunIdentity,
}

/// A campaign: its file, where it was read from, and its cases.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub file: CampaignFile,
    pub path: PathBuf,
    pub cases: Vec<Case>,
}

/// The run options every case runs with (the defaults: a campaign says everything else in its
/// scene keys, so that the case's identity is its scene).
pub fn case_run_options() -> RunOptions {
    RunOptions::default()
}

/// The identity `coupled::run` will check a case's checkpoint against.
pub fn identity_of(scene: &Scene) -> RunIdentity {
    let opts = case_run_options();
    let (c, hold) = compression_for(scene, &opts);
    RunIdentity::of(scene, &opts, c, hold)
}

/// The case hash of a run identity and repeat (see the module docs).
pub fn case_hash(identity: &RunIdentity, repeat: u32) -> String {
    let mut key = serde_json::json!({
        "run": identity.hash,
        "engine_version": ENGINE_VERSION,
    });
    if repeat > 0 {
        key["repeat"] = repeat.into();
    }
    sha256_hex(&key.to_string())[..16].to_string()
}

/// The axes of an `[axes]` table, nested tables read as dotted paths (`fault.length_m = [..]`
/// and `"fault.length_m" = [..]` are the same axis).
fn flatten_axes(
    prefix: &str,
    table: &toml::Table,
    out: &mut Vec<(String, Vec<toml::Value>)>,
) -> Result<(), String> {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => flatten_axes(&key, t, out)?,
            toml::Value::Array(values) if !values.is_empty() => out.push((key, values.clone())),
            toml::Value::Array(_) => return Err(format!("axis {key} has no values")),
            other => {
                return Err(format!(
                    "axis {key} = {other}: an axis is a list of values, e.g. {key} = [{other}]"
                ));
            }
        }
    }
    Ok(())
}

/// A TOML value as `--set` would read it from text.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl Campaign {
    /// Reads a campaign file and expands it into its cases (scenes resolved and validated).
    pub fn from_path(path: &Path) -> Result<Campaign, CampaignError> {
        let input = |message: String| CampaignError::Input {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| input(e.to_string()))?;
        let file: CampaignFile = toml::from_str(&text).map_err(|e| input(e.to_string()))?;
        if file.repeats == 0 {
            return Err(input("repeats = 0: at least one run of each case".into()));
        }
        let mut axes = Vec::new();
        flatten_axes("", &file.axes, &mut axes).map_err(input)?;
        let fixed = file
            .set
            .iter()
            .map(|s| s.parse::<Override>())
            .collect::<Result<Vec<_>, _>>()?;
        let mut bases = BaseScenes {
            dir: path.parent().unwrap_or(Path::new(".")),
            fixed: &fixed,
            loaded: Vec::new(),
        };
        let seeds: Vec<Option<u64>> = if file.seeds.is_empty() {
            vec![None]
        } else {
            file.seeds.iter().copied().map(Some).collect()
        };
        let combos: usize = axes.iter().map(|(_, v)| v.len()).product();
        let mut cases: Vec<Case> = Vec::new();
        for &seed in &seeds {
            for combo in 0..combos {
                // The odometer: the last axis turns fastest.
                let mut rest = combo;
                let mut picked = vec![toml::Value::Boolean(false); axes.len()];
                for (k, (_, values)) in axes.iter().enumerate().rev() {
                    picked[k] = values[rest % values.len()].clone();
                    rest /= values.len();
                }
                let values: Vec<(String, toml::Value)> = axes
                    .iter()
                    .zip(picked)
                    .map(|((key, _), v)| (key.clone(), v))
                    .collect();
                let scene = case_scene(&mut bases, &file.scene, seed, &values)?;
                let identity = identity_of(&scene);
                for repeat in 0..file.repeats {
                    let hash = case_hash(&identity, repeat);
                    if cases.iter().any(|c| c.hash == hash) {
                        continue;
                    }
                    cases.push(Case {
                        hash,
                        axes: values.clone(),
                        seed,
                        repeat,
                        scene: scene.clone(),
                        identity: identity.clone(),
                    });
                }
            }
        }
        Ok(Campaign {
            file,
            path: path.to_path_buf(),
            cases,
        })
    }
}

/// The scenes the campaign's cases start from, each read once: the campaign's `scene`, or
/// the one a `scene` axis names, with the fixed `set` applied.
struct BaseScenes<'a> {
    dir: &'a Path,
    fixed: &'a [Override],
    loaded: Vec<(PathBuf, Scene)>,
}

impl BaseScenes<'_> {
    fn get(&mut self, relative: &Path) -> Result<Scene, CampaignError> {
        let path = self.dir.join(relative);
        if let Some((_, s)) = self.loaded.iter().find(|(p, _)| *p == path) {
            return Ok(s.clone());
        }
        let scene = Scene::from_path(&path, self.fixed)?;
        self.loaded.push((path, scene.clone()));
        Ok(scene)
    }
}

/// The keys and values one axis value stands for: the axis's own key, or, for a table value
/// (keys varied together, e.g. `{ "fault.length_m" = 1.92, "fault.friction" = 0.35 }`),
/// every key of the table, nested tables as dotted paths.
fn expand_value(key: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    fn push_keys(path: String, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
        match v {
            toml::Value::Table(t) => {
                for (k, inner) in t {
                    push_keys(format!("{path}.{k}"), inner, out);
                }
            }
            other => out.push((path, other.clone())),
        }
    }
    match v {
        toml::Value::Table(t) => {
            for (k, inner) in t {
                push_keys(k.clone(), inner, out);
            }
        }
        other => out.push((key.to_string(), other.clone())),
    }
}

/// A case's scene: its base scene (a `scene` value, else the campaign's), the seed, then one
/// value per axis (`rate` with units, as --rate; any other key as --set).
fn case_scene(
    bases: &mut BaseScenes,
    default_scene: &Path,
    seed: Option<u64>,
    values: &[(String, toml::Value)],
) -> Result<Scene, CampaignError> {
    let mut keys = Vec::new();
    for (key, v) in values {
        expand_value(key, v, &mut keys);
    }
    let mut base_path = default_scene.to_path_buf();
    let mut sets: Vec<String> = Vec::new();
    if let Some(s) = seed {
        sets.push(format!("grains.seed={s}"));
    }
    let mut rate = None;
    for (key, v) in &keys {
        match key.as_str() {
            "scene" => base_path = PathBuf::from(value_text(v)),
            "rate" => {
                rate = Some(match v {
                    toml::Value::Float(x) => *x,
                    toml::Value::Integer(i) => *i as f64,
                    other => parse_rate_pa_s(&value_text(other))?,
                })
            }
            _ => sets.push(format!("{key}={}", value_text(v))),
        }
    }
    let base = bases.get(&base_path)?;
    let refs: Vec<&str> = sets.iter().map(String::as_str).collect();
    let scene = base.with_overrides(&refs)?;
    Ok(match rate {
        Some(r) => scene.with_rate(r)?,
        None => scene,
    })
}

/// What `case.json` holds: enough to run the case with nothing else (a Slurm task reads only
/// this), and to say which case of which campaign it is.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CaseFile {
    pub case: String,
    pub campaign: String,
    pub axes: serde_json::Map<String, serde_json::Value>,
    pub seed: Option<u64>,
    pub repeat: u32,
    pub engine_version: String,
    pub run: RunIdentity,
}

impl CaseFile {
    fn of(campaign: &str, case: &Case) -> CaseFile {
        CaseFile {
            case: case.hash.clone(),
            campaign: campaign.to_string(),
            axes: axes_json(&case.axes),
            seed: case.seed,
            repeat: case.repeat,
            engine_version: ENGINE_VERSION.to_string(),
            run: case.identity.clone(),
        }
    }

    /// The case's scene, from its resolved JSON, checked to be the case it says it is.
    pub fn scene(&self, path: &Path) -> Result<Scene, CampaignError> {
        let input = |message: String| CampaignError::Input {
            path: path.display().to_string(),
            message,
        };
        let file: SceneFile = serde_json::from_value(self.run.resolved["scene"].clone())
            .map_err(|e| input(format!("its scene: {e}")))?;
        let scene = Scene::validate(file)?;
        let identity = identity_of(&scene);
        if identity.hash != self.run.hash {
            return Err(input(format!(
                "its scene resolves to run {} here, the case was made for {} (another engine \
                 reads it differently)",
                &identity.hash[..12],
                &self.run.hash[..self.run.hash.len().min(12)]
            )));
        }
        Ok(scene)
    }
}

/// The axis values as a JSON object (keys in axis order).
pub fn axes_json(axes: &[(String, toml::Value)]) -> serde_json::Map<String, serde_json::Value> {
    axes.iter()
        .map(|(k, v)| {
            let j = serde_json::to_value(v).unwrap_or(serde_json::Value::String(value_text(v)));
            (k.clone(), j)
        })
        .collect()
}

/// `campaign.json`: the campaign's cases in order.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Index {
    pub name: String,
    pub campaign_file: String,
    pub engine_version: String,
    pub cases: Vec<IndexEntry>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IndexEntry {
    pub case: String,
    pub axes: serde_json::Map<String, serde_json::Value>,
    pub seed: Option<u64>,
    pub repeat: u32,
}

/// A case's state in its folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum State {
    Pending,
    Running,
    Interrupted,
    Failed,
    Done,
}

impl State {
    pub fn name(self) -> &'static str {
        match self {
            State::Pending => "pending",
            State::Running => "running",
            State::Interrupted => "interrupted",
            State::Failed => "failed",
            State::Done => "done",
        }
    }
}

/// `status.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Status {
    pub state: State,
    pub host: String,
    pub pid: u32,
    pub updated_unix_s: f64,
    /// Why it failed, or where it stopped.
    pub message: String,
}

pub const CASE_FILE: &str = "case.json";
pub const STATUS_FILE: &str = "status.json";
pub const RECORD_FILE: &str = "record.json";
pub const CHECKPOINT_FILE: &str = "checkpoint.ckpt";
pub const SERIES_FILE: &str = "series.csv";
pub const INDEX_FILE: &str = "campaign.json";

/// This machine's name, for status and records.
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname writes at most that many bytes.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    if ok && end > 0 {
        String::from_utf8_lossy(&buf[..end]).into_owned()
    } else {
        "unknown".to_string()
    }
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CampaignError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| folder_error(path, e))?;
    text.push('\n');
    write_atomically(path, text.as_bytes()).map_err(|e| folder_error(path, e))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|e| folder_error(path, e))?;
    serde_json::from_str(&text).map_err(|e| CampaignError::Input {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Writes the campaign's index and every case's `case.json` and `scene.toml` (those already
/// there are left as they are: their content is their name).
pub fn materialise(campaign: &Campaign, dir: &Path) -> Result<(), CampaignError> {
    std::fs::create_dir_all(dir).map_err(|e| folder_error(dir, e))?;
    for case in &campaign.cases {
        let cdir = dir.join(&case.hash);
        if cdir.join(CASE_FILE).exists() {
            continue;
        }
        std::fs::create_dir_all(&cdir).map_err(|e| folder_error(&cdir, e))?;
        let scene_toml = toml::to_string(&case.scene.file).map_err(|e| folder_error(&cdir, e))?;
        write_atomically(&cdir.join("scene.toml"), scene_toml.as_bytes())
            .map_err(|e| folder_error(&cdir, e))?;
        write_json(
            &cdir.join(CASE_FILE),
            &CaseFile::of(&campaign.file.name, case),
        )?;
    }
    let index = Index {
        name: campaign.file.name.clone(),
        campaign_file: campaign.path.display().to_string(),
        engine_version: ENGINE_VERSION.to_string(),
        cases: campaign
            .cases
            .iter()
            .map(|c| IndexEntry {
                case: c.hash.clone(),
                axes: axes_json(&c.axes),
                seed: c.seed,
                repeat: c.repeat,
            })
            .collect(),
    };
    write_json(&dir.join(INDEX_FILE), &index)
}

/// Reads a campaign folder's index.
pub fn read_index(dir: &Path) -> Result<Index, CampaignError> {
    let path = dir.join(INDEX_FILE);
    if !path.exists() {
        return Err(CampaignError::Input {
            path: dir.display().to_string(),
            message: format!(
                "no {INDEX_FILE}: not a campaign folder (`faultmargin campaign run` makes one)"
            ),
        });
    }
    read_json(&path)
}

/// A case's state as its folder shows it: done if its record exists, else its status file's
/// state (a `running` case whose process on this host is gone shows as interrupted), else
/// pending.
pub fn case_state(dir: &Path, case: &str) -> (State, Option<Status>) {
    let cdir = dir.join(case);
    if cdir.join(RECORD_FILE).exists() {
        return (State::Done, read_json(&cdir.join(STATUS_FILE)).ok());
    }
    match read_json::<Status>(&cdir.join(STATUS_FILE)) {
        Ok(s) if s.state == State::Running && s.host == host_name() && !process_alive(s.pid) => {
            (State::Interrupted, Some(s))
        }
        Ok(s) => (s.state, Some(s)),
        Err(_) => (State::Pending, None),
    }
}

fn process_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// How to run a case.
#[derive(Debug, Clone)]
pub struct CaseOptions {
    pub cache_dir: PathBuf,
    pub stop: Option<Arc<AtomicBool>>,
    /// Wall seconds between checkpoints (and one when stopped).
    pub checkpoint_every_s: Option<f64>,
}

/// How a case run ended.
#[derive(Debug, Clone)]
pub enum Outcome {
    /// Its record is written.
    Done(Box<RunResult>),
    /// Stopped; its checkpoint is written.
    Interrupted { step: u64 },
    /// Not started: the stop came first.
    NotStarted,
}

/// Runs one case of a campaign folder (resuming it from its checkpoint if it has one), in the
/// caller's rayon pool, and writes its record and status. A checkpoint of another build of the
/// same engine version is set aside and the case starts again (said on stderr); any other
/// failure is written to the case's status and returned.
pub fn run_case(dir: &Path, case: &str, opts: &CaseOptions) -> Result<Outcome, CampaignError> {
    let cdir = dir.join(case);
    if opts
        .stop
        .as_ref()
        .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed))
    {
        return Ok(Outcome::NotStarted);
    }
    let case_file: CaseFile = read_json(&cdir.join(CASE_FILE))?;
    let status = |state: State, message: String| {
        write_json(
            &cdir.join(STATUS_FILE),
            &Status {
                state,
                host: host_name(),
                pid: std::process::id(),
                updated_unix_s: unix_s(),
                message,
            },
        )
    };
    status(State::Running, String::new())?;
    let result = (|| -> Result<Outcome, CampaignError> {
        let scene = case_file.scene(&cdir.join(CASE_FILE))?;
        let ckpt = cdir.join(CHECKPOINT_FILE);
        let mut ropts = RunOptions {
            out_csv: Some(cdir.join(SERIES_FILE)),
            stop: opts.stop.clone(),
            cache_dir: opts.cache_dir.clone(),
            checkpoint: Some(CheckpointOptions {
                path: ckpt.clone(),
                every_wall_s: opts.checkpoint_every_s,
                announce: false,
            }),
            resume_from: ckpt.exists().then(|| ckpt.clone()),
            ..case_run_options()
        };
        let started = unix_s();
        let r = match coupled::run(&scene, &ropts) {
            Err(CoupledError::Checkpoint(e)) if e.is_other_build() => {
                eprintln!("[campaign] case {case}: {e}; starting it again");
                std::fs::rename(&ckpt, cdir.join("checkpoint.other-build.ckpt"))
                    .map_err(|e| folder_error(&ckpt, e))?;
                ropts.resume_from = None;
                coupled::run(&scene, &ropts)?
            }
            other => other?,
        };
        if r.interrupted {
            return Ok(Outcome::Interrupted { step: r.steps });
        }
        write_record(&cdir, &case_file, &scene, &r, started)?;
        std::fs::remove_file(&ckpt).ok();
        Ok(Outcome::Done(Box::new(r)))
    })();
    match &result {
        Ok(Outcome::Done(r)) => status(
            State::Done,
            format!(
                "{} at {:.2} kPa after {} steps",
                if r.failed { "failed" } else { "no failure" },
                r.p_fail_pa / 1e3,
                r.steps
            ),
        )?,
        Ok(Outcome::Interrupted { step }) => {
            status(State::Interrupted, format!("checkpointed at step {step}"))?
        }
        Ok(Outcome::NotStarted) => {}
        Err(e) => status(State::Failed, e.to_string())?,
    }
    result
}

/// `record.json`: the provenance of the run, then the run's result.
fn write_record(
    cdir: &Path,
    case: &CaseFile,
    scene: &Scene,
    r: &RunResult,
    started_unix_s: f64,
) -> Result<(), CampaignError> {
    let path = cdir.join(RECORD_FILE);
    let mut row = serde_json::Map::new();
    row.insert("case".into(), case.case.clone().into());
    row.insert("campaign".into(), case.campaign.clone().into());
    row.insert("axes".into(), serde_json::Value::Object(case.axes.clone()));
    row.insert(
        "seed".into(),
        scene.file.grains.as_ref().map(|g| g.seed).into(),
    );
    row.insert("repeat".into(), case.repeat.into());
    row.insert("engine_version".into(), ENGINE_VERSION.into());
    row.insert("engine_commit".into(), ENGINE_COMMIT.into());
    row.insert("host".into(), host_name().into());
    row.insert("started_unix_s".into(), started_unix_s.into());
    row.insert("finished_unix_s".into(), unix_s().into());
    row.insert("run_hash".into(), case.run.hash.clone().into());
    row.insert("resolved_run".into(), case.run.resolved.clone());
    match serde_json::to_value(r).map_err(|e| folder_error(&path, e))? {
        serde_json::Value::Object(m) => row.extend(m),
        other => {
            row.insert("result".into(), other);
        }
    }
    write_json(&path, &row)
}

/// Every record of the campaign's cases (in the index's order; with `all`, every case folder's,
/// in name order), each as one JSON line, and how many cases have none yet.
pub fn merged_records(dir: &Path, all: bool) -> Result<(Vec<String>, usize), CampaignError> {
    let cases: Vec<String> = if all {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .map_err(|e| folder_error(dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join(CASE_FILE).exists())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    } else {
        read_index(dir)?.cases.into_iter().map(|c| c.case).collect()
    };
    let mut lines = Vec::new();
    let mut missing = 0;
    for case in cases {
        let path = dir.join(&case).join(RECORD_FILE);
        if !path.exists() {
            missing += 1;
            continue;
        }
        let v: serde_json::Value = read_json(&path)?;
        lines.push(v.to_string());
    }
    Ok((lines, missing))
}

/// `run(job)` for every job, at most `workers` at once, each on its own thread; results in job
/// order. Not `par_iter`: a rayon worker blocked in another pool's `install` goes on taking
/// jobs, so every run would start at once and each run's wall time would mean nothing.
pub fn run_jobs<J: Sync, R: Send>(
    jobs: &[J],
    workers: usize,
    run: impl Fn(&J) -> R + Sync,
) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = workers.clamp(1, jobs.len().max(1));
    let mut done: Vec<(usize, R)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(job) = jobs.get(k) else { break };
                        mine.push((k, run(job)));
                    }
                    mine
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    done.sort_by_key(|(k, _)| *k);
    done.into_iter().map(|(_, r)| r).collect()
}

/// Settings of the Slurm job array.
#[derive(Debug, Clone)]
pub struct SlurmSettings {
    /// The binary each task runs (absolute).
    pub binary: PathBuf,
    pub cache_dir: PathBuf,
    pub checkpoint_every_s: f64,
    /// `--time` (Slurm's syntax), `--partition`, `--mem`, if given.
    pub time: Option<String>,
    pub partition: Option<String>,
    pub mem: String,
    /// Tasks of the array running at once (`%N`), if limited.
    pub max_running: Option<usize>,
}

/// The `sbatch` script of a job array over `cases` (one task a case, its index into
/// `cases.txt`). Each task runs `campaign run-case`, which resumes from the case's checkpoint;
/// `--requeue` lets Slurm put a preempted or failed node's task back in the queue, and
/// `--signal=B:TERM@60` sends the task TERM a minute before its time limit, so it checkpoints
/// (the script `exec`s the binary, so the batch shell's signal reaches it).
pub fn slurm_script(
    dir: &Path,
    name: &str,
    cases: &[String],
    s: &SlurmSettings,
) -> Result<String, CampaignError> {
    if cases.is_empty() {
        return Err(CampaignError::Slurm("no pending case to submit".into()));
    }
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let slurm = dir.join("slurm");
    let array = match s.max_running {
        Some(n) => format!("0-{}%{n}", cases.len() - 1),
        None => format!("0-{}", cases.len() - 1),
    };
    let mut lines = vec![
        "#!/bin/bash".to_string(),
        format!(
            "#SBATCH --job-name={}",
            shell_word(&format!("faultmargin-{name}"))
        ),
        format!("#SBATCH --array={array}"),
        "#SBATCH --ntasks=1".into(),
        "#SBATCH --cpus-per-task=1".into(),
        format!("#SBATCH --mem={}", shell_word(&s.mem)),
        "#SBATCH --requeue".into(),
        "#SBATCH --open-mode=append".into(),
        "#SBATCH --signal=B:TERM@60".into(),
        format!("#SBATCH --output={}/%A_%a.out", slurm.display()),
    ];
    if let Some(t) = &s.time {
        lines.push(format!("#SBATCH --time={}", shell_word(t)));
    }
    if let Some(p) = &s.partition {
        lines.push(format!("#SBATCH --partition={}", shell_word(p)));
    }
    lines.extend([
        String::new(),
        "# One task, one case (line SLURM_ARRAY_TASK_ID + 1 of cases.txt); run-case resumes it"
            .into(),
        "# from its checkpoint when the task is requeued.".into(),
        "set -eu".into(),
        format!(
            "case=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})",
            q(&slurm.join("cases.txt"))
        ),
        format!(
            "exec {} campaign run-case {} \"$case\" --cache-dir {} --checkpoint-every-s {}",
            q(&s.binary),
            q(dir),
            q(&s.cache_dir),
            s.checkpoint_every_s
        ),
    ]);
    Ok(lines.join("\n") + "\n")
}

/// A word safe in an `#SBATCH` line (which the shell does not read): letters, digits, `-_.:/%`.
fn shell_word(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_ascii_alphanumeric() || "-_.:/%=".contains(*c))
        .collect()
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes `slurm/cases.txt` and `slurm/job.sh` for `cases`; returns the script's path.
pub fn write_slurm(
    dir: &Path,
    name: &str,
    cases: &[String],
    s: &SlurmSettings,
) -> Result<(PathBuf, String), CampaignError> {
    let script = slurm_script(dir, name, cases, s)?;
    let slurm = dir.join("slurm");
    std::fs::create_dir_all(&slurm).map_err(|e| folder_error(&slurm, e))?;
    let list = cases.join("\n") + "\n";
    write_atomically(&slurm.join("cases.txt"), list.as_bytes())
        .map_err(|e| folder_error(&slurm, e))?;
    let path = slurm.join("job.sh");
    write_atomically(&path, script.as_bytes()).map_err(|e| folder_error(&path, e))?;
    Ok((path, script))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn campaign(text: &str) -> Campaign {
        let dir =
            std::env::temp_dir().join(format!("faultmargin-campaign-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml");
        let path = dir.join(format!("c{}.toml", sha256_hex(text).get(..8).unwrap()));
        std::fs::write(&path, format!("scene = {scene:?}\n{text}")).unwrap();
        Campaign::from_path(&path).unwrap()
    }

    #[test]
    fn axes_expand_to_every_combination_and_hashes_follow_the_scene() {
        let c = campaign(
            "name = \"t\"\nseeds = [1, 2]\n[axes]\nrate = [\"20kPa/min\", \"40kPa/min\"]\n\
             fault.shear_stress_pa = [20000.0, 21000.0, 22000.0]\n",
        );
        assert_eq!(c.cases.len(), 2 * 2 * 3);
        let mut hashes: Vec<&str> = c.cases.iter().map(|c| c.hash.as_str()).collect();
        hashes.sort();
        hashes.dedup();
        assert_eq!(hashes.len(), 12, "every case has its own hash");
        // The same case written through a quoted key and a fixed --set is the same case.
        let d = campaign(
            "name = \"other\"\nseeds = [2]\nset = [\"fault.shear_stress_pa=22000.0\"]\n\
             [axes]\n\"rate\" = [\"40kPa/min\"]\n",
        );
        assert_eq!(d.cases.len(), 1);
        assert!(c.cases.iter().any(|k| k.hash == d.cases[0].hash));
        let case = &d.cases[0];
        assert_eq!(case.scene.file.fault.shear_stress_pa, 22000.0);
        assert!((case.scene.rate_pa_s - 40e3 / 60.0).abs() < 1e-9);
    }

    #[test]
    fn a_table_value_sets_its_keys_together_and_a_scene_axis_picks_the_base() {
        let l192 = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L192.toml");
        let c = campaign(&format!(
            "name = \"t\"\n[axes]\nlayer = [{{ fault.length_m = 0.5, \
             \"fault.shear_stress_pa\" = 2.1e4 }}, {{ scene = {l192:?} }}]\n"
        ));
        assert_eq!(c.cases.len(), 2);
        let f0 = &c.cases[0].scene.file;
        assert_eq!((f0.name.as_str(), f0.fault.length_m), ("paper_L72", 0.5));
        assert_eq!(f0.fault.shear_stress_pa, 2.1e4);
        let f1 = &c.cases[1].scene.file;
        assert_eq!((f1.name.as_str(), f1.fault.length_m), ("paper_L192", 1.92));
    }

    #[test]
    fn repeats_are_cases_of_their_own_and_the_first_is_the_plain_case() {
        let one = campaign("name = \"a\"\n");
        let three = campaign("name = \"b\"\nrepeats = 3\n");
        assert_eq!(one.cases.len(), 1);
        assert_eq!(three.cases.len(), 3);
        assert_eq!(three.cases[0].hash, one.cases[0].hash);
    }

    #[test]
    fn the_slurm_script_requeues_and_signals_before_the_limit() {
        let s = SlurmSettings {
            binary: "/opt/fm/faultmargin".into(),
            cache_dir: "/scratch/cache".into(),
            checkpoint_every_s: 300.0,
            time: Some("02:00:00".into()),
            partition: None,
            mem: "2G".into(),
            max_running: Some(4),
        };
        let cases = vec!["aaaa".to_string(), "bbbb".to_string(), "cccc".to_string()];
        let text = slurm_script(Path::new("/data/camp"), "smoke", &cases, &s).unwrap();
        for line in [
            "#SBATCH --array=0-2%4",
            "#SBATCH --requeue",
            "#SBATCH --signal=B:TERM@60",
            "#SBATCH --time=02:00:00",
            "exec '/opt/fm/faultmargin' campaign run-case '/data/camp' \"$case\"",
        ] {
            assert!(text.contains(line), "{line} missing from\n{text}");
        }
        assert!(slurm_script(Path::new("/d"), "x", &[], &s).is_err());
    }
}
