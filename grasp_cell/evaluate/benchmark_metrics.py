"""The benchmark's metrics (Zeng et al. 2018, VPG) from a cell's stream of outcomes. Pure: no ROS.

Test run. The cell never stops between scenes; the sim ends a scene itself (it resets it) when every object
that started in the workspace has been removed, after `max_failed_actions` consecutive failed actions, or at
the action cap (`max_scene_actions`). A test run is the stretch of executed actions (grasps and pushes) from
the start of a scene up to and including the action after which the sim reset it. The actions after the last
reset form no run (they are cut off when the evaluation stops). Rejected commands are not actions.

Per run: grasps, successful grasps, pushes, objects removed (lifted, or pushed out of the workspace: the sim's
`objects_removed`; a double lift removes two objects but counts as one successful grasp), and whether it was
completed: the scene was cleared (`reset_reason` 'cleared') rather than ended by failures or the cap.

Over runs, VPG's definitions (its evaluate.py averages per-trial rates):
- completion: share of runs completed;
- grasp success: mean over runs of successful grasps / grasps (runs without a grasp left out);
- action efficiency: mean over completed runs of objects removed / actions (pushes count), at most 1 per run
  (a double lift, or blocks knocked out of the workspace, can remove more objects than there were actions);
- grasp_to_push_ratio: mean over runs of grasps / actions (VPG's "grasp to push ratio", a share in [0, 1]).
VPG takes grasp success and the ratio over completed runs only; here they are over every run, because the
floors seldom complete and a rate over a handful of lucky runs says little.
95 % confidence intervals: percentile bootstrap over runs (resampling whole runs), seeded, so the same runs
give the same interval. Pooled over several scene files, the bootstrap resamples scenes (each with all its runs):
the sim places a scene file's objects the same way every time and a frozen policy is greedy, so the runs of one
scene are repeats rather than independent draws, and resampling them one by one would make the interval too narrow.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
METRICS = ("completion", "grasp_success", "action_efficiency", "grasp_to_push_ratio")
CLEARED = "cleared"


@dataclass(frozen=True)
class RunResult:
    completed: bool
    grasps: int
    grasp_successes: int
    pushes: int
    objects_removed: int

    @property
    def actions(self) -> int:
        return self.grasps + self.pushes

    def to_dict(self) -> dict:
        return asdict(self)


def _flag(value) -> bool:
    return value is True or str(value).strip().lower() in ("true", "1")


def _count(value, default: int = 0) -> int:
    text = "" if value is None else str(value).strip()
    return int(text) if text else default


def _removed_by(row: dict) -> int:
    """Objects this action took out of the scene: the sim's `objects_removed`; from an older sim, which did not
    report it, the objects a successful grasp lifted (pushes out of the workspace then go uncounted)."""
    if str(row.get("objects_removed", "")).strip():
        return _count(row["objects_removed"])
    if row["primitive"] == "grasp" and _flag(row["success"]):
        return max(1, len([s for s in str(row.get("lifted_shapes", "")).split(",") if s]))
    return 0


def _cleared(row: dict, removed: int, objects: int | None) -> bool:
    """Whether the reset after this action came from a cleared scene. An older sim gave no reason (and its
    objects_remaining is the next scene's): then the run was cleared when it removed all `objects`."""
    reason = str(row.get("reset_reason", "")).strip()
    if reason:
        return reason == CLEARED
    return objects is not None and removed >= objects


def segment_runs(rows: list[dict], objects: int | None = None) -> list[RunResult]:
    """The complete test runs in a stream of outcomes (outcomes.csv rows: every value a string, or the same
    keys with Python values), in order. `objects`: the scene's objects, for outcomes without reset_reason."""
    runs, grasps, successes, pushes, removed = [], 0, 0, 0, 0
    for row in rows:
        if not _flag(row["executed"]):
            continue
        if row["primitive"] == "grasp":
            grasps += 1
            successes += _flag(row["success"])
        elif row["primitive"] == "push":
            pushes += 1
        else:
            raise ValueError(f"outcome primitive {row['primitive']!r} is neither grasp nor push")
        removed += _removed_by(row)
        if _flag(row["scene_reset"]):
            runs.append(RunResult(_cleared(row, removed, objects), grasps, successes, pushes, removed))
            grasps, successes, pushes, removed = 0, 0, 0, 0
    return runs


def per_run_values(runs: list[RunResult], groups=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each metric's per-run values over the runs it is defined on (see the module docstring), with each value's
    group (`groups[i]` for run i; default: every run its own)."""
    groups = np.arange(len(runs)) if groups is None else np.asarray(groups)
    if len(groups) != len(runs):
        raise ValueError(f"{len(groups)} groups for {len(runs)} runs")
    defined = {
        "completion": lambda r: True, "grasp_success": lambda r: r.grasps > 0,
        "action_efficiency": lambda r: r.completed and r.actions > 0, "grasp_to_push_ratio": lambda r: r.actions > 0,
    }
    value = {
        "completion": lambda r: float(r.completed), "grasp_success": lambda r: r.grasp_successes / r.grasps,
        "action_efficiency": lambda r: min(1.0, r.objects_removed / r.actions), "grasp_to_push_ratio": lambda r: r.grasps / r.actions,
    }
    result = {}
    for name in METRICS:
        keep = [i for i, r in enumerate(runs) if defined[name](r)]
        result[name] = (np.array([value[name](runs[i]) for i in keep], dtype=float), groups[keep])
    return result


def bootstrap_ci(values: np.ndarray, groups=None, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                 level: float = 0.95) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of `values` (None when there are none), resampling whole groups
    (`groups[i]` is value i's; default: each value its own group)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None
    _, index = np.unique(np.arange(values.size) if groups is None else np.asarray(groups), return_inverse=True)
    sums, counts = np.bincount(index, weights=values), np.bincount(index).astype(float)
    rng = np.random.default_rng(seed)
    picks = rng.integers(sums.size, size=(resamples, sums.size))
    means = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    return float(low), float(high)


def summarise(values: np.ndarray, groups=None) -> dict:
    """{"mean": m, "ci95": [lo, hi]}; both None when no run qualifies."""
    ci = bootstrap_ci(values, groups)
    return {"mean": round(float(np.mean(values)), 4) if len(values) else None,
            "ci95": [round(ci[0], 4), round(ci[1], 4)] if ci else None}


def evaluation(runs: list[RunResult], scene, policy: str, model: str | None, objects, groups=None) -> dict:
    """The evaluation.json document of these runs; `groups` (one label per run, e.g. its scene file) makes the
    intervals resample whole groups."""
    values = per_run_values(runs, groups)
    document = {"scene": scene, "policy": policy, "model": model, "runs": len(runs), "objects": objects}
    document.update({name: summarise(*values[name]) for name in METRICS})
    document["per_run"] = [r.to_dict() for r in runs]
    return document


def runs_of(document: dict) -> list[RunResult]:
    """The test runs recorded in an evaluation.json document."""
    return [RunResult(bool(r["completed"]), int(r["grasps"]), int(r["grasp_successes"]), int(r["pushes"]),
                    int(r["objects_removed"])) for r in document["per_run"]]


def percent(entry: dict) -> str:
    """'67.7 [60.1, 75.0]' (per cent, with its 95 % interval), '-' when undefined."""
    if entry["mean"] is None:
        return "-"
    low, high = entry["ci95"]
    return f"{100 * entry['mean']:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def table(rows: list[tuple[str, dict]]) -> str:
    """A Markdown table, one row per (label, evaluation document)."""
    lines = ["| case | runs | completion % | grasp success % | action efficiency % | grasps / actions % |",
             "|---|---|---|---|---|---|"]
    for label, doc in rows:
        lines.append(f"| {label} | {doc['runs']} | " + " | ".join(percent(doc[m]) for m in METRICS) + " |")
    return "\n".join(lines)
