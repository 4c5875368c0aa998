#!/usr/bin/env python3
"""The time compression's error on P^b_fail: wet runs of one compression against another, paired
by packing seed and rate (ramp equivalents, kPa), with the steps, CPU and wall ratios.

    python3 scripts/compression_error.py RUNS_L72_c15_sweep.jsonl -- \
        RUNS_L72_c1.jsonl RUNS_L72_c1_seed2.jsonl RUNS_L72_c1_seed3.jsonl

Files before `--`: the compressed runs; after: the reference runs (`simulate --json` rows).
"""
import json
import statistics as st
import sys


def wet(paths):
    out = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            for line in f:
                if line.strip():
                    r = json.loads(line)
                    if not r["drained"] and r.get("drained_from_pa") is None and r["failed"]:
                        out.append(r)
    return out


def main() -> int:
    if "--" not in sys.argv[1:]:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    k = sys.argv.index("--")
    compressed, reference = wet(sys.argv[1:k]), wet(sys.argv[k + 1:])
    errors, steps, cpu, wall = [], [], [], []
    print("| seed | rate kPa/min | c | compressed kPa | c | reference kPa | error kPa |")
    print("|---|---|---|---|---|---|---|")
    for a in sorted(compressed, key=lambda r: (r["packing_seed"], r["rate_pa_s"])):
        for b in reference:
            if (b["packing_seed"] == a["packing_seed"] and abs(b["rate_pa_s"] - a["rate_pa_s"])
                    <= 1e-9 * a["rate_pa_s"]):
                e = (a["p_fail_ramp_pa"] - b["p_fail_ramp_pa"]) / 1e3
                errors.append(e)
                steps.append(b["steps"] / a["steps"])
                wall.append(b["wall_time_s"] / a["wall_time_s"])
                if a.get("cpu_time_s") and b.get("cpu_time_s"):
                    cpu.append(b["cpu_time_s"] / a["cpu_time_s"])
                print(f"| {a['packing_seed']} | {a['rate_pa_s'] * 0.06:.0f} "
                      f"| {a['time_compression']:g} | {a['p_fail_ramp_pa'] / 1e3:.2f} "
                      f"| {b['time_compression']:g} | {b['p_fail_ramp_pa'] / 1e3:.2f} | {e:+.2f} |")
    if not errors:
        print("no pairs", file=sys.stderr)
        return 1
    print(f"\n{len(errors)} pairs: error {min(errors):+.2f} … {max(errors):+.2f} kPa, median "
          f"{st.median(errors):+.2f}, mean {st.mean(errors):+.2f}, "
          f"{sum(e < 0 for e in errors)} below; steps {min(steps):.1f}–{max(steps):.1f}× fewer, "
          f"CPU {min(cpu):.1f}–{max(cpu):.1f}×, wall {min(wall):.1f}–{max(wall):.1f}× less")
    return 0


if __name__ == "__main__":
    sys.exit(main())
