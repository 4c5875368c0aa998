#!/usr/bin/env python3
"""Each wet coupled run against eq:pfail's Kbeta 0.05-1 band, on two measures of its packing's P_c:
the drained staircase's bracket (P_c in (L - dP, L]) and a drained ramp's P^b at failure.

    python3 scripts/pfail_band.py WET.jsonl RAMP.jsonl

WET.jsonl: rows of `faultmargin sweep --json --calibrate-mu` or `simulate --json` (one object per
line; its drained staircase runs give the bracket). RAMP.jsonl: rows of
`faultmargin simulate --drained --set injection.protocol=ramp --json`, one per packing seed.

The band of a run is P_c plus eq:pfail's lag at the run's own rate and diffusivity, read from
the run's JSON (eq_pfail_kbeta_1_pa - p_c_pa for Kbeta = 1, eq_pfail_kbeta_0_05_pa - p_c_pa for
0.05): against the bracket, [lo + lag(1), hi + lag(0.05)]; against the ramp's P_c, [P_c +
lag(1), P_c + lag(0.05)]. The run's value is its ramp equivalent p_fail_ramp_pa. All in kPa.
"""
import json
import sys


def rows(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def judge(value, lo, hi):
    if value < lo:
        return "no, %+.2f" % (value - lo)
    if value > hi:
        return "no, %+.2f" % (value - hi)
    return "yes"


def main() -> int:
    if len(sys.argv) < 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    wet_all = rows(sys.argv[1])
    bracket = {
        r["packing_seed"]: r["p_c_drained_range_pa"]
        for r in wet_all
        if r.get("drained") and r.get("p_c_drained_range_pa")
    }
    ramp = {
        r["packing_seed"]: r["p_fail_pa"]
        for r in rows(sys.argv[2])
        if r.get("drained") and r.get("failed") and r.get("protocol") == "ramp"
    }
    # Wet runs proper: not drained, not a drained continuation, failed.
    wet = [
        r
        for r in wet_all
        if not r.get("drained") and r.get("drained_from_pa") is None and r.get("failed")
    ]
    print(
        "| seed | rate kPa/min | ramp-eq kPa | staircase P_c | band | inside "
        "| ramp P_c | band | inside |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    inside = {"staircase": 0, "ramp": 0}
    for r in sorted(wet, key=lambda r: (r["packing_seed"], r["rate_pa_s"])):
        seed = r["packing_seed"]
        lag_1 = r["eq_pfail_kbeta_1_pa"] - r["p_c_pa"]
        lag_005 = r["eq_pfail_kbeta_0_05_pa"] - r["p_c_pa"]
        v = r["p_fail_ramp_pa"] / 1e3
        cells = ["%s" % seed, "%.0f" % (r["rate_pa_s"] * 60 / 1e3), "%.2f" % v]
        if seed in bracket:
            lo, hi = bracket[seed]
            b = ((lo + lag_1) / 1e3, (hi + lag_005) / 1e3)
            j = judge(v, *b)
            inside["staircase"] += j == "yes"
            cells += ["(%.0f, %.0f]" % (lo / 1e3, hi / 1e3), "%.2f – %.2f" % b, j]
        else:
            cells += ["–", "–", "–"]
        if seed in ramp:
            pc = ramp[seed]
            b = ((pc + lag_1) / 1e3, (pc + lag_005) / 1e3)
            j = judge(v, *b)
            inside["ramp"] += j == "yes"
            cells += ["%.2f" % (pc / 1e3), "%.2f – %.2f" % b, j]
        else:
            cells += ["–", "–", "–"]
        print("| " + " | ".join(cells) + " |")
    print(
        "\ninside the band: %d of %d against the staircase P_c, %d of %d against the ramp P_c"
        % (inside["staircase"], len(wet), inside["ramp"], len(wet))
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
