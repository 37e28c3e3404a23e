"""`grasp_cell export-model RUN_OR_CHECKPOINT [--out models/default]`: the network alone, for shipping.

Reads a training checkpoint (a run directory's checkpoints/, or the checkpoint directory itself), writes
OUT/policy.pt (config, fp32 weights, counters, a description; no optimizer, no replay memory; loaded with
torch.load(weights_only=True) by policy_node's init_checkpoint, `grasp_cell run --eval-from` and
`grasp_cell evaluate --model`) and OUT/model.json, the same description for people. A targeted network (its
5th input channel is the target mask) is shipped with the identifier it was trained with, OUT/identifier.pt
(`--identifier`, else the training run's own), which `--eval-from` and `--model` then load along with it.
"""

from __future__ import annotations

from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_cell.cell.run_directory import RunDirectory

MAX_MODEL_BYTES = 5 * 1024 * 1024  # a model lives in git


def checkpoint_dir(source: Path) -> Path:
    return source / "checkpoints" if (source / "checkpoints").is_dir() else source


def describe(source: Path, extra: dict, training_command: str | None) -> dict:
    """What the model is: where it came from, how long it trained, on which objects, with which command."""
    description = {"source": str(source), "training_attempts": extra.get("attempts"), "training_actions": extra.get("actions"),
                   "training_pushes": extra.get("pushes")}
    run = _training_summary(source)
    if run:
        sim = run.get("node_params", {}).get("grasp_sim_node", {})
        description.update(object_set=sim.get("object_set"), training_seed=sim.get("seed"),
                           training_success_rate=run.get("success_rate"), training_commit=run.get("commit"))
    if training_command:
        description["training_command"] = training_command
    return description


def _training_summary(source: Path) -> dict:
    """The training run's summary.json ({} where `source` is a checkpoint directory, which has none)."""
    directory = RunDirectory(source)
    return directory.read_summary() if directory.summary_json.is_file() else {}


def run_identifier(source: Path, given: str | None) -> Path:
    """The identifier a targeted network goes with: `given`, else the one its training run used."""
    if given:
        path = Path(given).expanduser()
    else:
        run = _training_summary(source)
        named = run.get("node_params", {}).get("policy_node", {}).get("identifier")
        if not named:
            raise SystemExit("grasp_cell export-model: a targeted network needs its identifier (--identifier FILE)")
        path = Path(named)
    if not path.is_file():
        raise SystemExit(f"grasp_cell export-model: no identifier file at {path}")
    return path


def identifier_commands(metadata: dict) -> list[str]:
    """The commands that made an identifier, first to last (a run continued from another file names it)."""
    commands, record = [], metadata
    while record:
        if record.get("command"):
            commands.insert(0, record["command"])
        record = record.get("continued_from")
    return commands


def add_arguments(parser) -> None:
    parser.add_argument("source", help="a run directory (its checkpoints/) or a checkpoint directory")
    parser.add_argument("--out", default="models/default", help="model directory (default models/default)")
    parser.add_argument("--training-command", help="the command that trained it, recorded in the description")
    parser.add_argument("--identifier", help="targeted network: the identifier file to ship beside it (default: the "
                        "training run's identifier parameter)")


def main(args) -> int:
    from policy_node.agent import CheckpointError, DQNAgent

    source = Path(args.source).expanduser()
    try:
        agent, extra = DQNAgent.load(checkpoint_dir(source), eval_mode=True)
    except CheckpointError as error:
        raise SystemExit(f"grasp_cell export-model: {error}") from None
    description = describe(source, extra, args.training_command)
    identifier = None
    if agent.config.use_target_mask:
        from policy_node.shape_identifier import BUNDLED_IDENTIFIER_FILE, load_identifier, save_identifier

        identifier = load_identifier(run_identifier(source, args.identifier))
        # the file as shipped beside the network, and how it was made (never a path outside the model directory)
        description["identifier"] = BUNDLED_IDENTIFIER_FILE
        description["identifier_commands"] = identifier_commands(identifier.metadata)
    path = agent.export_model(Path(args.out), description)
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        path.unlink()
        raise SystemExit(f"grasp_cell export-model: {size} bytes is over {MAX_MODEL_BYTES} (the network is too big to ship)")
    atomic_write_json(Path(args.out) / "model.json", {**description, "file": path.name, "bytes": size,
                                                      "network": agent.config.network, "config": agent.config.to_dict()})
    if identifier is not None:
        save_identifier(Path(args.out) / BUNDLED_IDENTIFIER_FILE, identifier)
    print(f"{path}: {size / 1e6:.2f} MB, trained {description['training_attempts']} attempts")
    return 0
