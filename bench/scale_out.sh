#!/bin/sh
# Probes per hour with 2 local workers vs 1 local + 1 remote worker over DDS, and the job
# round trip of the DDS link. Needs root (network namespaces, a veth pair) and the release
# binaries (cargo build --release -p dem-bus -p dem-orchestrator -p dem-bridge).
#
# Two network namespaces joined by a veth pair (10.78.0.1 <-> 10.78.0.2); the orchestrator
# runs in the first, the remote worker in the second. The campaign (1000 disks, one point,
# 16 directions x 12 levels + control = 193 probes, the rose of the small scene) is prepared once; each measured session is a
# resume with `--forget probe_`, so its `seconds` covers the probes only (the identity of a
# campaign does not include its workers, local or remote). The remote worker's cache is
# emptied before each session: the point's checkpoint crosses DDS every time.
#
#   sudo bench/scale_out.sh [REPEATS]      # default 2; prints one JSON line per session
set -eu
REPS=${1:-2}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
B=$ROOT/target/release
DIR=${TMPDIR:-/tmp}/dem_bench_scale_out
rm -rf "$DIR"; mkdir -p "$DIR"
unshare -n sleep 3600 & NSA=$!
unshare -n sleep 3600 & NSB=$!
AGENT=
cleanup() {
    [ -n "$AGENT" ] && kill "$AGENT" 2>/dev/null || true
    kill $NSA $NSB 2>/dev/null || true
}
trap cleanup EXIT
sleep 0.3
ip link add dvbench0 netns $NSA type veth peer name dvbench1 netns $NSB
inns() { ns=$1; shift; nsenter --net=/proc/$ns/ns/net -- "$@"; }
for pair in "$NSA dvbench0 1" "$NSB dvbench1 2"; do
    set -- $pair
    inns $1 ip link set lo up
    inns $1 ip addr add 10.78.0.$3/24 dev $2
    inns $1 ip link set $2 multicast on
    inns $1 ip link set $2 up
    inns $1 ip route add 224.0.0.0/4 dev $2
done
common='
name = "bench_scale"
family = "A4"
output = "out"

[specimen]
particles = 1000
seed = 5

[investigation]
stress_ratios = [1.2]

[probes]
directions = 16
levels = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
'
printf '%s\n[run]\nworkers = 2\noversubscribe = true\nrecord = false\n' "$common" > "$DIR/local2.toml"
printf '%s\n[run]\nworkers = 1\noversubscribe = true\nrecord = false\n\n[[run.remote]]\nname = "wbench"\ndomain_id = 21\n' "$common" > "$DIR/mixed.toml"
export IOX2_LOG_LEVEL=Error
echo "preparing the campaign (2 local workers)..." >&2
inns $NSA "$B/dem-orchestrator" "$DIR/local2.toml" --quiet --no-analysis | tail -1 >&2
session() { # label file
    if [ "$2" = mixed.toml ]; then
        rm -rf "$DIR/cache"
        # nsenter execs the worker, so $! is the worker's pid (a shell function would not be)
        nsenter --net=/proc/$NSB/ns/net -- "$B/dem-bridge" worker --name wbench --domain 21 \
            --threads 1 --cache "$DIR/cache" 2> "$DIR/agent.log" & AGENT=$!
        sleep 1
    fi
    # one engine thread per worker in both set-ups (the remote worker shares these 2 cores)
    out=$(inns $NSA "$B/dem-orchestrator" "$DIR/$2" --quiet --no-analysis --forget probe_ \
        --engine-threads 1 2>/dev/null | tail -1)
    if [ -n "$AGENT" ]; then kill "$AGENT"; wait "$AGENT" 2>/dev/null || true; AGENT=; fi
    done_remote=$(grep -c "Probe)) Ok" "$DIR/out/logs/bench_scale_w1.link.log" 2>/dev/null || true)
    [ -f "$DIR/out/logs/bench_scale_w1.link.log" ] && mv "$DIR/out/logs/bench_scale_w1.link.log" "$DIR/link_$1_$r.log" 2>/dev/null || true
    secs=$(echo "$out" | sed 's/.*"seconds":\([0-9.]*\).*/\1/')
    echo "{\"workers\":\"$1\",\"remote_probes\":${done_remote:-0},\"probes\":193,\"seconds\":$secs,\"probes_per_hour\":$(echo "193*3600/$secs" | bc)}"
}
r=1
while [ $r -le "$REPS" ]; do
    session "2 local" local2.toml
    session "1 local + 1 remote" mixed.toml
    grep -h "Probe)) Ok\|LoadCheckpoint)) Ok" "$DIR"/link_1*_$r.log > "$DIR/link_jobs_$r.txt" || true
    r=$((r + 1))
done
echo "remote worker: jobs by kind and time (link log of the last session):" >&2
awk '{print $5, $(NF-1)}' "$DIR/link_jobs_$REPS.txt" | sort | awk '{n[$1]++; s[$1]+=$2} END {for (k in n) printf "  %s %d jobs, mean %.3f s\n", k, n[k], s[k]/n[k]}' >&2
grep -ah "fetched" "$DIR/agent.log" >&2 || true
# the job round trip over the veth: a ping is a job the worker answers at once
nsenter --net=/proc/$NSB/ns/net -- "$B/dem-bridge" worker --name wping --domain 22 --threads 1 \
    --cache "$DIR/cache_ping" 2>/dev/null & AGENT=$!
inns $NSA "$B/dem-bridge" ping --worker wping --domain 22 --count 500
