#!/usr/bin/env python3
"""Runs benchmark configurations in interleaved rounds behind a quiet-machine guard.

usage: interleave.py [--metric KEY] [--quiet-timeout S] [--max-other CORES] ROUNDS CONFIG_FILE [OUT.jsonl]

CONFIG_FILE has one configuration a line, `label<TAB>command` (blank lines and lines starting
with `#` are skipped). Each round runs every configuration once, in file order. The last line
of each command's stdout must be a JSON object; it is printed (and appended to OUT.jsonl) with
`label`, `round`, `other_cores` (CPU that other processes used during the run, in cores) and
`tries` added.

The guard (BENCHMARKS.md, "Noise"): before a run, wait up to --quiet-timeout s (300) for a
1 s window in which other processes use < 0.05 cores; after it, work out the CPU other
processes used during the run (busy time from /proc/stat minus the run's own CPU time) and
retry, at most 4 times, if that is above --max-other cores (0.10). At the end, per label:
median, min and max of the metric (--metric, default `particle_steps_per_s`; dem-bench also
reports `cpu_particle_steps_per_s`, which leaves out the time its thread waited for a core),
and of its ratio to the first label's within each round. Lines without the metric (such as
`dem-bench --calibrate-parallel`'s) are recorded but left out of the summary.
"""

import argparse

import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import time

TICK = os.sysconf("SC_CLK_TCK")


def busy_seconds():
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields[:8]) - idle) / TICK


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def wait_quiet(timeout, limit=0.05):
    start = time.time()
    while time.time() - start < timeout:
        b0 = busy_seconds()
        time.sleep(1.0)
        if busy_seconds() - b0 < limit:
            return True
    return False


def run_guarded(cmd, quiet_timeout, max_other):
    for tries in range(1, 5):
        quiet = wait_quiet(quiet_timeout)
        b0, c0, t0 = busy_seconds(), children_cpu(), time.time()
        out = subprocess.run(cmd, shell=True, capture_output=True, text=True)
        b1, c1, t1 = busy_seconds(), children_cpu(), time.time()
        if out.returncode != 0:
            sys.exit(f"failed ({out.returncode}): {cmd}\n{out.stderr}")
        other = max(0.0, (b1 - b0) - (c1 - c0)) / max(t1 - t0, 1e-9)
        if other <= max_other and quiet:
            break
    record = json.loads(out.stdout.strip().splitlines()[-1])
    record.update(other_cores=round(other, 4), tries=tries, quiet=quiet)
    return record


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--metric", default="particle_steps_per_s")
    ap.add_argument("--quiet-timeout", type=float, default=300.0)
    ap.add_argument("--max-other", type=float, default=0.10)
    ap.add_argument("rounds", type=int)
    ap.add_argument("configs")
    ap.add_argument("out", nargs="?")
    a = ap.parse_args()
    rounds = a.rounds
    configs = []
    with open(a.configs) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                label, cmd = line.split("\t", 1)
                configs.append((label, cmd))
    out = open(a.out, "a") if a.out else None
    rates = {label: [] for label, _ in configs}
    ratios = {label: [] for label, _ in configs}
    for r in range(rounds):
        first = None
        for label, cmd in configs:
            rec = run_guarded(cmd, a.quiet_timeout, a.max_other)
            rec.update(label=label, round=r)
            line = json.dumps(rec)
            print(line, flush=True)
            if out:
                out.write(line + "\n")
                out.flush()
            if a.metric not in rec:
                # e.g. the --calibrate-parallel line (its `speedup` is printed as it is)
                continue
            rate = rec[a.metric]
            rates[label].append(rate)
            first = rate if first is None else first
            ratios[label].append(rate / first)
    print(f"\n{a.metric}")
    print(f"{'label':40} {'median':>9} {'min':>9} {'max':>9}  ratio to {configs[0][0]}: median (min-max)")
    for label, _ in configs:
        x, q = rates[label], ratios[label]
        if not x:
            continue
        print(
            f"{label:40} {statistics.median(x):9.4g} {min(x):9.4g} {max(x):9.4g}  "
            f"{statistics.median(q):.3f} ({min(q):.3f}-{max(q):.3f})"
        )


if __name__ == "__main__":
    main()
