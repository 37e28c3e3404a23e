"""`grasp_cell run`: the whole cell in one command, with a progress bar.

Starts grasp_sim_node, heightmap_node and policy_node as processes on a private DDS
domain, runs N grasp attempts, stops everything cleanly and leaves in runs/<name>/:
attempts.csv and metrics.csv (the policy's), outcomes.csv (every outcome the sim
published), learning_curve.png, summary.json, checkpoints/ and logs/. A targeted run (the sim reported a
target_shape) also gets the targeted-shape paper's metrics (targeted_metrics): success.csv, episodes.csv,
targeted.json, targeted_success.png, and summary.json["targeted"].
"""

from __future__ import annotations

from cell_contract.shapes import OBJECT_SETS, SHAPES

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from cell_contract import names
from cell_contract.dds import cell_environment, private_domain_id
from cell_contract.files import atomic_write_csv, atomic_write_json
from cell_contract.names import LEARNER_FILE
from cell_contract.outcome import ALL_OUTCOME_KEYS

from .launcher import (FROZEN_POLICY_PARAMS, POLICY_NODES, CellProcesses, ViewerProcess, params_file_record,
                       start_viewer)
from .monitor import OutcomeMonitor
from grasp_cell.plots import plot_learning_curve
from grasp_cell.targeted.metrics import evaluate_run, headline, read_rows

GRAPH_TIMEOUT_S = 30.0  # for the monitor (and recorder) to discover the sim's and heightmap's publishers
STALL_TIMEOUT_S = 180.0  # no executed action for this long = the cell is stuck; stop and say so
_ENV_PREFIXES = ("ROS_", "RMW_", "FASTRTPS")


@dataclass
class RunSpec:
    name: str
    attempts: int
    out: Path = Path("runs")
    node_params: dict[str, dict] = field(default_factory=dict)
    params_file: str | None = None
    record: bool = False
    resume: bool = False
    domain_id: int | None = None
    progress_position: int = 0
    # > 0: stop after this many scene resets (test runs, `grasp_cell evaluate`) instead of after `attempts` grasps
    scene_resets: int = 0
    view: bool = False  # `grasp_cell view` beside the cell (web viewer; the recording in run_dir/view.rrd)

    @property
    def run_dir(self) -> Path:
        return Path(self.out) / self.name


class BackgroundRecorder:
    """A BagRecorder spinning on its own thread while the run goes on."""

    def __init__(self, output: Path, domain: int, topics=None):
        from grasp_cell.bags.record import DEFAULT_TOPICS, BagRecorder

        self.recorder = BagRecorder(output, "mcap", topics or DEFAULT_TOPICS, domain_id=domain)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="recorder", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.recorder.spin_for(0.2)

    def stop(self) -> dict[str, int]:
        self._stop.set()
        self._thread.join()
        return self.recorder.close()


OUTCOME_COLUMNS = ("primitive", "executed", "message", "stamp_ns", *ALL_OUTCOME_KEYS)


def outcome_rows(outcomes) -> list[dict]:
    """Outcomes as outcomes.csv rows: every value a string, as the file reads back."""
    return [{"primitive": o.primitive, "executed": str(int(o.executed)), "message": o.message,
             "stamp_ns": str(o.stamp_ns), **o.to_values()} for o in outcomes]


read_outcomes_csv = read_rows


def grasp_successes(outcome_rows: list[dict]) -> list[float]:
    """0/1 per executed grasp attempt, in order."""
    return [1.0 if r["success"] == "true" else 0.0 for r in outcome_rows
            if r["primitive"] == "grasp" and r["executed"] == "1"]


def git_commit() -> str:
    """The repository's short HEAD, for the record ('unknown' outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[2]).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _wait_for_listeners(cell: CellProcesses, monitor: OutcomeMonitor, recording: BackgroundRecorder | None,
                        viewer: ViewerProcess | None = None) -> str | None:
    """Block until the monitor (and recorder) see the running nodes' publishers, and a viewer subscribes to the
    policy's Q maps; the reason if not."""
    watched = [(monitor.node, names.OUTCOME)] if "grasp_sim_node" in cell.processes else []
    viewing = [names.Q_MAPS] if viewer is not None else []
    if recording:
        topics = {"grasp_sim_node": (names.OUTCOME, names.COLOR_IMAGE, names.DEPTH_IMAGE),
                  "heightmap_node": (names.HEIGHTMAP_COLOR, names.HEIGHTMAP_DEPTH)}
        watched += [(recording.recorder.node, t) for node in cell.processes for t in topics.get(node, ())]
    deadline = time.monotonic() + GRAPH_TIMEOUT_S
    while time.monotonic() < deadline:
        missing = [topic for node, topic in watched if node.count_publishers(topic) == 0]
        missing += [topic for topic in viewing if monitor.node.count_subscribers(topic) == 0]
        if not missing:
            return None
        if cell.dead():
            return None  # the run loop reports it with the node's log
        monitor.spin_for(0.1)  # the policy may be acting already: its outcomes count from the first
    return f"no publisher of {missing} seen after {GRAPH_TIMEOUT_S:.0f} s; early outcomes may be missed"


def run_cell(spec: RunSpec, show_progress: bool = True, stop: threading.Event | None = None) -> dict:
    """Run one cell for spec.attempts grasps; `stop` (set from another thread) ends it early."""
    run_dir = spec.run_dir
    if run_dir.exists() and not spec.resume and any(run_dir.iterdir()):
        raise SystemExit(f"{run_dir} exists; pass --resume to continue it or --name for a new run")
    run_dir.mkdir(parents=True, exist_ok=True)
    domain = spec.domain_id if spec.domain_id is not None else private_domain_id()
    os.environ.update({k: v for k, v in cell_environment(domain).items() if k.startswith(_ENV_PREFIXES)})
    previous = read_outcomes_csv(run_dir / "outcomes.csv") if spec.resume and (run_dir / "outcomes.csv").exists() else []
    (run_dir / LEARNER_FILE).unlink(missing_ok=True)  # an earlier leg's: this leg's policy writes its own

    node_params = {name: dict(params) for name, params in spec.node_params.items()}
    if spec.record:  # the recorder must hear every command, as the sim does
        for name in set(node_params) & set(POLICY_NODES):
            node_params[name].setdefault("command_listeners", 2)
    cell = CellProcesses(domain, run_dir / "logs", node_params, spec.params_file)
    monitor = OutcomeMonitor(domain)
    recording = BackgroundRecorder(run_dir / "bag", domain) if spec.record else None
    viewer = start_viewer(cell.env, run_dir / "logs", run_dir / "view.rrd") if spec.view else None
    start = time.monotonic()
    last_progress = start
    error = None
    # A recorded run starts the policy last, once the recorder hears the sim: DDS drops what a volatile topic
    # (the images) published before a subscriber matched, and a bag must hold every step. Else every node starts
    # at once (the policy's start-up overlaps the sim's): the monitor reads the outcome topic transient local,
    # so outcomes published before it matched still reach it. A viewed run, too, starts the policy once the viewer
    # listens: the policy computes Q maps only for a listener.
    cell.start(only=tuple(n for n in cell.nodes if n not in POLICY_NODES) if recording or viewer else None)
    warning = _wait_for_listeners(cell, monitor, recording, viewer)
    if warning:
        print(f"grasp_cell run: {warning}", file=sys.stderr)
    cell.start()  # the policy, where it waited for the recorder
    by_scenes = spec.scene_resets > 0
    total, unit = (spec.scene_resets, "run") if by_scenes else (spec.attempts, "grasp")
    # resumed, `attempts` is the run's total (as for a fleet): the grasps of the legs before count
    before = 0 if by_scenes else len(grasp_successes(previous))
    done = lambda: monitor.scene_resets if by_scenes else before + monitor.grasps  # noqa: E731
    heard = executed = 0
    try:
        with tqdm(total=total, initial=min(before, total), unit=unit, desc=spec.name, dynamic_ncols=True,
                  position=spec.progress_position, disable=not show_progress, leave=True) as bar:
            while done() < total:
                if stop is not None and stop.is_set():
                    error = "interrupted"
                    break
                monitor.spin_for(0.2)
                if len(monitor.outcomes) > heard:
                    heard = len(monitor.outcomes)
                    # an executed action is progress (a frozen policy may push for a while); a rejected command
                    # is not: a policy that asks only for what the sim rejects would otherwise run without end
                    if monitor.grasps + monitor.pushes > executed:
                        executed = monitor.grasps + monitor.pushes
                        last_progress = time.monotonic()
                    bar.update(done() - bar.n)
                    bar.set_postfix(success50=f"{monitor.recent_success:.2f}", grasps=monitor.grasps, pushes=monitor.pushes,
                                    att_s=f"{monitor.grasps / (time.monotonic() - start):.2f}")
                dead = cell.dead()
                if dead:
                    error = f"{dead[0]} exited:\n{cell.log_tail(dead[0])}"
                    break
                if time.monotonic() - last_progress > STALL_TIMEOUT_S:
                    error = (f"no executed action for {STALL_TIMEOUT_S:.0f} s ({monitor.rejected} commands rejected "
                             f"in all); see {run_dir / 'logs'}")
                    break
    except KeyboardInterrupt:
        error = "interrupted"
    finally:
        wall = time.monotonic() - start
        exit_codes = cell.stop()
        monitor.spin_for(0.5)  # outcomes already on the wire
        monitor.close()
        bag_counts = recording.stop() if recording else None
        viewer_exit = viewer.stop() if viewer else None

    rows = previous + outcome_rows(monitor.outcomes)
    _write_rows(rows, run_dir / "outcomes.csv")
    successes = grasp_successes(rows)
    if successes:
        plot_learning_curve(successes, run_dir / "learning_curve.png", title=f"grasp success: {spec.name}")
    summary = {
        "name": spec.name, "run_dir": str(run_dir), "attempts": len(successes),
        "success_rate": round(sum(successes) / len(successes), 4) if successes else None,
        "pushes": sum(1 for r in rows if r["primitive"] == "push" and r["executed"] == "1"),
        "rejected": sum(1 for r in rows if r["executed"] != "1"),
        "wall_s": round(wall, 1), "attempts_per_s": round(monitor.grasps / wall, 3) if wall > 0 else None,
        "node_params": node_params, "params_file": params_file_record(spec.params_file), "domain_id": domain,
        "commit": git_commit(), "exit_codes": exit_codes, "error": error,
        "bag": {"path": str(run_dir / "bag"), "messages": bag_counts} if recording else None,
        "view": {"path": str(run_dir / "view.rrd"), "exit_code": viewer_exit} if viewer else None,
        "targeted": None, "learner": _learner_stats(run_dir),
    }
    if any(r.get("target_shape") for r in rows):
        policy = spec.node_params.get("policy_node", {})
        try:
            summary["targeted"] = evaluate_run(run_dir, algo=f"DQN-{policy.get('replay', 'tail')}-targeted"
                                               + ("-eval" if policy.get("eval") == "true" else ""))
        except (OSError, KeyError, ValueError) as exc:  # the run's own files come first; say why the metrics failed
            summary["targeted"] = {"error": f"targeted metrics failed: {type(exc).__name__}: {exc}"}
    atomic_write_json(run_dir / "summary.json", summary, default=str)
    return summary


def _learner_stats(run_dir: Path) -> dict | None:
    """What the policy's learner thread reached (its replay ratio and backlog), as it wrote it at shutdown."""
    try:
        return json.loads((run_dir / LEARNER_FILE).read_text())
    except (OSError, ValueError):
        return None


def _write_rows(rows: list[dict], path: Path) -> None:
    if rows:
        atomic_write_csv(path, list(rows[0]), rows)


def spec_from_args(args) -> RunSpec:
    if getattr(args, "retarget", False) and not getattr(args, "target_shape", None):
        raise SystemExit("--retarget needs --target-shape (targeted mode)")
    name = args.name or f"{args.replay or 'run'}-seed{args.seed or 0}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.out) / name

    def given(**values):  # flags the user gave win over the YAML; others leave the YAML alone
        return {k: v for k, v in values.items() if v is not None}

    return RunSpec(
        name=name, attempts=args.attempts, out=Path(args.out), params_file=args.params, record=args.record,
        resume=args.resume, domain_id=args.domain_id, view=getattr(args, "view", False),
        node_params={
            "grasp_sim_node": given(seed=args.seed, object_set=args.object_set, camera_rate=0.5,
                                    num_objects=getattr(args, "num_objects", None),
                                    target_shape=getattr(args, "target_shape", None),
                                    retarget_each_scene="true" if getattr(args, "retarget", False) else None,
                                    random_colours="true" if getattr(args, "random_colours", False) else None),
            "heightmap_node": {},
            # a fresh run's policy stops acting at the run's total: deciding on s' at once, it would otherwise have one
            # more grasp out when the runner stops the cell. Not when resuming: the policy's count comes from its
            # checkpoint, the runner's from outcomes.csv, and after a hard kill the two differ
            "policy_node": given(seed=args.seed, replay=args.replay, run_dir=str(run_dir.resolve()),
                                 resume=str(bool(args.resume)).lower(),
                                 max_attempts=None if args.resume else args.attempts, **targeted_policy_params(args)),
        },
    )


def targeted_policy_params(args) -> dict:
    """The policy's side of --target-shape / --identifier / --pushes / --eval-from (only what was given).

    A targeted run is grasp-only unless --pushes: the sim resets a scene once its last target is lifted, so
    that grasp's label is r = 1 with no future term, while a series of scene-changing pushes is worth
    0.5 / (1 - gamma) = 1.0 at gamma 0.5: pushes tie with the target grasp and crowd it out.
    """
    params = {}
    target = getattr(args, "target_shape", None)
    if target:
        if not getattr(args, "retarget", False):  # retargeting: the sim's /grasp_cell/target_shape alone
            params["target_shape"] = target
        if not getattr(args, "pushes", False):
            params["grasp_only"] = "true"
    if getattr(args, "identifier", None):
        params["identifier"] = str(Path(args.identifier).expanduser().resolve())
    if getattr(args, "eval_from", None):
        from policy_node.agent import shipped_model  # torch: only when a frozen policy is tested

        from policy_node.shape_identifier import bundled_identifier

        model = shipped_model(args.eval_from).resolve()
        params["init_checkpoint"] = str(model)
        params.update(FROZEN_POLICY_PARAMS)
        bundled = bundled_identifier(model)
        if bundled is not None and "identifier" not in params:  # a targeted model brings its own identifier
            params["identifier"] = str(bundled)
    return params


def report(summary: dict) -> str:
    """What the cell did, for a person: attempts, lifts per shape, speed, the files left behind."""
    run_dir = Path(summary["run_dir"])
    rows = read_outcomes_csv(run_dir / "outcomes.csv") if (run_dir / "outcomes.csv").exists() else []
    lifted: dict[str, int] = {}
    for row in rows:
        if row["primitive"] == "grasp" and row["success"] == "true":
            lifted[row["object_shape"]] = lifted.get(row["object_shape"], 0) + 1
    rate = summary["success_rate"]
    lines = [
        f"{summary['attempts']} grasp attempts and {summary['pushes']} pushes in {summary['wall_s']} s "
        f"({summary['attempts_per_s']} attempts/s): {sum(lifted.values())} objects lifted"
        + (f" ({100 * rate:.0f} %)" if rate is not None else ""),
        "lifted by shape: " + (", ".join(f"{k} {v}" for k, v in sorted(lifted.items())) or "none"),
        f"in {run_dir}/: " + ", ".join(sorted(p.name + ("/" if p.is_dir() else "") for p in run_dir.iterdir())),
    ]
    targeted = summary.get("targeted")
    if targeted:
        lines.append(targeted["error"] if "error" in targeted else headline(targeted))
    if summary["error"]:
        lines.append(f"error: {summary['error']}")
    return "\n".join(lines)


def add_arguments(parser) -> None:
    parser.add_argument("--attempts", type=int, default=200, help="grasp attempts to run (default 200); with --resume the run's "
                        "total, the attempts before included")
    parser.add_argument("--replay", help="replay strategy: none|uniform|prioritized|tail|tail_prioritized (default: the "
                     "policy's parameter, tail)")
    parser.add_argument("--seed", type=int, help="seed of the sim and the policy (default: their parameters, 0)")
    parser.add_argument("--num-objects", type=int, help="objects per scene (default: the sim's parameter, 8)")
    parser.add_argument("--params", help="ROS parameter YAML file (node name -> ros__parameters)")
    parser.add_argument("--out", default="runs", help="directory that holds run directories (default runs/)")
    parser.add_argument("--name", help="run directory name (default: replay-seed-timestamp)")
    parser.add_argument("--object-set", choices=OBJECT_SETS, help="default: the sim's parameter, blocks")
    parser.add_argument("--domain-id", type=int, help="DDS domain (default: a private one)")
    parser.add_argument("--resume", action="store_true", help="resume from the run directory's checkpoint")
    parser.add_argument("--record", action="store_true", help="also record a rosbag2 (MCAP) bag into the run directory")
    parser.add_argument("--view", action="store_true", help="start `grasp_cell view` beside the cell: prints the web "
                        "viewer's address; the recording is kept in the run directory's view.rrd (needs the view extra)")
    parser.add_argument("--target-shape", choices=SHAPES,
                     help="targeted mode: the sim keeps at least one such object in every scene, the policy gets +1 for it "
                     "and -1 for another object; implies grasp-only (see --pushes)")
    parser.add_argument("--retarget", action="store_true", help="targeted mode: every new scene draws its own target "
                     "among the object set's shapes (needs --target-shape, which only switches targeted mode on); trains one network "
                     "for any target")
    parser.add_argument("--random-colours", action="store_true", help="every object a random colour instead of its "
                     "shape's own (tests whether a policy sees shapes or colours)")
    parser.add_argument("--identifier", help="shape identifier file (grasp_cell identify): the policy's observations carry "
                     "the target mask from it (5-channel network)")
    parser.add_argument("--pushes", action="store_true", help="targeted mode: keep pushes (by default a targeted run is "
                     "grasp-only: with one target per scene a push series is worth as much as the target grasp)")
    fleet = parser.add_argument_group("fleet (docs/fleet.md)")
    fleet.add_argument("--cells", type=int, help="a fleet of N cells feeding one learner; --attempts then counts "
                       "each cell's grasps")
    fleet.add_argument("--role", choices=("all", "learner", "cell"), default="all",
                       help="all: the N cells and the learner here (default); learner / cell: one part, for a "
                       "fleet across hosts on the same ROS_DOMAIN_ID")
    fleet.add_argument("--cell-index", type=int, default=0, help="--role cell: which cell this host runs (0..N-1, default 0)")
    fleet.add_argument("--updates-per-attempt", type=float, help="the learner's replay ratio (default: the "
                       "policy's parameter, 1.0)")
    fleet.add_argument("--kill-cell-every", type=int, default=0, help="fault drill: SIGKILL one cell (in turn) "
                       "every this many fleet attempts, mid-primitive, and restart it at once (default 0: never)")
    parser.add_argument("--eval-from", metavar="CHECKPOINT_OR_MODEL", help="test a frozen policy: start from this "
                     "checkpoint or model ('default', 'targeted': the shipped networks under models/), greedy, no learning; a "
                     "model directory holding identifier.pt brings its identifier along")


def fleet_spec_from_args(args):
    from .fleet import FleetSpec

    if args.record:
        raise SystemExit("--record is for a single cell (record a fleet's cell with `grasp_cell record`)")
    if getattr(args, "view", False) and args.role != "all":
        raise SystemExit("--view needs --role all (beside a split fleet, run `grasp_cell view --cells N` on any host)")
    single = spec_from_args(args)
    policy = dict(single.node_params["policy_node"])
    if args.updates_per_attempt is not None:
        policy["updates_per_attempt"] = args.updates_per_attempt
    return FleetSpec(name=single.name, attempts=args.attempts, cells=args.cells or 1, role=args.role,
                     cell_index=args.cell_index, out=single.out, params_file=single.params_file, resume=args.resume,
                     domain_id=args.domain_id, kill_cell_every=args.kill_cell_every, view=getattr(args, "view", False),
                     node_params={"grasp_sim_node": single.node_params["grasp_sim_node"],
                                  "heightmap_node": single.node_params["heightmap_node"], "policy_node": policy})


def main(args) -> int:
    if getattr(args, "cells", None) or getattr(args, "role", "all") != "all":
        from .fleet import report as fleet_report, run_fleet

        summary = run_fleet(fleet_spec_from_args(args))
        print(fleet_report(summary))
        return 1 if summary["error"] else 0
    summary = run_cell(spec_from_args(args))
    print(report(summary))
    return 1 if summary["error"] else 0
