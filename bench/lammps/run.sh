#!/bin/sh
# usage: run.sh DATAFILE STEPS [extra lmp args...]
# Runs LAMMPS (serial, 1 OpenMP thread) on dense.in and prints one JSON line
# parsed from LAMMPS' "Loop time of X on P procs for N steps with M atoms".
# Full LAMMPS output goes to $LOG (default: a temp file, removed afterwards).
set -e
if [ $# -lt 2 ]; then echo "usage: $0 DATAFILE STEPS [extra lmp args]" >&2; exit 2; fi
DATA=$1; STEPS=$2; shift 2
HERE=$(cd "$(dirname "$0")" && pwd)
LMP=${LMP:-lmp}
OUT=${LOG:-$(mktemp /tmp/lammps_run.XXXXXX)}
OMP_NUM_THREADS=1 "$LMP" -in "$HERE/dense.in" -log none -nocite \
    -var data "$DATA" -var steps "$STEPS" -var check "${CHECK:-0}" "$@" > "$OUT" 2>&1 \
  || { cat "$OUT" >&2; exit 1; }
awk -v steps="$STEPS" '
  /^Loop time of / && $9 == steps && steps > 0 {
    secs = $4; n = $9; atoms = $12; found = 1 }
  END {
    if (!found) { print "no matching Loop time line" > "/dev/stderr"; exit 1 }
    printf("{\"code\":\"lammps\",\"particles\":%d,\"steps\":%d,\"seconds\":%.6g,\"particle_steps_per_s\":%.6g}\n",
           atoms, n, secs, atoms * n / secs) }' "$OUT"
[ -n "$LOG" ] || rm -f "$OUT"
