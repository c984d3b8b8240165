#!/bin/bash
# Instructions executed per time step, counted by valgrind's callgrind: a figure that does not
# depend on how busy the machine is (unlike the wall time), for comparing builds and codes.
#
# usage: bench/instructions.sh STEPS_A STEPS_B COMMAND_PREFIX...
#   runs `COMMAND_PREFIX... N` for N = STEPS_A and STEPS_B (the prefix must end with the
#   argument that takes the step count) and prints one JSON line with the instructions per
#   step: (Ir(STEPS_B) - Ir(STEPS_A)) / (STEPS_B - STEPS_A), which leaves out start-up and
#   file reading. valgrind runs no AVX-512 and hides it from the program, so dem-bench counts
#   its AVX2 loops here even on a CPU where it would run the AVX-512VL ones.
# examples (D=../shared/bench):
#   bench/instructions.sh 200 400 target/release/dem-bench --data $D/dense5600.data --run-steps 20 --steps
#   bench/instructions.sh 100 200 sh bench/lammps/run.sh $D/dense5600.data
set -euo pipefail
if [ $# -lt 3 ]; then sed -n 2,12p "$0" >&2; exit 2; fi
A=$1; B=$2; shift 2
command -v valgrind >/dev/null || { echo "valgrind is not installed (apt-get install valgrind)" >&2; exit 1; }
OUT=$(mktemp -d /tmp/instructions.XXXXXX)
trap 'rm -rf "$OUT"' EXIT
count() {
  # --trace-children: the LAMMPS wrapper is a shell script
  valgrind --tool=callgrind --trace-children=yes --callgrind-out-file="$OUT/cg.$1.%p" "${@:2}" "$1" >/dev/null 2>"$OUT/log.$1" \
    || { cat "$OUT/log.$1" >&2; exit 1; }
  local total=0
  for f in "$OUT"/cg."$1".*; do
    n=$(callgrind_annotate "$f" 2>/dev/null | awk '/PROGRAM TOTALS/ {gsub(",", "", $1); print $1}')
    total=$((total + ${n:-0}))
  done
  echo "$total"
}
ia=$(count "$A" "$@")
ib=$(count "$B" "$@")
python3 -c "import json; print(json.dumps({'steps_a': $A, 'steps_b': $B, 'instructions_a': $ia, 'instructions_b': $ib, 'instructions_per_step': ($ib - $ia) / ($B - $A)}))"
