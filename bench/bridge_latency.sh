#!/bin/sh
# Latency and throughput of dem-bridge for cell_state at the default rate (dem-sim publishes
# one CellState per control period; no rate_hz in the bridge config, so every message read is
# sent). Needs root (a network namespace) and python3 with cyclonedds; release binaries
# dem-sim, dem-servo, dem-bridge in target/release.
#
# Per session: a network namespace with only `lo` (multicast routed on it); dem-servo and
# dem-sim outside (iceoryx2 shared memory is common to both namespaces), dem-bridge and the
# Cyclone subscriber (bench/bridge_latency_sub.py) inside. The lock-step demo's scene:
# checkpoint nodes/sim/tests/fixtures/a4_400.lab.json, the PI servo of
# nodes/bridge/lockstep_bridge_demo.toml, PERIODS control periods.
# Latency = Python receive wall clock - header.stamp_ns (Header::now, wall clock, same host).
#
#   sudo bench/bridge_latency.sh [REPEATS] [PERIODS]    # defaults 3, 3000
# prints one JSON line per session (QoS reliable and best_effort, interleaved)
set -eu
REPS=${1:-3}
PERIODS=${2:-3000}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
B=$ROOT/target/release
FIX=$ROOT/nodes/sim/tests/fixtures/a4_400.lab.json
DIR=${TMPDIR:-/tmp}/dem_bench_bridge_latency_$$
mkdir -p "$DIR"
export IOX2_LOG_LEVEL=Error
CYC='<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo" multicast="true"/></Interfaces><AllowMulticast>true</AllowMulticast></General></Domain></CycloneDDS>'
unshare -n sleep 3600 & NS=$!
SERVO= BRIDGE= SUB=
cleanup() {
    for p in $SUB $BRIDGE $SERVO $NS; do kill "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
sleep 0.3
# nsenter and env exec, so `$!` of a backgrounded `nsenter ...` is the program's pid (a shell
# function in the background would be a subshell, and killing it would orphan the bridge)
echo "$CYC" > "$DIR/cyclone.xml"
NSE="nsenter --net=/proc/$NS/ns/net -- env CYCLONEDDS_URI=file://$DIR/cyclone.xml"
inns() { $NSE "$@"; }
inns ip link set lo up
inns ip link set lo multicast on
inns ip route add 224.0.0.0/4 dev lo
session() { # reliability rep
    run=brlat_$$_$1_$2
    cfg=$DIR/$run.toml
    printf 'run = "%s"\n\n[[topic]]\nname = "cell_state"\ndirection = "to_ros"\nreliability = "%s"\ndepth = 100\n' \
        "$run" "$1" > "$cfg"
    "$B/dem-servo" --run "$run" --law pi --modulus 5000 --relax-time 0.2 --max-rate 0.005 \
        2> "$DIR/$run.servo.log" & SERVO=$!
    $NSE python3 "$ROOT/bench/bridge_latency_sub.py" --run "$run" --reliability "$1" --idle 3 \
        > "$DIR/$run.sub.json" 2> "$DIR/$run.sub.log" & SUB=$!
    i=0; until grep -q ready "$DIR/$run.sub.json" 2>/dev/null; do sleep 0.1; i=$((i+1)); [ $i -lt 100 ]; done
    $NSE "$B/dem-bridge" run --config "$cfg" --run "$run" 2> "$DIR/$run.bridge.log" & BRIDGE=$!
    sleep 2   # DDS discovery (bridge writer <-> Cyclone reader) before the first period
    t0=$(date +%s.%N)
    "$B/dem-sim" --run "$run" --checkpoint "$FIX" --periods "$PERIODS" --max-pause-s 60 \
        > "$DIR/$run.sim.log" 2>&1
    t1=$(date +%s.%N)
    wait $SUB || true; SUB=
    kill -TERM $BRIDGE; wait $BRIDGE 2>/dev/null || true; BRIDGE=
    kill $SERVO 2>/dev/null || true; wait $SERVO 2>/dev/null || true; SERVO=
    summary=$(tail -1 "$DIR/$run.sub.json")
    bstats=$(grep "cell_state.*forwarded" "$DIR/$run.bridge.log" | tail -1 | tr -d '"\\' )
    python3 - "$1" "$2" "$PERIODS" "$t0" "$t1" "$summary" "$bstats" <<'PY'
import json, sys
rel, rep, periods, t0, t1, summary, bstats = sys.argv[1:]
s = json.loads(summary); wall = float(t1) - float(t0); periods = int(periods)
out = {"qos": rel, "rep": int(rep), "published": periods, "sim_wall_s": round(wall, 3),
       "published_per_s": round(periods / wall, 1)}
out.update(s)
out["delivered_fraction"] = round(s["received"] / periods, 4)
out["bridge_counters"] = bstats
print(json.dumps(out), flush=True)
PY
}
r=1
while [ "$r" -le "$REPS" ]; do
    session reliable $r
    session best_effort $r
    r=$((r+1))
done
rm -rf "$DIR"
