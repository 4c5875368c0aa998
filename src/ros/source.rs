//! A simulated boundary-pressure sensor for demos and benchmarks: the scene's staircase
//! protocol (excess pressure P0 + ΔP per hold, the first step at t = 0) plus a small
//! deterministic ripple, published as `sensor_msgs/msg/FluidPressure` in ABSOLUTE Pa (excess plus
//! the scene's reference pressure), stamped with the wall clock.

use super::node::{NodeError, wall_now};
use super::settings::NodeSettings;
use crate::msgs::{FluidPressure, Header, Time};
use crate::scene::Scene;
use futures::StreamExt;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, NodeName, NodeOptions, Publisher, QosProfile,
    qos::{History, Reliability},
};
use std::time::{Duration, Instant};

/// Steps the simulated sensor climbs before it steps back down (100 steps of the paper's
/// 0.01 σn: up to P0 + σn).
pub const STAIRCASE_STEPS_UP: u64 = 100;

/// The simulated sensor's signal.
#[derive(Debug, Clone)]
pub struct StaircaseSignal {
    pub reference_pa: f64,
    pub initial_pa: f64,
    pub step_pa: f64,
    pub hold_s: f64,
    /// Peak of the deterministic ripple (Pa).
    pub ripple_pa: f64,
}

impl StaircaseSignal {
    pub fn from_scene(scene: &Scene) -> StaircaseSignal {
        StaircaseSignal {
            reference_pa: scene.file.fluid.reference_pressure_pa,
            initial_pa: scene.initial_pressure_pa(),
            step_pa: scene.step_pa(),
            hold_s: scene.hold_s,
            ripple_pa: 1.0,
        }
    }

    /// Excess pressure at `t_s` seconds after the start (Pa): a step up every hold for
    /// [`STAIRCASE_STEPS_UP`] steps, then a step down every hold back to the start, and again, so
    /// a source left running stays inside the advisor's plausible band.
    pub fn excess_pa(&self, t_s: f64) -> f64 {
        let up = STAIRCASE_STEPS_UP as f64;
        let k = ((t_s.max(0.0) / self.hold_s).floor() + 1.0) % (2.0 * up);
        let steps = if k <= up { k } else { 2.0 * up - k };
        self.initial_pa + self.step_pa * steps + self.ripple_pa * (t_s * 7.0).sin()
    }

    /// The sample at `t_s` seconds after the start, stamped `stamp`.
    pub fn sample(&self, t_s: f64, stamp: Time) -> FluidPressure {
        FluidPressure {
            header: Header {
                stamp,
                frame_id: "demo_source".into(),
            },
            fluid_pressure: self.reference_pa + self.excess_pa(t_s),
            variance: 0.0,
        }
    }
}

/// A participant with one publisher of `FluidPressure` on the node's input topic.
pub struct SourceParticipant {
    // Field order is drop order: publisher, node, then the context.
    pub publisher: Publisher<FluidPressure>,
    pub node: ros2_client::Node,
    pub context: Context,
}

impl SourceParticipant {
    pub fn new(
        domain_id: u16,
        settings: &NodeSettings,
        name: &str,
    ) -> Result<SourceParticipant, NodeError> {
        let err = |what: &str| {
            let what = what.to_string();
            move |e: ros2_client::CreateError| NodeError::Create {
                what: what.clone(),
                message: format!("{e:?}"),
            }
        };
        let context = Context::with_options(ContextOptions::new().domain_id(domain_id))
            .map_err(err("the source participant"))?;
        let node_name = NodeName::new("/faultmargin_demo", name).map_err(|e| NodeError::Name {
            name: name.into(),
            message: e.to_string(),
        })?;
        let mut node = context
            .new_node(node_name, NodeOptions::new().enable_rosout(false))
            .map_err(|e| NodeError::Create {
                what: "the source node".into(),
                message: format!("{e:?}"),
            })?;
        let topic_name = settings.resolve_topic(&settings.topics.boundary_pressure);
        let qos = QosProfile::subscription_default()
            .reliability(Reliability::BestEffort)
            .history(History::KeepLast {
                depth: settings.qos.boundary_pressure.depth,
            });
        let topic = node
            .create_topic(
                &Name::parse(&topic_name).map_err(|e| NodeError::Name {
                    name: topic_name.clone(),
                    message: e.to_string(),
                })?,
                MessageTypeName::new("sensor_msgs", "FluidPressure"),
                &qos,
            )
            .map_err(err("the source topic"))?;
        let publisher = node
            .create_publisher(&topic, Some(qos))
            .map_err(err("the source publisher"))?;
        Ok(SourceParticipant {
            publisher,
            node,
            context,
        })
    }
}

/// Publishes the scene's staircase at `rate_hz` until `stop` yields or `duration_s` passes
/// (`None`: forever). Returns the number of samples sent.
pub fn run_demo_source(
    domain_id: u16,
    settings: &NodeSettings,
    scene: &Scene,
    rate_hz: f64,
    duration_s: Option<f64>,
    stop: async_channel::Receiver<()>,
) -> Result<u64, NodeError> {
    let source = SourceParticipant::new(domain_id, settings, "demo_source")?;
    let signal = StaircaseSignal::from_scene(scene);
    let period = Duration::from_secs_f64(1.0 / rate_hz.clamp(0.1, 1.0e5));
    let start = Instant::now();
    let mut sent = 0u64;
    let mut ticks = smol::Timer::interval(period);
    smol::block_on(async {
        loop {
            let stopped = futures::select! {
                _ = stop.recv().fuse_next() => true,
                _ = ticks.next().fuse_next() => false,
            };
            if stopped {
                break;
            }
            let t_s = start.elapsed().as_secs_f64();
            if duration_s.is_some_and(|d| t_s > d) {
                break;
            }
            if source
                .publisher
                .publish(signal.sample(t_s, wall_now()))
                .is_ok()
            {
                sent += 1;
            }
            if sent.is_multiple_of((rate_hz.max(1.0) as u64 * 10).max(1)) {
                eprintln!(
                    "[faultmargin demo-source] {sent} samples sent; excess pressure now {:.0} Pa",
                    signal.excess_pa(t_s)
                );
            }
        }
    });
    drop(source);
    Ok(sent)
}

/// `FutureExt::fuse` under a name that does not clash with `StreamExt`.
trait FuseNext: futures::Future + Sized {
    fn fuse_next(self) -> futures::future::Fuse<Self> {
        futures::FutureExt::fuse(self)
    }
}
impl<F: futures::Future> FuseNext for F {}
