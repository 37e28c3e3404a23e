"""The two metrics of the targeted-shape paper (Reinforcement Learning for Targeted 3D Object Top-Down
Grasping with Emphasis on Selective Shape Manipulation) for a targeted run, from the run directory's
outcomes.csv.

Episode. The paper scores "correct grasps within n test episodes", where an episode ends with the object
picked up. The cell never stops between scenes, so an episode is cut out of the stream of outcomes:

    an episode is the run of executed actions (grasps and pushes) from the start of a scene, or from the
    previous lift, up to and including the next grasp that lifts an object; or, when the scene is reset
    before anything is lifted (max_failures failed grasps in a row, or the target pushed off the table),
    up to that reset.

    success: the lifted object has the target shape (the sim's `target_hit`). An episode that ends in a
    reset without a lift is a failure; a wrong object lifted is a failure. Failed grasps (nothing lifted)
    do not end an episode: they cost time, which is the second metric. The actions after the run's last
    lift or reset form no episode.

Success ratio: hits / n over blocks of n consecutive episodes; each block is one "test run" and the CSV has
one row per block, in the paper's format `algo,ts,#episodes,success`. For a frozen policy (a run started
with `grasp_cell run --eval-from CHECKPOINT`) the blocks are independent test runs of the same policy (`ts`
= its training attempts); over a training run they are a learning curve (`ts` = grasp attempts so far).

Time to grasp, over the successful episodes: the number of executed actions (the lifting grasp included)
and the sim seconds from the episode's start (the stamp of the outcome that ended the previous episode,
when the scene had settled) to the stamp of the lifting outcome. Sim time counts the physics of every
primitive and also the time the cell stood idle waiting for the policy (idle frames advance the sim clock),
as a real cell's clock would. The run's first episode has no start stamp in outcomes.csv; the stamp of
the first state in attempts.csv is used when present, else its time is left out.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig, atomic_write_csv, atomic_write_json
from cell_contract.run_tables import ATTEMPTS_CSV, OUTCOMES_CSV, read_table

SUCCESS_FIELDS = ("algo", "ts", "#episodes", "success")
PAPER_BEST = 0.69  # the targeted-shape paper: DQN after 50,000-75,000 steps
GOAL = 0.90  # the cell's goal: targeted success ratio after <= 2000 training attempts


@dataclass(frozen=True)
class Episode:
    index: int  # 0-based, in run order
    target_shape: str  # the sim's target when the episode ended
    end: str  # 'target' (success), 'other' (another object lifted) or 'reset' (scene reset, nothing lifted)
    lifted_shape: str  # '' when nothing was lifted
    end_attempt: int  # the sim's grasp-attempt count at the end
    actions: int  # executed grasps + pushes, the last one included
    grasps: int
    rejected: int  # commands the sim rejected meanwhile (not actions)
    sim_s: float | None  # sim seconds from start to end; None when the start is unknown
    scene_reset: bool = False  # the sim reset the scene after the episode's last action
    lifted_shapes: str | None = None  # every object the last grasp lifted, comma-separated (None: not recorded)

    @property
    def hit(self) -> bool:
        return self.end == "target"


def _true(text) -> bool:
    return str(text).strip().lower() in ("1", "true", "1.0")


def first_state_stamp_ns(attempts_csv: Path) -> int | None:
    """stamp_ns of the first state the policy acted on (attempts.csv), None when unknown."""
    if not Path(attempts_csv).is_file():
        return None
    for row in read_table(attempts_csv):
        try:
            return int(row["stamp_ns"])
        except (KeyError, ValueError):
            return None
    return None


def episodes_from_outcomes(rows: list[dict], first_start_ns: int | None = None) -> list[Episode]:
    """Episodes (module docstring) from outcomes.csv rows in publication order."""
    episodes: list[Episode] = []
    start_ns = first_start_ns
    actions = grasps = rejected = 0
    for row in rows:
        if row["executed"] != "1":
            rejected += 1
            continue
        actions += 1
        is_grasp = row["primitive"] == "grasp"
        grasps += is_grasp
        lifted = is_grasp and _true(row["success"])
        if not (lifted or _true(row["scene_reset"])):
            continue
        stamp = int(row["stamp_ns"])
        end = ("target" if _true(row["target_hit"]) else "other") if lifted else "reset"
        episodes.append(Episode(
            index=len(episodes), target_shape=row["target_shape"], end=end,
            lifted_shape=row["object_shape"] if lifted else "", end_attempt=int(row["attempt"]),
            actions=actions, grasps=grasps, rejected=rejected,
            sim_s=(stamp - start_ns) * 1e-9 if start_ns is not None else None, scene_reset=_true(row["scene_reset"]),
            lifted_shapes=row.get("lifted_shapes")))
        start_ns, actions, grasps, rejected = stamp, 0, 0, 0
    return episodes


def success_rows(episodes: list[Episode], episodes_per_test: int, algo: str, ts: int | None = None,
                 tests: int = 0) -> list[dict]:
    """One row per block of `episodes_per_test` consecutive episodes (the incomplete last block is dropped;
    `tests` > 0 keeps only the first `tests` blocks). ts: given, or the grasp attempts at the block's end."""
    if episodes_per_test < 1:
        raise ValueError(f"episodes_per_test must be >= 1, got {episodes_per_test}")
    rows = []
    for first in range(0, len(episodes) - episodes_per_test + 1, episodes_per_test):
        block = episodes[first:first + episodes_per_test]
        hits = sum(e.hit for e in block)
        rows.append({"algo": algo, "ts": ts if ts is not None else block[-1].end_attempt,
                     "#episodes": episodes_per_test, "success": round(hits / episodes_per_test, 4)})
        if tests and len(rows) == tests:
            break
    return rows


def time_to_grasp(episodes: list[Episode]) -> dict:
    """Actions and sim seconds per successful target grasp (module docstring)."""
    hits = [e for e in episodes if e.hit]
    timed = [e.sim_s for e in hits if e.sim_s is not None]

    def stats(values) -> dict:
        if not values:
            return {"mean": None, "median": None, "p90": None}
        values = np.asarray(values, dtype=float)
        return {"mean": round(float(values.mean()), 3), "median": round(float(np.median(values)), 3),
                "p90": round(float(np.percentile(values, 90)), 3)}

    return {"successful_episodes": len(hits), "actions": stats([e.actions for e in hits]),
            "grasps": stats([e.grasps for e in hits]), "sim_s": stats(timed), "timed_episodes": len(timed)}


def summarize(episodes: list[Episode], rows: list[dict]) -> dict:
    successes = [r["success"] for r in rows]
    ends = {kind: sum(e.end == kind for e in episodes) for kind in ("target", "other", "reset")}
    lifted: dict[str, int] = {}
    for e in episodes:
        if e.lifted_shape:
            lifted[e.lifted_shape] = lifted.get(e.lifted_shape, 0) + 1
    # A grasp can lift two objects; the sim names the highest (object_shape, which target_hit judges) and,
    # since lifted_shapes was added, all of them. Wrong lifts that brought the target up too count as
    # failures above; this is the ratio if they counted. Runs without lifted_shapes: a wrong lift after
    # which the scene was reset for want of a target is taken as one (almost always it is).
    recorded = all(e.lifted_shapes is not None for e in episodes)
    if recorded:
        double = sum(e.end == "other" and e.target_shape in e.lifted_shapes.split(",") for e in episodes)
    else:
        double = sum(e.end == "other" and e.scene_reset for e in episodes)
    multi = sum(len(e.lifted_shapes.split(",")) > 1 for e in episodes if e.lifted_shapes) if recorded else None
    by_target = {}
    for shape in sorted({e.target_shape for e in episodes}):
        mine = [e for e in episodes if e.target_shape == shape]
        by_target[shape] = {"episodes": len(mine), "success_ratio": round(sum(e.hit for e in mine) / len(mine), 4)}
    return {
        "target_shapes": sorted({e.target_shape for e in episodes}),
        "episodes": len(episodes),
        "success_ratio_all_episodes": round(ends["target"] / len(episodes), 4) if episodes else None,
        "test_runs": len(rows),
        "episodes_per_test": rows[0]["#episodes"] if rows else None,
        "success_ratio_mean": round(float(np.mean(successes)), 4) if successes else None,
        "success_ratio_std": round(float(np.std(successes, ddof=1)), 4) if len(successes) > 1 else None,
        "success_ratio_min": min(successes) if successes else None,
        "success_ratio_max": max(successes) if successes else None,
        "episodes_ended_by": ends,
        "wrong_lifts_with_the_target_along": double,
        "double_lifts_counted_from": "lifted_shapes" if recorded else "resets after a wrong lift",
        "multi_object_lifts": multi,
        "success_ratio_counting_those": round((ends["target"] + double) / len(episodes), 4) if episodes else None,
        "lifted_by_shape": dict(sorted(lifted.items())),
        "success_by_target": by_target,  # several when the sim retargets each scene
        "time_to_grasp": time_to_grasp(episodes),
    }


def plot_curve(episodes: list[Episode], rows: list[dict], png: Path, window: int, title: str) -> Path:
    """Target success over grasp attempts: sliding mean over `window` episodes and the block rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from grasp_cell.plots import sliding_mean

    figure, axes = plt.subplots(figsize=(7, 4), dpi=110)
    if episodes:
        axes.plot([e.end_attempt for e in episodes], sliding_mean([float(e.hit) for e in episodes], window),
                  label=f"target success, last {window} episodes", color="tab:blue")
    if rows:
        axes.plot([r["ts"] for r in rows], [r["success"] for r in rows], "o", color="tab:orange", markersize=4,
                  label=f"blocks of {rows[0]['#episodes']} episodes")
    axes.axhline(GOAL, color="tab:green", linestyle="--", linewidth=1, label=f"goal {GOAL:.2f}")
    axes.axhline(PAPER_BEST, color="grey", linestyle=":", linewidth=1, label=f"targeted-shape paper, DQN, 75k steps: {PAPER_BEST:.2f}")
    axes.set_xlabel("grasp attempt")
    axes.set_ylabel("targeted success ratio")
    axes.set_ylim(0, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title(title)
    axes.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)
    return png


def evaluate_run(run_dir: Path, episodes_per_test: int = 50, algo: str = "DQN-targeted", ts: int | None = None,
                 tests: int = 0, out: Path | None = None, curve_window: int = 50) -> dict:
    """Score a targeted run directory; writes success.csv, episodes.csv, targeted.json and
    targeted_success.png into `out` (default: the run directory) and returns the summary."""
    run_dir = Path(run_dir)
    out = Path(out) if out else run_dir
    out.mkdir(parents=True, exist_ok=True)
    outcomes = read_table(run_dir / OUTCOMES_CSV)
    episodes = episodes_from_outcomes(outcomes, first_state_stamp_ns(run_dir / ATTEMPTS_CSV))
    rows = success_rows(episodes, episodes_per_test, algo, ts, tests)
    executed = [r for r in outcomes if r["executed"] == "1"]
    summary = {
        "run_dir": str(run_dir), "algo": algo, "ts": ts,
        "grasp_attempts": sum(r["primitive"] == "grasp" for r in executed),
        "pushes": sum(r["primitive"] == "push" for r in executed),
        "rejected": len(outcomes) - len(executed),
        **summarize(episodes, rows),
    }
    atomic_write_csv(out / "success.csv", SUCCESS_FIELDS, rows)
    atomic_write_csv(out / "episodes.csv", [*Episode.__dataclass_fields__, "hit"],
                     [{**asdict(e), "hit": int(e.hit)} for e in episodes])
    atomic_write_json(out / "targeted.json", summary)
    plot_curve(episodes, rows, out / "targeted_success.png", curve_window, f"targeted success: {run_dir.name}")
    return summary


def headline(summary: dict) -> str:
    """One paragraph for a person."""
    t = summary["time_to_grasp"]

    def fmt(value, unit=""):
        return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value}{unit}"

    return (f"targeted {', '.join(summary['target_shapes']) or '?'}: {summary['episodes']} episodes, success ratio "
            f"{fmt(summary['success_ratio_mean'])} (mean of {summary['test_runs']} blocks of "
            f"{fmt(summary['episodes_per_test'])} episodes; all episodes {fmt(summary['success_ratio_all_episodes'])}); "
            f"ended by {summary['episodes_ended_by']} ({summary['wrong_lifts_with_the_target_along']} wrong lifts brought "
            f"the target up too); per successful target grasp: {fmt(t['actions']['mean'])} actions, "
            f"{fmt(t['sim_s']['mean'], ' sim s')} (medians {fmt(t['actions']['median'])}, {fmt(t['sim_s']['median'], ' s')})")


def add_arguments(parser) -> None:
    parser.add_argument("run_dir", help="run directory of `grasp_cell run --target-shape ...`")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per test run / block (default 50)")
    parser.add_argument("--tests", type=int, default=0,
                          help="score only the first TESTS blocks as test runs (a frozen-policy run; default 0: every block)")
    parser.add_argument("--ts", type=int, help="the `ts` column: training attempts of the tested policy "
                          "(default: grasp attempts so far at each block's end, a training curve)")
    parser.add_argument("--algo", default="DQN-targeted", help="the `algo` column (default DQN-targeted)")
    parser.add_argument("--out", help="directory for success.csv, episodes.csv, targeted.json and the PNG "
                          "(default: the run directory)")


def main(args) -> int:
    summary = evaluate_run(Path(args.run_dir), args.episodes, args.algo, args.ts, args.tests,
                           Path(args.out) if args.out else None)
    print(headline(summary))
    print(f"written: success.csv, episodes.csv, targeted.json, targeted_success.png in {args.out or args.run_dir}")
    return 0
