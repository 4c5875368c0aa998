#!/usr/bin/env python3
"""Independent DDS peer for tests/node_hostile.rs: a Cyclone DDS participant (no ROS 2, no
ros2-client) that plays a timed script of sensor_msgs/msg/FluidPressure samples at
`faultmargin node` and records, with its own monotonic receive time, everything the node
publishes (schedule, forecast, /diagnostics).

The plan (JSON from the Rust test): {"namespace", "samples": [[at_s, sec, nanosec, bits], ...],
"listen_s"}: each sample is sent `at_s` seconds after the node's endpoints matched (its stamp and
the bits of its f64 pressure as given, so zero, saturated and non-normalised stamps go out as
they are); the peer then listens `listen_s` more seconds. Out (JSON): the receive times, in
seconds since the first sample was sent, of every schedule, forecast and status, with the fields
the test checks. Exit 0 once the script ran, 1 if the node never matched (the reason on stderr
and in the JSON); judging what was received is the test's."""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ros_peer import FluidPressure, Header, Peer, Time, f64  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--plan", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    with open(args.plan) as fh:
        plan = json.load(fh)
    peer = Peer(args.domain, plan["namespace"])
    failures = []
    if not peer.wait(peer.matched, 20.0):
        failures.append("the node's endpoints did not match the peer's within 20 s")
    time.sleep(0.3)
    peer.poll()
    # What arrived before the script (the node's periodic status) is not timed.
    peer.schedules, peer.forecasts, peer.diags = [], [], []
    received = {"schedules": [], "forecasts": [], "diagnostics": []}
    start = time.monotonic()

    def poll():
        now = time.monotonic() - start
        for s in peer.schedule.take(N=1000):
            received["schedules"].append({
                "t": now, "action": s.action, "frame_id": s.header.frame_id,
                "sec": s.header.stamp.sec, "nanosec": s.header.stamp.nanosec,
                "pressures": list(s.step_pressures_pa),
            })
        for f in peer.forecast.take(N=1000):
            received["forecasts"].append({
                "t": now, "sec": f.header.stamp.sec, "nanosec": f.header.stamp.nanosec,
                "model": f.model, "margin_pa": f.margin_pa, "compute_time_s": f.compute_time_s,
            })
        for d in peer.diagnostics.take(N=1000):
            for s in d.status:
                received["diagnostics"].append({
                    "t": now, "level": s.level, "message": s.message,
                    "values": {kv.key: kv.value for kv in s.values},
                })

    sent = []
    for at_s, sec, nanosec, bits in plan["samples"]:
        while time.monotonic() - start < at_s:
            poll()
            time.sleep(min(0.002, max(0.0, at_s - (time.monotonic() - start))))
        peer.writer.write(FluidPressure(Header(Time(sec, nanosec), "peer_sensor"), f64(bits), 0.0))
        sent.append(time.monotonic() - start)
    end = time.monotonic() + plan["listen_s"]
    while time.monotonic() < end:
        poll()
        time.sleep(0.002)
    poll()
    out = {"failures": failures, "sent": sent, **received}
    with open(args.out, "w") as fh:
        json.dump(out, fh)
    for f in failures:
        print("hostile_peer: FAIL:", f, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
