"""`grasp_cell experiment`: the replay-tail study, one command.

For every (strategy, seed) it runs the full cell over DDS (real nodes, private domain) for
`attempts` grasp attempts with the novelty schedule (training set, then novel objects mixed
in after `novelty_after`), plus the two floors (random, heuristic). It writes per-run
directories, summary.json, summary.md and success_vs_attempts.png into `out`. Finished runs
(summary.json without error and with all attempts) are skipped, so an interrupted study resumes.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from cell_contract.files import atomic_savefig, atomic_write_json, atomic_write_text
from cell_contract.shapes import OBJECT_SETS

from grasp_cell.plots import sliding_mean
from grasp_cell.cell.parallel import run_in_parallel
from grasp_cell.cell.run import RunSpec, git_commit, run_cell
from grasp_cell.cell.run_directory import RunDirectory, grasp_successes
from .stats import percent, run_statistics, strategy_summary

FLOORS = ("random", "heuristic")


@dataclass
class Protocol:
    attempts: int = 2000
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    strategies: list[str] = field(default_factory=lambda: ["tail", "prioritized", "uniform"])
    floors: list[str] = field(default_factory=lambda: list(FLOORS))
    novelty_after: int | None = None  # default: half of attempts
    novelty_set: str = "mixed"
    num_objects: int = 8
    policy_params: dict = field(default_factory=dict)  # extra policy_node parameters

    def __post_init__(self) -> None:
        if self.novelty_after is None:
            self.novelty_after = self.attempts // 2


def load_protocol(args) -> Protocol:
    values = {}
    if args.protocol:
        values.update(yaml.safe_load(Path(args.protocol).read_text()) or {})
    for key in ("attempts", "seeds", "strategies", "floors", "novelty_after", "novelty_set", "num_objects"):
        value = getattr(args, key, None)
        if value is not None:
            values[key] = value
    return Protocol(**values)


def run_specs(protocol: Protocol, out: Path, record: bool) -> list[tuple[str, int, RunSpec]]:
    specs = []
    for strategy in protocol.strategies + protocol.floors:
        for seed in protocol.seeds:
            name = f"{strategy}-seed{seed}"
            run_dir = (out / name).resolve()
            sim = {"seed": seed, "num_objects": protocol.num_objects, "object_set": "train", "camera_rate": 0.5,
                   "novelty_after": protocol.novelty_after, "novelty_set": protocol.novelty_set}
            params = {"grasp_sim_node": sim, "heightmap_node": {}}
            if strategy in FLOORS:
                params["scripted_policy"] = {"mode": strategy, "seed": seed}
            else:
                params["policy_node"] = {"seed": seed, "replay": strategy, "run_dir": str(run_dir),
                                         **protocol.policy_params}
            specs.append((strategy, seed, RunSpec(name=name, attempts=protocol.attempts, out=out,
                                                  node_params=params, record=record)))
    return specs


def _finished(spec: RunSpec) -> bool:
    directory = RunDirectory(spec.run_dir)
    if not directory.summary_json.exists():
        return False
    summary = directory.read_summary()
    return not summary.get("error") and summary.get("attempts", 0) >= spec.attempts


def _execute(spec: RunSpec, stop: threading.Event) -> dict:
    if stop.is_set():
        return {"error": "interrupted before it started"}
    if spec.run_dir.exists():  # an unfinished run starts over: its partial outcomes are not comparable
        shutil.rmtree(spec.run_dir)
    return run_cell(spec, stop=stop)


def summarise(protocol: Protocol, specs, out: Path, wall_s: float) -> dict:
    per_strategy: dict[str, dict[int, dict]] = {}
    curves: dict[str, list[np.ndarray]] = {}
    for strategy, seed, spec in specs:
        if not _finished(spec):  # a killed or failed run's shorter record would skew the means
            continue
        directory = RunDirectory(spec.run_dir)
        successes = grasp_successes(directory.read_outcomes())[: protocol.attempts]
        run_summary = directory.read_summary()
        stats = run_statistics(successes, protocol.novelty_after)
        stats["pushes"] = run_summary.get("pushes")
        stats["attempts_per_s"] = run_summary.get("attempts_per_s")
        stats["wall_s"] = run_summary.get("wall_s")
        stats["commit"] = run_summary.get("commit")  # runs resumed later may come from other commits
        per_strategy.setdefault(strategy, {})[seed] = stats
        curves.setdefault(strategy, []).append(sliding_mean(successes, 50))
    summary = {
        "protocol": {**asdict(protocol), "commit": git_commit(), "wall_s": round(wall_s, 1),
                     "runs_wall_s": round(sum(st["wall_s"] or 0.0 for runs in per_strategy.values()
                                              for st in runs.values()), 1),
                     "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}"},
        "strategies": {s: strategy_summary(runs) for s, runs in per_strategy.items()},
    }
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "summary.md", summary_markdown(summary))
    if curves:
        plot_study(curves, protocol, out / "success_vs_attempts.png")
    return summary


def summary_markdown(summary: dict) -> str:
    p = summary["protocol"]
    commits = {run.get("commit") or "?" for st in summary["strategies"].values() for run in st["per_seed"].values()}
    lines = [
        f"# Replay-tail study: {p['attempts']} grasp attempts x seeds {p['seeds']}, novelty "
        f"({p['novelty_set']}) after attempt {p['novelty_after']}",
        "",
        f"commit {p['commit']} (runs: {', '.join(sorted(commits)) or '?'}), {p.get('runs_wall_s')} s of cell time over "
        f"the runs ({p['wall_s']} s in the last invocation). Success in %, mean ± std over seeds.",
        "",
        "| strategy | overall | after novelty | first 200 after novelty | last 500 | attempts to 80 % | pushes/run | attempts/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["strategies"].items():
        per_seed = s["per_seed"].values()
        pushes = np.mean([r["pushes"] or 0 for r in per_seed]) if per_seed else 0
        rate = np.mean([r["attempts_per_s"] or 0 for r in per_seed]) if per_seed else 0
        lines.append(
            f"| {name} | {percent(s['overall_mean'])} ± {percent(s['overall_std'])} | "
            f"{percent(s['after_novelty_mean'])} ± {percent(s['after_novelty_std'])} | "
            f"{percent(s['first_200_after_novelty_mean'])} | {percent(s['last_500_mean'])} | "
            f"{s['attempts_to_80'] if s['attempts_to_80'] is not None else '–'} | {pushes:.0f} | {rate:.2f} |")
    lines += ["", "The replay-tail paper (seed 000): 89 % average grasp success with replay tail vs 86 % without, 2000 attempts.", ""]
    return "\n".join(lines)


def plot_study(curves: dict[str, list[np.ndarray]], protocol: Protocol, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 4.5), dpi=110)
    for strategy, runs in curves.items():
        length = min(len(r) for r in runs)
        if length == 0:
            continue
        stacked = np.stack([r[:length] for r in runs])
        attempts = np.arange(1, length + 1)
        mean = stacked.mean(axis=0)
        axes.plot(attempts, mean, label=strategy, linestyle="--" if strategy in FLOORS else "-")
        if len(runs) > 1:
            axes.fill_between(attempts, stacked.min(axis=0), stacked.max(axis=0), alpha=0.15)
    if protocol.novelty_after:
        axes.axvline(protocol.novelty_after, color="k", linestyle=":", label="novel objects mixed in")
    axes.set_xlabel("grasp attempt")
    axes.set_ylabel("grasp success (last 50)")
    axes.set_ylim(0, 1.02)
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right", fontsize=8)
    axes.set_title("success vs attempts: mean over seeds, band = min..max")
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)


def add_arguments(parser) -> None:
    parser.add_argument("--protocol", help="YAML file with protocol fields (attempts, seeds, strategies, ...)")
    parser.add_argument("--attempts", type=int, help="grasp attempts per run (default 2000)")
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds (default 0 1 2)")
    parser.add_argument("--strategies", nargs="+", help="replay strategies (default tail prioritized uniform)")
    parser.add_argument("--floors", nargs="*", help="floors to run: random heuristic (default both)")
    parser.add_argument("--novelty-after", dest="novelty_after", type=int, help="default: half of attempts")
    parser.add_argument("--novelty-set", dest="novelty_set", choices=OBJECT_SETS)
    parser.add_argument("--num-objects", dest="num_objects", type=int)
    parser.add_argument("--out", default="runs/study", help="study directory (default runs/study)")
    parser.add_argument("--parallel", type=int, default=1, help="cells at once, each on its own DDS domain (default 1)")
    parser.add_argument("--record", action="store_true", help="bag every run")
    parser.add_argument("--summary-only", action="store_true", help="run nothing: tabulate and plot the runs of "
                            "the protocol that finished (e.g. a subset of seeds or strategies)")


def main(args) -> int:
    protocol = load_protocol(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = run_specs(protocol, out, args.record)
    if getattr(args, "summary_only", False):
        summarise(protocol, specs, out, 0.0)
        print((out / "summary.md").read_text())
        return 0
    todo = [spec for _, _, spec in specs if not _finished(spec)]
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already finished; {len(todo)} to go, "
          f"{args.parallel} at a time", flush=True)
    for position, spec in enumerate(todo):
        spec.progress_position = position % max(1, args.parallel)
    start = time.monotonic()
    errors = run_in_parallel(todo, _execute, args.parallel, lambda spec: spec.name, error_chars=500)
    summarise(protocol, specs, out, time.monotonic() - start)
    print((out / "summary.md").read_text())
    for error in errors:
        print(f"run failed: {error}")
    return 1 if errors else 0
