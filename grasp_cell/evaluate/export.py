"""`grasp_cell export-model RUN_OR_CHECKPOINT [--out models/default]`: the network alone, for shipping.

Reads a training checkpoint (a run directory's checkpoints/, or the checkpoint directory itself), writes
OUT/policy.pt (config, fp32 weights, counters, a description; no optimizer, no replay memory; loaded with
torch.load(weights_only=True) by policy_node's init_checkpoint, `grasp_cell run --eval-from` and
`grasp_cell evaluate --model`) and OUT/model.json, the same description for people.
"""

from __future__ import annotations

import json
from pathlib import Path

from cell_contract.files import atomic_write_json

MAX_MODEL_BYTES = 5 * 1024 * 1024  # a model lives in git


def checkpoint_dir(source: Path) -> Path:
    return source / "checkpoints" if (source / "checkpoints").is_dir() else source


def describe(source: Path, extra: dict, training_command: str | None) -> dict:
    """What the model is: where it came from, how long it trained, on which objects, with which command."""
    description = {"source": str(source), "training_attempts": extra.get("attempts"), "training_actions": extra.get("actions"),
                   "training_pushes": extra.get("pushes")}
    summary = source / "summary.json"
    if summary.is_file():
        run = json.loads(summary.read_text())
        sim = run.get("node_params", {}).get("grasp_sim_node", {})
        description.update(object_set=sim.get("object_set"), training_seed=sim.get("seed"),
                           training_success_rate=run.get("success_rate"), training_commit=run.get("commit"))
    if training_command:
        description["training_command"] = training_command
    return description


def add_arguments(parser) -> None:
    parser.add_argument("source", help="a run directory (its checkpoints/) or a checkpoint directory")
    parser.add_argument("--out", default="models/default", help="model directory (default models/default)")
    parser.add_argument("--training-command", help="the command that trained it, recorded in the description")


def main(args) -> int:
    from policy_node.agent import CheckpointError, DQNAgent

    source = Path(args.source).expanduser()
    try:
        agent, extra = DQNAgent.load(checkpoint_dir(source), eval_mode=True)
    except CheckpointError as error:
        raise SystemExit(f"grasp_cell export-model: {error}") from None
    description = describe(source, extra, args.training_command)
    path = agent.export_model(Path(args.out), description)
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        path.unlink()
        raise SystemExit(f"grasp_cell export-model: {size} bytes is over {MAX_MODEL_BYTES} (the network is too big to ship)")
    atomic_write_json(Path(args.out) / "model.json", {**description, "file": path.name, "bytes": size,
                                                      "network": agent.config.network, "config": agent.config.to_dict()})
    print(f"{path}: {size / 1e6:.2f} MB, trained {description['training_attempts']} attempts")
    return 0
