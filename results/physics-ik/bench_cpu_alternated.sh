#!/bin/sh
# ../physics-steps/bench_cpu.py (the bench's 30 scripted grasps, timed in CPU time) alternately from a checkout of
# the code before (OLD, e.g. `git worktree add --detach /work/old-physics2 568e861`) and from this one, ROUNDS
# times each, in the same minutes; one JSON line per run in bench-cpu.txt, then the medians.
# Run from the repository root: OLD=/work/old-physics2 PYTHON=.venv/bin/python sh results/physics-ik/bench_cpu_alternated.sh
set -e
OLD=${OLD:?checkout of the code before}; ROUNDS=${ROUNDS:-5}; PYTHON=${PYTHON:-.venv/bin/python}
NEW=$(pwd); SCRIPT=$NEW/results/physics-steps/bench_cpu.py; OUT=$NEW/results/physics-ik/bench-cpu.txt
: > "$OUT"
for k in $(seq 1 "$ROUNDS"); do
  echo "before $(cd "$OLD" && PYTHONPATH=$OLD "$PYTHON" "$SCRIPT" 2>/dev/null | tail -1)" >> "$OUT"
  echo "after $(cd "$NEW" && PYTHONPATH=$NEW "$PYTHON" "$SCRIPT" 2>/dev/null | tail -1)" >> "$OUT"
done
"$PYTHON" - "$OUT" <<'PY'
import json, statistics, sys
rows = [line.split(" ", 1) for line in open(sys.argv[1])]
for side in ("before", "after"):
    runs = [json.loads(r) for s, r in rows if s == side]
    cpu = [r["physics_cpu_ms_per_grasp"] for r in runs]
    print(side, "CPU ms per grasp", cpu, "median", statistics.median(cpu), "| wall median",
          statistics.median(r["physics_wall_ms_per_grasp"] for r in runs), "| success", sorted({r["grasp_success"] for r in runs}))
PY
