#!/usr/bin/env python3
"""The slip events of coupled runs, hold by hold, from the time series `faultmargin simulate
--out FILE` writes (CSV: time_s, ..., pressure_step, boundary_pa, thickness_m, mean_pressure_pa,
mid_pressure_pa, slip_m, wall_vx_m_s; slip_m counted from the start of injection).

    python3 scripts/slip_events.py SERIES.csv [SERIES.csv ...] [--min-slip-um 5]

For each hold with more slip than --min-slip-um (µm): its level P^b (kPa; the mean P^b of its
samples on a ramp), the slip during the hold (µm), the dilation Δh of the layer over the hold
(µm, thickness at the hold's end minus at its start), and the lowest ⟨p⟩ − P^b in the hold
(kPa; below zero, the layer's mean pore pressure fell under the boundary's: the dilatant
suction that arrests a slip). The last hold of a failed run is the runaway. Then the count of
such holds before the last one: the arrested slips.
"""
import csv
import sys


def holds(path):
    """(level, [rows]) per hold, in order."""
    out = []
    with open(path, encoding="utf-8") as f:
        for row in csv.DictReader(f):
            level = int(row["pressure_step"])
            if not out or out[-1][0] != level:
                out.append((level, []))
            out[-1][1].append(row)
    return out


def main() -> int:
    args = sys.argv[1:]
    min_slip_um = 5.0
    if "--min-slip-um" in args:
        k = args.index("--min-slip-um")
        min_slip_um = float(args[k + 1])
        del args[k : k + 2]
    if not args:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    for path in args:
        hs = holds(path)
        print(path)
        print("  level  P^b kPa  slip µm   Δh µm  min ⟨p⟩−P^b kPa")
        events = 0
        prev_slip = 0.0
        for n, (level, rows) in enumerate(hs):
            slip_end = float(rows[-1]["slip_m"])
            slip = (slip_end - prev_slip) * 1e6
            # Level 0 (equilibration) counts its own slip; from level 1 on, slip_m restarts at
            # zero at the start of injection.
            prev_slip = 0.0 if level == 0 else slip_end
            if level == 0 or slip <= min_slip_um:
                continue
            pb = sum(float(r["boundary_pa"]) for r in rows) / len(rows) / 1e3
            dh = (float(rows[-1]["thickness_m"]) - float(rows[0]["thickness_m"])) * 1e6
            suction = min(float(r["mean_pressure_pa"]) - float(r["boundary_pa"]) for r in rows)
            last = n == len(hs) - 1
            events += not last
            print(
                "  %5d  %7.2f  %7.1f  %6.1f  %15.2f%s"
                % (level, pb, slip, dh, suction / 1e3, "  (last hold)" if last else "")
            )
        print("  %d holds with more than %.0f µm of slip before the last" % (events, min_slip_um))
    return 0


if __name__ == "__main__":
    sys.exit(main())
