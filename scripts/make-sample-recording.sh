#!/usr/bin/env bash
# Records tests/data/sample-run.mcap: the live node on the built-in scene and its default
# settings, fed for 30 s at 10 Hz by the demo source over a private ROS 2 domain. The node's
# audit log is the recording; `faultmargin replay tests/data/sample-run.mcap` reproduces its
# decisions. Rerun it whenever the advisor's decisions change (the replay then says which
# decision differs first).
set -euo pipefail
bin=${FAULTMARGIN:-target/release/faultmargin}
out=${1:-tests/data/sample-run.mcap}
domain=${DOMAIN:-77}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$bin" node --domain "$domain" --audit "$tmp/run.mcap" >"$tmp/node.log" 2>&1 &
node=$!
sleep 3
"$bin" demo-source --domain "$domain" --rate-hz 10 --duration-s 30 >"$tmp/source.log" 2>&1
sleep 2
kill -INT "$node"
wait "$node" || true
"$bin" audit verify "$tmp/run.mcap"
"$bin" replay "$tmp/run.mcap" | tail -1
cp "$tmp/run.mcap" "$out"
echo "wrote $out"
