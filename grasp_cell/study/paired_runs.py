"""Two variants of the cell, each run on the same training seeds, compared seed by seed: the figures of one
`grasp_cell run` directory, the comparison of a metric between the variants (means with t intervals, the
range of the reference's seeds, the paired difference) and the success curves in one plot.

Used by the before/after checks under results/ (learning-check, network-check); each check's script fixes its
variants, seeds, criterion and wording.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig
from grasp_cell.cell.run_directory import RunDirectory
from grasp_cell.intervals import mean_ci, paired_difference
from grasp_cell.plots import read_grasp_successes, sliding_mean

WINDOWS = {"all": (0, 1000), "last500": (500, 1000)}  # grasp attempts [start, end) of a 1000-attempt run


RUN_TABLES = ("attempts.csv", "metrics.csv", "outcomes.csv", "summary.json")  # what a check keeps of a run


def keep_tables(run: Path, results: Path) -> None:
    """A run's tables (RUN_TABLES: no checkpoints, no logs) under `results`/runs/, unless it already is there."""
    target = results / "runs" / run.name
    if run.resolve() == target.resolve():
        return
    target.mkdir(parents=True, exist_ok=True)
    for name in RUN_TABLES:
        if (run / name).is_file():
            shutil.copy2(run / name, target / name)


def run_figures(run_dir: Path, windows: dict = WINDOWS, extra_ms=()) -> tuple[dict, list[float]]:
    """(figures, the run's grasp successes in order): success per window, pushes, the median update (and the
    medians of the `extra_ms` columns of attempts.csv), wall time and commit, from summary.json and attempts.csv."""
    directory = RunDirectory(run_dir)
    summary = directory.read_summary()
    successes = read_grasp_successes(directory.attempts_csv)
    rows = directory.read_attempts()
    figures = {f"success_{name}": float(np.mean(successes[a:b])) if successes[a:b] else None  # a stopped run
               for name, (a, b) in windows.items()}
    figures.update(attempts=len(successes), summary_success_rate=summary["success_rate"], pushes=summary["pushes"])
    for column in ("update_ms",) + tuple(extra_ms):
        values = [float(r[column]) for r in rows if r.get(column) not in (None, "", "nan")]
        figures[f"{column}_median"] = float(np.median(values)) if values else None
    figures.update(wall_s=summary["wall_s"], commit=summary.get("commit"))
    return figures, successes


def compare(per_seed: dict[str, dict[int, float]], reference: str, candidate: str) -> dict:
    """One metric, variant -> seed -> value: both variants' means with t intervals, the reference seeds' range,
    whether the candidate's mean lies within it (or above it: `candidate_mean_at_least_reference_min`), and the
    paired difference candidate - reference."""
    ref, cand = list(per_seed[reference].values()), list(per_seed[candidate].values())
    cand_mean = float(np.mean(cand))
    return {
        reference: mean_ci(ref), candidate: mean_ci(cand), f"{reference}_range": [min(ref), max(ref)],
        f"{candidate}_mean_within_{reference}_range": min(ref) <= cand_mean <= max(ref),
        f"{candidate}_mean_at_least_{reference}_min": cand_mean >= min(ref),
        f"{candidate}_minus_{reference}_paired": paired_difference(per_seed[candidate], per_seed[reference]),
    }


def equal_or_better(figures: dict[str, dict], name: Callable[[str, int], str], reference: str, candidate: str,
                    seeds, loss: float, windows: dict = WINDOWS) -> tuple[list[int], dict]:
    """The before/after checks' criterion on every window of `windows` (those run_figures was given), over the seeds both variants finished
    (`name(variant, seed)` keys `figures`): the seeds compared and, with two or more, per window the comparison
    and `met`, the candidate's mean at least the reference's lowest seed and the paired mean at least `loss`."""
    done = [s for s in seeds if name(reference, s) in figures and name(candidate, s) in figures]
    comparison = {}
    if len(done) >= 2:
        for metric in (f"success_{w}" for w in windows):
            per = {v: {s: figures[name(v, s)][metric] for s in done} for v in (reference, candidate)}
            c = compare(per, reference, candidate)
            paired = c[f"{candidate}_minus_{reference}_paired"]["mean"]
            c["met"] = bool(c[f"{candidate}_mean_at_least_{reference}_min"] and paired >= loss)
            comparison[metric] = c
    return done, comparison


def print_check(figures: dict[str, dict], comparison: dict, reference: str, candidate: str, done=None,
                windows: dict | None = None) -> None:
    """A check's lines for the terminal: with `windows`, each run's success per window and its pushes; then each
    window's comparison (equal_or_better); with `done`, a note when fewer than two seed pairs have finished."""
    for name, f in figures.items() if windows else ():
        shares = ", ".join(f"{w.replace('last', 'last ')} {f[f'success_{w}']:.3f}" for w in windows)
        print(f"{name}: {shares}, pushes {f['pushes']}")
    for metric, c in comparison.items():
        p = c[f"{candidate}_minus_{reference}_paired"]
        print(f"{metric}: {reference} {c[reference]['mean']:.3f} {c[reference]['ci95']}, {candidate} "
              f"{c[candidate]['mean']:.3f} {c[candidate]['ci95']}; paired {p['mean']:+.3f} {p['ci95']}; met: {c['met']}")
    if done is not None and len(done) < 2:
        print(f"{len(done)} seed pair(s) finished: the comparison needs two")


def plot_curves(curves: dict[str, list[float]], png: Path, dashed: str, title: str, window: int = 100) -> None:
    """Sliding-mean success of each run ('<variant>-...-seed<k>'), one colour per seed, the `dashed` variant dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 4.5), dpi=110)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    for name, successes in curves.items():
        variant, seed = name.split("-")[0], int(name.rsplit("seed", 1)[1])
        axes.plot(np.arange(1, len(successes) + 1), sliding_mean(successes, window), color=colours[seed % len(colours)],
                  linestyle="--" if variant == dashed else "-", label=f"{variant}, seed {seed}")
    axes.set_xlabel("grasp attempt")
    axes.set_ylabel(f"grasp success, last {window}")
    axes.set_ylim(0, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title(title)
    axes.legend(loc="lower right", ncol=2, fontsize=8)
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)
