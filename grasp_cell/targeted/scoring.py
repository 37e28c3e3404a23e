"""The targeted test's scoring, shared by every way of running it (the nodes' benchmark, the env's baselines):
test seeds kept apart from the seeds that trained or chose anything, the per-seed figures of a seed's episodes,
the mean over seeds with its Student-t interval, and the random-object chance rate.

The seeds are the independent units: every scene of one seed comes from one sim stream."""

from __future__ import annotations

import numpy as np

from grasp_cell.intervals import mean_ci
from grasp_cell.targeted.targeted_metrics import Episode

DEFAULT_TEST_SEEDS = (5101, 5102, 5103, 5104, 5105)


class SeedOverlap(ValueError):
    """A test seed was used for training or for choosing something."""


def identifier_seeds(metadata: dict | None) -> dict[str, list[int]]:
    """The seeds an identifier file records: the scenes it trained on and the held-out ones that chose it."""
    protocol = (metadata or {}).get("protocol", {})
    return {"training": [int(protocol["train_seed"])] if "train_seed" in protocol else [],
            "selection": [int(protocol["heldout_seed"])] if "heldout_seed" in protocol else []}


def check_disjoint(test_seeds, recorded: dict[str, list[int]]) -> None:
    """SeedOverlap naming every test seed that is also a training or selection seed (or a repeated one)."""
    test = [int(s) for s in test_seeds]
    problems = [f"test seed {s} repeated" for s in sorted({s for s in test if test.count(s) > 1})]
    for role, seeds in recorded.items():
        shared = sorted(set(test) & set(seeds))
        if shared:
            problems.append(f"test seeds {shared} are {role} seeds")
    if problems:
        raise SeedOverlap("; ".join(problems))


def t_interval(values) -> dict:
    """Mean over seeds with its seed-level Student-t 95 % interval (grasp_cell.intervals.mean_ci), rounded."""
    result = mean_ci(values)
    return {"mean": None if result["mean"] is None else round(result["mean"], 4),
            "ci95": None if result["ci95"] is None else [round(v, 4) for v in result["ci95"]], "n": result["n"]}


def seed_scores(episodes: list[Episode], count: int) -> dict:
    """The first `count` episodes' figures (fewer when the run made fewer)."""
    used = episodes[:count]
    grasps = sum(e.grasps for e in used)
    hits = [e for e in used if e.hit]
    wrong = sum(e.end == "other" for e in used)
    by_target: dict[str, list[int]] = {}
    for e in used:
        by_target.setdefault(e.target_shape, []).append(int(e.hit))
    timed = [e.sim_s for e in hits if e.sim_s is not None]
    return {
        "episodes": len(used), "grasps": grasps, "target_lifts": len(hits), "wrong_lifts": wrong,
        "resets_without_lift": sum(e.end == "reset" for e in used),
        "success_ratio": round(len(hits) / len(used), 4) if used else None,
        "target_hit_per_grasp": round(len(hits) / grasps, 4) if grasps else None,
        "wrong_lifts_per_grasp": round(wrong / grasps, 4) if grasps else None,
        "actions_per_success": round(sum(e.actions for e in used) / len(hits), 3) if hits else None,
        "sim_s_per_success": round(float(np.mean(timed)), 3) if timed else None,
        "by_target": {k: [sum(v), len(v)] for k, v in sorted(by_target.items())},
    }


def random_pick_chance(num_objects: int, shapes: int, episodes: int = 200_000, seed: int = 0) -> float:
    """Monte Carlo success ratio of lifting a uniformly random object each episode (module docstring)."""
    rng = np.random.default_rng(seed)
    hits, targets, left = 0, 0, 0
    for _ in range(episodes):
        if targets == 0 or left == 0:
            left = num_objects
            targets = 1 + int(rng.binomial(num_objects - 1, 1.0 / shapes))
        if rng.random() < targets / left:
            hits += 1
            targets -= 1
        left -= 1
    return round(hits / episodes, 4)


def fresh_scene_chance(num_objects: int, shapes: int) -> float:
    """The success ratio of lifting a uniformly random object when every episode starts on a fresh scene (the
    env's rule): the first object has the target shape, each other one with probability 1 / shapes."""
    return round((1.0 + (num_objects - 1) / shapes) / num_objects, 4)


def aggregate(per_seed: dict[int, dict]) -> dict:
    scores = [per_seed[s] for s in sorted(per_seed)]
    pooled: dict[str, list[int]] = {}
    for score in scores:
        for shape, (hit, n) in score["by_target"].items():
            pooled.setdefault(shape, [0, 0])
            pooled[shape][0] += hit
            pooled[shape][1] += n
    summary = {name: t_interval([s[name] for s in scores if s[name] is not None])
               for name in ("success_ratio", "target_hit_per_grasp", "wrong_lifts_per_grasp", "actions_per_success",
                            "sim_s_per_success")}
    summary["success_by_target"] = {k: {"success_ratio": round(h / n, 4), "episodes": n} for k, (h, n) in pooled.items()}
    summary["episodes"] = sum(s["episodes"] for s in scores)
    summary["grasps"] = sum(s["grasps"] for s in scores)
    return summary
