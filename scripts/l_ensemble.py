#!/usr/bin/env python3
"""P^b_fail against L over many packings: per file (one length, one rate, one compression), the
mean, standard error and median of the wet runs' ramp-equivalent P^b_fail, of their drained twins'
P_c (the top of the drained staircase's bracket), of the excess P^b_fail - P_c, and how many runs
lie inside eq:pfail's Kbeta 1 ... 0.05 band with P_c anywhere in the bracket. All in kPa.

    python3 scripts/l_ensemble.py RUNS_L72_tau022_c15_200_seeds.jsonl \
        RUNS_L192_tau022_c15_seeds.jsonl RUNS_L384_tau022_c15_seeds.jsonl

Each file: rows of `faultmargin sweep --calibrate-mu --json` (a wet and a drained run per packing).
"""
import json
import statistics as st
import sys


def summary(values):
    n = len(values)
    se = st.stdev(values) / n**0.5 if n > 1 else float("nan")
    sd = st.stdev(values) if n > 1 else float("nan")
    return st.mean(values), se, sd, st.median(values)


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    print("| file | packings | ramp-eq mean ± se (sd), median | drained P_c mean ± se "
          "| excess mean ± se (min – max) | inside the band |")
    print("|---|---|---|---|---|---|")
    for path in sys.argv[1:]:
        with open(path, encoding="utf-8") as f:
            rows = [json.loads(line) for line in f if line.strip()]
        drained = {r["packing_seed"]: r["p_c_drained_range_pa"] for r in rows
                   if r["drained"] and r.get("p_c_drained_range_pa")}
        wet = [r for r in rows if not r["drained"] and r["failed"]
               and r["packing_seed"] in drained]
        if not wet:
            print(f"| {path} | 0 | – | – | – | – |")
            continue
        raw, p_c, excess, inside = [], [], [], 0
        for r in wet:
            lo, hi = drained[r["packing_seed"]]
            g = (r["eq_pfail_kbeta_1_pa"] - r["p_c_pa"]) / 2.0
            p = r["p_fail_ramp_pa"]
            raw.append(p / 1e3)
            p_c.append(hi / 1e3)
            excess.append((p - hi) / 1e3)
            inside += lo + 2.0 * g <= p <= hi + 21.0 * g
        m, se, sd, med = summary(raw)
        pm, pse, _, _ = summary(p_c)
        em, ese, _, _ = summary(excess)
        print(f"| {path} | {len(wet)} | {m:.2f} ± {se:.2f} ({sd:.2f}), {med:.2f} "
              f"| {pm:.2f} ± {pse:.2f} | {em:.2f} ± {ese:.2f} ({min(excess):.2f} – "
              f"{max(excess):.2f}) | {inside} of {len(wet)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
