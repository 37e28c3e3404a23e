#!/bin/sh
# `grasp_cell bench --only sim` alternately from a checkout of the code before these settings (OLD, e.g.
# `git worktree add --detach /work/old-physics c5d5b48`) and from this one, ROUNDS times each, in the same minutes.
# Run from the repository root: OLD=/work/old-physics sh results/physics-steps/bench_before_after.sh
set -e
OLD=${OLD:?checkout of the code before}; ROUNDS=${ROUNDS:-5}; PYTHON=${PYTHON:-.venv/bin/python}
NEW=$(pwd); OUT=${OUT_DIR:-$NEW/results/physics-steps/bench}; mkdir -p "$OUT"
for k in $(seq 1 "$ROUNDS"); do
  (cd "$OLD" && PYTHONPATH=$OLD "$PYTHON" -m grasp_cell.cli bench --only sim | sed -n "/^{/,\$p" > "$OUT/before-$k.json")
  (cd "$NEW" && PYTHONPATH=$NEW "$PYTHON" -m grasp_cell.cli bench --only sim | sed -n "/^{/,\$p" > "$OUT/after-$k.json")
done
"$PYTHON" - "$OUT" <<'PY'
import json, statistics, sys
from pathlib import Path
out = Path(sys.argv[1])
for side in ("before", "after"):
    runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"{side}-*.json"))]
    physics = [r["sim"]["sim_physics_ms_per_grasp"]["value"] for r in runs]
    rate = [r["sim"]["sim_only_grasp_attempts_per_s"]["value"] for r in runs]
    print(side, "physics ms per grasp", physics, "median", statistics.median(physics),
          "| sim-only attempts/s median", statistics.median(rate))
PY
