"""`grasp_cell targeted-benchmark`: the targeted test. A frozen policy through the real nodes over DDS, one
cell per test seed, every object a random colour (so colour says nothing about shape), a new target drawn
for every scene among the object set's shapes.

Per test seed: the first `--episodes` episodes (grasp_cell.targeted.targeted_metrics: an episode ends with a lift or
a scene reset). Reported per seed and as the mean over seeds with a 95 % Student-t interval over seeds (the
seeds are the independent units: every scene of one seed comes from one sim stream):

- success ratio: episodes that lifted the target / episodes (the targeted-shape paper's metric);
- target-hit rate per grasp: target lifts / grasp attempts; wrong-object lifts per grasp;
- per target shape (pooled over seeds); actions and sim seconds per successful episode;
- chance: a picker that lifts a uniformly random object of the scene each episode, under the sim's scene
  rule (the first object dropped has the target shape, the others are drawn uniformly from the set; the
  scene is redrawn once no target is left or it is empty), estimated by Monte Carlo.

`--policy colour` runs scripted_policy_node's colour-only rule instead (the object nearest the target shape's
own colour, grasped as the oracle grasps): with random colours, what a policy that learned colour can do.

Seeds. The training run's summary.json names the seeds it trained on (sim and policy); the identifier file
names its training and held-out (selection) scene seeds. The test seeds must be none of them: the command
refuses to run otherwise, and benchmark.json records all three sets.
"""

from __future__ import annotations

import time
from pathlib import Path

from cell_contract.files import atomic_savefig, atomic_write_json
from cell_contract.shapes import OBJECT_SETS

from grasp_cell.cell.launcher import FROZEN_POLICY_PARAMS
from grasp_cell.cell.run_directory import RunDirectory
from grasp_cell.targeted.targeted_metrics import episodes_from_outcomes, first_state_stamp_ns
from grasp_cell.targeted.scoring import (DEFAULT_TEST_SEEDS, SeedOverlap, aggregate, check_disjoint, identifier_seeds,
                                         random_pick_chance, seed_scores)

# --target-blind: no such file, so policy_node keeps its 5-channel network and an all-zero mask
BLIND_IDENTIFIER = "no-identifier:target-blind"


def recorded_seeds(train_summary: dict, identifier_metadata: dict | None = None) -> dict[str, list[int]]:
    """{'training': seeds the policy (and identifier) trained on, 'selection': seeds that chose anything}."""
    training, selection = set(), set()
    for node in ("grasp_sim_node", "policy_node"):
        seed = train_summary.get("node_params", {}).get(node, {}).get("seed")
        training.add(int(seed) if seed is not None else 0)  # an unset seed is the nodes' default, 0
    from_identifier = identifier_seeds(identifier_metadata)
    training.update(from_identifier["training"])
    selection.update(from_identifier["selection"])
    return {"training": sorted(training), "selection": sorted(selection)}


def plot(per_seed: dict[int, dict], summary: dict, chance: float, png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    seeds = sorted(per_seed)
    left.bar([str(s) for s in seeds], [per_seed[s]["success_ratio"] for s in seeds], color="tab:blue")
    mean = summary["success_ratio"]
    left.axhline(mean["mean"], color="k", label=f"mean {mean['mean']:.3f}")
    if mean["ci95"]:
        left.axhspan(*mean["ci95"], color="k", alpha=0.15, label="95 % CI over seeds")
    left.axhline(chance, color="tab:red", ls="--", label=f"random object {chance:.3f}")
    left.set(ylim=(0, 1), xlabel="test seed", ylabel="success ratio", title="per test seed")
    left.legend(fontsize=7, loc="lower right")
    by_target = summary["success_by_target"]
    right.bar(list(by_target), [v["success_ratio"] for v in by_target.values()], color="tab:green")
    right.set(ylim=(0, 1), ylabel="success ratio", title="per target shape (pooled)")
    right.tick_params(axis="x", rotation=45, labelsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_savefig(fig, png)
    plt.close(fig)


def add_arguments(parser) -> None:
    parser.add_argument("--policy", choices=("learned", "colour"), default="learned",
                        help="learned (policy_node, frozen; needs --model and --train-run) or colour (scripted_policy_node: "
                        "the object nearest the target shape's own colour, grasped as the oracle grasps; trained on "
                        "nothing); default learned")
    parser.add_argument("--model", help="checkpoint or model directory, or a shipped name ('targeted')")
    parser.add_argument("--train-run", help="the training run directory (its summary.json names the training seeds)")
    parser.add_argument("--identifier", help="identifier file (default: the one shipped beside the model)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_TEST_SEEDS),
                        help=f"test seeds (default {' '.join(map(str, DEFAULT_TEST_SEEDS))})")
    parser.add_argument("--episodes", type=int, default=50, help="episodes scored per seed (default 50)")
    parser.add_argument("--attempts", type=int, default=90, help="grasp attempts per seed, enough for --episodes (default 90)")
    parser.add_argument("--object-set", choices=OBJECT_SETS, default="blocks", help="object set (default blocks)")
    parser.add_argument("--num-objects", type=int, default=8, help="objects per scene (default 8)")
    parser.add_argument("--fixed-colours", action="store_true", help="the shapes' own colours (not the benchmark)")
    parser.add_argument("--target-blind", action="store_true", help="the policy's target mask all zeros (its identifier "
                        "parameter names no file, so the node's fallback applies): what the network does with no "
                        "information about the target, as a policy that sees only colour has under random colours")
    parser.add_argument("--label", default="policy", help="name of this row (default policy)")
    parser.add_argument("--out", default="results/targeted-v2/test", help="results directory (default "
                        "results/targeted-v2/test); cells run under runs/targeted-benchmark/")


def main(args) -> int:
    from cell_contract.shapes import BLOCK_SHAPES
    from grasp_cell.cell.run import RunSpec, git_commit, run_cell
    from grasp_sim_node.objects import TARGET_SHAPES_OF_SET
    from policy_node.agent import shipped_model
    from policy_node.shape_identifier import bundled_identifier, load_identifier

    learned = args.policy == "learned"
    if learned and not (args.model and args.train_run):
        raise SystemExit("grasp_cell targeted-benchmark: a learned policy needs --model and --train-run")
    if not learned and (args.model or args.train_run or args.identifier or args.target_blind):
        raise SystemExit("grasp_cell targeted-benchmark: --policy colour takes no model, training run, identifier "
                         "or --target-blind")
    model = identifier = None
    recorded = {"training": [], "selection": []}  # a rule is trained on nothing and chose nothing
    if learned:
        model = shipped_model(args.model).resolve()
        identifier = Path(args.identifier).resolve() if args.identifier else bundled_identifier(model)
        if identifier is None:
            raise SystemExit("grasp_cell targeted-benchmark: no identifier (--identifier, or one shipped beside the model)")
        train_summary = RunDirectory(args.train_run).read_summary()
        recorded = recorded_seeds(train_summary, load_identifier(identifier).metadata)
    try:
        check_disjoint(args.seeds, recorded)
    except SeedOverlap as error:
        raise SystemExit(f"grasp_cell targeted-benchmark: {error}") from None
    out = Path(args.out) / args.label
    per_seed, cells = {}, {}
    start = time.monotonic()
    for seed in args.seeds:
        run_dir = Path(f"runs/targeted-benchmark/{args.label}-seed{seed}").resolve()
        if learned:
            policy = {"policy_node": {"seed": seed, "run_dir": str(run_dir), **FROZEN_POLICY_PARAMS,
                                      "init_checkpoint": str(model),
                                      "identifier": BLIND_IDENTIFIER if args.target_blind else str(identifier),
                                      "grasp_only": "true"}}
        else:
            policy = {"scripted_policy": {"mode": "colour", "seed": seed}}
        spec = RunSpec(name=f"{args.label}-seed{seed}", attempts=args.attempts, out=Path("runs/targeted-benchmark"),
                       node_params={
                           "grasp_sim_node": {"seed": seed, "object_set": args.object_set, "num_objects": args.num_objects,
                                              "camera_rate": 0.5, "target_shape": "cube", "retarget_each_scene": "true",
                                              "random_colours": "false" if args.fixed_colours else "true"},
                           "heightmap_node": {}, **policy})
        summary = run_cell(spec)
        if summary.get("error"):
            raise SystemExit(f"grasp_cell targeted-benchmark: seed {seed}: {summary['error']}")
        directory = RunDirectory(spec.run_dir)
        episodes = episodes_from_outcomes(directory.read_outcomes(), first_state_stamp_ns(directory.attempts_csv))
        per_seed[seed] = seed_scores(episodes, args.episodes)
        cells[seed] = str(spec.run_dir)
    shapes = TARGET_SHAPES_OF_SET.get(args.object_set, BLOCK_SHAPES)
    chance = random_pick_chance(args.num_objects, len(shapes))
    summary = aggregate(per_seed)
    document = {
        "what": "targeted test: frozen policy through the real nodes, a target drawn per scene, "
                + ("the shapes' own colours" if args.fixed_colours else "every object a random colour"),
        "label": args.label, "policy": args.policy, "model": str(model) if model else None,
        "identifier": str(identifier) if identifier else None, "target_blind": bool(args.target_blind),
        "object_set": args.object_set, "num_objects": args.num_objects, "random_colours": not args.fixed_colours,
        "episodes_per_seed": args.episodes, "attempts_per_seed": args.attempts,
        "seeds": {"test": list(args.seeds), **recorded, "training_run": str(Path(args.train_run)) if args.train_run else None},
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "summary": summary,
        "chance_random_object": chance,
        "target_shapes": list(shapes),
        "cells": {str(k): v for k, v in cells.items()},
        "wall_s": round(time.monotonic() - start, 1),
        "commit": git_commit(),
    }
    atomic_write_json(out / "benchmark.json", document)
    plot(per_seed, summary, chance, out / "benchmark.png", f"{args.label}: {args.object_set}, random colours, "
         f"{len(args.seeds)} test seeds x {args.episodes} episodes")
    ratio = summary["success_ratio"]
    print(f"{args.label}: success ratio {ratio['mean']} (95 % CI over seeds {ratio['ci95']}); per grasp target hit "
          f"{summary['target_hit_per_grasp']['mean']}, wrong lifts {summary['wrong_lifts_per_grasp']['mean']}; chance "
          f"{chance}; {out / 'benchmark.json'}")
    return 0
