#!/usr/bin/env python3
"""Independent DDS peer for tests/ros_interop.rs: a Cyclone DDS participant (no ROS 2, no
ros2-client) that drives `faultmargin node`.

Phases:
  1. wait until the node's subscription and publishers match ours;
  2. publish the good measured series (sensor_msgs/msg/FluidPressure) at its rate, then a burst
     unpaced, receiving PressureSchedule / FailureForecast / DiagnosticArray all along;
  3. wait for the decisions of phase 2 (as many forecasts as the test expects);
  4. publish the bad samples (NaN, out of order, duplicate, negative, jump) and wait until
     /diagnostics names each rejection kind in a WARN;
  5. go silent and wait for a STALE status and a "hold" schedule.

It checks what it can on its own (message types decode, threshold, levels, reasons) and dumps
everything it received to --out as JSON: each schedule and forecast as its re-serialized CDR
(hex, with the 4-byte encapsulation header) so the Rust test can compare it byte for byte with
the same scene computed offline. Exit 0 when every phase passed, 1 otherwise (the reason on
stderr and in the JSON)."""

import argparse
import json
import struct
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
import cyclonedds.idl.types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class FluidPressure(IdlStruct, typename="sensor_msgs::msg::dds_::FluidPressure_"):
    header: Header
    fluid_pressure: t.float64
    variance: t.float64


@dataclass
class PressureSchedule(IdlStruct, typename="faultmargin_msgs::msg::dds_::PressureSchedule_"):
    header: Header
    start_time: Time
    action: str
    step_times_s: t.sequence[t.float64]
    step_pressures_pa: t.sequence[t.float64]
    equivalent_rate_pa_s: t.float64
    max_pressure_pa: t.float64
    max_rate_pa_s: t.float64
    min_margin_pa: t.float64


@dataclass
class FailureForecast(IdlStruct, typename="faultmargin_msgs::msg::dds_::FailureForecast_"):
    header: Header
    margin_pa: t.float64
    min_margin_pa: t.float64
    horizon_s: t.float64
    fails_within_horizon: bool
    t_fail_s: t.float64
    p_fail_pa: t.float64
    shut_in_fails: bool
    shut_in_t_fail_s: t.float64
    shut_in_min_margin_pa: t.float64
    fraction_above_threshold: t.float64
    threshold_pa: t.float64
    model: str
    error_bound_pa: t.float64
    compute_time_s: t.float64


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.uint8
    name: str
    message: str
    hardware_id: str
    values: t.sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: t.sequence[DiagnosticStatus]


WARN, STALE = 1, 3


def f64(bits):
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


class Peer:
    def __init__(self, domain, ns):
        self.dp = DomainParticipant(domain)
        sensor = Qos(
            Policy.Reliability.BestEffort,
            Policy.Durability.Volatile,
            Policy.History.KeepLast(1000),
        )
        latched = Qos(
            Policy.Reliability.Reliable(duration(seconds=1)),
            Policy.Durability.TransientLocal,
            Policy.History.KeepLast(100),
        )
        reliable = Qos(
            Policy.Reliability.Reliable(duration(seconds=1)),
            Policy.Durability.Volatile,
            Policy.History.KeepLast(10000),
        )
        self.writer = DataWriter(self.dp, Topic(self.dp, f"rt{ns}/boundary_pressure", FluidPressure), qos=sensor)
        self.schedule = DataReader(self.dp, Topic(self.dp, f"rt{ns}/schedule", PressureSchedule), qos=latched)
        self.forecast = DataReader(self.dp, Topic(self.dp, f"rt{ns}/forecast", FailureForecast), qos=reliable)
        self.diagnostics = DataReader(self.dp, Topic(self.dp, "rt/diagnostics", DiagnosticArray), qos=reliable)
        self.schedules, self.forecasts, self.diags = [], [], []

    def matched(self):
        return (
            self.writer.get_publication_matched_status().current_count > 0
            and self.schedule.get_subscription_matched_status().current_count > 0
            and self.forecast.get_subscription_matched_status().current_count > 0
            and self.diagnostics.get_subscription_matched_status().current_count > 0
        )

    def poll(self):
        for s in self.schedule.take(N=1000):
            self.schedules.append(s)
        for f in self.forecast.take(N=1000):
            self.forecasts.append(f)
        for d in self.diagnostics.take(N=1000):
            self.diags.append(d)

    def wait(self, cond, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if cond():
                return True
            time.sleep(0.01)
        self.poll()
        return cond()

    def publish(self, sec, nanosec, bits):
        self.writer.write(
            FluidPressure(Header(Time(sec, nanosec), "peer_sensor"), f64(bits), 0.0)
        )


def statuses(diags):
    for d in diags:
        for s in d.status:
            yield s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--plan", required=True, help="JSON written by the Rust test")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    with open(args.plan) as fh:
        plan = json.load(fh)
    peer = Peer(args.domain, plan["namespace"])
    failures = []
    phases = {}

    t0 = time.monotonic()
    if not peer.wait(peer.matched, 20.0):
        failures.append("the node's endpoints did not match the peer's within 20 s")
    phases["matched_s"] = time.monotonic() - t0
    time.sleep(0.3)

    # Phase 2: the good series, paced.
    period = 1.0 / plan["rate_hz"]
    start = time.monotonic()
    for i, (sec, nanosec, bits) in enumerate(plan["good"]):
        due = start + i * period
        while time.monotonic() < due:
            peer.poll()
            time.sleep(min(0.002, max(0.0, due - time.monotonic())))
        peer.publish(sec, nanosec, bits)
    # The burst: unpaced.
    for sec, nanosec, bits in plan["burst"]:
        peer.publish(sec, nanosec, bits)
    phases["good_sent_s"] = time.monotonic() - t0

    # Phase 3: every decision arrives (reliable), and the latched schedule too.
    want = plan["expected_decisions"]
    if not peer.wait(lambda: len(peer.forecasts) >= want and len(peer.schedules) >= want, 10.0):
        failures.append(
            f"expected {want} decisions, got {len(peer.forecasts)} forecasts and "
            f"{len(peer.schedules)} schedules"
        )
    for f in peer.forecasts:
        if f.threshold_pa != plan["threshold_pa"]:
            failures.append(f"forecast threshold_pa {f.threshold_pa} != {plan['threshold_pa']}")
            break

    # Phase 4: bad samples, each must be named in a WARN.
    n_diag_before = len(peer.diags)
    for sec, nanosec, bits in plan["bad"]:
        peer.publish(sec, nanosec, bits)
        peer.wait(lambda: False, 0.15)

    def warned(kind):
        return any(
            s.level == WARN and kind in s.message for s in statuses(peer.diags[n_diag_before:])
        )

    kinds = plan["bad_kinds"]
    if not peer.wait(lambda: all(warned(k) for k in kinds), 5.0):
        failures.append(
            "missing WARN for "
            + ", ".join(k for k in kinds if not warned(k))
            + "; saw: "
            + "; ".join(f"{s.level}:{s.message}" for s in statuses(peer.diags[n_diag_before:]))
        )
    phases["warned_s"] = time.monotonic() - t0

    # Phase 5: silence → STALE and a hold.
    silent_at = time.monotonic()
    n_sched_before = len(peer.schedules)
    n_diag_before = len(peer.diags)

    def stale():
        return any(s.level == STALE for s in statuses(peer.diags[n_diag_before:])) and any(
            s.action == "hold" for s in peer.schedules[n_sched_before:]
        )

    if not peer.wait(stale, plan["staleness_s"] + 5.0):
        failures.append("no STALE status and hold schedule after the input went silent")
    phases["stale_after_silence_s"] = time.monotonic() - silent_at

    out = {
        "failures": failures,
        "phases": phases,
        "schedules": [s.serialize().hex() for s in peer.schedules],
        "forecasts": [f.serialize().hex() for f in peer.forecasts],
        "diagnostics": [
            {"level": s.level, "name": s.name, "message": s.message,
             "values": {kv.key: kv.value for kv in s.values}}
            for s in statuses(peer.diags)
        ],
    }
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    if failures:
        for f in failures:
            print("ros_peer: FAIL:", f, file=sys.stderr)
        return 1
    print("ros_peer: all phases passed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
