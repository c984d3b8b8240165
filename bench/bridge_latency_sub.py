#!/usr/bin/env python3
"""Cyclone DDS subscriber of rt/dem/<run>/cell_state for bench/bridge_latency.sh.

Latency of a sample = time.time_ns() when Cyclone hands it over minus header.stamp_ns, which
dem-sim sets with Header::now (wall clock, CLOCK_REALTIME, same host): sim publish on
iceoryx2 -> bridge poll -> XCDR1 encode -> RustDDS over loopback -> Cyclone -> Python.
Blocks in a WaitSet (no polling delay on this side). Prints {"ready":..} then one JSON summary.
"""
import argparse, json, sys, time
from dataclasses import dataclass

from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, uint32, uint64
import cyclonedds.idl.annotations as annotate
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


def pct(v, p):
    if not v:
        return None
    v = sorted(v)
    return v[min(len(v) - 1, int(round(p / 100 * (len(v) - 1))))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True)
    ap.add_argument("--reliability", choices=["reliable", "best_effort"], default="reliable")
    ap.add_argument("--depth", type=int, default=100)
    ap.add_argument("--idle", type=float, default=3.0, help="stop this long after the last sample")
    ap.add_argument("--timeout", type=float, default=300.0)
    a = ap.parse_args()
    rel = (Policy.Reliability.Reliable(duration(seconds=1)) if a.reliability == "reliable"
           else Policy.Reliability.BestEffort)
    q = Qos(rel, Policy.History.KeepLast(a.depth),
            Policy.DataRepresentation(use_cdrv0_representation=True))
    dp = DomainParticipant(0)
    topic = Topic(dp, f"rt/dem/{a.run}/cell_state", CellState, qos=q)
    reader = DataReader(dp, topic, qos=q)
    print(json.dumps({"ready": a.run}), flush=True)
    lat_us, steps = [], []
    first = last = None
    end = time.monotonic() + a.timeout
    while time.monotonic() < end:
        for s in reader.take_iter(timeout=duration(seconds=a.idle)):
            now = time.time_ns()
            if not isinstance(s, CellState):
                continue
            lat_us.append((now - s.header.stamp_ns) / 1e3)
            steps.append(s.header.step)
            last = time.monotonic()
            if first is None:
                first = last
        if lat_us:
            break
    span = (last - first) if lat_us else 0.0
    print(json.dumps({
        "received": len(lat_us),
        "distinct_steps": len(set(steps)),
        "recv_span_s": round(span, 3),
        "recv_per_s": round((len(lat_us) - 1) / span, 1) if span > 0 else None,
        "lat_us_p50": pct(lat_us, 50), "lat_us_p90": pct(lat_us, 90),
        "lat_us_p99": pct(lat_us, 99), "lat_us_max": max(lat_us) if lat_us else None,
        "lat_us_min": min(lat_us) if lat_us else None,
    }), flush=True)


if __name__ == "__main__":
    sys.exit(main())
