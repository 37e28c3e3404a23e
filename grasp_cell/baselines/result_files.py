"""The files a `grasp_cell baselines` run writes into `out`, each to a temporary name and renamed into place,
rewritten after every checkpoint so a stopped run keeps what it measured:

- `success_<algo>.csv`: `algo,ts,#episodes,success`, one row per test run (the paper's format);
- `time_to_grasp_<algo>.csv`: `algo,ts,run,episode,sim_seconds,actions`, one row per successful test
  episode (sim seconds from the settled scene to the settled lift, and attempts used);
- `train_<algo>.csv`: every training attempt (`step,episode,reward,success,lifted,object_shape,actions`);
- `summary.json`: per algorithm: settings, hyperparameters, wall time, and per checkpoint the mean / std
  success ratio over test runs and the mean time to grasp (merged with the other algorithms' entries);
- `success_ratio.png`: success ratio vs training attempts of every algorithm with a CSV in `out`.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from cell_contract.files import atomic_savefig, atomic_write_csv, atomic_write_json
from cell_contract.run_tables import SUMMARY_JSON, read_document, read_table
from policy_node.precision import cpu_has_native_bf16

from .config import ALGO_LABELS, BaselineConfig
from .evaluation import EpisodeResult, checkpoint_summary

SUCCESS_HEADER = ("algo", "ts", "#episodes", "success")
TIME_HEADER = ("algo", "ts", "run", "episode", "sim_seconds", "actions")
TRAIN_HEADER = ("step", "episode", "reward", "success", "lifted", "object_shape", "actions")
PLOT_NAME = "success_ratio.png"


class ResultWriter:
    """Collects checkpoints and training attempts, rewrites every output file at each checkpoint."""

    def __init__(self, config: BaselineConfig, hyperparameters: dict, env_options: dict) -> None:
        self.config = config
        self.label = ALGO_LABELS[config.algo]
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.hyperparameters = hyperparameters
        self.env_options = env_options
        self.success_rows: list[tuple] = []
        self.time_rows: list[tuple] = []
        self.train_rows: list[tuple] = []
        self.checkpoints: list[dict] = []
        self.started = time.perf_counter()
        self.eval_seconds = 0.0
        self.train_episodes = 0
        self.gradient_updates = 0  # set by the trainer: optimizer steps taken (0 = it never learnt)
        self.test: dict | None = None  # the targeted test's document, once it ran

    def record_attempt(self, step: int, reward: float, info: dict, episode_over: bool) -> None:
        self.train_rows.append((step, self.train_episodes, reward, int(info["success"]), int(info["lifted"]),
                                info["object_shape"], info["actions"]))
        self.train_episodes += int(episode_over)

    def record_checkpoint(self, ts: int, results: list[list[EpisodeResult]], eval_seconds: float) -> dict:
        self.eval_seconds += eval_seconds
        for run, episodes in enumerate(results):
            self.success_rows.append((self.label, ts, len(episodes), round(sum(e.success for e in episodes) / len(episodes), 4)))
            for index, e in enumerate(episodes):
                if e.success:
                    self.time_rows.append((self.label, ts, run, index, round(e.sim_seconds, 4), e.actions))
        summary = checkpoint_summary(ts, results)
        self.checkpoints.append(summary)
        self.flush()
        return summary

    def flush(self) -> None:
        algo = self.config.algo
        atomic_write_csv(self.out / f"success_{algo}.csv", SUCCESS_HEADER, self.success_rows)
        atomic_write_csv(self.out / f"time_to_grasp_{algo}.csv", TIME_HEADER, self.time_rows)
        atomic_write_csv(self.out / f"train_{algo}.csv", TRAIN_HEADER, self.train_rows)
        summary_path = self.out / SUMMARY_JSON
        summary = {}
        if summary_path.is_file():
            try:
                summary = read_document(summary_path)
            except ValueError:
                summary = {}  # a foreign or broken file is replaced, not merged
        wall = time.perf_counter() - self.started
        train_lifts = [row for row in self.train_rows if row[4]]
        summary[algo] = {
            "label": self.label,
            "config": asdict(self.config),
            "env": self.env_options,
            "hyperparameters": self.hyperparameters,
            "attempts": len(self.train_rows),
            "train_episodes": self.train_episodes,
            "train_target_lifts": sum(row[3] for row in self.train_rows),
            "train_wrong_lifts": sum(1 for row in train_lifts if not row[3]),
            "gradient_updates": int(self.gradient_updates),
            "wall_seconds": round(wall, 1),
            "eval_wall_seconds": round(self.eval_seconds, 1),
            "machine": {"cores": os.cpu_count(), "torch_threads": self.config.threads, "python": platform.python_version(),
                        "torch": torch.__version__, "cpu_native_bf16": cpu_has_native_bf16()},
            "checkpoints": self.checkpoints,
            "test": self.test,
        }
        atomic_write_json(summary_path, summary, sort_keys=True)
        plot_success_ratio(self.out)


def read_success_csvs(out: Path) -> dict[str, dict[int, list[float]]]:
    """algo label -> ts -> success ratios of the test runs, from every success_*.csv in `out`."""
    curves: dict[str, dict[int, list[float]]] = {}
    for path in sorted(Path(out).glob("success_*.csv")):
        for row in read_table(path):
            curves.setdefault(row["algo"], {}).setdefault(int(row["ts"]), []).append(float(row["success"]))
    return curves


def plot_success_ratio(out: Path) -> Path | None:
    """Success ratio (mean +- std over test runs) vs training attempts, every algorithm side by side."""
    curves = read_success_csvs(out)
    if not curves:
        return None
    # imported here, as grasp_cell/plots.py does: the headless backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4), dpi=110)
    all_ts = sorted({ts for curve in curves.values() for ts in curve})
    spacing = min(np.diff(all_ts)) if len(all_ts) > 1 else max(all_ts[0], 1)
    offset_step = 0.06 * spacing  # nudge the algorithms apart so their error bars do not overlap
    for k, (label, curve) in enumerate(sorted(curves.items())):
        ts = np.array(sorted(curve), dtype=float)
        means = np.array([np.mean(curve[t]) for t in sorted(curve)])
        stds = np.array([np.std(curve[t]) for t in sorted(curve)])
        shift = (k - (len(curves) - 1) / 2) * offset_step
        axes.errorbar(ts + shift, means, yerr=stds, marker="o", capsize=3, label=label)
    axes.set_xlabel("training attempts (env steps)")
    axes.set_ylabel("success ratio (target lifted / test episodes)")
    axes.set_ylim(-0.02, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title("GraspCell-v0: average success ratio vs timesteps")
    axes.legend(loc="best")
    figure.tight_layout()
    png = Path(out) / PLOT_NAME
    atomic_savefig(figure, png)
    plt.close(figure)
    return png
