//! `faultmargin campaign`: run a campaign's pending cases on this machine, merge their
//! records, show where each case stands, and write (and submit) a Slurm job array of them.
//! The campaign file, its cases and the folder are `faultmargin::campaign`'s.

use super::output::{Align, Table};
use super::simulate::{prepare_packing, stop_flag};
use faultmargin::Error;
use faultmargin::campaign::{
    self, Campaign, CaseOptions, Outcome, SlurmSettings, State, case_state, materialise,
    merged_records, read_index, run_case, run_jobs, write_slurm,
};
use faultmargin::coupled::RunOptions;
use faultmargin::dem::DemParams;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// Campaigns: many coupled runs of one base scene in a folder that survives interruptions,
/// edits and a move to a Slurm cluster (see docs/guide/campaigns.md).
#[derive(clap::Subcommand)]
pub enum CampaignCommand {
    Run(RunArgs),
    Merge(MergeArgs),
    Status(StatusArgs),
    Submit(SubmitArgs),
    RunCase(RunCaseArgs),
}

/// Runs the campaign's pending cases on this machine, several at once, each on one thread:
/// cases already done are skipped, interrupted ones resume from their checkpoints. Ctrl-C or
/// SIGTERM checkpoints the running cases; the same command continues them.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The campaign file (configs/campaigns/*.toml).
    campaign: PathBuf,
    /// The campaign folder (made if absent).
    #[arg(long, value_name = "DIR")]
    dir: PathBuf,
    /// Cases at once (default: the cores, or RAYON_NUM_THREADS).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Wall seconds between each running case's checkpoints.
    #[arg(long, value_name = "S", default_value_t = 300.0)]
    checkpoint_every_s: f64,
    /// Where prepared packings are cached (shared with simulate and bench dem).
    #[arg(long, default_value = "target/faultmargin-bench")]
    cache_dir: PathBuf,
}

/// Writes one JSONL of the campaign's records, each with its case hash, axis values, seed,
/// engine version and commit, host, timings and resolved run.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// The campaign folder.
    dir: PathBuf,
    /// Where to write it (`-`: stdout). Default: DIR/records.jsonl.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Every case folder's record, not only the current campaign's cases.
    #[arg(long)]
    all: bool,
}

/// Shows each case as done, running, interrupted, failed or pending, from the folder, and the
/// Slurm job's tasks (squeue, sacct) when the campaign was submitted and they are on PATH.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// The campaign folder.
    dir: PathBuf,
    /// One JSON object per case on stdout instead of the table.
    #[arg(long)]
    json: bool,
}

/// Writes an sbatch job array of the campaign's cases that are not done (one task a case, one
/// CPU each, --requeue, --signal=B:TERM@60 so a task checkpoints before its limit) into
/// DIR/slurm/job.sh and submits it; --dry-run prints it instead.
#[derive(clap::Args)]
pub struct SubmitArgs {
    /// The campaign file.
    campaign: PathBuf,
    /// The campaign folder (on storage every node sees).
    #[arg(long, value_name = "DIR")]
    dir: PathBuf,
    /// Submit to Slurm (the one scheduler supported).
    #[arg(long, required = true)]
    slurm: bool,
    /// Write the script and print it; submit nothing.
    #[arg(long)]
    dry_run: bool,
    /// Each task's time limit, in Slurm's syntax (e.g. 04:00:00).
    #[arg(long, value_name = "TIME")]
    time: Option<String>,
    #[arg(long, value_name = "NAME")]
    partition: Option<String>,
    /// Memory per task.
    #[arg(long, default_value = "2G")]
    mem: String,
    /// Tasks running at once.
    #[arg(long, value_name = "N")]
    max_running: Option<usize>,
    /// Wall seconds between each task's checkpoints.
    #[arg(long, value_name = "S", default_value_t = 300.0)]
    checkpoint_every_s: f64,
    /// Where prepared packings are cached (on storage every node sees).
    #[arg(long, default_value = "target/faultmargin-bench")]
    cache_dir: PathBuf,
}

/// Runs one case of a campaign folder, resuming it from its checkpoint: what each Slurm task
/// runs.
#[derive(clap::Args)]
pub struct RunCaseArgs {
    /// The campaign folder.
    dir: PathBuf,
    /// The case (its folder's name).
    case: String,
    #[arg(long, default_value = "target/faultmargin-bench")]
    cache_dir: PathBuf,
    #[arg(long, value_name = "S", default_value_t = 300.0)]
    checkpoint_every_s: f64,
    /// Threads of the run's pool (the same bits on any count).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

pub fn run(command: CampaignCommand) -> Result<(), Error> {
    match command {
        CampaignCommand::Run(a) => run_local(&a),
        CampaignCommand::Merge(a) => merge(&a),
        CampaignCommand::Status(a) => status(&a),
        CampaignCommand::Submit(a) => submit(&a),
        CampaignCommand::RunCase(a) => run_one(&a),
    }
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, Error> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Output {
            path: "thread pool".into(),
            message: e.to_string(),
        })
}

fn positive_seconds(flag: &str, s: f64) -> Result<f64, Error> {
    if s.is_finite() && s > 0.0 {
        Ok(s)
    } else {
        Err(Error::Input {
            path: flag.into(),
            message: format!("{s}: must be a number of seconds > 0"),
        })
    }
}

/// The campaign read and its folder written; the cases neither done nor running. A case
/// running elsewhere (another process here, or a Slurm task) is left to it, and said; a case
/// whose process here is gone counts as interrupted.
fn open(path: &Path, dir: &Path) -> Result<(Campaign, Vec<usize>), Error> {
    let c = Campaign::from_path(path)?;
    materialise(&c, dir)?;
    let states: Vec<State> = c.cases.iter().map(|k| case_state(dir, &k.hash).0).collect();
    let running = states.iter().filter(|&&s| s == State::Running).count();
    if running > 0 {
        eprintln!(
            "[campaign] {running} case(s) running elsewhere are left to it (`faultmargin \
             campaign status {}` shows where; a stale one is cleared by removing its {})",
            dir.display(),
            campaign::STATUS_FILE
        );
    }
    let pending = (0..c.cases.len())
        .filter(|&k| !matches!(states[k], State::Done | State::Running))
        .collect();
    Ok((c, pending))
}

/// Prepares (or loads) the packing of every case in `which` that will start from one, once
/// per distinct packing and on every core, before the cases race to compact it.
fn prepare_packings(c: &Campaign, which: &[usize], dir: &Path, cache: &Path) -> Result<(), Error> {
    let mut seen: Vec<DemParams> = Vec::new();
    for &k in which {
        let case = &c.cases[k];
        if dir
            .join(&case.hash)
            .join(campaign::CHECKPOINT_FILE)
            .exists()
        {
            continue;
        }
        let dem = DemParams::from_scene(&case.scene)?;
        if seen.contains(&dem) {
            continue;
        }
        let opts = RunOptions {
            cache_dir: cache.to_path_buf(),
            ..campaign::case_run_options()
        };
        prepare_packing(&case.scene, &opts)?;
        seen.push(dem);
    }
    Ok(())
}

fn axes_text(axes: &serde_json::Map<String, serde_json::Value>) -> String {
    axes.iter()
        .map(|(k, v)| match v {
            serde_json::Value::String(s) => format!("{k}={s}"),
            other => format!("{k}={other}"),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn duration_text(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
    }
}

/// Cases finished in this run of the command, for the progress line and its ETA.
struct Progress {
    total: usize,
    done_before: usize,
    to_run: usize,
    finished: usize,
    workers: usize,
    started: Instant,
}

impl Progress {
    /// ETA: the cases left times the mean wall time of a case finished so far, over the workers.
    fn line(&mut self, what: &str) -> String {
        self.finished += 1;
        let left = self.to_run - self.finished;
        let per_case = self.started.elapsed().as_secs_f64() * self.workers.min(self.to_run) as f64
            / self.finished as f64;
        let eta = per_case * left as f64 / self.workers.min(left.max(1)) as f64;
        format!(
            "[campaign] {}/{} done · {what} · ETA {}",
            self.done_before + self.finished,
            self.total,
            if left == 0 {
                "0s".to_string()
            } else {
                duration_text(eta)
            }
        )
    }
}

fn run_local(a: &RunArgs) -> Result<(), Error> {
    let every = positive_seconds("--checkpoint-every-s", a.checkpoint_every_s)?;
    let (c, pending) = open(&a.campaign, &a.dir)?;
    let stop = stop_flag()?;
    let workers = a
        .jobs
        .unwrap_or_else(rayon::current_num_threads)
        .clamp(1, pending.len().max(1));
    let resuming = pending
        .iter()
        .filter(|&&k| {
            a.dir
                .join(&c.cases[k].hash)
                .join(campaign::CHECKPOINT_FILE)
                .exists()
        })
        .count();
    let done = (0..c.cases.len())
        .filter(|&k| case_state(&a.dir, &c.cases[k].hash).0 == State::Done)
        .count();
    eprintln!(
        "[campaign] {}: {} cases, {done} done, {} to run ({resuming} from checkpoints) on \
         {workers} worker(s), folder {}",
        c.file.name,
        c.cases.len(),
        pending.len(),
        a.dir.display()
    );
    prepare_packings(&c, &pending, &a.dir, &a.cache_dir)?;
    let progress = Mutex::new(Progress {
        total: c.cases.len(),
        done_before: done,
        to_run: pending.len(),
        finished: 0,
        workers,
        started: Instant::now(),
    });
    let opts = CaseOptions {
        cache_dir: a.cache_dir.clone(),
        stop: Some(stop),
        checkpoint_every_s: Some(every),
    };
    let outcomes = run_jobs(&pending, workers, |&k| {
        let case = &c.cases[k];
        let label = format!(
            "{} {}{}",
            case.hash,
            axes_text(&campaign::axes_json(&case.axes)),
            case.seed.map_or(String::new(), |s| format!(" seed={s}"))
        );
        let outcome = pool(1).and_then(|p| Ok(p.install(|| run_case(&a.dir, &case.hash, &opts))?));
        let what = match &outcome {
            Ok(Outcome::Done(r)) => format!(
                "{label}: {} at {:.2} kPa in {:.1} s",
                if r.failed { "failed" } else { "no failure" },
                r.p_fail_pa / 1e3,
                r.wall_time_s
            ),
            Ok(Outcome::Interrupted { step }) => format!("{label}: checkpointed at step {step}"),
            Ok(Outcome::NotStarted) => return outcome,
            Err(e) => format!("{label}: error: {e}"),
        };
        if let Ok(mut p) = progress.lock() {
            eprintln!("{}", p.line(&what));
        }
        outcome
    });
    let interrupted = outcomes
        .iter()
        .filter(|o| matches!(o, Ok(Outcome::Interrupted { .. })))
        .count();
    let errors: Vec<&Error> = outcomes.iter().filter_map(|o| o.as_ref().err()).collect();
    if interrupted > 0 {
        eprintln!(
            "[campaign] stopped: {interrupted} case(s) checkpointed; the same command resumes them"
        );
    }
    match errors.first() {
        Some(first) => Err(Error::Output {
            path: a.dir.display().to_string(),
            message: format!(
                "{} case(s) failed (see `faultmargin campaign status {}`); the first: {first}",
                errors.len(),
                a.dir.display()
            ),
        }),
        None => Ok(()),
    }
}

fn merge(a: &MergeArgs) -> Result<(), Error> {
    let (lines, missing) = merged_records(&a.dir, a.all)?;
    let mut text = lines.join("\n");
    if !text.is_empty() {
        text.push('\n');
    }
    let out = a.out.clone().unwrap_or_else(|| a.dir.join("records.jsonl"));
    if out == Path::new("-") {
        print!("{text}");
    } else {
        std::fs::write(&out, &text).map_err(|e| Error::Output {
            path: out.display().to_string(),
            message: e.to_string(),
        })?;
        eprintln!("wrote {} record(s) to {}", lines.len(), out.display());
    }
    if missing > 0 {
        eprintln!("{missing} case(s) have no record yet");
    }
    Ok(())
}

/// The Slurm job's tasks as squeue and sacct report them, if the campaign was submitted and
/// they are installed.
fn slurm_lines(dir: &Path) -> Vec<String> {
    let Ok(job) = std::fs::read_to_string(dir.join("slurm").join("job_id")) else {
        return Vec::new();
    };
    let job = job.trim().to_string();
    let mut out = vec![format!("slurm job {job}:")];
    let queries: [(&str, Vec<&str>); 2] = [
        ("squeue", vec!["-h", "-r", "-j", &job, "-o", "%i %T %R"]),
        (
            "sacct",
            vec![
                "-n",
                "-X",
                "-P",
                "-j",
                &job,
                "-o",
                "JobID,State,ExitCode,Elapsed",
            ],
        ),
    ];
    for (tool, args) in queries {
        match std::process::Command::new(tool).args(&args).output() {
            Ok(o) if o.status.success() => {
                out.push(format!("  {tool}:"));
                out.extend(
                    String::from_utf8_lossy(&o.stdout)
                        .lines()
                        .filter(|l| !l.trim().is_empty())
                        .map(|l| format!("    {l}")),
                );
            }
            Ok(o) => out.push(format!(
                "  {tool}: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            )),
            Err(_) => out.push(format!("  {tool}: not on PATH")),
        }
    }
    out
}

fn status(a: &StatusArgs) -> Result<(), Error> {
    let index = read_index(&a.dir)?;
    let mut counts = [0usize; 5];
    let mut table = Table::new(&[
        ("case", Align::Left),
        ("axes", Align::Left),
        ("seed", Align::Right),
        ("state", Align::Left),
        ("host", Align::Left),
        ("", Align::Left),
    ]);
    for e in &index.cases {
        let (state, st) = case_state(&a.dir, &e.case);
        counts[state as usize] += 1;
        if a.json {
            super::output::json_line(&serde_json::json!({
                "case": e.case,
                "axes": e.axes,
                "seed": e.seed,
                "repeat": e.repeat,
                "state": state,
                "host": st.as_ref().map(|s| s.host.clone()),
                "message": st.as_ref().map(|s| s.message.clone()),
            }))?;
        } else {
            table.row(vec![
                e.case.clone(),
                axes_text(&e.axes),
                e.seed.map_or("–".into(), |s| s.to_string()),
                state.name().to_string(),
                st.as_ref().map_or(String::new(), |s| s.host.clone()),
                st.map_or(String::new(), |s| s.message),
            ]);
        }
    }
    if a.json {
        return Ok(());
    }
    println!(
        "campaign {}: {} cases: {} done, {} running, {} interrupted, {} failed, {} pending",
        index.name,
        index.cases.len(),
        counts[State::Done as usize],
        counts[State::Running as usize],
        counts[State::Interrupted as usize],
        counts[State::Failed as usize],
        counts[State::Pending as usize]
    );
    table.print();
    for l in slurm_lines(&a.dir) {
        println!("{l}");
    }
    Ok(())
}

fn absolute(p: &Path) -> Result<PathBuf, Error> {
    std::fs::create_dir_all(p)
        .and_then(|_| p.canonicalize())
        .map_err(|e| Error::Output {
            path: p.display().to_string(),
            message: e.to_string(),
        })
}

fn submit(a: &SubmitArgs) -> Result<(), Error> {
    let every = positive_seconds("--checkpoint-every-s", a.checkpoint_every_s)?;
    let dir = absolute(&a.dir)?;
    let (c, pending) = open(&a.campaign, &dir)?;
    let cases: Vec<String> = pending.iter().map(|&k| c.cases[k].hash.clone()).collect();
    let binary = std::env::current_exe().map_err(|e| Error::Output {
        path: "the faultmargin binary".into(),
        message: e.to_string(),
    })?;
    let settings = SlurmSettings {
        binary,
        cache_dir: absolute(&a.cache_dir)?,
        checkpoint_every_s: every,
        time: a.time.clone(),
        partition: a.partition.clone(),
        mem: a.mem.clone(),
        max_running: a.max_running,
    };
    let (script_path, script) = write_slurm(&dir, &c.file.name, &cases, &settings)?;
    if a.dry_run {
        print!("{script}");
        eprintln!(
            "dry run: {} task(s) in {}; not submitted",
            cases.len(),
            script_path.display()
        );
        return Ok(());
    }
    prepare_packings(&c, &pending, &dir, &settings.cache_dir)?;
    let out = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(&script_path)
        .output()
        .map_err(|e| campaign::CampaignError::Slurm(format!("cannot run sbatch: {e}")))?;
    if !out.status.success() {
        return Err(campaign::CampaignError::Slurm(format!(
            "sbatch refused the job: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ))
        .into());
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let job = stdout.trim().split(';').next().unwrap_or("").to_string();
    let id_path = dir.join("slurm").join("job_id");
    std::fs::write(&id_path, format!("{job}\n")).map_err(|e| Error::Output {
        path: id_path.display().to_string(),
        message: e.to_string(),
    })?;
    println!(
        "submitted job {job}: {} task(s); `faultmargin campaign status {}` follows it",
        cases.len(),
        dir.display()
    );
    Ok(())
}

fn run_one(a: &RunCaseArgs) -> Result<(), Error> {
    let every = positive_seconds("--checkpoint-every-s", a.checkpoint_every_s)?;
    let opts = CaseOptions {
        cache_dir: a.cache_dir.clone(),
        stop: Some(stop_flag()?),
        checkpoint_every_s: Some(every),
    };
    match pool(a.threads)?.install(|| run_case(&a.dir, &a.case, &opts))? {
        Outcome::Done(r) => eprintln!(
            "case {}: {} at {:.2} kPa in {:.1} s",
            a.case,
            if r.failed { "failed" } else { "no failure" },
            r.p_fail_pa / 1e3,
            r.wall_time_s
        ),
        Outcome::Interrupted { step } => {
            eprintln!("case {}: checkpointed at step {step}", a.case)
        }
        Outcome::NotStarted => eprintln!("case {}: stopped before it started", a.case),
    }
    Ok(())
}
