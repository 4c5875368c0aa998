#!/bin/bash
# Writes each bag of this record into /tmp with make_big_bag.py, replays it with the release
# binary under /usr/bin/time -v, keeps the raw outputs in raw/, and deletes the bag.
# Run from the repository root after `cargo build --release` and `scripts/interop-venv.sh`.
set -u
PY=target/interop-venv/bin/python
HERE=docs/runs/2026-12-24-replay-memory
FM=target/release/faultmargin
SCENE=configs/paper_L384.toml
R=$HERE/raw
mkdir -p "$R"
# name, hours of 100 Hz pressure (with a 1 Hz 270 kB camera frame), mode
measure() {
  local bag=/tmp/fm-replay-memory-$1
  rm -rf "$bag"
  $PY $HERE/make_big_bag.py "$bag" 101325 "$2" 100 270000 ${3:-} > "$R/gen-$1.log" 2>&1
  ls -l "$bag" > "$R/$1.files"
  du -sb "$bag" >> "$R/$1.files"
  /usr/bin/time -v "$FM" replay "$bag" --scene "$SCENE" --set advisor.decision_period_s=60 \
    --out "$bag-replay.mcap" > "$R/$1.out" 2> "$R/$1.time"
  ls -l "$bag-replay.mcap" >> "$R/$1.files"
  rm -rf "$bag" "$bag-replay.mcap"
}
measure plain-2g 2.1
measure plain-200m 0.21
measure file-2g 2.1 file
