//! Benchmarks of the live node (`faultmargin bench node`, `faultmargin bench long-run`):
//!
//! - latency from a measurement arriving at the node (taken from its reader) to the decision's
//!   forecast being published, median and p99, with every sample triggering a decision; and the
//!   end-to-end latency source publish → forecast received, seen from the source (which polls
//!   for forecasts only between its own sends, every ~20 µs: an upper bound at high rates);
//! - the sustained input rate: the source publishes at increasing rates and the node must take
//!   every sample (none lost, none left queued);
//! - a long run: 10⁶ samples at 1 kHz stamps through the node core (advisor included), with the
//!   per-sample time at the start and the end and the resident memory.
//!
//! The node runs in-process on its own thread, on its own DDS participant; the source is a second
//! participant in this thread. Both stay on the domain given.

use super::core::{CoreTiming, NodeCore};
use super::node::{NodeConfig, RunSummary, run_node, wall_now};
use super::settings::NodeSettings;
use super::source::{SourceParticipant, StaircaseSignal};
use crate::advisor::Advisor;
use crate::msgs::{FailureForecast, Time};
use crate::scene::Scene;
use ros2_client::{MessageTypeName, Name, QosProfile, Subscription, qos::History};
use serde::Serialize;
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Percentiles of a set of durations (s).
#[derive(Debug, Clone, Serialize)]
pub struct Percentiles {
    pub count: usize,
    pub median_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl Percentiles {
    pub fn of(values: &[f64]) -> Option<Percentiles> {
        if values.is_empty() {
            return None;
        }
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Some(Percentiles {
            count: v.len(),
            median_s: at(0.5),
            p99_s: at(0.99),
            max_s: at(1.0),
        })
    }
}

/// One rate step of the node benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct RateResult {
    pub target_rate_hz: f64,
    /// Rate the source actually achieved (Hz).
    pub sent_rate_hz: f64,
    pub sent: u64,
    /// Samples the node took from its reader.
    pub received: u64,
    pub decisions: u64,
    pub max_batch: usize,
    /// Arrival → forecast published, inside the node.
    pub node_latency: Option<Percentiles>,
    /// Source publish → forecast received by the source.
    pub end_to_end_latency: Option<Percentiles>,
    pub kept_up: bool,
}

/// The node benchmark's report.
#[derive(Debug, Clone, Serialize)]
pub struct NodeBenchReport {
    pub build: &'static str,
    pub decision_period_s: f64,
    pub rates: Vec<RateResult>,
    /// Highest target rate at which the node took every sample.
    pub sustained_rate_hz: Option<f64>,
}

/// Runs the node in-process and drives it at each rate for `seconds_per_rate`.
pub fn node_bench(
    scene: &Scene,
    base: &NodeSettings,
    domain_id: u16,
    rates_hz: &[f64],
    seconds_per_rate: f64,
    decision_period_s: f64,
) -> Result<NodeBenchReport, crate::Error> {
    let mut rates = Vec::new();
    for &rate in rates_hz {
        let r = one_rate(
            scene,
            base,
            domain_id,
            rate,
            seconds_per_rate,
            decision_period_s,
        )?;
        eprintln!(
            "[bench node] {:>8.0} Hz target: sent {} at {:.0} Hz, node took {}, decisions {}, \
             max batch {}, node latency median {} p99 {}, end-to-end median {} p99 {}",
            r.target_rate_hz,
            r.sent,
            r.sent_rate_hz,
            r.received,
            r.decisions,
            r.max_batch,
            fmt_us(r.node_latency.as_ref().map(|p| p.median_s)),
            fmt_us(r.node_latency.as_ref().map(|p| p.p99_s)),
            fmt_us(r.end_to_end_latency.as_ref().map(|p| p.median_s)),
            fmt_us(r.end_to_end_latency.as_ref().map(|p| p.p99_s)),
        );
        rates.push(r);
    }
    let sustained_rate_hz = rates
        .iter()
        .take_while(|r| r.kept_up)
        .map(|r| r.target_rate_hz)
        .last();
    Ok(NodeBenchReport {
        build: if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        },
        decision_period_s,
        rates,
        sustained_rate_hz,
    })
}

fn fmt_us(v: Option<f64>) -> String {
    v.map(|s| format!("{:.0} µs", s * 1e6))
        .unwrap_or_else(|| "-".into())
}

fn one_rate(
    scene: &Scene,
    base: &NodeSettings,
    domain_id: u16,
    rate_hz: f64,
    seconds: f64,
    decision_period_s: f64,
) -> Result<RateResult, crate::Error> {
    let mut settings = base.clone();
    settings.advisor.decision_period_s = decision_period_s;
    settings.timing.staleness_s = 30.0;
    settings.audit.enabled = false;
    // The source pushes a staircase at up to ΔP per sample: keep the jump screen out of the way.
    settings.advisor.max_jump_rate_pa_s = 1.0e9;
    let config = NodeConfig {
        scene: scene.clone(),
        scene_text: String::new(),
        settings: settings.clone(),
        domain_id,
        log_decisions: false,
        rosout: false,
    };
    let (stop_tx, stop_rx) = async_channel::bounded::<()>(1);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let node_thread = std::thread::spawn(move || run_node(config, stop_rx, Some(ready_tx)));
    if ready_rx.recv_timeout(Duration::from_secs(20)).is_err() {
        drop(stop_tx);
        return match node_thread.join() {
            Ok(Err(e)) => Err(crate::Error::Output {
                path: "bench node".into(),
                message: e.to_string(),
            }),
            _ => Err(crate::Error::Output {
                path: "bench node".into(),
                message: "the node did not start".into(),
            }),
        };
    }

    let mut source = SourceParticipant::new(domain_id, &settings, "bench_source").map_err(|e| {
        crate::Error::Output {
            path: "bench source".into(),
            message: e.to_string(),
        }
    })?;
    let forecast_name = settings.resolve_topic(&settings.topics.forecast);
    let forecast_qos = QosProfile::subscription_default()
        .reliability_reliable(ros2_client::qos::WhenFull::DEFAULT)
        .history(History::KeepLast { depth: 10_000 });
    let forecasts: Option<Subscription<FailureForecast>> = Name::parse(&forecast_name)
        .ok()
        .and_then(|name| {
            source
                .node
                .create_topic(
                    &name,
                    MessageTypeName::new("faultmargin_msgs", "FailureForecast"),
                    &forecast_qos,
                )
                .ok()
        })
        .and_then(|topic| {
            source
                .node
                .create_subscription(&topic, Some(forecast_qos.clone()))
                .ok()
        });
    // Discovery (110–170 ms seen) and matching.
    std::thread::sleep(Duration::from_millis(1500));

    let signal = StaircaseSignal::from_scene(scene);
    let count = (rate_hz * seconds).round().max(1.0) as u64;
    let mut sent_at: HashMap<Time, Instant> = HashMap::with_capacity(count as usize);
    let mut e2e: Vec<f64> = Vec::new();
    let take_forecasts = |e2e: &mut Vec<f64>, sent_at: &HashMap<Time, Instant>| {
        if let Some(sub) = &forecasts {
            while let Ok(Some((f, _))) = sub.take() {
                if let Some(t0) = sent_at.get(&f.header.stamp) {
                    e2e.push(t0.elapsed().as_secs_f64());
                }
            }
        }
    };
    let start = Instant::now();
    let stamp0 = wall_now();
    let mut sent = 0u64;
    for i in 0..count {
        let due = start + Duration::from_secs_f64(i as f64 / rate_hz);
        loop {
            let now = Instant::now();
            if now >= due {
                break;
            }
            // Poll for forecasts every ~20 µs while waiting: the end-to-end figure has that
            // resolution (plus the sleep's overshoot), and the polling leaves the CPU to the node.
            take_forecasts(&mut e2e, &sent_at);
            if due - now > Duration::from_micros(30) {
                std::thread::sleep(Duration::from_micros(20));
            } else {
                std::hint::spin_loop();
            }
        }
        let t_s = i as f64 / rate_hz;
        let stamp = Time::from_secs_f64(stamp0.as_secs_f64() + t_s).unwrap_or(stamp0);
        let sample = signal.sample(t_s, stamp);
        sent_at.insert(stamp, Instant::now());
        if source.publisher.publish(sample).is_ok() {
            sent += 1;
        }
    }
    let sent_rate_hz = sent as f64 / start.elapsed().as_secs_f64().max(1e-9);
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(700) {
        take_forecasts(&mut e2e, &sent_at);
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = stop_tx.send_blocking(());
    let summary: RunSummary = match node_thread.join() {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => {
            return Err(crate::Error::Output {
                path: "bench node".into(),
                message: e.to_string(),
            });
        }
        Err(_) => {
            return Err(crate::Error::Output {
                path: "bench node".into(),
                message: "the node thread panicked".into(),
            });
        }
    };
    drop(forecasts);
    let _ = &mut source;
    drop(source);
    let received = summary.counters.received;
    Ok(RateResult {
        target_rate_hz: rate_hz,
        sent_rate_hz,
        sent,
        received,
        decisions: summary.counters.decisions,
        max_batch: summary.max_batch,
        node_latency: Percentiles::of(&summary.decision_latency_s),
        end_to_end_latency: Percentiles::of(&e2e),
        kept_up: received == sent && sent_rate_hz >= 0.95 * rate_hz,
    })
}

/// The long-run report.
#[derive(Debug, Clone, Serialize)]
pub struct LongRunReport {
    pub build: &'static str,
    pub samples: u64,
    pub sample_rate_hz: f64,
    pub decision_period_s: f64,
    pub window: u64,
    /// Mean wall time per sample over the first and the last `window` samples (s).
    pub per_sample_start_s: f64,
    pub per_sample_end_s: f64,
    pub decisions: u64,
    pub rss_start_kib: Option<u64>,
    pub rss_end_kib: Option<u64>,
    pub rss_peak_kib: Option<u64>,
    pub total_s: f64,
}

/// A field of `/proc/self/status` in KiB (Linux only).
pub fn proc_status_kib(field: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    text.lines()
        .find(|l| l.starts_with(field))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Feeds `samples` samples at `rate_hz` stamps through the node core, as the node would.
pub fn long_run(
    scene: &Scene,
    settings: &NodeSettings,
    samples: u64,
    rate_hz: f64,
    window: u64,
) -> LongRunReport {
    let rss_start_kib = proc_status_kib("VmRSS:");
    let mut core = NodeCore::new(
        Advisor::new(scene.clone(), settings.advisor.clone()),
        CoreTiming::from_settings(&settings.timing),
        0.0,
    );
    let signal = StaircaseSignal::from_scene(scene);
    let window = window.clamp(1, samples.max(1));
    let total = Instant::now();
    let mut window_start = Instant::now();
    let mut per_sample_start_s = f64::NAN;
    let mut per_sample_end_s = f64::NAN;
    let stamp0 = 1_000_000.0;
    for i in 0..samples {
        if i == samples - window {
            window_start = Instant::now();
        }
        let t_s = i as f64 / rate_hz;
        let stamp = Time::from_secs_f64(stamp0 + t_s).unwrap_or_default();
        let out = core.on_sample(&signal.sample(t_s, stamp), t_s, stamp);
        std::hint::black_box(out);
        if i + 1 == window {
            per_sample_start_s = window_start.elapsed().as_secs_f64() / window as f64;
        }
    }
    if samples >= window {
        per_sample_end_s = window_start.elapsed().as_secs_f64() / window as f64;
    }
    LongRunReport {
        build: if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        },
        samples,
        sample_rate_hz: rate_hz,
        decision_period_s: settings.advisor.decision_period_s,
        window,
        per_sample_start_s,
        per_sample_end_s,
        decisions: core.counters().decisions,
        rss_start_kib,
        rss_end_kib: proc_status_kib("VmRSS:"),
        rss_peak_kib: proc_status_kib("VmHWM:"),
        total_s: total.elapsed().as_secs_f64(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_set() {
        let v: Vec<f64> = (1..=100).map(|i| i as f64).collect();
        let p = Percentiles::of(&v).unwrap();
        assert_eq!(p.count, 100);
        assert_eq!(p.median_s, 51.0);
        assert_eq!(p.p99_s, 99.0);
        assert_eq!(p.max_s, 100.0);
        assert!(Percentiles::of(&[]).is_none());
    }

    #[test]
    fn long_run_small_reports_every_field() {
        let r = long_run(
            &Scene::builtin_default(),
            &NodeSettings::default(),
            2000,
            1000.0,
            500,
        );
        assert!(r.per_sample_start_s > 0.0 && r.per_sample_end_s > 0.0);
        assert_eq!(r.decisions, 2);
    }
}
