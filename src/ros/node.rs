//! The live ROS 2 node on `ros2-client`: one participant, one node, one subscription (measured
//! boundary pressure) and three publishers (schedule, forecast, `/diagnostics`), all run by one
//! smol `LocalExecutor` with the node's spinner. Each wake-up drains the subscription, so a
//! burst never leaves the node behind. It owns the order of effects (audit log first, then
//! publish) and the shutdown order (stop the main future, finish the audit log and verify it if
//! it is small enough to keep the exit short ([`EXIT_VERIFY_MAX_BYTES`]), drop
//! the DDS entities, the node, the executor, then the context), so peers see the node leave.
//!
//! No forecast runs on the executor: the loop awaits samples, ticks, the stop signal and the
//! forecast thread's answers ([`super::worker`]), and each of those is cheap, so statuses and
//! decisions (or overdue holds) keep their cadence and a stop is served within one drain
//! (≤ [`MAX_DRAIN_S`]). Shutdown never joins the forecast thread: a forecast in flight is
//! abandoned (counted in [`RunSummary::forecasts_abandoned`]) and dies with the process.
//!
//! The audit log ([`RunLog`]: on by default, a run folder of rotated files) gets, per sample and
//! in [`crate::audit::AuditWriter::log_step`]'s order: the sample as
//! received (before the advisor sees it, so every decision's `inputs_sha256` covers it), its
//! rejection record if rejected; when a decision's forecast is back (after later samples,
//! perhaps), the forecast and the decision (fdatasync'd) before the schedule and forecast are
//! published. Stale and overdue holds are decisions too. The node's periodic `/diagnostics`
//! statuses are logged as published. `faultmargin replay` of the log (its input channel, and its
//! decision channel for where each decision was made) therefore reproduces every decision byte
//! for byte.

use super::core::{CoreTiming, NodeCore, Output};
use super::discovery::Discovery;
use super::params::ParamTable;
use super::settings::{DEFAULT_NODE_TOML, DurabilityKind, NodeSettings, ReliabilityKind, TopicQos};
use super::stamps::ReceiveTimeFallback;
use super::worker::Answer;
use crate::advisor::Advisor;
use crate::audit::folder::{AuditTarget, RunLog};
use crate::audit::{AuditError, AuditOptions, RunInfo};
use crate::msgs::{DiagnosticArray, FailureForecast, FluidPressure, PressureSchedule, Time};
use crate::scene::Scene;
use futures::StreamExt;
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
    qos::{Durability, History, Reliability, WhenFull},
};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// The node could not start (a DDS entity or the audit log could not be created).
#[derive(Debug, Error)]
pub enum NodeError {
    #[error("ROS 2: cannot create {what}: {message}")]
    Create { what: String, message: String },
    #[error("ROS 2: bad name {name:?}: {message}")]
    Name { name: String, message: String },
    #[error("ROS_DOMAIN_ID / --domain {0:?} is not a domain id (0–232)")]
    Domain(String),
    #[error(
        "cannot open the audit log {path}: {source} (give a folder the node can write with \
         --audit DIR or audit.dir, or turn the log off with --no-audit)"
    )]
    Audit { path: String, source: AuditError },
    #[error(transparent)]
    RosArgs(#[from] super::args::RosArgsError),
    #[error(transparent)]
    Settings(#[from] super::settings::SettingsError),
    #[error(transparent)]
    Discovery(#[from] super::discovery::DiscoveryError),
}

impl NodeError {
    /// A bad domain id and an audit folder or file that cannot be written are bad input (the
    /// operator names them); DDS entities that cannot be created are failures at run time.
    pub fn is_input_error(&self) -> bool {
        matches!(
            self,
            NodeError::Domain(_)
                | NodeError::Audit { .. }
                | NodeError::RosArgs(_)
                | NodeError::Settings(_)
                | NodeError::Discovery(_)
        )
    }
}

/// What the node is run with.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    pub scene: Scene,
    /// The scene file's text (with any `--set` overrides appended as comments), for the audit
    /// log's metadata.
    pub scene_text: String,
    pub settings: NodeSettings,
    pub domain_id: u16,
    /// Log every decision on stderr (demos; off for benchmarks).
    pub log_decisions: bool,
    /// Publish the node's log records on `/rosout` (`--disable-rosout-logs` turns it off).
    pub rosout: bool,
}

/// The largest audit log the node verifies on exit by default (bytes;
/// `audit.verify_on_exit_max_bytes`). `verify` reads about 85 MB/s here
/// (a 1.2 GB log in 14 s, `docs/runs/2026-12-24-audit-verify-memory/`), so this keeps the exit
/// after SIGINT/SIGTERM within about half a second; a longer log is finished and left for
/// `faultmargin audit verify`, which the node names.
pub const EXIT_VERIFY_MAX_BYTES: u64 = 40_000_000;

/// `verify`'s measured reading speed (bytes/s), for the message that says why it was skipped.
const VERIFY_BYTES_PER_S: f64 = 85e6;

/// Most samples taken in one wake-up before the loop serves its ticks and stop signal again.
pub const MAX_BATCH: usize = 10_000;

/// Longest one wake-up drains the subscription (s) before serving ticks and the stop signal.
pub const MAX_DRAIN_S: f64 = 0.05;

/// Most decisions whose latency is kept for the run summary (the first ones; bounded memory).
pub const LATENCY_SAMPLES_KEPT: usize = 1_000_000;

/// What a finished run reports.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub counters: super::core::Counters,
    /// Arrival of the triggering sample (taken from the reader) → decision's forecast published
    /// (s), for the first [`LATENCY_SAMPLES_KEPT`] decisions.
    pub decision_latency_s: Vec<f64>,
    /// Most samples taken in one wake-up.
    pub max_batch: usize,
    /// Forecast requests still unanswered at shutdown (abandoned with the forecast thread).
    pub forecasts_abandoned: usize,
    pub publish_errors: u64,
    pub audit_errors: u64,
    /// Whether the audit log was finished cleanly (None: no audit log).
    pub audit_finished: Option<Result<(), String>>,
    /// `audit verify` of the finished log: its report line, or the first bad record (None: no
    /// audit log, or it could not be finished).
    pub audit_verified: Option<Result<String, String>>,
    pub run_s: f64,
}

/// The domain id from `--domain`, else `ROS_DOMAIN_ID`, else 0.
pub fn domain_id(flag: Option<u16>) -> Result<u16, NodeError> {
    if let Some(d) = flag {
        return check_domain(d);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => v
            .trim()
            .parse::<u16>()
            .map_err(|_| NodeError::Domain(v.clone()))
            .and_then(check_domain),
        _ => Ok(0),
    }
}

fn check_domain(d: u16) -> Result<u16, NodeError> {
    if d <= 232 {
        Ok(d)
    } else {
        Err(NodeError::Domain(d.to_string()))
    }
}

/// The ROS time now (system clock), as stamped on the node's own messages.
pub fn wall_now() -> Time {
    let d = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    Time {
        sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
        nanosec: d.subsec_nanos(),
    }
}

fn qos_profile(q: &TopicQos) -> QosProfile {
    let reliability = match q.reliability {
        ReliabilityKind::BestEffort => Reliability::BestEffort,
        ReliabilityKind::Reliable => Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        },
    };
    let durability = match q.durability {
        DurabilityKind::Volatile => Durability::Volatile,
        DurabilityKind::TransientLocal => Durability::TransientLocal,
    };
    QosProfile::subscription_default()
        .reliability(reliability)
        .durability(durability)
        .history(History::KeepLast { depth: q.depth })
}

/// rclcpp's `/rosout` QoS: reliable, transient local, keep last 1000, lifespan 10 s.
fn rosout_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1000 })
        .lifespan(Some(Duration::from_secs(10)))
}

fn parse_name(full: &str) -> Result<Name, NodeError> {
    Name::parse(full).map_err(|e| NodeError::Name {
        name: full.to_string(),
        message: e.to_string(),
    })
}

fn create_err(what: &str) -> impl Fn(ros2_client::CreateError) -> NodeError + '_ {
    move |e| NodeError::Create {
        what: what.to_string(),
        message: format!("{e:?}"),
    }
}

/// `audit verify` of the run's log as the node finished it: the run folder across its files,
/// or the single file.
fn verify_on_exit(folder: Option<&std::path::Path>, files: &[PathBuf]) -> Result<String, String> {
    let inputs = |r: &crate::audit::verify::VerifyReport| {
        r.messages
            .get(crate::audit::TOPIC_INPUT)
            .copied()
            .unwrap_or(0)
    };
    match (folder, files.first()) {
        (Some(folder), _) => crate::audit::verify::verify_run(folder)
            .map(|run| {
                format!(
                    "{}: {} file(s), {} decisions chained, {} inputs",
                    run.folder,
                    run.files.len(),
                    run.decisions,
                    run.files.iter().map(inputs).sum::<u64>()
                )
            })
            .map_err(|e| e.to_string()),
        (None, Some(file)) => crate::audit::verify::verify_file(file)
            .map(|r| {
                format!(
                    "{}: {} decisions chained, {} inputs",
                    r.path,
                    r.decisions,
                    inputs(&r)
                )
            })
            .map_err(|e| e.to_string()),
        (None, None) => Err("no audit file".into()),
    }
}

/// The publishers and the state the main loop mutates.
struct Live {
    core: NodeCore,
    audit: Option<RunLog>,
    audit_path: String,
    audit_failed: bool,
    /// Longest a logged record waits before it is linked and handed to the OS (s).
    audit_flush_s: f64,
    audit_flushed: Instant,
    /// Where the log goes, as each `/diagnostics` status states it.
    audit_note: String,
    schedule: Publisher<PressureSchedule>,
    forecast: Publisher<FailureForecast>,
    diagnostics: Publisher<DiagnosticArray>,
    epoch: Instant,
    summary: RunSummary,
    publish_failed: bool,
    log_decisions: bool,
    last_logged_level: Option<u8>,
    /// Reader to admission of the sample being handled (s), for the decision latency.
    taken_s: f64,
    stamps: ReceiveTimeFallback,
}

impl Live {
    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    fn audit_result(&mut self, what: &str, r: Result<(), AuditError>) {
        if let Err(e) = r {
            self.summary.audit_errors += 1;
            if !self.audit_failed {
                self.audit_failed = true;
                let message = format!(
                    "audit log {} failing ({what}): {e}; advising without a complete audit",
                    self.audit_path
                );
                log::error!("{message}");
                self.core.report_error(message);
            }
        }
    }

    /// Links and hands to the OS what was logged since the last flush, once `audit.flush_s`
    /// has passed: a killed node loses at most that much of its log.
    fn flush_audit_if_due(&mut self) {
        if self.audit_flushed.elapsed().as_secs_f64() < self.audit_flush_s {
            return;
        }
        self.audit_flushed = Instant::now();
        if let Some(a) = self.audit.as_mut() {
            let r = a.checkpoint();
            self.audit_result("flush", r);
        }
    }

    fn published<D>(&mut self, what: &str, r: Result<(), ros2_client::WriteError<D>>) {
        if let Err(e) = r {
            self.summary.publish_errors += 1;
            if !self.publish_failed {
                self.publish_failed = true;
                let message = format!("cannot publish {what}: {e}");
                log::error!("{message}");
                self.core.report_error(message);
            }
        }
    }

    fn on_sample(&mut self, sample: FluidPressure, arrived: Instant) {
        let (sample, notice) = self.stamps.apply(sample, wall_now());
        // Logged (stderr, /rosout) with the /diagnostics WARN it becomes.
        if let Some(n) = notice {
            self.core.report_notice(n);
        }
        // Refused at the door (stamp far from the receive time): recorded as a rejection, kept
        // out of the input stream that a replay reads.
        if let Err(outputs) = self.core.admit(&sample, self.now_s(), wall_now()) {
            self.emit(outputs);
            return;
        }
        if let Some(a) = self.audit.as_mut() {
            let r = a.log_input(&sample);
            self.audit_result("input", r);
        }
        self.flush_audit_if_due();
        // Taken from the reader until admitted: added to the wait for its forecast.
        self.taken_s = arrived.elapsed().as_secs_f64();
        let outputs = self.core.on_sample(&sample, self.now_s(), wall_now());
        self.emit(outputs);
    }

    fn on_answer(&mut self, answer: Answer) {
        self.taken_s = 0.0;
        let outputs = self.core.on_answer(answer, self.now_s(), wall_now());
        self.emit(outputs);
    }

    fn on_forecast_thread_gone(&mut self) {
        let outputs = self.core.on_forecast_thread_gone(self.now_s(), wall_now());
        self.emit(outputs);
    }

    fn on_tick(&mut self) {
        let outputs = self.core.on_tick(self.now_s(), wall_now());
        self.emit(outputs);
        self.flush_audit_if_due();
    }

    fn emit(&mut self, outputs: Vec<Output>) {
        for o in outputs {
            match o {
                Output::Rejection(d) => {
                    if let Some(a) = self.audit.as_mut() {
                        let r = a.log_diagnostics(&d);
                        self.audit_result("rejection", r);
                    }
                }
                Output::Decision {
                    decision: d,
                    forecast,
                    waited_s,
                } => {
                    if let Some(w) = waited_s
                        && self.summary.decision_latency_s.len() < LATENCY_SAMPLES_KEPT
                    {
                        self.summary.decision_latency_s.push(w + self.taken_s);
                    }
                    if self.log_decisions {
                        log::info!(
                            "decision {}: {} (margin {:.1} Pa, model {}; {})",
                            d.sequence,
                            d.action,
                            d.forecast.margin_pa,
                            d.forecast.model,
                            d.reason
                        );
                    }
                    // On disk before anything is published (log_step's order: forecast, decision).
                    if let Some(a) = self.audit.as_mut() {
                        let r = match &forecast {
                            Some(f) => a.log_forecast(f),
                            None => Ok(()),
                        };
                        let r = r.and_then(|()| a.log_decision(&d));
                        self.audit_result("decision", r);
                    }
                }
                Output::Schedule(s) => {
                    let r = self.schedule.publish(s);
                    self.published("schedule", r);
                }
                Output::Forecast(f) => {
                    // Logged with its decision.
                    let r = self.forecast.publish(f);
                    self.published("forecast", r);
                }
                Output::Diagnostics(mut d) => {
                    if let Some(s) = d.status.first_mut() {
                        s.values.push(crate::msgs::KeyValue {
                            key: "audit_log".into(),
                            value: self.audit_note.clone(),
                        });
                    }
                    if let Some(a) = self.audit.as_mut() {
                        let r = a.log_diagnostics(&d);
                        self.audit_result("diagnostics", r);
                    }
                    // WARNs (each rejection report) always; other levels when they change.
                    let level_now = d.status.first().map(|s| s.level);
                    let changed = level_now != self.last_logged_level;
                    self.last_logged_level = level_now;
                    if let Some(s) = d.status.first()
                        && s.level != crate::msgs::DiagnosticStatus::LEVEL_OK
                        && (changed || s.level == crate::msgs::DiagnosticStatus::LEVEL_WARN)
                    {
                        let level = match s.level {
                            1 => "WARN",
                            2 => "ERROR",
                            3 => "STALE",
                            _ => "?",
                        };
                        match s.level {
                            crate::msgs::DiagnosticStatus::LEVEL_ERROR => {
                                log::error!("{level}: {}", s.message)
                            }
                            _ => log::warn!("{level}: {}", s.message),
                        }
                    }
                    let r = self.diagnostics.publish(d);
                    self.published("diagnostics", r);
                }
            }
        }
    }
}

/// Runs the node until `stop` yields (or all its senders are gone), then shuts down in order.
/// `ready` is told once the DDS entities exist.
pub fn run_node(
    config: NodeConfig,
    stop: async_channel::Receiver<()>,
    ready: Option<std::sync::mpsc::Sender<()>>,
) -> Result<RunSummary, NodeError> {
    let settings = &config.settings;
    let started = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs();
    let audit = match settings.audit_target() {
        Some(target) => {
            let run = RunInfo {
                run_id: crate::audit::run_id_now(),
                scene_name: config.scene.file.name.clone(),
                scene_toml: config.scene_text.clone(),
            };
            // What a replay needs besides the scene (attached): the advisor's settings.
            let extra = std::collections::BTreeMap::from([
                (
                    "advisor_settings".to_string(),
                    serde_json::to_string(&settings.advisor).unwrap_or_default(),
                ),
                ("writer".to_string(), "faultmargin node".to_string()),
            ]);
            let shown = match &target {
                AuditTarget::File(p) | AuditTarget::Folder(p) => p.display().to_string(),
            };
            let rotation = settings.audit_rotation();
            let options = AuditOptions::default();
            Some(
                RunLog::create(&target, started, &run, &options, &extra, rotation).map_err(
                    |source| NodeError::Audit {
                        path: shown,
                        source,
                    },
                )?,
            )
        }
        None => None,
    };
    let audit_path: Option<PathBuf> = audit.as_ref().map(|a| a.path().to_path_buf());
    let audit_note = match &audit {
        Some(a) => {
            let rotation = settings.audit_rotation();
            let where_ = a.folder().unwrap_or(a.path()).display().to_string();
            let rotating = if a.folder().is_some() {
                format!(
                    ", a new file past {} MB or {} s",
                    rotation.rotate_bytes as f64 / 1e6,
                    rotation.rotate_s
                )
            } else {
                String::new()
            };
            log::info!(
                "audit log: {where_} (each decision fsynced, other records on file within {} s{rotating})",
                settings.audit.flush_s
            );
            where_
        }
        None => {
            log::warn!("audit log OFF (--no-audit): this run's decisions are not on record");
            "off (--no-audit)".to_string()
        }
    };

    let discovery = Discovery::choose(|k| std::env::var(k).ok(), &settings.discovery.interface)?;
    log::info!("{}", discovery.describe());
    if let Some(w) = super::distro::graph_warning(std::env::var("ROS_DISTRO").ok().as_deref()) {
        log::warn!("{w}");
    }
    let mut participant =
        ros2_client::dds::rustdds::DomainParticipantBuilder::new(config.domain_id)
            .same_host_loopback(discovery.same_host_loopback);
    if let Some(nets) = &discovery.only_networks {
        participant = participant.with_only_networks(nets.iter().copied());
    }
    let context = participant
        .build()
        .map_err(|e| NodeError::Create {
            what: "the DDS participant".into(),
            message: format!("{e:?}"),
        })
        .and_then(|dp| {
            Context::from_domain_participant(dp).map_err(create_err("the ROS context"))
        })?;
    let node_name = NodeName::new(&settings.node.namespace, &settings.node.name).map_err(|e| {
        NodeError::Name {
            name: format!("{}/{}", settings.node.namespace, settings.node.name),
            message: e.to_string(),
        }
    })?;
    let mut node: Node = context
        .new_node(
            node_name,
            // The node's own /rosout publisher (rclcpp's QoS) and parameter services (with
            // descriptions, both service mappings) replace ros2-client's.
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| NodeError::Create {
            what: "the node".into(),
            message: format!("{e:?}"),
        })?;
    let executor = smol::LocalExecutor::new();
    let spinner = node.spinner().map_err(create_err("the node's spinner"))?;
    executor.spawn(spinner.spin()).detach();
    let (params_tx, params_rx) = async_channel::bounded::<NodeSettings>(16);
    super::params::serve(
        &executor,
        &mut node,
        std::rc::Rc::new(std::cell::RefCell::new(ParamTable::new(
            settings,
            DEFAULT_NODE_TOML,
        ))),
        params_tx,
    )?;

    let topic = |node: &Node, name: &str, pkg: &str, ty: &str, q: &TopicQos| {
        node.create_topic(
            &parse_name(&settings.resolve_topic(name))?,
            MessageTypeName::new(pkg, ty),
            &qos_profile(q),
        )
        .map_err(create_err(name))
    };
    let t_in = topic(
        &node,
        &settings.topics.boundary_pressure,
        "sensor_msgs",
        "FluidPressure",
        &settings.qos.boundary_pressure,
    )?;
    let t_schedule = topic(
        &node,
        &settings.topics.schedule,
        "faultmargin_msgs",
        "PressureSchedule",
        &settings.qos.schedule,
    )?;
    let t_forecast = topic(
        &node,
        &settings.topics.forecast,
        "faultmargin_msgs",
        "FailureForecast",
        &settings.qos.forecast,
    )?;
    let t_diag = topic(
        &node,
        &settings.topics.diagnostics,
        "diagnostic_msgs",
        "DiagnosticArray",
        &settings.qos.diagnostics,
    )?;
    let sub: Subscription<FluidPressure> = node
        .create_subscription(&t_in, Some(qos_profile(&settings.qos.boundary_pressure)))
        .map_err(create_err("the boundary-pressure subscription"))?;
    let schedule = node
        .create_publisher(&t_schedule, Some(qos_profile(&settings.qos.schedule)))
        .map_err(create_err("the schedule publisher"))?;
    let forecast = node
        .create_publisher(&t_forecast, Some(qos_profile(&settings.qos.forecast)))
        .map_err(create_err("the forecast publisher"))?;
    let diagnostics = node
        .create_publisher(&t_diag, Some(qos_profile(&settings.qos.diagnostics)))
        .map_err(create_err("the diagnostics publisher"))?;

    let rosout = if config.rosout {
        let t_rosout = node
            .create_topic(
                &parse_name("/rosout")?,
                MessageTypeName::new("rcl_interfaces", "Log"),
                &rosout_qos(),
            )
            .map_err(create_err("/rosout"))?;
        let p = node
            .create_publisher::<ros2_client::log::Log>(&t_rosout, Some(rosout_qos()))
            .map_err(create_err("the /rosout publisher"))?;
        let p = std::sync::Arc::new(p);
        super::logging::attach_rosout(std::sync::Arc::clone(&p), &node.fully_qualified_name());
        Some(p)
    } else {
        None
    };

    let t = &settings.timing;
    let timing = CoreTiming::from_settings(t);
    let tick_s = (t.staleness_s / 4.0)
        .min(t.diagnostics_period_s / 2.0)
        .min(t.forecast_deadline_s / 4.0)
        .min(if t.warn_min_interval_s > 0.0 {
            t.warn_min_interval_s
        } else {
            f64::INFINITY
        })
        .clamp(0.01, 0.25);
    let core = NodeCore::new(
        Advisor::new(config.scene.clone(), settings.advisor.clone()),
        timing,
        0.0,
    )
    .with_stamp_window(t.max_stamp_offset_s)
    .with_identity(&node.fully_qualified_name(), &config.scene.file.name)
    .with_forecast_thread()
    .map_err(|e| NodeError::Create {
        what: "the forecast thread".into(),
        message: e.to_string(),
    })?;
    let epoch = Instant::now();
    let mut live = Live {
        core,
        audit,
        audit_path: audit_path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_default(),
        audit_failed: false,
        audit_flush_s: settings.audit.flush_s,
        audit_flushed: Instant::now(),
        audit_note,
        schedule,
        forecast,
        diagnostics,
        epoch,
        summary: RunSummary::default(),
        publish_failed: false,
        log_decisions: config.log_decisions,
        last_logged_level: None,
        taken_s: 0.0,
        stamps: ReceiveTimeFallback::new(
            &settings.resolve_topic(&settings.topics.boundary_pressure),
        ),
    };
    log::info!(
        "up on domain {}: {} <- {} ; -> {}, {}, {} (scene {})",
        config.domain_id,
        node.fully_qualified_name(),
        settings.resolve_topic(&settings.topics.boundary_pressure),
        settings.resolve_topic(&settings.topics.schedule),
        settings.resolve_topic(&settings.topics.forecast),
        settings.resolve_topic(&settings.topics.diagnostics),
        config.scene.file.name,
    );
    if let Some(r) = ready {
        let _ = r.send(());
    }

    let main = async {
        let samples = sub.async_stream();
        futures::pin_mut!(samples);
        let mut ticks = StreamExt::fuse(smol::Timer::interval(Duration::from_secs_f64(tick_s)));
        let stop = stop;
        futures::pin_mut!(stop);
        let answers = futures::stream::iter(live.core.forecast_answers())
            .flatten()
            .fuse();
        futures::pin_mut!(answers);
        let mut read_error_logged = false;
        let params_changed = params_rx;
        futures::pin_mut!(params_changed);
        loop {
            futures::select! {
                _ = stop.next() => break,
                changed = params_changed.next() => {
                    if let Some(s) = changed {
                        live.core.set_timing(CoreTiming::from_settings(&s.timing));
                    }
                }
                first = samples.next() => {
                    let arrived = Instant::now();
                    let mut batch = 0usize;
                    match first {
                        Some(Ok((m, _))) => { batch += 1; live.on_sample(m, arrived); }
                        Some(Err(e)) => {
                            if !read_error_logged {
                                read_error_logged = true;
                                log::warn!("dropped an undecodable sample: {e:?}");
                            }
                        }
                        None => break,
                    }
                    // Drain what else is queued, up to a bound in count and time so that a flood
                    // cannot starve the ticks (diagnostics, staleness) or the stop signal; the
                    // rest is taken on the next turn of the loop.
                    let drain_started = Instant::now();
                    while batch < MAX_BATCH
                        && drain_started.elapsed() < Duration::from_secs_f64(MAX_DRAIN_S)
                    {
                        match sub.take() {
                            Ok(Some((m, _))) => {
                                batch += 1;
                                live.on_sample(m, Instant::now());
                            }
                            Ok(None) => break,
                            Err(e) => {
                                if !read_error_logged {
                                    read_error_logged = true;
                                    log::warn!("dropped an undecodable sample: {e:?}");
                                }
                            }
                        }
                    }
                    live.summary.max_batch = live.summary.max_batch.max(batch);
                }
                answer = answers.next() => match answer {
                    Some(answer) => live.on_answer(answer),
                    None => live.on_forecast_thread_gone(),
                },
                _ = ticks.next() => live.on_tick(),
            }
        }
    };
    smol::block_on(executor.run(main));

    // Shutdown, in order: the main future is done; finish the audit log; drop the DDS entities,
    // the node, the executor and last the context.
    let Live {
        core,
        audit,
        schedule,
        forecast,
        diagnostics,
        mut summary,
        ..
    } = live;
    summary.counters = core.counters().clone();
    summary.forecasts_abandoned = core.forecasts_pending();
    summary.run_s = epoch.elapsed().as_secs_f64();
    if let Some(a) = audit {
        let folder = a.folder().map(|f| f.to_path_buf());
        let files = a.files().to_vec();
        let r = a.finish().map(|_| ()).map_err(|e| e.to_string());
        match &r {
            Ok(()) => log::info!("audit log finished"),
            Err(e) => log::error!("audit log could not be finished: {e}"),
        }
        let verify_max_bytes = settings.audit.verify_on_exit_max_bytes;
        let log_bytes: u64 = files
            .iter()
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum();
        let shown = folder
            .as_ref()
            .or(files.first())
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        if r.is_ok() && log_bytes > verify_max_bytes {
            log::warn!(
                "audit log not verified on exit: at {:.0} MB it would hold the exit for about {:.0} s; \
                 check it with `faultmargin audit verify {shown}`",
                log_bytes as f64 / 1e6,
                log_bytes as f64 / VERIFY_BYTES_PER_S,
            );
        } else if r.is_ok() {
            let v = verify_on_exit(folder.as_deref(), &files);
            match &v {
                Ok(line) => log::info!("audit log verified: {line}"),
                Err(e) => log::error!("audit log FAILED verification: {e}"),
            }
            summary.audit_verified = Some(v);
        }
        summary.audit_finished = Some(r);
    }
    super::logging::detach_rosout();
    drop(rosout);
    drop(sub);
    drop(schedule);
    drop(forecast);
    drop(diagnostics);
    drop(core);
    drop(node);
    drop(executor);
    drop(context);
    Ok(summary)
}
