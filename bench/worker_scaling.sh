#!/bin/sh
# Scaling from 1 to 2 local workers, with the servo as its own process (the default) and in
# composition mode (run.compose_servo = true, the servo law inside each dem-sim). Every session
# re-runs all probes of an equilibrated campaign (`--forget probe_`, one engine thread per
# worker) from a fresh copy of its run directory, so only the probes are timed; the campaign's
# identity does not include its workers or the composition mode, so one prepared run serves all.
#
#   bench/worker_scaling.sh CAMPAIGN.toml RUN_DIR [ROUNDS]
#
# MODES (environment, default "separate composed") picks the servo modes measured.
# RUN_DIR: a finished run of CAMPAIGN (e.g. `dem-orchestrator launch_scripts/bench_probes_5600.toml
# --output /work/runs/bench5600`). Prints one line per session: mode, workers, wall s, user s,
# sys s; the sessions of a round are taken in turn so that machine noise hits them alike.
set -eu
CAMPAIGN=$1
BASE=$2
ROUNDS=${3:-3}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
B=$ROOT/target/release
TMP=${TMPDIR:-/tmp}/dem_worker_scaling
rm -rf "$TMP"; mkdir -p "$TMP"
sed 's/^\[run\]$/[run]\ncompose_servo = true/' "$CAMPAIGN" > "$TMP/composed.toml"
grep -q '^compose_servo = true' "$TMP/composed.toml" || { echo "no [run] section in $CAMPAIGN" >&2; exit 2; }
cp "$CAMPAIGN" "$TMP/separate.toml"
for r in $(seq 1 "$ROUNDS"); do
    for mode in ${MODES:-separate composed}; do
        for w in 1 2; do
            out=$TMP/run_${mode}_$w
            rm -rf "$out"; cp -r "$BASE" "$out"
            # /usr/bin/time writes its line last on the (redirected) stderr
            /usr/bin/time -f "%e %U %S" "$B/dem-orchestrator" "$TMP/$mode.toml" \
                --output "$out" --workers $w --engine-threads 1 --forget probe_ --quiet \
                --no-analysis >/dev/null 2>"$TMP/err_${mode}_$w"
            t=$(tail -1 "$TMP/err_${mode}_$w")
            echo "round $r $mode workers $w wall_user_sys $t"
        done
    done
done
