#!/usr/bin/env bash
# One-command demo of the ROS 2 node: `faultmargin node` plus a simulated boundary-pressure sensor
# (the scene's staircase, `faultmargin demo-source`) on the same ROS 2 domain, for SECONDS
# (default 20). The node logs each decision, every rejected sample and STALE on stderr; after the
# source stops, the node goes STALE and advises "hold"; then both are stopped with SIGINT.
# Usage: scripts/ros-demo.sh [SECONDS] [extra `faultmargin node` arguments...]
# Any ROS 2 tool on the same domain sees the topics, e.g. `ros2 topic echo /faultmargin/forecast`.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-20}"
shift || true
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
export RUST_LOG="${RUST_LOG:-rustdds=error}"
cargo build --release --quiet
bin=target/release/faultmargin
"$bin" node --log-decisions "$@" &
node_pid=$!
trap 'kill -INT "$node_pid" 2>/dev/null || true' EXIT
sleep 1
"$bin" demo-source --rate-hz 100 --duration-s "$seconds"
echo "demo: source stopped; waiting for STALE and the hold advice" >&2
sleep 3
kill -INT "$node_pid"
wait "$node_pid"
trap - EXIT
