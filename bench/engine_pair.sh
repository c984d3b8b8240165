#!/bin/sh
# What two cores of this machine give to the engine's own work when nothing is shared: one
# single-thread dem-bench alone, then two of them at the same time (separate processes, no
# communication at all: a trivially parallel run of the engine's instruction mix). The
# combined speed-up, (rate_a + rate_b) / rate_alone, is the ceiling for both a 2-thread engine
# and two campaign workers on this machine; compare it with the trivially parallel sqrt loop
# of `dem-bench --calibrate-parallel`, which uses no memory.
#
# Caveat: the two processes' timed loops start and end at slightly different times, and the
# rates are added as if they overlapped fully, which flatters the pair. `dem-bench --threads 2
# --independent-blocks 100` measures the same ceiling inside one process, in synchronised
# blocks, with the threads taking turns at the 1-thread reference.
#
#   bench/engine_pair.sh DATA [STEPS] [ROUNDS]
#
# Prints one line per round: alone rate, the pair's two rates, combined speed-up.
set -eu
DATA=$1
STEPS=${2:-2000}
ROUNDS=${3:-5}
B=$(cd "$(dirname "$0")/.." && pwd)/target/release/dem-bench
TMP=${TMPDIR:-/tmp}/dem_engine_pair
mkdir -p "$TMP"
rate() { tail -1 "$1" | sed 's/.*"particle_steps_per_s":\([0-9.e+]*\).*/\1/'; }
for r in $(seq 1 "$ROUNDS"); do
    "$B" --data "$DATA" --steps "$STEPS" --threads 1 > "$TMP/alone" 2>/dev/null
    "$B" --data "$DATA" --steps "$STEPS" --threads 1 > "$TMP/a" 2>/dev/null &
    pa=$!
    "$B" --data "$DATA" --steps "$STEPS" --threads 1 > "$TMP/b" 2>/dev/null &
    pb=$!
    wait $pa $pb
    one=$(rate "$TMP/alone"); a=$(rate "$TMP/a"); b=$(rate "$TMP/b")
    echo "round $r alone $one pair $a $b speedup $(awk -v a="$a" -v b="$b" -v o="$one" 'BEGIN { printf "%.3f", (a + b) / o }')"
done
