"""The replay-tail study's summary (schema 2): summary.json, summary.md and two plots per shift protocol.

summary.json: `{"schema": 2, "protocols": {name: P}}`, P holding per strategy the per-seed numbers and, for each
statistic, the mean over seeds with its seed-level 95 % t interval; per strategy pair the paired difference
(same seeds, same scenes) with its interval; the floors and the oracle on the same post-shift scenes. Success
values are ratios in [0, 1]; recovery is in training attempts after the shift; forgetting in success points
(ratio). Only finished runs count; the missing ones show as `n` below the protocol's seeds.
"""

from __future__ import annotations

import os
import platform
from itertools import combinations
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig, atomic_write_json, atomic_write_text

from grasp_cell.cell.run import git_commit
from grasp_cell.cell.run_directory import RunDirectory, executed_grasps
from grasp_cell.plots import sliding_mean
from .protocol import FLOORS, ORACLE, STRATEGIES, TASKS, StudyProtocol
from grasp_cell.intervals import mean_ci, paired_difference

from .stats import percent

LEARNER_STATS = ("overall", "after_shift", "first200_after_shift", "forgetting", "recovery_attempts",
                 "curve_recovery_attempts", "probe_pre_final", "probe_post_final")
FIXED_STATS = ("after_shift", "first200_after_shift", "probe_pre_final", "probe_post_final")
PAIR_STATS = ("overall", "after_shift", "first200_after_shift", "probe_pre_final", "probe_post_final", "forgetting",
              "recovery_attempts", "curve_recovery_attempts")
# The replay-tail paper's figures: 2000 attempts, replay tail vs without
PAPER_TAIL, PAPER_WITHOUT = 0.89, 0.86
CURVE_WINDOW = 50
PRECISION_TARGET = 0.02  # half-width of each strategy's after-shift interval
LEVEL_TARGET = 0.05  # best learner after the shift vs the oracle


def _ci(values) -> dict:
    result = mean_ci(values)
    return {"mean": result["mean"], "ci95": result["ci95"], "n": result["n"]}


def _finished_runs(runs) -> dict:
    """(protocol, agent) -> {seed: (run, summary)} of the finished runs."""
    found: dict = {}
    for run in runs:
        summary = run.finished_summary()
        if summary is not None:
            found.setdefault((run.shift.name, run.agent), {})[run.seed] = (run, summary)
    return found


def _probe_curve(per_seed: dict, task: str, points) -> list[dict]:
    curve = []
    for point in points:
        values = [summary["probes"][task].get(str(point)) for _, summary in per_seed.values()]
        curve.append({"attempt": point, **_ci(values)})
    return curve


def protocol_summary(protocol: StudyProtocol, shift_name: str, found: dict) -> dict:
    strategies, fixed = {}, {}
    seeds_stats: dict[str, dict[int, dict]] = {}
    for agent in protocol.strategies:
        per_seed = found.get((shift_name, agent), {})
        stats = {seed: summary["statistics"] for seed, (_, summary) in sorted(per_seed.items())}
        seeds_stats[agent] = stats
        entry = {"per_seed": [stats[s] for s in sorted(stats)]}
        entry.update({key: _ci(s[key] for s in stats.values()) for key in LEARNER_STATS})
        entry["probes"] = {task: _probe_curve(per_seed, task, protocol.probe_points) for task in TASKS}
        entry["train_wall_s"] = sum(summary["train_wall_s"] for _, summary in per_seed.values())
        entry["probe_wall_s"] = sum(summary["probe_wall_s"] for _, summary in per_seed.values())
        strategies[agent] = entry
    order = [s for s in STRATEGIES if s in protocol.strategies]
    pairs = {}
    for first, second in combinations(order, 2):
        pairs[f"{first}-{second}"] = {
            key: {k: v for k, v in paired_difference({s: st[key] for s, st in seeds_stats[first].items()},
                                                     {s: st[key] for s, st in seeds_stats[second].items()}).items()}
            for key in PAIR_STATS}
    for agent in tuple(FLOORS) + (ORACLE,):
        per_seed = found.get((shift_name, agent), {})
        stats = {seed: summary["statistics"] for seed, (_, summary) in sorted(per_seed.items())}
        entry = {"per_seed": [stats[s] for s in sorted(stats)]}
        entry.update({key: _ci(s[key] for s in stats.values()) for key in FIXED_STATS})
        entry["wall_s"] = sum(summary["train_wall_s"] + summary["probe_wall_s"] for _, summary in per_seed.values())
        fixed[agent] = entry
    return {
        "shift_after": protocol.shift_after, "attempts": protocol.attempts, "seeds": list(protocol.seeds),
        "metric": protocol.protocols[shift_name].metric, "probe_points": list(protocol.probe_points),
        "probe_attempts": protocol.probe_attempts,
        "strategies": strategies, "pairs": pairs,
        "floors": {floor: fixed[floor] for floor in FLOORS}, "oracle": fixed[ORACLE],
    }


def build_summary(protocol: StudyProtocol, runs) -> dict:
    runs = list(runs)
    found = _finished_runs(runs)
    protocols = {name: protocol_summary(protocol, name, found) for name in protocol.protocols}
    wall = sum(summary["train_wall_s"] + summary["probe_wall_s"] for per_seed in found.values()
               for _, summary in per_seed.values())
    return {
        "schema": 2, "protocols": protocols,
        "study": {"name": protocol.name, "commit": git_commit(), "runs_finished": sum(len(v) for v in found.values()),
                  "runs_planned": len(runs),
                  "cell_wall_s": round(wall, 1),
                  "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
                  "paper": {"tail": PAPER_TAIL, "without": PAPER_WITHOUT}},
    }


# --- summary.md -------------------------------------------------------------------------------------

def _interval(value: dict, show) -> str:
    """'mean [lo, hi]' of a statistic, each number written by `show`; 'mean (n=N)' when too few seeds for an interval."""
    if value["mean"] is None:
        return "–"
    if value["ci95"] is None:
        return f"{show(value['mean'])} (n={value['n']})"
    lo, hi = value["ci95"]
    return f"{show(value['mean'])} [{show(lo)}, {show(hi)}]"


def _pct(value: dict) -> str:
    return _interval(value, percent)


def _count(value: dict) -> str:
    return _interval(value, lambda x: f"{x:.0f}")


def summary_markdown(summary: dict, protocol: StudyProtocol) -> str:
    study = summary["study"]
    lines = [
        f"# Replay-tail study v2 ({study['name']}): {protocol.attempts} training attempts, shift after "
        f"{protocol.shift_after}, seeds {list(protocol.seeds)}",
        "",
        f"commit {study['commit']}; {study['runs_finished']} of {study['runs_planned']} runs finished; "
        f"{study['cell_wall_s']:.0f} s of cell time in them ({study['machine']}).",
        "Success in %, mean over seeds with the seed-level 95 % t interval in brackets; n = seeds when fewer "
        "than 2. Forgetting in points, recovery in training attempts after the shift (probe: first probe point "
        "at 90 % of the final post-shift probe; curve: the last-50 training success at 90 % of the last 250).",
        "",
    ]
    for name, p in summary["protocols"].items():
        shift = protocol.protocols[name]
        lines += [f"## {name}: {shift.pre} → {shift.post} (scored by `{p['metric']}`)", "",
                  "| agent | seeds | overall | after shift | first 200 after | pre-task probe at end | "
                  "post-task probe at end | forgetting | recovery (probe) | recovery (curve) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for agent, s in p["strategies"].items():
            forgetting = s["forgetting"]
            lines.append(
                f"| {agent} | {s['after_shift']['n']} | {_pct(s['overall'])} | {_pct(s['after_shift'])} | "
                f"{_pct(s['first200_after_shift'])} | {_pct(s['probe_pre_final'])} | {_pct(s['probe_post_final'])} | "
                f"{_pct(forgetting)} | {_count(s['recovery_attempts'])} | {_count(s['curve_recovery_attempts'])} |")
        for agent, s in [*p["floors"].items(), (ORACLE, p["oracle"])]:
            label = f"floor: {agent}" if agent != ORACLE else "oracle"
            if agent in shift.skip:
                label += " (not run in this protocol)"
            lines.append(f"| {label} | {s['after_shift']['n']} | | {_pct(s['after_shift'])} | "
                         f"{_pct(s['first200_after_shift'])} | {_pct(s['probe_pre_final'])} | "
                         f"{_pct(s['probe_post_final'])} | | | |")
        lines += ["", "Paired differences (first minus second, same seeds and scenes), points:", "",
                  "| pair | seeds | overall | after shift | first 200 after | post-task probe at end | forgetting |",
                  "|---|---|---|---|---|---|---|"]
        for pair, d in p["pairs"].items():
            lines.append(f"| {pair} | {len(d['after_shift']['seeds'])} | {_pct(d['overall'])} | {_pct(d['after_shift'])} | "
                         f"{_pct(d['first200_after_shift'])} | {_pct(d['probe_post_final'])} | {_pct(d['forgetting'])} |")
        lines += ["", *targets_lines(p), ""]
    lines += [f"The replay-tail paper: {100 * PAPER_TAIL:.0f} % with replay tail vs {100 * PAPER_WITHOUT:.0f} % without, "
              "2000 attempts, one seed, no confidence interval.", ""]
    return "\n".join(lines)


def targets_lines(p: dict) -> list[str]:
    lines = []
    widths = {a: (s["after_shift"]["ci95"][1] - s["after_shift"]["ci95"][0]) / 2
              for a, s in p["strategies"].items() if s["after_shift"]["ci95"]}
    if widths:
        worst = max(widths, key=widths.get)
        met = all(w <= PRECISION_TARGET for w in widths.values()) and len(widths) == len(p["strategies"])
        lines.append(f"- Precision (after-shift half-width ≤ {100 * PRECISION_TARGET:.0f} points): "
                     f"{'met' if met else 'not met'}; widest {worst} ±{100 * widths[worst]:.1f}.")
    means = {a: s["after_shift"]["mean"] for a, s in p["strategies"].items() if s["after_shift"]["mean"] is not None}
    oracle = p["oracle"]["after_shift"]["mean"]
    if means and oracle is not None:
        best = max(means, key=means.get)
        gap = oracle - means[best]
        lines.append(f"- Level (best learner within {100 * LEVEL_TARGET:.0f} points of the oracle after the shift): "
                     f"{'met' if gap <= LEVEL_TARGET else 'not met'}; {best} {percent(means[best])} vs oracle "
                     f"{percent(oracle)}.")
    return lines


# --- plots --------------------------------------------------------------------------------------------

def _band(stacked: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mean = stacked.mean(axis=0)
    if len(stacked) < 2:
        return mean, mean, mean
    from grasp_cell.intervals import student_t_quantile

    half = student_t_quantile(0.975, len(stacked) - 1) * stacked.std(axis=0, ddof=1) / np.sqrt(len(stacked))
    return mean, mean - half, mean + half


def _scores(run_dir: Path, metric: str) -> list[float]:
    return [1.0 if r.get(metric) == "true" else 0.0 for r in executed_grasps(RunDirectory(run_dir).read_outcomes())]


def plot_protocol(protocol: StudyProtocol, name: str, found: dict, summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shift = protocol.protocols[name]
    written = []
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    for agent in protocol.agents:
        per_seed = found.get((name, agent), {})
        curves = [sliding_mean(_scores(run.files_dir, shift.metric), CURVE_WINDOW) for run, _ in per_seed.values()]
        curves = [c for c in curves if len(c)]
        if not curves:
            continue
        length = min(len(c) for c in curves)
        mean, low, high = _band(np.stack([c[:length] for c in curves]))
        offset = 0 if agent in protocol.strategies else protocol.shift_after
        attempts = np.arange(1, length + 1) + offset
        line, = axes.plot(attempts, mean, label=f"{agent} (n={len(curves)})",
                          linestyle="-" if agent in protocol.strategies else "--")
        axes.fill_between(attempts, low, high, alpha=0.15, color=line.get_color())
    axes.axvline(protocol.shift_after, color="k", linestyle=":", label="shift")
    axes.set_xlabel("training grasp attempt")
    axes.set_ylabel(f"{shift.metric} (last {CURVE_WINDOW})")
    axes.set_ylim(0, 1.02)
    axes.set_xlim(0, protocol.attempts)
    axes.grid(alpha=0.3)
    axes.legend(loc="lower left", fontsize=8)  # the shift line always has a label
    axes.set_title(f"{name}: mean over seeds, band = 95 % t interval")
    figure.tight_layout()
    path = out / f"success_vs_attempts_{name}.png"
    atomic_savefig(figure, path)
    plt.close(figure)
    written.append(path)

    p = summary["protocols"][name]
    figure, panels = plt.subplots(1, 2, figsize=(11, 4.5), dpi=110, sharey=True)
    for axes, task in zip(panels, TASKS):
        for agent, s in p["strategies"].items():
            points = [(c["attempt"], c["mean"], c["ci95"]) for c in s["probes"][task] if c["mean"] is not None]
            if not points:
                continue
            x = [a for a, _, _ in points]
            y = [m for _, m, _ in points]
            err = np.array([[m - ci[0], ci[1] - m] if ci else [0.0, 0.0] for _, m, ci in points]).T
            axes.errorbar(x, y, yerr=err, marker="o", markersize=3, capsize=2, label=agent)
        for agent, s in [*p["floors"].items(), (ORACLE, p["oracle"])]:
            value = s[f"probe_{task}_final"]["mean"]
            if value is not None:
                axes.axhline(value, linestyle="--", linewidth=1, label=agent, color="grey" if agent != ORACLE else "k")
        axes.axvline(protocol.shift_after, color="k", linestyle=":")
        axes.set_title(f"{task}-shift task probe: {shift.task(task)}", fontsize=9)
        axes.set_xlabel("training grasp attempts before the probe")
        axes.set_ylim(0, 1.02)
        axes.grid(alpha=0.3)
    panels[0].set_ylabel(f"frozen probe {shift.metric} ({protocol.probe_attempts} grasps)")
    if panels[1].get_legend_handles_labels()[0]:
        panels[1].legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    path = out / f"probes_{name}.png"
    atomic_savefig(figure, path)
    plt.close(figure)
    written.append(path)
    return written


def write_study_summary(protocol: StudyProtocol, runs, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = build_summary(protocol, runs)
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "summary.md", summary_markdown(summary, protocol))
    found = _finished_runs(runs)
    for name in protocol.protocols:
        plot_protocol(protocol, name, found, summary, out)
    return summary
