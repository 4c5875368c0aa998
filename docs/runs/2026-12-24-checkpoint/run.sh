#!/usr/bin/env bash
# Checkpoint size and write time, and resume identity on 1 and 2 threads, on the paper's
# L = 72 d layer (200 kPa/min, compression 15): a reference run left alone, then for each
# (threads stopped, threads resumed) a run stopped by SIGTERM after STOP_S seconds and resumed
# from its checkpoint. Writes the records, logs and compare.txt into OUT (default: here).
# Usage: FAULTMARGIN_BIN=path/to/faultmargin run.sh [OUT]   (from the repository root)
set -euo pipefail
bin="${FAULTMARGIN_BIN:-faultmargin}"
out="${1:-$(dirname "$0")}"
stop_s="${STOP_S:-8}"
tmp="$(mktemp -d)"
scene=(--scene configs/paper_L72.toml --rate 200kPa/min --compression 15 --no-progress --json)
"$bin" simulate "${scene[@]}" --out "$tmp/reference.csv" > "$out/reference.json"
for pair in 1:1 2:2 1:2; do
  a="${pair%:*}"; b="${pair#*:}"; name="stop${a}_resume${b}"
  "$bin" simulate "${scene[@]}" --threads "$a" --out "$tmp/$name.csv" \
    --checkpoint "$tmp/$name.ckpt" --checkpoint-every-s 2 \
    > "$out/$name.stopped.json" 2> "$out/$name.stopped.stderr" &
  pid=$!
  sleep "$stop_s"
  kill -TERM "$pid"
  wait "$pid"
  ls -l "$tmp/$name.ckpt" | awk '{print $5}' > "$out/$name.ckpt_bytes"
  "$bin" simulate "${scene[@]}" --threads "$b" --out "$tmp/$name.csv" --resume "$tmp/$name.ckpt" \
    > "$out/$name.resumed.json" 2> "$out/$name.resumed.stderr"
done
sha256sum "$tmp"/*.csv | sed "s|$tmp/||" > "$out/csv.sha256"
python3 - "$out" > "$out/compare.txt" <<'PY'
import json, sys, os
out = sys.argv[1]
timings = {"wall_time_s", "cpu_time_s", "particle_steps_per_s", "resumes"}
ref = json.load(open(os.path.join(out, "reference.json")))
print(f"reference: {ref['steps']} steps, {ref['grains']} grains, failed={ref['failed']} at "
      f"{ref['p_fail_pa']/1e3:.2f} kPa, wall {ref['wall_time_s']:.1f} s, hash {ref['final_state_hash']}")
for name in ["stop1_resume1", "stop2_resume2", "stop1_resume2"]:
    s = json.load(open(os.path.join(out, f"{name}.stopped.json")))
    r = json.load(open(os.path.join(out, f"{name}.resumed.json")))
    diff = [k for k in ref if k not in timings and ref[k] != r.get(k)]
    size = open(os.path.join(out, f"{name}.ckpt_bytes")).read().strip()
    print(f"{name}: stopped at step {s['steps']} (interrupted={s['interrupted']}), checkpoint "
          f"{size} bytes; resumed: hash {r['final_state_hash']}, resumes={r['resumes']}, "
          f"fields differing from the reference (timings aside): {diff or 'none'}")
PY
rm -rf "$tmp"
cat "$out/compare.txt"
