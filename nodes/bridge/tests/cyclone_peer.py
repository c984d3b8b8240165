#!/usr/bin/env python3
"""A foreign DDS peer of dem-bridge (Eclipse Cyclone DDS, `pip install cyclonedds`).

The IDL of the dem_msgs types is written out here by hand, as a ROS 2 peer would generate it
from the .msg files: typename `dem_msgs::msg::dds_::<Type>_`, final extensibility, XCDR1.

Modes (one JSON object per line on stdout; `{"ready": ...}` once the entities exist):
  read --topic T --type CellState|Event|ParticleSnapshot --count N --timeout S
  lifecycle --run R --node NAME --command TRANSITION:AT_STEP:SEQ [...] --timeout S
      publishes each command and waits for the servo's answer (Event code 16/17 naming SEQ)
      on rt/dem/R/events
  graph --namespace /dem/R --node dem_bridge --timeout S
      reads ros_discovery_info (rmw_dds_common, as `ros2 node list` does) until that node shows
  bad --run R --variant values|short|long [--timeout S]
      publishes malformed or out-of-range LifecycleCommands on rt/dem/R/servo_lifecycle
"""

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, sequence, uint8, uint32, uint64
import cyclonedds.idl.annotations as annotate
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
@annotate.final
class Header(IdlStruct, typename="dem_msgs::msg::dds_::Header_"):
    stamp_ns: uint64
    step: uint64
    time: float64


@dataclass
@annotate.final
class CellState(IdlStruct, typename="dem_msgs::msg::dds_::CellState_"):
    header: Header
    cell_matrix: array[float64, 4]
    stress: array[float64, 3]
    strain: array[float64, 3]
    log_strain: array[float64, 3]
    velocity_gradient: array[float64, 4]
    max_unbalanced_force: float64
    max_unbalanced_torque: float64
    kinetic_energy: float64
    elastic_energy: float64
    coordination: float64
    coordination_non_rattlers: float64
    solid_fraction: float64
    particles: uint32
    contacts: uint32


@dataclass
@annotate.final
class Event(IdlStruct, typename="dem_msgs::msg::dds_::Event_"):
    header: Header
    severity: uint8
    code: uint32
    text: str


@dataclass
@annotate.final
class LifecycleCommand(IdlStruct, typename="dem_msgs::msg::dds_::LifecycleCommand_"):
    header: Header
    node_name: str
    transition: uint8
    at_step: uint64
    sequence: uint64


@dataclass
@annotate.final
class SetpointCommand(IdlStruct, typename="dem_msgs::msg::dds_::SetpointCommand_"):
    header: Header
    targets: array[float64, 3]
    at_step: uint64
    sequence: uint64
    modes: array[uint8, 3]


@dataclass
@annotate.final
class ParticleRecord(IdlStruct, typename="dem_msgs::msg::dds_::ParticleRecord_"):
    x: float64
    y: float64
    vx: float64
    vy: float64
    omega: float64
    radius: float64
    mass: float64
    fx: float64
    fy: float64
    torque: float64


@dataclass
@annotate.final
class ParticleSnapshot(IdlStruct, typename="dem_msgs::msg::dds_::ParticleSnapshot_"):
    header: Header
    cell_matrix: array[float64, 4]
    particles: sequence[ParticleRecord]


# The same type name with a field missing / a field too many: a peer with another definition.
@dataclass
@annotate.final
class ShortLifecycleCommand(IdlStruct, typename="dem_msgs::msg::dds_::LifecycleCommand_"):
    header: Header
    node_name: str
    transition: uint8
    at_step: uint64


@dataclass
@annotate.final
class LongLifecycleCommand(IdlStruct, typename="dem_msgs::msg::dds_::LifecycleCommand_"):
    header: Header
    node_name: str
    transition: uint8
    at_step: uint64
    sequence: uint64
    extra: uint64


# rmw_dds_common (Jazzy): what ROS 2 graph tools read on `ros_discovery_info`.
@dataclass
@annotate.final
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: array[uint8, 16]


@dataclass
@annotate.final
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str
    node_name: str
    reader_gid_seq: sequence[Gid]
    writer_gid_seq: sequence[Gid]


@dataclass
@annotate.final
class ParticipantEntitiesInfo(
    IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"
):
    gid: Gid
    node_entities_info_seq: sequence[NodeEntitiesInfo]


TYPES = {
    "CellState": CellState,
    "Event": Event,
    "LifecycleCommand": LifecycleCommand,
    "ParticleSnapshot": ParticleSnapshot,
}


def qos(depth=50):
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def emit(obj):
    print(json.dumps(obj), flush=True)


def plain(sample):
    if isinstance(sample, Header):
        return {"stamp_ns": sample.stamp_ns, "step": sample.step, "time": sample.time}
    out = {}
    for name in sample.__dataclass_fields__:
        v = getattr(sample, name)
        if isinstance(v, Header):
            v = plain(v)
        elif isinstance(v, (list, tuple)):
            v = [plain(x) if hasattr(x, "__dataclass_fields__") else x for x in v]
        out[name] = v
    return out


def wait_matched(writer, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if writer.get_matched_subscriptions():
            return True
        time.sleep(0.02)
    return False


def now_ns():
    return time.time_ns()


def mode_read(args):
    dp = DomainParticipant(0)
    topic = Topic(dp, args.topic, TYPES[args.type], qos=qos())
    reader = DataReader(dp, topic, qos=qos())
    emit({"ready": args.topic})
    got = 0
    end = time.monotonic() + args.timeout
    while got < args.count and time.monotonic() < end:
        for s in reader.take(N=100):
            if not isinstance(s, TYPES[args.type]):
                continue
            got += 1
            emit({"sample": plain(s), "t": time.monotonic()})
        time.sleep(0.002)
    emit({"done": got})
    return 0 if got >= args.count else 1


def mode_graph(args):
    dp = DomainParticipant(0)
    q = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    topic = Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo, qos=q)
    reader = DataReader(dp, topic, qos=q)
    emit({"ready": "graph"})
    end = time.monotonic() + args.timeout
    while time.monotonic() < end:
        for s in reader.take(N=100):
            if not isinstance(s, ParticipantEntitiesInfo):
                continue
            for n in s.node_entities_info_seq:
                emit({"node": n.node_namespace + "/" + n.node_name,
                      "readers": len(n.reader_gid_seq), "writers": len(n.writer_gid_seq)})
                if n.node_namespace == args.namespace and n.node_name == args.node:
                    return 0
        time.sleep(0.01)
    emit({"error": f"no node {args.namespace}/{args.node} on ros_discovery_info"})
    return 1


def mode_lifecycle(args):
    dp = DomainParticipant(0)
    cmd_topic = Topic(dp, f"rt/dem/{args.run}/servo_lifecycle", LifecycleCommand, qos=qos())
    ev_topic = Topic(dp, f"rt/dem/{args.run}/events", Event, qos=qos())
    writer = DataWriter(dp, cmd_topic, qos=qos())
    reader = DataReader(dp, ev_topic, qos=qos())
    emit({"ready": "lifecycle"})
    if not wait_matched(writer, args.timeout):
        emit({"error": "the bridge's reader of servo_lifecycle was not discovered"})
        return 2
    end = time.monotonic() + args.timeout
    for spec in args.command:
        transition, at_step, seq = (int(x) for x in spec.split(":"))
        cmd = LifecycleCommand(
            header=Header(stamp_ns=now_ns(), step=0, time=0.0),
            node_name=args.node,
            transition=transition,
            at_step=at_step,
            sequence=seq,
        )
        writer.write(cmd)
        emit({"sent": plain(cmd)})
        answered = False
        while not answered and time.monotonic() < end:
            for e in reader.take(N=100):
                if not isinstance(e, Event):
                    continue
                emit({"event": plain(e)})
                if e.code in (16, 17) and f"lifecycle command {seq} " in e.text:
                    answered = True
            time.sleep(0.005)
        if not answered:
            emit({"error": f"no answer to lifecycle command {seq}"})
            return 1
    return 0


def mode_setpoint(args):
    """Publishes one SetpointCommand (modes and targets as "m:v,m:v,m:v", m 0 = rate, 1 = stress)
    on rt/dem/R/setpoint and waits for the simulator's answer (Event code 18 or 19)."""
    dp = DomainParticipant(0)
    cmd_topic = Topic(dp, f"rt/dem/{args.run}/setpoint", SetpointCommand, qos=qos())
    ev_topic = Topic(dp, f"rt/dem/{args.run}/events", Event, qos=qos())
    writer = DataWriter(dp, cmd_topic, qos=qos())
    reader = DataReader(dp, ev_topic, qos=qos())
    emit({"ready": "setpoint"})
    if not wait_matched(writer, args.timeout):
        emit({"error": "the bridge's reader of setpoint was not discovered"})
        return 2
    pairs = [x.split(":") for x in args.targets.split(",")]
    cmd = SetpointCommand(
        header=Header(stamp_ns=now_ns(), step=0, time=0.0),
        targets=[float(v) for _, v in pairs],
        at_step=args.at_step,
        sequence=args.sequence,
        modes=[int(m) for m, _ in pairs],
    )
    writer.write(cmd)
    emit({"sent": plain(cmd)})
    end = time.monotonic() + args.timeout
    while time.monotonic() < end:
        for e in reader.take(N=100):
            if not isinstance(e, Event):
                continue
            emit({"event": plain(e)})
            if e.code in (18, 19) and f"setpoint {args.sequence} " in e.text:
                return 0
        time.sleep(0.005)
    emit({"error": f"no answer to setpoint {args.sequence}"})
    return 1


def mode_bad(args):
    dp = DomainParticipant(0)
    ty = {"values": LifecycleCommand, "short": ShortLifecycleCommand, "long": LongLifecycleCommand}[
        args.variant
    ]
    topic = Topic(dp, f"rt/dem/{args.run}/servo_lifecycle", ty, qos=qos())
    writer = DataWriter(dp, topic, qos=qos())
    emit({"ready": args.variant})
    if not wait_matched(writer, args.timeout):
        emit({"error": "the bridge's reader of servo_lifecycle was not discovered"})
        return 2
    h = Header(stamp_ns=now_ns(), step=0, time=0.0)
    if args.variant == "values":
        samples = [
            # NaN time
            LifecycleCommand(Header(now_ns(), 0, math.nan), "servo", 1, 100, 1),
            # unknown transition code
            LifecycleCommand(h, "servo", 9, 100, 2),
            # empty node name
            LifecycleCommand(h, "", 1, 100, 3),
            # node name longer than 64 bytes
            LifecycleCommand(h, "s" * 65, 1, 100, 4),
        ]
    elif args.variant == "short":
        samples = [ShortLifecycleCommand(h, "servo", 1, 100)]
    else:
        samples = [LongLifecycleCommand(h, "servo", 1, 100, 5, 77)]
    for s in samples:
        writer.write(s)
        emit({"sent": args.variant})
    # let the reliable writer deliver before the participant goes away
    time.sleep(0.5)
    return 0


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="mode", required=True)
    r = sub.add_parser("read")
    r.add_argument("--topic", required=True)
    r.add_argument("--type", required=True, choices=sorted(TYPES))
    r.add_argument("--count", type=int, default=5)
    r.add_argument("--timeout", type=float, default=20)
    lc = sub.add_parser("lifecycle")
    lc.add_argument("--run", required=True)
    lc.add_argument("--node", required=True)
    lc.add_argument("--command", action="append", required=True)
    lc.add_argument("--timeout", type=float, default=20)
    sp = sub.add_parser("setpoint")
    sp.add_argument("--run", required=True)
    sp.add_argument("--targets", required=True)
    sp.add_argument("--at-step", type=int, default=0)
    sp.add_argument("--sequence", type=int, required=True)
    sp.add_argument("--timeout", type=float, default=20)
    g = sub.add_parser("graph")
    g.add_argument("--namespace", required=True)
    g.add_argument("--node", required=True)
    g.add_argument("--timeout", type=float, default=20)
    b = sub.add_parser("bad")
    b.add_argument("--run", required=True)
    b.add_argument("--variant", required=True, choices=["values", "short", "long"])
    b.add_argument("--timeout", type=float, default=20)
    args = p.parse_args()
    modes = {
        "read": mode_read,
        "lifecycle": mode_lifecycle,
        "setpoint": mode_setpoint,
        "graph": mode_graph,
        "bad": mode_bad,
    }
    return modes[args.mode](args)


if __name__ == "__main__":
    sys.exit(main())
