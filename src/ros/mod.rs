//! The ROS 2 side of faultmargin: `faultmargin node`, the live advisor a lab integrates.
//!
//! - [`args`]: `--ros-args` as rcl parses them (remaps, parameters, params files, log level);
//! - [`discovery`]: the discovery range and interface the participant announces on;
//! - [`settings`]: `configs/node.toml`, typed and validated;
//! - [`core`]: the node's logic without the middleware (advisor, staleness, diagnostics);
//! - [`logging`]: the `log` backend (stderr and `/rosout`);
//! - [`params`]: the node settings as ROS 2 parameters, served in both service mappings;
//! - [`node`]: the `ros2-client` glue (topics, QoS, the executor, signals, shutdown order);
//! - [`bench`](mod@bench): latency, sustained rate and long-run benchmarks;
//! - [`stamps`]: the receive-time fallback for a sensor that does not stamp;
//! - [`worker`]: the forecast thread, so no forecast runs on the node's executor;
//! - [`source`]: a simulated pressure source for demos and benchmarks.

pub mod args;
pub mod bench;
pub mod core;
pub mod discovery;
pub mod distro;
pub mod logging;
pub mod node;
pub mod params;
pub mod settings;
pub mod source;
pub mod stamps;
pub mod worker;
