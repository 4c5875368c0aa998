#!/usr/bin/env python3
"""Independent DDS peer (Cyclone DDS, no ROS 2, no ros2-client) for the `--ros-args` interop
test in tests/ros_interop.rs. The node runs with `--ros-args -r __ns:=/rig2 -r
boundary_pressure:=/sensors/p0 -p advisor.horizon_s:=300 --params-file F`. The peer:

  1. finds the node as /rig2/faultmargin in `ros_discovery_info` (rmw_dds_common, Jazzy gids);
  2. publishes FluidPressure on /sensors/p0 stamped zero (a sensor that does not stamp) and
     waits for forecasts on /rig2/forecast with horizon_s = 300 and a /diagnostics WARN that the
     receive time stands in;
  3. calls the parameter services in both service mappings: plain payloads (the default
     middleware's mapping, request id in inline QoS or the sample's own identity) and
     rmw_cyclonedds' (a 16-byte header before the payload): list, get, describe, a set refused
     (read-only, and out of range) and a set accepted, read back;
  4. reads /rosout (transient local) for the node's records under its logger name.

Prints one JSON object with what it saw; exit 0 when every check passed, 1 otherwise (the
failed checks listed in the JSON)."""

import argparse
import json
import sys
import time
import types
from dataclasses import dataclass

from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
import cyclonedds.idl.types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

P = "rcl_interfaces::srv::dds_::"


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
class FailureForecastHead(IdlStruct, typename="faultmargin_msgs::msg::dds_::FailureForecast_"):
    header: Header
    margin_pa: t.float64
    min_margin_pa: t.float64
    horizon_s: t.float64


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


@dataclass
class Log(IdlStruct, typename="rcl_interfaces::msg::dds_::Log_"):
    stamp: Time
    level: t.uint8
    name: str
    msg: str
    file: str
    function: str
    line: t.uint32


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: t.array[t.uint8, 16]


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str
    node_name: str
    reader_gid_seq: t.sequence[Gid]
    writer_gid_seq: t.sequence[Gid]


@dataclass
class ParticipantEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid
    node_entities_info_seq: t.sequence[NodeEntitiesInfo]


@dataclass
class ParameterValue(IdlStruct, typename="rcl_interfaces::msg::dds_::ParameterValue_"):
    type: t.uint8
    bool_value: bool
    integer_value: t.int64
    double_value: t.float64
    string_value: str
    byte_array_value: t.sequence[t.uint8]
    bool_array_value: t.sequence[bool]
    integer_array_value: t.sequence[t.int64]
    double_array_value: t.sequence[t.float64]
    string_array_value: t.sequence[str]


@dataclass
class Parameter(IdlStruct, typename="rcl_interfaces::msg::dds_::Parameter_"):
    name: str
    value: ParameterValue


@dataclass
class SetParametersResult(IdlStruct, typename="rcl_interfaces::msg::dds_::SetParametersResult_"):
    successful: bool
    reason: str


@dataclass
class FloatingPointRange(IdlStruct, typename="rcl_interfaces::msg::dds_::FloatingPointRange_"):
    from_value: t.float64
    to_value: t.float64
    step: t.float64


@dataclass
class IntegerRange(IdlStruct, typename="rcl_interfaces::msg::dds_::IntegerRange_"):
    from_value: t.int64
    to_value: t.int64
    step: t.int64


@dataclass
class ParameterDescriptor(IdlStruct, typename="rcl_interfaces::msg::dds_::ParameterDescriptor_"):
    name: str
    type: t.uint8
    description: str
    additional_constraints: str
    read_only: bool
    dynamic_typing: bool
    floating_point_range: t.sequence[FloatingPointRange]
    integer_range: t.sequence[IntegerRange]


@dataclass
class ListParametersResult(IdlStruct, typename="rcl_interfaces::msg::dds_::ListParametersResult_"):
    names: t.sequence[str]
    prefixes: t.sequence[str]


def service_types(cyclone):
    """The request/response types of the services used, with rmw_cyclonedds' 16-byte header
    (client id, sequence number) before the payload when `cyclone`."""

    def make(name, fields):
        head = [("client_id", t.uint64), ("seq", t.int64)] if cyclone else []
        ann = dict(head + fields)
        cls = types.new_class(
            name, (IdlStruct,), {"typename": P + name + "_"}, lambda ns: ns.update({"__annotations__": ann})
        )
        return cls

    table = {
        "list": (
            make("ListParameters_Request", [("prefixes", t.sequence[str]), ("depth", t.uint64)]),
            make("ListParameters_Response", [("result", ListParametersResult)]),
        ),
        "get": (
            make("GetParameters_Request", [("names", t.sequence[str])]),
            make("GetParameters_Response", [("values", t.sequence[ParameterValue])]),
        ),
        "describe": (
            make("DescribeParameters_Request", [("names", t.sequence[str])]),
            make("DescribeParameters_Response", [("values", t.sequence[ParameterDescriptor])]),
        ),
        "set": (
            make("SetParameters_Request", [("parameter", t.sequence[Parameter])]),
            make("SetParameters_Response", [("results", t.sequence[SetParametersResult])]),
        ),
    }
    return {k: tuple(dataclass(c) for c in v) for k, v in table.items()}


SERVICE = {"list": "list_parameters", "get": "get_parameters", "describe": "describe_parameters", "set": "set_parameters"}


class Client:
    """The parameter services of `node` over their rq/…Request and rr/…Reply topics."""

    def __init__(self, domain, node, cyclone):
        self.dp = DomainParticipant(domain)
        self.cyclone = cyclone
        self.types = service_types(cyclone)
        qos = Qos(
            Policy.Reliability.Reliable(duration(seconds=1)),
            Policy.Durability.Volatile,
            Policy.History.KeepLast(10),
        )
        self.io = {}
        for k, (req, resp) in self.types.items():
            s = SERVICE[k]
            w = DataWriter(self.dp, Topic(self.dp, f"rq{node}/{s}Request", req), qos=qos)
            r = DataReader(self.dp, Topic(self.dp, f"rr{node}/{s}Reply", resp), qos=qos)
            self.io[k] = (w, r)
        self.seq = 0
        self.client_id = 0x0123456789ABCDEF

    def ready(self):
        return all(
            w.get_publication_matched_status().current_count > 0
            and r.get_subscription_matched_status().current_count > 0
            for w, r in self.io.values()
        )

    def call(self, kind, timeout_s=5.0, **fields):
        req_t, _ = self.types[kind]
        w, r = self.io[kind]
        self.seq += 1
        if self.cyclone:
            fields = dict(client_id=self.client_id, seq=self.seq, **fields)
        w.write(req_t(**fields))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for reply in r.take(N=10):
                if not self.cyclone or (reply.client_id == self.client_id and reply.seq == self.seq):
                    return reply
            time.sleep(0.01)
        return None


def double(v):
    return ParameterValue(3, False, 0, v, "", [], [], [], [], [])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--node", default="/rig2/faultmargin")
    ap.add_argument("--input", default="/sensors/p0")
    ap.add_argument("--reference-pa", type=float, default=101325.0)
    ap.add_argument("--graph-only", type=float, metavar="SECONDS",
                    help="only look for the node in ros_discovery_info this long: exit 0 if found, 3 if not")
    args = ap.parse_args()
    seen = {"failed": []}

    def check(name, ok, detail=None):
        seen[name] = detail if detail is not None else bool(ok)
        print(f"{name}: {'ok' if ok else 'FAILED'} {seen[name]}", file=sys.stderr, flush=True)
        if not ok:
            seen["failed"].append(name)

    dp = DomainParticipant(args.domain)
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile, Policy.History.KeepLast(1000))
    latched = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.TransientLocal, Policy.History.KeepLast(1000))
    discovery = DataReader(dp, Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo), qos=latched)
    rosout = DataReader(dp, Topic(dp, "rt/rosout", Log), qos=latched)
    sensor = DataWriter(
        dp,
        Topic(dp, f"rt{args.input}", FluidPressure),
        qos=Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1000)),
    )
    ns, name = args.node.rsplit("/", 1)
    forecast = DataReader(dp, Topic(dp, f"rt{ns}/forecast", FailureForecastHead), qos=reliable)
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=reliable)

    # 1. The node in the graph under its remapped name.
    nodes = set()
    end = time.monotonic() + (args.graph_only or 15)
    while time.monotonic() < end and (ns, name) not in nodes:
        for info in discovery.take(N=100):
            for n in info.node_entities_info_seq:
                nodes.add((n.node_namespace, n.node_name))
        time.sleep(0.05)
    check("graph_node", (ns, name) in nodes, sorted("/".join(n) for n in nodes))
    if args.graph_only:
        return 0 if (ns, name) in nodes else 3

    # 2. Zero-stamped samples on the remapped input: forecasts at the -p horizon, one WARN.
    end = time.monotonic() + 10
    while time.monotonic() < end and sensor.get_publication_matched_status().current_count == 0:
        time.sleep(0.02)
    forecasts, warns, stale, names = [], [], [], set()
    for i in range(80):
        sensor.write(FluidPressure(Header(Time(0, 0), "unstamped"), args.reference_pa + 2.0e4 + 10.0 * i, 0.0))
        time.sleep(0.05)
        forecasts += forecast.take(N=100)
        for d in diagnostics.take(N=100):
            for s in d.status:
                names.add((s.name, s.hardware_id))
                if s.level == 1 and "does not stamp" in s.message:
                    warns.append(s.message)
                if s.level == 3:
                    stale.append(s.message)
    end = time.monotonic() + 5
    while time.monotonic() < end and not forecasts:
        forecasts += forecast.take(N=100)
        time.sleep(0.05)
    check("forecasts", len(forecasts) >= 2, len(forecasts))
    check("horizon_s", bool(forecasts) and all(f.horizon_s == 300.0 for f in forecasts), [f.horizon_s for f in forecasts[:3]])
    check("unstamped_warn", len(warns) == 1 and args.input in warns[0], warns)
    check("no_stale_while_fed", not stale, stale)
    check("diagnostics_identity", names == {("rig2/faultmargin: advisor", "paper_L384@/rig2/faultmargin")}, sorted(names))

    # 3. Parameters, in both service mappings.
    for mapping, cyclone in (("default", False), ("cyclone", True)):
        c = Client(args.domain, args.node, cyclone)
        end = time.monotonic() + 10
        while time.monotonic() < end and not c.ready():
            time.sleep(0.02)
        check(f"{mapping}_matched", c.ready())
        lst = c.call("list", prefixes=[], depth=0)
        names = list(lst.result.names) if lst else []
        check(f"{mapping}_list", "advisor.horizon_s" in names and "timing.staleness_s" in names, len(names))
        got = c.call("get", names=["advisor.horizon_s", "advisor.tolerance_pa", "node.namespace"])
        values = [(v.type, v.double_value, v.string_value) for v in got.values] if got else []
        check(
            f"{mapping}_get",
            values[:1] == [(3, 300.0, "")] and values[1][1] == 25.0 and values[2][2] == "/rig2",
            values,
        )
        desc = c.call("describe", names=["advisor.horizon_s", "timing.staleness_s"])
        d = [(x.read_only, x.description) for x in desc.values] if desc else []
        check(f"{mapping}_describe", len(d) == 2 and d[0][0] and not d[1][0] and "horizon" in d[0][1], d)
        value = 1.75 if cyclone else 1.25
        res = c.call(
            "set",
            parameter=[
                Parameter("advisor.horizon_s", double(10.0)),
                Parameter("timing.staleness_s", double(-1.0)),
                Parameter("timing.staleness_s", double(value)),
            ],
        )
        r = [(x.successful, x.reason) for x in res.results] if res else []
        check(
            f"{mapping}_set",
            len(r) == 3 and not r[0][0] and "read-only" in r[0][1] and not r[1][0] and "timing.staleness_s" in r[1][1] and r[2][0],
            r,
        )
        back = c.call("get", names=["timing.staleness_s"])
        check(f"{mapping}_set_read_back", bool(back) and back.values[0].double_value == value, back and back.values[0].double_value)

    # 4. /rosout: the node's records under its logger name.
    logs = []
    end = time.monotonic() + 5
    while time.monotonic() < end and not any("up on domain" in m.msg for m in logs):
        logs += rosout.take(N=1000)
        time.sleep(0.05)
    mine = [m for m in logs if m.name == "rig2.faultmargin"]
    check("rosout", any("up on domain" in m.msg and m.level == 20 and m.line > 0 and m.file for m in mine), [(m.level, m.name, m.msg[:60]) for m in logs[:5]])
    check("rosout_warn", any(m.level == 30 and "does not stamp" in m.msg for m in mine))
    check("rosout_param_set", any("parameter set: timing.staleness_s" in m.msg for m in mine))

    print(json.dumps(seen, default=str))
    return 0 if not seen["failed"] else 1


if __name__ == "__main__":
    sys.exit(main())
