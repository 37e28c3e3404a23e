"""`grasp_cell study`: the replay-tail study with a shift, frozen probes and paired seeds (protocol schema 2).

For every (shift protocol, agent, seed) it runs the real cell over DDS, one cell at a time, segment by
segment (see grasp_cell.study.protocol): train to the next probe point from the previous segment's
checkpoint, then probe the frozen policy on the pre-shift and the post-shift task's fixed scenes. A run
directory `out/<protocol>/<agent>-seed<k>/` holds one cell directory per step (`seg-<i>-<start>-<stop>`,
`probe-<point>-<task>`) and, once every step is done, the run's outcomes.csv, metrics.csv, probes.csv and
summary.json.

Resuming: a step is done when its cell directory has a summary.json without error and with its attempts
(and, for a training segment, its checkpoint); done steps are skipped, a step that is not done is deleted
and run again from the previous checkpoint, so a killed run restarts cleanly at the step it was in.
Finished runs (a summary.json naming the run with the protocol's attempts scored, in the run directory or
in the copy committed under --results) are skipped.
Checkpoints of a segment are deleted once the next segment and its probes are done (the last segment's
stays: the trained policy).
"""

from __future__ import annotations

import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from cell_contract.files import atomic_write_csv

from grasp_cell.cell.run import RunSpec, git_commit, run_cell
from grasp_cell.cell.run_directory import OUTCOME_COLUMNS, RunDirectory, is_executed_grasp
from .protocol import ORACLE, TASKS, ProtocolError, ShiftProtocol, StudyProtocol, is_learner, load_protocol, subset
from .stats import (curve_recovery_attempts, forgetting, recovery_attempts, window_mean)

FIRST_AFTER_SHIFT = 200  # the "first 200 after the shift" window
METRICS_BLOCK = 50  # attempts per metrics.csv row, as the policy writes it
RUN_FILES = ("outcomes.csv", "metrics.csv", "probes.csv", "summary.json")


@dataclass(frozen=True)
class Step:
    kind: str  # "train" | "probe"
    name: str  # the cell directory's name inside the run directory
    attempts: int
    start: int = 0  # train: first training attempt (0-based); probe: the probe point
    stop: int = 0
    index: int = 0  # train: segment index
    task: str = ""  # probe: pre | post


@dataclass(frozen=True)
class StudyRun:
    protocol: StudyProtocol
    shift: ShiftProtocol
    agent: str
    seed: int
    out: Path
    published: Path | None = None  # the results tree (--results) where finished runs are committed

    @property
    def name(self) -> str:
        return f"{self.agent}-seed{self.seed}"

    @property
    def run_dir(self) -> Path:
        return self.out / self.shift.name / self.name

    @property
    def files_dir(self) -> Path:
        """Where the finished run's files are: its run directory, or else its copy in the results tree (a
        fresh clone has the committed runs there and no run directories); the run directory when neither
        holds this run's finished summary."""
        found = self._finished_copy()
        return found[0] if found is not None else self.run_dir

    def _finished_copy(self) -> tuple[Path, dict] | None:
        """The first of the run directory and its committed copy that holds this run's finished summary."""
        copies = [self.published / "runs" / self.shift.name / self.name] if self.published is not None else []
        for directory in (self.run_dir, *copies):
            summary = self._finished_summary_in(directory)
            if summary is not None:
                return directory, summary
        return None

    @property
    def learner(self) -> bool:
        return is_learner(self.agent)

    def steps(self) -> list[Step]:
        p = self.protocol
        steps = []
        if not self.learner:  # a fixed rule: one probe per task, then the post-shift segments
            steps += [Step("probe", f"probe-fixed-{task}", p.probe_attempts, task=task) for task in TASKS]
        for index, start, stop in p.segments(self.learner):
            if self.learner and start == 0:
                steps += [Step("probe", f"probe-{0:04d}-{task}", p.probe_attempts, start=0, task=task) for task in TASKS]
            steps.append(Step("train", f"seg-{index:02d}-{start:04d}-{stop:04d}", stop - start, start, stop, index))
            if self.learner:
                steps += [Step("probe", f"probe-{stop:04d}-{task}", p.probe_attempts, start=stop, task=task)
                          for task in TASKS]
        return steps

    def train_step_before(self, step: Step) -> Step | None:
        """The training segment whose checkpoint `step` starts from (None: a fresh network)."""
        previous = None
        for candidate in self.steps():
            if candidate == step:
                return previous
            if candidate.kind == "train":
                previous = candidate
        raise ValueError(f"{step} is not a step of {self.name}")

    # --- cell parameters ------------------------------------------------------------------
    def _policy_params(self, cell_dir: Path, attempts: int, task: str) -> dict:
        p, shift = self.protocol, self.shift
        if self.learner:
            params = {**p.learner, **shift.policy, "seed": self.seed, "replay": self.agent, "run_dir": str(cell_dir),
                      "max_attempts": attempts, "checkpoint_every": 0}
            target = shift.task(task).get("target_shape")
            if target:
                params["target_shape"] = target
            return {"policy_node": params}
        return {"scripted_policy": {"mode": self.agent, "seed": self.seed}}

    def spec(self, step: Step) -> RunSpec:
        cell_dir = (self.run_dir / step.name).resolve()
        p = self.protocol
        if step.kind == "train":
            task = p.segment_task(step.start)
            sim = {**p.sim, **self.shift.task(task), "seed": p.segment_seed(self.seed, step.index)}
        else:
            task = step.task
            sim = {**p.sim, **p.probe_sim, **self.shift.task(task), "seed": p.probe_seeds[task]}
        params = {"grasp_sim_node": sim, "heightmap_node": {}, **self._policy_params(cell_dir, step.attempts, task)}
        if self.learner:
            policy = params["policy_node"]
            before = self.train_step_before(step)
            if before is not None:
                policy["init_checkpoint"] = str((self.run_dir / before.name / "checkpoints").resolve())
            if step.kind == "probe":
                policy.update({**p.probe_policy, "eval": True})
        return RunSpec(name=step.name, attempts=step.attempts, out=self.run_dir.resolve(), node_params=params)

    # --- state on disk --------------------------------------------------------------------
    def finished_summary(self) -> dict | None:
        """The finished run's summary.json, or None: none yet, or one another protocol left there (it names
        another run or scored another number of attempts)."""
        found = self._finished_copy()
        return found[1] if found is not None else None

    def _finished_summary_in(self, directory: Path) -> dict | None:
        summary = RunDirectory(directory).summary_or_none()
        if not isinstance(summary, dict) or not isinstance(summary.get("statistics"), dict):
            return None
        scored = sum(step.attempts for step in self.steps() if step.kind == "train")
        mine = (summary.get("protocol"), summary.get("agent"), summary.get("seed")) == (self.shift.name, self.agent,
                                                                                      self.seed)
        return summary if mine and summary["statistics"].get("attempts") == scored else None

    def finished(self) -> bool:
        return self.finished_summary() is not None

    def step_done(self, step: Step) -> bool:
        cell_dir = self.run_dir / step.name
        summary = RunDirectory(cell_dir).summary_or_none()
        if summary is None or summary.get("error") or (summary.get("attempts") or 0) < step.attempts:
            return False
        if step.kind == "train" and self.learner:
            return (cell_dir / "checkpoints" / "agent.pt").is_file() or self._later_segment_done(step)
        return True

    def _later_segment_done(self, step: Step) -> bool:
        later = [s for s in self.steps() if s.kind == "train" and s.index > step.index]
        return bool(later) and self.step_done(later[0])

    def drop_checkpoints_before(self, step: Step) -> None:
        """Once `step` (a segment) and its probes are done, the previous segment's checkpoint is not needed."""
        before = self.train_step_before(step)
        if before is not None:
            shutil.rmtree(self.run_dir / before.name / "checkpoints", ignore_errors=True)


# --- the run's outputs --------------------------------------------------------------------------

def scored(rows: list[dict], metric: str, limit: int | None = None) -> tuple[list[dict], list[float]]:
    """The rows up to and including the `limit`-th executed grasp, and the 0/1 score of each grasp."""
    kept, scores = [], []
    for row in rows:
        if limit is not None and len(scores) >= limit:
            break
        kept.append(row)
        if is_executed_grasp(row):
            scores.append(1.0 if row.get(metric) == "true" else 0.0)
    return kept, scores


def run_statistics(run: StudyRun, successes: list[float], probes: dict[str, dict[int, float]]) -> dict:
    """One run's numbers. A learner's successes cover every training attempt; a fixed rule's only the
    attempts after the shift (it learns nothing before), so its `overall` is None."""
    p = run.protocol
    shift = p.shift_after
    after = successes[shift:] if run.learner else successes
    stats = {
        "seed": run.seed, "attempts": len(successes),
        "overall": window_mean(successes, 0) if run.learner else None,
        "after_shift": window_mean(after, 0),
        "first200_after_shift": window_mean(after, 0, FIRST_AFTER_SHIFT),
        "forgetting": None, "recovery_attempts": None, "curve_recovery_attempts": None,
    }
    if run.learner:
        stats["forgetting"] = forgetting(probes["pre"], shift, p.attempts)
        stats["recovery_attempts"] = recovery_attempts(probes["post"], shift, p.recovery_final_points)
        stats["curve_recovery_attempts"] = curve_recovery_attempts(successes, shift)
    final = p.attempts if run.learner else -1  # a fixed rule's one probe per task is filed under -1
    stats["probe_pre_final"] = probes["pre"].get(final)
    stats["probe_post_final"] = probes["post"].get(final)
    return stats


def finish_run(run: StudyRun, cells: dict[str, dict]) -> dict:
    """Combine the steps' cells into the run's outcomes.csv, metrics.csv, probes.csv and summary.json."""
    from policy_node.attempt_log import write_metrics_csv  # the policy's metrics.csv format, one writer

    metric = run.shift.metric
    rows, successes, probe_rows = [], [], []
    probes: dict[str, dict[int, float]] = {task: {} for task in TASKS}
    for step in run.steps():
        cell_rows = RunDirectory(run.run_dir / step.name).read_outcomes()
        kept, scores = scored(cell_rows, metric, step.attempts)
        if step.kind == "train":
            rows += [{"segment": step.index, **row} for row in kept]
            successes += scores
        else:
            point = step.start if run.learner else -1
            rate = sum(scores) / len(scores) if scores else None
            probes[step.task][point] = rate
            probe_rows.append({"attempt": point if run.learner else "", "task": step.task, "grasps": len(scores),
                               "successes": int(sum(scores)), "rate": "" if rate is None else f"{rate:.4f}",
                               "probe_seed": run.protocol.probe_seeds[step.task]})
    directory = RunDirectory(run.run_dir)
    directory.write_outcomes(rows, ("segment", *OUTCOME_COLUMNS))
    write_metrics_csv(directory.metrics_csv, f"DQN-{run.agent}" if run.learner else run.agent, successes,
                      METRICS_BLOCK)
    atomic_write_csv(run.run_dir / "probes.csv", ("attempt", "task", "grasps", "successes", "rate", "probe_seed"),
                     probe_rows)
    training = [cells[s.name] for s in run.steps() if s.kind == "train"]
    summary = {
        "protocol": run.shift.name, "agent": run.agent, "seed": run.seed, "metric": metric,
        "statistics": run_statistics(run, successes, probes),
        "probes": {task: {str(k): v for k, v in values.items()} for task, values in probes.items()},
        "pushes": sum(c.get("pushes") or 0 for c in training),
        "train_wall_s": round(sum(c.get("wall_s") or 0.0 for c in training), 1),
        "probe_wall_s": round(sum(c.get("wall_s") or 0.0 for n, c in cells.items()
                                  if n.startswith("probe-")), 1),
        "commits": sorted({c.get("commit") or "unknown" for c in cells.values()}),
        "finished_commit": git_commit(),
    }
    directory.write_summary(summary)
    return summary


# --- execution ----------------------------------------------------------------------------------

def _log(text: str) -> None:
    print(f"{time.strftime('%H:%M:%S')} {text}", flush=True)


def execute_run(run: StudyRun, stop: threading.Event, show_progress: bool) -> str | None:
    """Every step of one run that is not done yet; the error that stopped it, or None."""
    steps = run.steps()
    cells = {}
    redo = False  # once one step is redone, every later step depends on it and is redone too
    for position, step in enumerate(steps):
        cell_dir = run.run_dir / step.name
        if not redo and run.step_done(step):
            cells[step.name] = RunDirectory(cell_dir).read_summary()
            continue
        redo = True
        if stop.is_set():
            return "interrupted"
        if cell_dir.exists():  # a step that did not finish: its partial outcomes are not comparable
            shutil.rmtree(cell_dir)
        _log(f"{run.shift.name}/{run.name}: {step.name} ({position + 1}/{len(steps)})")
        summary = run_cell(run.spec(step), show_progress=show_progress, stop=stop)
        if summary.get("error"):
            return f"{step.name}: {str(summary['error'])[:1000]}"
        if (summary.get("attempts") or 0) < step.attempts:
            return f"{step.name}: {summary.get('attempts')} of {step.attempts} attempts"
        cells[step.name] = summary
        if step.kind == "probe" and run.learner and step.task == TASKS[-1]:
            train = next((s for s in steps if s.kind == "train" and s.stop == step.start), None)
            if train is not None:
                run.drop_checkpoints_before(train)
    finish_run(run, cells)
    return None


def run_tiers(protocol: StudyProtocol) -> list[tuple[str, ...]]:
    """The agents in the order their runs go: the first two strategies, then the floors and the oracle (cheap,
    and the level target needs them), then each further strategy; a cut thus removes strategies, not seeds."""
    fixed = protocol.floors + ((ORACLE,) if protocol.oracle else ())
    tiers = [protocol.strategies[:2], fixed] + [(s,) for s in protocol.strategies[2:]]
    return [tier for tier in tiers if tier]


def study_runs(protocol: StudyProtocol, out: Path, published: Path | None = None) -> list[StudyRun]:
    """Tier by tier (run_tiers), seed by seed inside a tier, each shift protocol; a run already committed
    under `published` (the results tree) counts as finished."""
    return [StudyRun(protocol, shift, agent, seed, out, published) for tier in run_tiers(protocol)
            for seed in protocol.seeds
            for shift in protocol.protocols.values() for agent in tier if agent not in shift.skip]


def selected_runs(full: StudyProtocol, part: StudyProtocol, out: Path, published: Path | None = None) -> list[StudyRun]:
    """The full protocol's runs, in its order, restricted to a subset of it (`subset`): a run of
    `--agents prioritized uniform` keeps the full protocol's tiers, where tiering the subset on its own
    would put its first two strategies in one tier and run them seed by seed together."""
    return [run for run in study_runs(full, out, published)
            if run.shift.name in part.protocols and run.seed in part.seeds and run.agent in part.agents]


def publish_run(run: StudyRun, results: Path) -> None:
    """Copy a finished run's files into the results tree (results/<study>/runs/<protocol>/<agent>-seed<k>/)."""
    target = results / "runs" / run.shift.name / run.name
    target.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        shutil.copyfile(run.run_dir / name, target / name)


def add_arguments(parser) -> None:
    parser.add_argument("--protocol", required=True, help="study protocol YAML (schema 2), e.g. "
                        "results/study-v2/protocol.yaml")
    parser.add_argument("--out", default="runs/study-v2", help="where the runs go (default runs/study-v2)")
    parser.add_argument("--results", help="also copy each finished run's outcomes.csv, metrics.csv, probes.csv and "
                        "summary.json here (under runs/) and write summary.json, summary.md and the plots here")
    parser.add_argument("--protocols", nargs="+", help="only these shift protocols (default: all)")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds (default: the protocol's)")
    parser.add_argument("--agents", nargs="+", help="only these strategies / floors / oracle (default: all)")
    parser.add_argument("--max-runs", type=int, help="stop after this many runs finished in this invocation")
    parser.add_argument("--summary-only", action="store_true", help="run nothing: tabulate and plot the finished runs")
    parser.add_argument("--plan", action="store_true", help="print the runs and their state, run nothing")


def main(args) -> int:
    from .summary import write_study_summary

    try:
        full = load_protocol(args.protocol)
        protocol = subset(full, args.protocols, args.seeds, args.agents)
    except ProtocolError as error:
        print(f"grasp_cell study: {error}", file=sys.stderr)
        return 2
    out = Path(args.out)
    results = Path(args.results) if args.results else out
    published = Path(args.results) if args.results else None
    runs = selected_runs(full, protocol, out, published)
    if args.plan or args.summary_only:
        if args.plan:
            for run in runs:
                done = sum(run.step_done(s) for s in run.steps())
                print(f"{run.shift.name}/{run.name}: {'finished' if run.finished() else f'{done}/{len(run.steps())} steps'}")
        if args.summary_only:
            write_study_summary(full, study_runs(full, out, published), results)
            print((results / "summary.md").read_text())
        return 0
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM,)}
    todo = [run for run in runs if not run.finished()]
    _log(f"{len(runs)} runs, {len(runs) - len(todo)} finished; {len(todo)} to go, one cell at a time")
    errors, finished = [], 0
    try:
        for run in todo:
            if stop.is_set() or (args.max_runs is not None and finished >= args.max_runs):
                break
            started = time.monotonic()
            try:
                error = execute_run(run, stop, show_progress=sys.stderr.isatty())
            except KeyboardInterrupt:
                stop.set()
                error = "interrupted"
            if error:
                errors.append(f"{run.shift.name}/{run.name}: {error}")
                _log(f"{run.shift.name}/{run.name} not finished: {error}")
                if stop.is_set() or error.endswith("interrupted"):
                    break
                continue
            finished += 1
            _log(f"{run.shift.name}/{run.name} finished in {time.monotonic() - started:.0f} s")
            if args.results:
                publish_run(run, results)
            write_study_summary(full, study_runs(full, out, published), results)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if errors:
        for error in errors:
            print(f"not finished: {error}")
        print("rerun the same command to resume: finished steps and runs are kept")
    return 1 if errors else 0
