#!/usr/bin/env python3
"""Per-hold pore-pressure deficit of coupled runs: P^b minus the equilibrated mean pore pressure
<p>_eq at the end of each completed hold, from the JSON rows `faultmargin simulate --json` or
`faultmargin sweep --json` writes (one object per line; drained runs skipped).

    python3 scripts/hold_deficit.py RUNS_L72_c15_sweep.jsonl [LAST_HOLDS]

For each wet run: the largest deficit over its completed holds and over the last LAST_HOLDS
(default 4) completed holds before the failing one, in Pa. A deficit of ~0 means the layer held
that level at uniform pore pressure P^b (the drained state) by the end of the hold.
"""
import json
import sys


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    last = int(sys.argv[2]) if len(sys.argv) > 2 else 4
    print("seed  rate kPa/min  P^b_fail kPa  max deficit Pa (all holds / last %d)" % last)
    with open(sys.argv[1], encoding="utf-8") as f:
        for line in f:
            if not line.strip():
                continue
            run = json.loads(line)
            if run.get("drained"):
                continue
            done = [s for s in run["steps_summary"] if s["complete"]]
            deficits = [s["boundary_pa"] - s["p_mean_eq_pa"] for s in done]
            tail = deficits[-last:]
            print(
                "%4s  %12.0f  %12.1f  %8.1f / %8.1f"
                % (
                    run.get("packing_seed"),
                    run["rate_pa_s"] * 60 / 1e3,
                    run["p_fail_pa"] / 1e3,
                    max(deficits, default=float("nan")),
                    max(tail, default=float("nan")),
                )
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
