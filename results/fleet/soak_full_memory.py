"""A fleet soak that starts with its replay memory already full, to look for pauses after checkpoints.

The 10 000-attempt soak's one pause came at attempt 9600, long after its 1000-experience memory filled; filling it
takes about 1000 steps. Here the learner resumes from a checkpoint whose memory already holds `--capacity`
experiences (synthetic 112 x 112 states of the soak's grid, their colours noise so that they compress no better
than camera images), so every checkpoint of the run writes a full memory. Reported: the run's own figures
(`longest_silence` on the monotonic clock, `wall_clock_steps`) and, for each checkpoint the learner logged, the
longest gap between its attempts.csv rows (their wall-clock `wall_time`, as the soak's pause was read) in the
`--window` seconds after it.

Run from the repository root:
`python results/fleet/soak_full_memory.py --attempts 400 --out runs --json results/fleet/soak-full-memory.json`
"""

from __future__ import annotations

import argparse
import csv
import re
import time
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_write_json
from cell_contract.grid import HeightmapGrid, Workspace

PARAMS = "results/fleet/soak_params.yaml"
CHECKPOINT_LINE = re.compile(r"\[(\d+\.\d+)\].*checkpoint at fleet attempt (\d+) \((\d+) experiences, (\d+) ms\)")


def full_checkpoint(run_dir: Path, capacity: int, resolution: float = 0.004, seed: int = 0) -> None:
    from policy_node.agent import AgentConfig, DQNAgent
    from policy_node.state import Observation

    grid = HeightmapGrid(Workspace(), resolution)
    agent = DQNAgent(AgentConfig(replay_capacity=capacity, seed=seed))
    rng = np.random.default_rng(seed)

    def state(k: int) -> Observation:
        depth = np.zeros(grid.shape, np.float32)
        for _ in range(8):
            r, c = rng.integers(8, np.array(grid.shape) - 8)
            depth[r - 6:r + 6, c - 6:c + 6] = rng.uniform(0.02, 0.08)
        return Observation(rng.integers(0, 255, grid.shape + (3,), dtype=np.uint8), depth, stamp_ns=k)

    previous = state(0)
    for k in range(capacity):
        following = state(k + 1)
        agent.memory.add(previous, k % 2, k % 16, int(rng.integers(grid.shape[0])), int(rng.integers(grid.shape[1])),
                         0.0, 0.0, next_state=following, future=True, step=k)
        previous = following
    agent.save(run_dir / "checkpoints", extra={"actions": 0, "attempts": 0, "cells": {}})


def gaps_after_checkpoints(run_dir: Path, window_s: float) -> list[dict]:
    log = (run_dir / "logs" / "policy_node.log").read_text(errors="replace")
    checkpoints = [(float(t), int(a), int(n), int(ms)) for t, a, n, ms in CHECKPOINT_LINE.findall(log)]
    with open(run_dir / "attempts.csv", newline="") as handle:
        times = sorted(float(row["wall_time"]) for row in csv.DictReader(handle) if row.get("wall_time"))
    out = []
    for wall, attempt, experiences, ms in checkpoints:
        after = [t for t in times if wall - 1.0 <= t <= wall + window_s]
        gap = max((b - a for a, b in zip(after, after[1:])), default=None)
        out.append({"attempt": attempt, "experiences": experiences, "checkpoint_ms": ms,
                    "longest_row_gap_s_after": round(gap, 2) if gap is not None else None})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--attempts", type=int, default=400, help="fleet attempts in total (2 cells)")
    parser.add_argument("--capacity", type=int, default=1000, help="replay memory, full from the start")
    parser.add_argument("--kill-every", type=int, default=0)
    parser.add_argument("--window", type=float, default=20.0, help="seconds after a checkpoint to look at")
    parser.add_argument("--out", default="runs")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    from grasp_cell.cell.fleet import FleetSpec, run_fleet

    name = f"fleet-soak-full-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.out) / name
    full_checkpoint(run_dir, args.capacity)
    spec = FleetSpec(name=name, attempts=-(-args.attempts // 2), cells=2, out=Path(args.out), resume=True,
                     kill_cell_every=args.kill_every, show_progress=False, params_file=PARAMS,
                     node_params={"grasp_sim_node": {"seed": 0, "camera_rate": 0.5}, "heightmap_node": {},
                                  "policy_node": {"seed": 0, "replay_capacity": args.capacity}})
    summary = run_fleet(spec)
    checkpoints = gaps_after_checkpoints(run_dir, args.window)
    figures = {k: summary[k] for k in ("attempts", "pushes", "wall_s", "attempts_per_s", "error", "exit_codes",
                                       "longest_silence", "wall_clock_steps", "learner", "cell_kills", "run_dir")}
    figures.update(replay_capacity=args.capacity, params_file=PARAMS, checkpoints=checkpoints,
                   longest_row_gap_s_after_any_checkpoint=max(
                       (c["longest_row_gap_s_after"] or 0.0 for c in checkpoints), default=None))
    if args.json:
        atomic_write_json(args.json, figures)
    print(figures)


if __name__ == "__main__":
    main()
