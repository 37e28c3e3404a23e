"""`grasp_cell evaluate`: the benchmark. A policy, frozen, through the real nodes over DDS, scored by VPG's test
protocol (Zeng et al. 2018): completion, grasp success, action efficiency, with 95 % intervals over test runs.

A case is a scene file (every reset reloads it) or random clutter of N objects of an object set (drops drawn
from the cell's seed). Each case runs on one or more cells (`--parallel`: a clutter case is split over cells
with seeds seed, seed + 1, ...; scene files take one cell each). The sim ends every test run itself (see
benchmark_metrics.py): cleared, `max_failed_actions` (10) consecutive failed actions, or the action cap
(`max_scene_actions`). The learned policy runs with eval:=true (greedy, no learning) from a checkpoint or a model
(`--model default` = the shipped network, models/default/); `--no-push` makes it grasp-only.

Writes into --out: evaluation.json (one case; with several scenes one per scene under <scene>/ and, at the top,
all their runs pooled), protocol.json (how it was run), cells/<cell>/ (each cell's outcomes.csv, summary.json and
node logs; with `--view` its view.rrd). Prints a table.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cell_contract.files import atomic_write_json
from cell_contract.run_tables import read_document
from grasp_cell.cell.launcher import FROZEN_POLICY_PARAMS
from grasp_cell.cell.parallel import run_in_parallel
from grasp_cell.cell.run import RunSpec, git_commit, run_cell
from grasp_cell.cell.run_directory import RunDirectory

from .benchmark_metrics import evaluation, runs_of, segment_runs, table

POLICIES = ("learned", "random", "heuristic", "oracle")
MAX_FAILED_ACTIONS = 10  # VPG: a test run ends after 10 consecutive failed actions
# Test seeds: training runs use seeds below this, so no test scene was ever trained on.
DEFAULT_SEED = 1000
ROW_RUNS = 30  # runs per benchmark row: --runs defaults to this many over all the scenes given
REPO = Path(__file__).resolve().parents[2]


def default_action_cap(objects: int) -> int:
    """Enough for a policy that removes one object every other action, plus room for a few pushes."""
    return 2 * objects + 10


def scene_file_objects(path: Path) -> int:
    """Objects in a scene file, read by the sim's own parser (a bad file fails here, before any cell starts)."""
    from grasp_sim_node.scene_file import SceneFileError, parse_scene_file

    try:
        entries = parse_scene_file(path)
    except (OSError, SceneFileError) as exc:
        raise SystemExit(f"grasp_cell evaluate: {exc}") from None
    if not entries:
        raise SystemExit(f"grasp_cell evaluate: scene file {path} holds no object")
    return len(entries)


def resolve_model(name: str | None) -> Path | None:
    """--model: 'default' -> models/default (the shipped network); else a checkpoint or model path."""
    from policy_node.agent import shipped_model  # torch: only when a learned policy runs

    if name is None:
        return None
    path = shipped_model(name).resolve()
    if not path.exists():
        hint = " (train and export one: see docs/results.md)" if name == "default" else ""
        raise SystemExit(f"grasp_cell evaluate: no model at {path}{hint}")
    return path


def model_sha256(path: Path | None) -> str | None:
    """The network's file hash: a model directory's name says nothing once it is retrained in place."""
    if path is None:
        return None
    network = path
    if path.is_dir():
        try:
            network = path / json.loads((path / "model.json").read_text()).get("file", "policy.pt")
        except (OSError, ValueError):
            network = path / "policy.pt"
    if not network.is_file():
        return None
    return hashlib.sha256(network.read_bytes()).hexdigest()


def model_label(path: Path | None) -> str | None:
    """How evaluation.json names the model: relative to the repository when inside it."""
    if path is None:
        return None
    try:
        return str(path.relative_to(REPO))
    except ValueError:
        return str(path)


@dataclass
class Case:
    label: str  # evaluation.json "scene": the scene file as given, or "clutter:N:<object set>"
    name: str  # its directory name
    objects: int
    runs: int
    scene_file: Path | None = None
    cells: list[CellShare] = field(default_factory=list)


@dataclass
class CellShare:
    """One cell's share of a case: `runs` test runs on its own DDS domain with its own seed."""

    case: Case
    seed: int
    spec: RunSpec


def make_cases(args) -> list[Case]:
    object_set = args.object_set or "blocks"
    if args.scene:
        per_scene = args.runs or max(1, math.ceil(ROW_RUNS / len(args.scene)))
        cases, names = [], set()
        for given in args.scene:
            path = Path(given).expanduser().resolve()
            name = path.stem if path.stem not in names else f"{path.parent.name}-{path.stem}"
            names.add(name)
            cases.append(Case(given, name, scene_file_objects(path), per_scene, scene_file=path))
        return cases
    runs = args.runs or ROW_RUNS
    return [Case(f"clutter:{args.clutter}:{object_set}", f"clutter-{args.clutter}-{object_set}", args.clutter, runs)]


def node_params(args, case: Case, seed: int, cell_dir: Path, model: Path | None) -> dict[str, dict]:
    cap = args.action_cap or default_action_cap(case.objects)
    sim = {"seed": seed, "camera_rate": 0.5, "max_failed_actions": MAX_FAILED_ACTIONS, "max_failures": MAX_FAILED_ACTIONS,
           "max_scene_actions": cap, "novelty_after": 0}
    if case.scene_file is not None:
        sim["scene_file"] = str(case.scene_file)
    else:
        sim.update(num_objects=case.objects, object_set=args.object_set or "blocks")
    if args.random_colours:
        sim["random_colours"] = "true"
    params = {"grasp_sim_node": sim, "heightmap_node": {}}
    if args.policy == "learned":
        from policy_node.shape_identifier import bundled_identifier

        params["policy_node"] = {"seed": seed, "run_dir": str(cell_dir.resolve()), **FROZEN_POLICY_PARAMS,
                                 "init_checkpoint": str(model), "grasp_only": "true" if args.no_push else "false"}
        bundled = bundled_identifier(model)
        if bundled is not None:  # a targeted model's mask channel needs its identifier
            params["policy_node"]["identifier"] = str(bundled)
    else:
        params["scripted_policy"] = {"mode": args.policy, "seed": seed}
    return params


def plan_cells(args, cases: list[Case], out: Path, model: Path | None) -> list[CellShare]:
    """Every case's cells: a clutter case split over --parallel cells (seeds seed, seed + 1, ...), a scene file one."""
    shares = []
    for case in cases:
        split = max(1, min(args.parallel, case.runs)) if case.scene_file is None else 1
        for k in range(split):
            runs = case.runs // split + (1 if k < case.runs % split else 0)
            seed = args.seed + k
            name = f"{case.name}-seed{seed}"
            cell_dir = out / "cells" / name
            spec = RunSpec(name=name, attempts=0, out=out / "cells", params_file=args.params, scene_resets=runs,
                           node_params=node_params(args, case, seed, cell_dir, model), view=args.view,
                           command="grasp_cell evaluate")
            share = CellShare(case, seed, spec)
            case.cells.append(share)
            shares.append(share)
    return shares


def _finished(share: CellShare) -> bool:
    """A cell that already produced its runs under the same parameters (a rerun resumes)."""
    directory = RunDirectory(share.spec.run_dir)
    if not (directory.summary_json.exists() and directory.outcomes_csv.exists()):
        return False
    summary = directory.read_summary()
    same = summary.get("node_params") == share.spec.node_params
    runs = segment_runs(directory.read_outcomes(), share.case.objects)
    return same and not summary.get("error") and len(runs) >= share.spec.scene_resets


def _execute(share: CellShare, stop: threading.Event) -> dict:
    if stop.is_set():
        return {"error": "interrupted before it started"}
    if share.spec.run_dir.exists():  # an unfinished cell starts over: a cut-off run is no test run
        shutil.rmtree(share.spec.run_dir)
    return run_cell(share.spec, stop=stop)


def case_runs(case: Case) -> list:
    runs = []
    for share in case.cells:
        outcomes = RunDirectory(share.spec.run_dir).read_outcomes(missing_ok=True)
        if outcomes:
            runs += segment_runs(outcomes, case.objects)[: share.spec.scene_resets]
    return runs


def write_results(args, cases: list[Case], out: Path, model: Path | None) -> list[tuple[str, dict]]:
    """evaluation.json per case (and pooled over several scenes); the rows of the printed table."""
    policy = args.policy + ("-no-push" if args.no_push and args.policy == "learned" else "")
    label = model_label(model)
    rows = []
    documents = []
    for case in cases:
        doc = evaluation(case_runs(case), case.label, policy, label, case.objects)
        documents.append(doc)
        target = out / case.name if len(cases) > 1 else out
        atomic_write_json(target / "evaluation.json", doc)
        rows.append((case.name, doc))
    if len(cases) > 1:
        pooled_runs = [(k, run) for k, doc in enumerate(documents) for run in runs_of(doc)]
        pooled = evaluation([run for _, run in pooled_runs], [c.label for c in cases], policy, label,
                            [c.objects for c in cases], groups=[k for k, _ in pooled_runs])
        atomic_write_json(out / "evaluation.json", pooled)
        rows.append((f"all {len(cases)} scenes", pooled))
    return rows


def add_arguments(parser) -> None:
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--scene", nargs="+", metavar="FILE", help="scene files (each reset reloads the file)")
    where.add_argument("--clutter", type=int, metavar="N", help="random clutter: N objects dropped with the cell's seed")
    where.add_argument("--tabulate", nargs="+", metavar="EVALUATION_JSON", help="run nothing: the table of these "
                       "evaluation.json files (each row named by its directory)")
    parser.add_argument("--object-set", help="object set of --clutter (default blocks, the training set)")
    parser.add_argument("--runs", type=int, help=f"test runs per case (default {ROW_RUNS}, spread over the scene "
                        "files given: ceil(30 / files) each)")
    parser.add_argument("--policy", choices=POLICIES, default="learned",
                        help="learned (policy_node, frozen) or a scripted floor / the oracle (default learned)")
    parser.add_argument("--model", help="learned: a checkpoint or model directory or file, or 'default' (the shipped "
                        "network in models/default/; the default)")
    parser.add_argument("--no-push", action="store_true", help="learned: grasp-only (the ablation)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"seed of the first cell (default {DEFAULT_SEED}; "
                        "test seeds start there, training seeds stay below)")
    parser.add_argument("--random-colours", action="store_true", help="every object a random colour")
    parser.add_argument("--action-cap", type=int, help="actions after which the sim ends a test run "
                        "(default 2 x objects + 10)")
    parser.add_argument("--parallel", type=int, default=1, help="cells at once, each on its own DDS domain (default 1)")
    parser.add_argument("--params", help="ROS parameter YAML for every node (flags win over it)")
    parser.add_argument("--view", action="store_true", help="start `grasp_cell view` beside each cell in turn (needs "
                        "--parallel 1 and the view extra): prints each cell's web viewer address; its recording is kept "
                        "in cells/<cell>/view.rrd")
    parser.add_argument("--out", default=None, help="output directory (default runs/evaluate/<case>-<policy>)")


def tabulate(paths: list[str]) -> str:
    rows = []
    for given in paths:
        path = Path(given)
        try:
            rows.append((path.parent.name, read_document(path)))
        except (OSError, ValueError) as exc:
            raise SystemExit(f"grasp_cell evaluate: cannot read {path}: {exc}") from None
    return table(rows)


def main(args) -> int:
    if args.tabulate:
        print(tabulate(args.tabulate))
        return 0
    if args.clutter is not None and not 1 <= args.clutter <= 30:
        raise SystemExit("grasp_cell evaluate: --clutter must be in 1..30 (the sim's num_objects)")
    if args.policy != "learned" and (args.model or args.no_push):
        raise SystemExit("grasp_cell evaluate: --model and --no-push are for --policy learned")
    if args.runs is not None and args.runs < 1 or args.parallel < 1:
        raise SystemExit("grasp_cell evaluate: --runs and --parallel must be >= 1")
    if args.view and args.parallel > 1:  # each cell is on its own DDS domain: one viewer cannot hear them all
        raise SystemExit("grasp_cell evaluate: --view shows one cell at a time: use --parallel 1 (each cell then "
                         "gets the viewer in turn)")
    model = resolve_model(args.model or "default") if args.policy == "learned" else None
    cases = make_cases(args)
    policy = args.policy + ("-no-push" if args.no_push else "")
    out = Path(args.out or f"runs/evaluate/{cases[0].name if len(cases) == 1 else 'scenes'}-{policy}")
    out.mkdir(parents=True, exist_ok=True)
    shares = plan_cells(args, cases, out, model)
    todo = [s for s in shares if not _finished(s)]
    for position, share in enumerate(todo):
        share.spec.progress_position = position % args.parallel
    print(f"{sum(c.runs for c in cases)} test runs of {policy} on {len(cases)} case(s), {len(shares)} cell(s), "
          f"{len(shares) - len(todo)} already done, {args.parallel} at a time", flush=True)
    start, commit = time.monotonic(), git_commit()  # the code the cells start with, whatever lands meanwhile
    errors = run_in_parallel(todo, _execute, args.parallel, lambda share: share.spec.name)
    wall = time.monotonic() - start
    rows = write_results(args, cases, out, model)
    atomic_write_json(out / "protocol.json", {
        "command": "grasp_cell evaluate " + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["evaluate"] else sys.argv[1:]),
        "policy": policy, "model": model_label(model), "model_sha256": model_sha256(model), "seed": args.seed,
        "max_failed_actions": MAX_FAILED_ACTIONS,
        "action_cap": {c.name: args.action_cap or default_action_cap(c.objects) for c in cases},
        "cells": {s.spec.name: {"seed": s.seed, "runs": s.spec.scene_resets} for s in shares},
        "commit": commit, "wall_s": round(wall, 1), "errors": errors,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
    })
    print(table(rows))
    print(f"in {out}/: evaluation.json, protocol.json, cells/")
    short = [f"{case.name}: {doc['runs']} of {case.runs} test runs" for (_, doc), case in zip(rows, cases)
             if doc["runs"] < case.runs]
    for problem in errors + short:
        print(f"error: {problem}", file=sys.stderr)
    return 1 if errors or short else 0
