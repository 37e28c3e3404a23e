"""`grasp_cell run`: the whole cell in one command, with a progress bar.

Starts grasp_sim_node, heightmap_node and policy_node (with `--executor external` also cell_executor, which drives
the cell through the policy's service) as processes on a private DDS domain, runs N grasp attempts, stops
everything cleanly and leaves in runs/<name>/: attempts.csv and metrics.csv (the policy's), outcomes.csv (every outcome the sim
published), learning_curve.png, summary.json, checkpoints/ and logs/. A targeted run (the sim reported a
target_shape) also gets the targeted-shape paper's metrics (targeted_metrics): success.csv, episodes.csv,
targeted.json, targeted_success.png, and summary.json["targeted"].
"""

from __future__ import annotations

from cell_contract.shapes import OBJECT_SETS, SHAPES

import importlib.util
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cell_contract import names
from cell_contract.dds import cell_environment, private_domain_id

from .launcher import (FROZEN_POLICY_PARAMS, POLICY_NODES, CellProcesses, ViewerProcess, params_file_record,
                       start_viewer)
from .node_arguments import cell_remaps
from .monitor import OutcomeMonitor
from .run_directory import RunDirectory, grasp_successes, outcome_rows
from .supervise import Supervised, Watch, export_dds_environment, report_missing, supervise, wait_for_publishers
from grasp_cell.plots import plot_learning_curve
from grasp_cell.targeted.targeted_metrics import evaluate_run, headline

GRAPH_TIMEOUT_S = 30.0  # for the monitor (and recorder) to discover the sim's and heightmap's publishers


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
    # the sim's camera topics and encodings (names.CAMERA_LAYOUTS), heightmap_node remapped onto them
    camera_layout: str = "cell"
    remaps: tuple[str, ...] = ()  # 'NODE:FROM:=TO' rules (`--remap`), after the camera layout's
    command: str = "grasp_cell run"  # the command the run is part of, for what it prints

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


def git_commit() -> str:
    """The repository's short HEAD, for the record ('unknown' outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[2]).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _launch(spec: RunSpec, cell: CellProcesses, monitor: OutcomeMonitor, recording: BackgroundRecorder | None,
            viewer: ViewerProcess | None) -> None:
    """Start the nodes. A recorded run starts the policy last, once the recorder hears the sim: DDS drops what a
    volatile topic (the images) published before a subscriber matched, and a bag must hold every step. A viewed
    run, too, starts the policy once the viewer listens: the policy computes Q maps only for a listener. Else
    every node starts at once (the policy's start-up overlaps the sim's): the monitor reads the outcome topic
    transient local, so outcomes published before it matched still reach it."""
    cell.start(only=tuple(n for n in cell.nodes if n not in POLICY_NODES) if recording or viewer else None)
    watched = [(monitor.node, names.OUTCOME)] if "grasp_sim_node" in cell.processes else []
    if recording:
        topics = {"grasp_sim_node": (names.OUTCOME, *names.CAMERA_LAYOUTS[spec.camera_layout][:2]),
                  "heightmap_node": (names.HEIGHTMAP_COLOR, names.HEIGHTMAP_DEPTH)}
        watched += [(recording.recorder.node, t) for node in cell.processes for t in topics.get(node, ())]
    listened = [(monitor.node, names.Q_MAPS)] if viewer is not None else []
    report_missing(spec.command, wait_for_publishers(monitor, watched, [cell], GRAPH_TIMEOUT_S, listened),
                   GRAPH_TIMEOUT_S)
    cell.start()  # the policy, where it waited for the recorder or the viewer


def _cell_watch(spec: RunSpec, monitor: OutcomeMonitor, previous: list[dict], show_progress: bool) -> Watch:
    """A cell counts grasps (or, `scene_resets`, test runs); an executed action is progress (a frozen policy may
    push for a while), a rejected command is not: a policy that asks only for what the sim rejects would
    otherwise run without end."""
    by_scenes = spec.scene_resets > 0
    # resumed, `attempts` is the run's total (as for a fleet): the grasps of the legs before count
    before = 0 if by_scenes else len(grasp_successes(previous))
    return Watch(
        desc=spec.name, total=spec.scene_resets if by_scenes else spec.attempts, unit="run" if by_scenes else "grasp",
        initial=before, position=spec.progress_position, show_progress=show_progress,
        done=lambda: monitor.scene_resets if by_scenes else before + monitor.grasps,
        progress=lambda: monitor.grasps + monitor.pushes,
        figures=lambda elapsed: dict(success50=f"{monitor.recent_success:.2f}", grasps=monitor.grasps,
                                     pushes=monitor.pushes, att_s=f"{monitor.grasps / elapsed:.2f}"),
        stall_error=lambda seconds: (f"no executed action for {seconds:.0f} s ({monitor.rejected} commands "
                                     f"rejected in all); see {RunDirectory(spec.run_dir).logs}"))


def run_cell(spec: RunSpec, show_progress: bool = True, stop: threading.Event | None = None) -> dict:
    """Run one cell for spec.attempts grasps; `stop` (set from another thread) ends it early."""
    directory = RunDirectory(spec.run_dir)
    directory.claim(spec.resume)
    domain = spec.domain_id if spec.domain_id is not None else private_domain_id()
    export_dds_environment(cell_environment(domain))
    previous = directory.read_outcomes(missing_ok=True) if spec.resume else []
    directory.forget_learner_stats()

    node_params = {name: dict(params) for name, params in spec.node_params.items()}
    if spec.record:  # the recorder must hear every command, as the sim does
        for name in set(node_params) & set(POLICY_NODES):
            node_params[name].setdefault("command_listeners", 2)
    if "grasp_sim_node" in node_params and spec.camera_layout != "cell":  # else the sim's parameter (cell)
        node_params["grasp_sim_node"]["camera_layout"] = spec.camera_layout
    remaps = cell_remaps(spec.camera_layout, spec.remaps, tuple(node_params))
    cell = CellProcesses(domain, directory.logs, node_params, spec.params_file, remaps=remaps)
    monitor = OutcomeMonitor(domain)
    if spec.record:
        from grasp_cell.bags.record import layout_topics  # rclpy and rosbags: only for a recorded run

        recording = BackgroundRecorder(directory.path / "bag", domain, layout_topics(spec.camera_layout))
    else:
        recording = None
    viewer = (start_viewer(cell.env, directory.logs, directory.path / "view.rrd", command=spec.command)
              if spec.view else None)
    if viewer is not None and "policy_node" in cell.node_params:
        # the policy starts once the viewer listens, but its own participant may match the viewer's reader only after
        # its first decision, whose Q maps would then go unsent: that decision waits for the reader
        cell.node_params["policy_node"].setdefault("q_map_listeners", 1)
    bag, view = {}, {}

    def stop_recording() -> None:
        if recording:
            messages = recording.stop()
            failure = recording.recorder.failure
            bag.update(path=str(directory.path / "bag"), messages=messages, failure=str(failure) if failure else None)
        if viewer:
            view.update(path=str(directory.path / "view.rrd"), exit_code=viewer.stop())

    result = supervise([cell], monitor, _cell_watch(spec, monitor, previous, show_progress),
                       launch=lambda: _launch(spec, cell, monitor, recording, viewer), stop=stop, teardown=stop_recording)
    rows = previous + outcome_rows(monitor.outcomes)
    directory.write_outcomes(rows)
    summary = _cell_summary(spec, directory, rows, result, monitor.grasps)
    summary.update(node_params=node_params, camera_layout=spec.camera_layout, remaps=remaps,
                   params_file=params_file_record(spec.params_file), domain_id=domain,
                   commit=git_commit(), exit_codes=result.exit_codes, error=result.error, bag=bag or None, view=view or None,
                   targeted=_targeted_metrics(spec, directory, rows), learner=directory.learner_stats())
    directory.write_summary(summary)
    return summary


def _cell_summary(spec: RunSpec, directory: RunDirectory, rows: list[dict], result: Supervised, grasps: int) -> dict:
    """What the cell did, from its outcomes (the legs before a resume included); the learning curve beside."""
    successes = grasp_successes(rows)
    if successes:
        plot_learning_curve(successes, directory.path / "learning_curve.png", title=f"grasp success: {spec.name}")
    wall = result.wall_s
    return {
        "name": spec.name, "run_dir": str(directory.path), "attempts": len(successes),
        "success_rate": round(sum(successes) / len(successes), 4) if successes else None,
        "pushes": sum(1 for r in rows if r["primitive"] == "push" and r["executed"] == "1"),
        "rejected": sum(1 for r in rows if r["executed"] != "1"),
        "wall_s": round(wall, 1), "attempts_per_s": round(grasps / wall, 3) if wall > 0 else None,
    }


def _targeted_metrics(spec: RunSpec, directory: RunDirectory, rows: list[dict]) -> dict | None:
    """A targeted run (the sim reported a target_shape) gets the targeted-shape paper's metrics."""
    if not any(r.get("target_shape") for r in rows):
        return None
    policy = spec.node_params.get("policy_node", {})
    try:
        return evaluate_run(directory.path, algo=f"DQN-{policy.get('replay', 'tail')}-targeted"
                            + ("-eval" if policy.get("eval") == "true" else ""))
    except (OSError, KeyError, ValueError) as exc:  # the run's own files come first; say why the metrics failed
        return {"error": f"targeted metrics failed: {type(exc).__name__}: {exc}"}


def spec_from_args(args) -> RunSpec:
    if getattr(args, "retarget", False) and not getattr(args, "target_shape", None):
        raise SystemExit("--retarget needs --target-shape (targeted mode)")
    name = args.name or f"{args.replay or 'run'}-seed{args.seed or 0}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.out) / name

    def given(**values):  # flags the user gave win over the YAML; others leave the YAML alone
        return {k: v for k, v in values.items() if v is not None}

    spec = RunSpec(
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
    if getattr(args, "executor", "builtin") == "external":
        use_external_executor(spec.node_params, None if args.resume else args.attempts)
    spec.camera_layout, spec.remaps = getattr(args, "camera_layout", "cell"), tuple(getattr(args, "remap", None) or ())
    try:  # a bad rule stops the run before anything starts
        cell_remaps(spec.camera_layout, spec.remaps, tuple(spec.node_params))
    except ValueError as error:
        raise SystemExit(f"grasp_cell run: {error}") from None
    if spec.camera_layout == "realsense" and importlib.util.find_spec("tf2_msgs") is None:
        raise SystemExit("grasp_cell run: --camera-layout realsense puts the camera pose on /tf_static only, and "
                         "heightmap_node reads it with tf2_msgs, which is not importable here (`make` builds it)")
    return spec


def use_external_executor(node_params: dict, max_attempts: int | None) -> None:
    """The cell driven as a real one is: policy_node only answers its service and learns from the outcomes of the
    candidates it served (drive_cell false), cell_executor asks it, checks and executes (msgs_doc/cell_executor.md).
    A fresh run's executor stops at the run's total, as the policy would."""
    node_params["policy_node"]["drive_cell"] = "false"
    node_params["cell_executor"] = {} if max_attempts is None else {"max_attempts": max_attempts}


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
    rows = RunDirectory(run_dir).read_outcomes(missing_ok=True)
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
    parser.add_argument("--params", help="ROS parameter YAML file (node name -> ros__parameters); the flags here win "
                        "over it")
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
    parser.add_argument("--executor", choices=("builtin", "external"), default="builtin",
                        help="builtin: the policy commands the sim itself (default); external: cell_executor drives "
                        "the cell through the policy's GetActionCandidates service, as a real cell would "
                        "(docs/real-cell.md), learning included")
    parser.add_argument("--camera-layout", choices=tuple(names.CAMERA_LAYOUTS), default="cell",
                        help="the sim's camera topics: cell (camera/color/image_raw, rgb8, 32FC1 metres; default) or "
                        "realsense (realsense-ros' camera/camera/... topics, bgr8, 16UC1 millimetres, the pose on "
                        "/tf_static), heightmap_node remapped onto them (docs/real-cell.md)")
    parser.add_argument("--remap", action="append", metavar="NODE:FROM:=TO",
                        help="a ROS remap rule for one node of the cell (grasp_sim_node, heightmap_node, policy_node; "
                        "cell_executor with --executor external), e.g. heightmap_node:camera/color/image_raw:=rgb; "
                        "repeatable")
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
    if getattr(args, "executor", "builtin") != "builtin":
        raise SystemExit("--executor external is for a single cell (a fleet's learner serves no service)")
    single = spec_from_args(args)
    policy = dict(single.node_params["policy_node"])
    if args.updates_per_attempt is not None:
        policy["updates_per_attempt"] = args.updates_per_attempt
    return FleetSpec(name=single.name, attempts=args.attempts, cells=args.cells or 1, role=args.role,
                     cell_index=args.cell_index, out=single.out, params_file=single.params_file, resume=args.resume,
                     domain_id=args.domain_id, kill_cell_every=args.kill_cell_every, view=getattr(args, "view", False),
                     camera_layout=single.camera_layout, remaps=single.remaps,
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
