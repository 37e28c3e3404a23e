"""`grasp_cell bench --fleet`: the fleet's figures, each beside its reference from the same run.

- decisions: N waiting states decided in one batched forward pass (`DQNAgent.decide_many`) against N
  single decisions and against one, on the same agent (target: 4 batched <= 2x one);
- the learner: updates/s of one update (online step + replayed minibatch) on the learn threads;
- fleets of N cells + 1 learner on this host (`run_fleet`, N = 1, 2 by default): attempts/s per cell and
  in total, the speed-up over N = 1 (target for N = 2: >= 1.2x), the learner's replay ratio asked and
  reached, its backlog (the queue between cells and learner) and how often it stored without training;
- DDS traffic per cell: heightmap pairs (counted by each cell's heightmap node), commands and outcomes
  crossing between a cell and the learner, in bytes per attempt and per second.

`grasp_cell bench --fleet-soak`: 2 cells, one killed and restarted in turn every `--fleet-soak-kill-every`
fleet attempts, the learner's RSS and descriptors sampled, leaked processes checked after the stop.
"""

from __future__ import annotations

import os
import signal
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_write_json
from cell_contract.grid import HeightmapGrid, Workspace

BATCH_TARGET = 2.0  # batched decision for 4 cells over one decision
SPEEDUP_TARGET = 1.2  # 2 cells + learner over 1 cell + learner, attempts/s in total
RECOMMENDED_RATIO = 1.0  # updates per attempt: the single cell's (one update per step)
COMMAND_BYTES = 128  # a PoseStamped on the wire, header included (upper bound)
OUTCOME_BYTES = 1024  # a DiagnosticArray outcome with its key-values (upper bound)


def _synthetic_states(grid: HeightmapGrid, count: int, seed: int = 0):
    from policy_node.state import Observation

    rng = np.random.default_rng(seed)
    states = []
    for k in range(count):
        depth = np.zeros(grid.shape, np.float32)
        for _ in range(6):
            r, c = rng.integers(10, np.array(grid.shape) - 10)
            depth[r - 8:r + 8, c - 8:c + 8] = rng.uniform(0.02, 0.06)
        color = rng.integers(0, 255, grid.shape + (3,), dtype=np.uint8)
        states.append(Observation(color, depth, stamp_ns=k))
    return states


def decision_figures(cells: int = 4, repeats: int = 5) -> dict:
    """Median ms of one decision, N single decisions and one batched decision of N states."""
    import torch

    from policy_node.agent import AgentConfig, DQNAgent

    grid = HeightmapGrid(Workspace(), 0.002)
    agent = DQNAgent(AgentConfig())
    states = _synthetic_states(grid, cells)
    agent.decide(states[0])  # warm-up (allocations, kernels)
    agent.decide_many(states)
    one, single, batched = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        agent.decide(states[0])
        one.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        for state in states:
            agent.decide(state)
        single.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        agent.decide_many(states)
        batched.append((time.perf_counter() - start) * 1e3)
    one_ms, single_ms, batched_ms = (statistics.median(v) for v in (one, single, batched))
    ratio = batched_ms / one_ms
    return {
        "grid": f"{grid.height}x{grid.width}", "network": agent.config.network, "threads": agent.decide_threads,
        "torch_threads": torch.get_num_threads(), "repeats": repeats,
        "decision_ms_one": round(one_ms, 1),
        f"decision_ms_{cells}_single": round(single_ms, 1),
        f"decision_ms_{cells}_batched": round(batched_ms, 1),
        f"batched_{cells}_over_one": {"value": round(ratio, 2), "reference": BATCH_TARGET, "comparison": "<=",
                                      "ok": ratio <= BATCH_TARGET},
        f"batched_{cells}_over_{cells}_single": round(batched_ms / single_ms, 2),
    }


def learner_figures(updates: int = 8) -> dict:
    """Updates/s of the learner's update (online step + one replayed minibatch) on the learn threads."""
    from policy_node.agent import AgentConfig, DQNAgent, Transition

    grid = HeightmapGrid(Workspace(), 0.002)
    agent = DQNAgent(AgentConfig())
    states = _synthetic_states(grid, updates + 8, seed=1)
    for k in range(8):  # a memory to replay from
        agent.learn(Transition(states[k], agent.decide(states[k]), 0.0, True, states[k + 1], 0.0))
    times = []
    for k in range(8, 8 + updates - 1):
        decision = agent.decide(states[k])
        start = time.perf_counter()
        agent.learn(Transition(states[k], decision, 0.5, True, states[k + 1], decision.max_q))
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {"update_ms": round(median * 1e3, 1), "updates_per_s": round(1 / median, 2),
            "learn_threads": agent.learn_threads, "batch_size": agent.config.batch_size, "updates": len(times)}


def traffic(summary: dict, grid: HeightmapGrid) -> dict:
    """Bytes between each cell and the learner: its heightmap pairs, commands and outcomes."""
    pair_bytes = grid.height * grid.width * (3 + 4) + 2 * 64  # rgb8 + 32FC1, and two headers
    out = {"heightmap_pair_bytes": pair_bytes}
    for label, cell in summary["per_cell"].items():
        frames = cell.get("heightmap_frames")
        attempts = max(1, cell["attempts"])
        if frames is None:
            continue
        total = frames * pair_bytes + cell.get("commands", attempts) * COMMAND_BYTES + attempts * OUTCOME_BYTES
        out[label] = {"heightmap_pairs": frames, "bytes_per_attempt": int(total / attempts),
                      "kbytes_per_s": round(total / 1024 / max(summary["wall_s"], 1e-9), 1)}
    return out


def fleet_run_figures(cells: int, attempts: int, ratio: float, out: Path, seed: int = 0) -> dict:
    from grasp_cell.cell.fleet import FleetSpec, run_fleet

    name = f"bench-fleet-{cells}-{time.strftime('%Y%m%d-%H%M%S')}"
    spec = FleetSpec(name=name, attempts=attempts, cells=cells, out=out, show_progress=sys.stderr.isatty(),
                     node_params={"grasp_sim_node": {"seed": seed, "camera_rate": 0.5}, "heightmap_node": {},
                                  "policy_node": {"seed": seed, "updates_per_attempt": ratio}})
    summary = run_fleet(spec)
    learner = summary["learner"]
    return {
        "cells": cells, "attempts_per_cell": attempts, "wall_s": summary["wall_s"],
        "attempts_per_s_total": summary["attempts_per_s"],
        "attempts_per_s_per_cell": {k: v["attempts_per_s"] for k, v in summary["per_cell"].items()},
        # pushes are actions too: with an untrained policy their share varies from run to run, so the
        # actions' rate is the steadier measure of what the fleet does per second
        "pushes": summary["pushes"],
        "actions_per_s_total": round((summary["attempts"] + summary["pushes"]) / summary["wall_s"], 3)
        if summary["wall_s"] else None,
        "updates_per_attempt": ratio,
        "achieved_updates_per_attempt": _number(learner.get("achieved_updates_per_attempt")),
        "learner_max_backlog": _number(learner.get("max_backlog_seen")),
        "learner_skipped_for_backlog": _number(learner.get("skipped_for_backlog")),
        "learner_busy_s": _number(learner.get("busy_s")),
        "learner_updates": _number(learner.get("updates")),
        "traffic": traffic(summary, HeightmapGrid(Workspace(), 0.002)),
        "load_average": [round(v, 2) for v in os.getloadavg()], "error": summary["error"], "run_dir": summary["run_dir"],
    }


def _number(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return int(value) if value.is_integer() else round(value, 3)


def bench_figures(cells=(1, 2), attempts: int = 20, ratio: float = RECOMMENDED_RATIO, out: str = "runs") -> dict:
    figures = {"decisions": decision_figures(), "learner": learner_figures(), "fleets": {}}
    for n in cells:
        figures["fleets"][str(n)] = fleet_run_figures(n, attempts, ratio, Path(out))
    one = figures["fleets"].get("1", {}).get("attempts_per_s_total")
    for n, fleet in figures["fleets"].items():
        if one and n != "1" and fleet.get("attempts_per_s_total"):
            speedup = fleet["attempts_per_s_total"] / one
            fleet["speedup_over_1_cell"] = {"value": round(speedup, 2), "reference": SPEEDUP_TARGET, "comparison": ">=",
                                            "ok": speedup >= SPEEDUP_TARGET} if n == "2" else round(speedup, 2)
            one_actions = figures["fleets"]["1"].get("actions_per_s_total")
            if one_actions and fleet.get("actions_per_s_total"):
                fleet["actions_speedup_over_1_cell"] = round(fleet["actions_per_s_total"] / one_actions, 2)
    figures["reference"] = ("targets: a batched decision for 4 cells <= 2x one decision; 2 cells + 1 learner >= 1.2x "
                            "the attempts/s of 1 cell + 1 learner at updates_per_attempt 1.0")
    return figures


def soak_figures(attempts_total: int = 10_000, kill_every: int = 1000, replay_capacity: int = 1000,
                 out: str = "runs", seed: int = 0, params_file: str | None = None) -> dict:
    """2 cells for `attempts_total` attempts, one killed and restarted every `kill_every`; RSS, fds, leaks."""
    from grasp_cell.cell.fleet import FleetSpec, run_fleet

    from .soak import group_members

    name = f"fleet-soak-{time.strftime('%Y%m%d-%H%M%S')}"
    spec = FleetSpec(name=name, attempts=-(-attempts_total // 2), cells=2, out=Path(out), kill_cell_every=kill_every,
                     show_progress=sys.stderr.isatty(),
                     node_params={"grasp_sim_node": {"seed": seed, "camera_rate": 0.5}, "heightmap_node": {},
                                  "policy_node": {"seed": seed, "replay_capacity": replay_capacity}},
                     params_file=params_file)
    summary = run_fleet(spec)
    time.sleep(0.5)
    leaked = group_members(summary["node_pids"])  # start_new_session: pgid = the node's pid
    for pid in leaked:  # reported, and not left behind
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    samples = summary["learner_resources"]
    full_at = next((s for s in samples if s["attempts"] >= replay_capacity), None)
    after = [s for s in samples if full_at is not None and s["wall_s"] >= full_at["wall_s"]]
    figures = {
        "attempts": summary["attempts"], "target_attempts": attempts_total, "wall_s": summary["wall_s"],
        "attempts_per_s": summary["attempts_per_s"], "per_cell": summary["per_cell"],
        "cell_kills": len(summary["cell_kills"]), "error": summary["error"], "exit_codes": summary["exit_codes"],
        "leaked_processes": len(leaked), "replay_capacity": replay_capacity, "params_file": params_file,
        "learner_rss_mb_first": samples[0]["rss_mb"] if samples else None,
        "learner_rss_mb_when_full": after[0]["rss_mb"] if after else None,
        "learner_rss_mb_end": samples[-1]["rss_mb"] if samples else None,
        "learner_fds_first": samples[0]["fds"] if samples else None,
        "learner_fds_end": samples[-1]["fds"] if samples else None,
        "learner_rss_mb_range_when_full": [min(s["rss_mb"] for s in after), max(s["rss_mb"] for s in after)] if after else None,
        "learner_rss_mb_per_1000_attempts_when_full": _slope_per_1000(after),
        "learner_fds_max": max((s["fds"] for s in samples), default=None),
        "learner": summary["learner"], "run_dir": summary["run_dir"],
        # on the runner's monotonic clock: how long the whole fleet, and each cell, went without an outcome
        "longest_silence": summary["longest_silence"],
        "wall_clock_steps": summary["wall_clock_steps"],
        "reference": "no crash; learner RSS flat once the replay memory is full; no leaked process or descriptor; "
                     "no silence beyond a killed cell's restart",
    }
    run_dir = Path(summary["run_dir"])
    atomic_write_json(run_dir / "fleet_soak.json", dict(figures, learner_resources=samples))
    if samples:
        from grasp_cell.plots import plot_soak_resources

        figures["plot"] = str(plot_soak_resources(
            samples, run_dir / "fleet_soak.png", full_at["attempts"] if full_at else None,
            [kill["at_attempts"] for kill in summary["cell_kills"]],
            f"fleet soak: 2 cells, {summary['attempts']} attempts, a cell killed every {kill_every}"))
    return figures


def _slope_per_1000(samples: list[dict]) -> float | None:
    """Least-squares slope of RSS (MB) per 1000 attempts: flat memory reads as noise around 0."""
    if len(samples) < 3:
        return None
    slope = np.polyfit([s["attempts"] for s in samples], [s["rss_mb"] for s in samples], 1)[0]
    return round(float(slope) * 1000, 2)
