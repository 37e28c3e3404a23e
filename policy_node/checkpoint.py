"""Checkpoint I/O: the agent's checkpoints and models, written and read back.

Checkpoints (`save` / `load`): a directory with `agent.pt` (network, optimizer, counters, RNG, config;
read back with torch.load(weights_only=True)) and the replay file it names (`replay-<n>.npz`).
Each file is written to a temporary name and renamed into place, the replay first, so the directory
always holds a consistent pair; older replay files are removed afterwards, and a new one whose agent.pt could not
be written (a full disk) at once.

Models (`export_model`; `load` reads them too): the network alone, for shipping a trained policy, e.g.
models/default/policy.pt: config, fp32 weights, counters and a free-form JSON description; no optimizer and no
replay memory. An agent loaded from a model starts with an empty memory and a fresh optimizer.

agent.py composes CheckpointMixin into DQNAgent (and starts a run's agent from a checkpoint, `start_agent`);
this module knows the agent's class only as the `cls` of its class methods.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from cell_contract.files import atomic_write, remove_stale_temporaries

from .agent_config import AgentConfig
from .payloads import load_payload
from .replay import ReplayFormatError, ReplayMemory

if TYPE_CHECKING:
    from .agent import DQNAgent

CHECKPOINT_FORMAT = "grasp_cell.policy/1"
CHECKPOINT_FILE = "agent.pt"
MODEL_FORMAT = "grasp_cell.policy-network/1"
MODEL_FILE = "policy.pt"

# The trained networks shipped with the repository (`grasp_cell evaluate --model default`, `--model targeted`)
SHIPPED_MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
SHIPPED_MODELS = ("default", "targeted")
DEFAULT_MODEL = SHIPPED_MODELS_DIR / "default"

# Fields that define the network's shape: a checkpoint only loads into an agent that agrees on them.
ARCHITECTURE_FIELDS = ("network", "num_rotations", "use_target_mask")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, truncated, foreign or incompatible with this agent."""


def shipped_model(name: str | os.PathLike) -> Path:
    """A shipped model's name ('default', 'targeted') -> its directory under models/; any other name is a
    path (~ expanded)."""
    return SHIPPED_MODELS_DIR / str(name) if str(name) in SHIPPED_MODELS else Path(name).expanduser()


def start_source(checkpoint_dir: Path, resume: bool, init_checkpoint: str) -> Path | None:
    """Where a run's network comes from (start_agent): its own checkpoint when resuming, else init_checkpoint, else
    nowhere (None: a fresh network)."""
    if resume and (checkpoint_dir / CHECKPOINT_FILE).is_file():
        return checkpoint_dir
    return shipped_model(init_checkpoint) if init_checkpoint else None


class CheckpointMixin:
    """DQNAgent's checkpoints and models. The agent supplies config, net, optimizer, rng, memory, steps, updates
    and replay_updates (DQNAgent.__init__), and `sync_acting` (ActingMixin)."""

    def counters(self) -> dict[str, int]:
        return {"steps": self.steps, "updates": self.updates, "replay_updates": self.replay_updates}

    def save(self, directory: str | os.PathLike, extra: dict | None = None) -> Path:
        """Write the checkpoint (agent.pt + its replay file) into `directory`; returns agent.pt's path.

        `extra` (JSON-able) travels along, e.g. the node's attempt and success counters.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        replay_name = f"replay-{self.memory.total_added:08d}-{self.updates:08d}.npz"
        self.memory.save(directory / replay_name)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "network": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "counters": self.counters(),
            "rng": json.dumps(self.rng.bit_generator.state),
            "replay": {"file": replay_name, "size": len(self.memory), "total_added": self.memory.total_added},
            "extra": json.dumps(extra or {}),
            "torch_version": str(torch.__version__),
        }
        path = directory / CHECKPOINT_FILE
        try:
            atomic_write(path, lambda f: torch.save(payload, f))
        except BaseException:
            # no agent.pt names the new replay file: on a full disk it would hold the space the next save needs
            if replay_name != self._replay_file_named(path):
                (directory / replay_name).unlink(missing_ok=True)
            raise
        for old in directory.glob("replay-*.npz"):
            if old.name != replay_name:
                old.unlink(missing_ok=True)
        remove_stale_temporaries(directory)  # what a writer killed mid-write (kill -9) left behind
        return path

    @staticmethod
    def _replay_file_named(path: Path) -> str | None:
        """The replay file the checkpoint at `path` names (None if there is none or it is unreadable)."""
        try:
            return str(CheckpointMixin.read_checkpoint(path)["replay"]["file"])
        except (CheckpointError, KeyError, TypeError):
            return None

    def export_model(self, path: str | os.PathLike, description: dict | None = None) -> Path:
        """Write the network alone (see the module docstring) to `path` (a .pt file, or a directory that gets
        policy.pt); `description` (JSON-able) says how it was trained. Returns the file's path."""
        path = Path(path)
        if path.suffix != ".pt":
            path = path / MODEL_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        weights = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in self.net.state_dict().items()}
        payload = {"format": MODEL_FORMAT, "config": self.config.to_dict(), "network": weights,
                   "counters": self.counters(), "description": json.dumps(description or {}),
                   "torch_version": str(torch.__version__)}
        atomic_write(path, lambda f: torch.save(payload, f))
        return path

    @staticmethod
    def read_checkpoint(directory: str | os.PathLike) -> dict:
        """The validated payload of a checkpoint (a directory holding agent.pt, or the file itself) or of a model
        (a directory holding policy.pt and no agent.pt, or the file); payload["format"] says which."""
        path = Path(directory)
        if path.is_dir():
            path = path / (MODEL_FILE if (path / MODEL_FILE).is_file() and not (path / CHECKPOINT_FILE).is_file()
                           else CHECKPOINT_FILE)
        payload = load_payload(path, (CHECKPOINT_FORMAT, MODEL_FORMAT), ("config", "network", "counters"),
                               CheckpointError, not_a="grasp_cell checkpoint or model", kind="checkpoint")
        if payload["format"] == CHECKPOINT_FORMAT:
            missing = [k for k in ("optimizer", "rng", "replay", "extra") if k not in payload]
            if missing:
                raise CheckpointError(f"{path}: checkpoint lacks {missing}")
        payload["path"] = str(path)
        return payload

    @staticmethod
    def read_model_description(path: str | os.PathLike) -> dict:
        """What a model says about its training (its `description`); {} for a checkpoint."""
        payload = CheckpointMixin.read_checkpoint(path)
        if payload["format"] != MODEL_FORMAT:
            return {}
        try:
            return dict(json.loads(payload["description"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{payload['path']}: unreadable description ({exc})") from None

    @classmethod
    def load(cls, directory: str | os.PathLike, config: AgentConfig | None = None,
             eval_mode: bool = False, stored_network: bool = False) -> tuple[DQNAgent, dict]:
        """An agent restored from a checkpoint, and the checkpoint's `extra` dict.

        With `config`, its values win (e.g. another device or replay strategy) but the architecture fields
        must match the checkpoint's (with `stored_network`, the checkpoint's network preset replaces config's
        first); without it the stored config is used, which resumes exactly.
        """
        payload = cls.read_checkpoint(directory)
        try:
            stored = AgentConfig.from_dict(payload["config"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{payload['path']}: unusable config ({exc})") from None
        if config is None:
            config = stored
        elif stored_network:
            config = dataclasses.replace(config, network=stored.network)
        mismatch = [f for f in ARCHITECTURE_FIELDS if getattr(config, f) != getattr(stored, f)]
        if mismatch:
            raise CheckpointError(f"{payload['path']}: network differs in {mismatch} "
                                  f"(checkpoint: {[getattr(stored, f) for f in mismatch]}, "
                                  f"requested: {[getattr(config, f) for f in mismatch]})")
        agent = cls(config, eval_mode=eval_mode)
        extra = agent._restore(payload, Path(payload["path"]).parent)
        return agent, extra

    def _restore(self, payload: dict, directory: Path) -> dict:
        where = payload["path"]
        try:
            self.net.load_state_dict(payload["network"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{where}: network weights do not fit ({str(exc).splitlines()[0]})") from None
        if payload["format"] == MODEL_FORMAT:  # the network alone: counters only (epsilon goes on from there)
            try:
                self.steps, self.updates = int(payload["counters"]["steps"]), int(payload["counters"]["updates"])
            except (KeyError, TypeError, ValueError) as exc:
                raise CheckpointError(f"{where}: counters unreadable ({exc})") from None
            self.net.to(memory_format=torch.channels_last)
            self.sync_acting()
            return {}
        same_optimizer = type(self.config).from_dict(payload["config"]).optimizer == self.config.optimizer
        if same_optimizer:
            try:
                self.optimizer.load_state_dict(payload["optimizer"])
            except (ValueError, KeyError, TypeError) as exc:
                raise CheckpointError(f"{where}: optimizer state does not fit ({exc})") from None
            for group in self.optimizer.param_groups:  # a config override of lr / decay wins
                group["lr"] = self.config.lr
                group["weight_decay"] = self.config.weight_decay
        try:
            counters = payload["counters"]
            self.steps, self.updates = int(counters["steps"]), int(counters["updates"])
            self.replay_updates = int(counters["replay_updates"])
            self.rng.bit_generator.state = json.loads(payload["rng"])
            extra = json.loads(payload["extra"])
            replay = payload["replay"]
            replay_file = str(replay["file"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: counters, RNG or replay entry unreadable ({exc})") from None
        if Path(replay_file).name != replay_file:
            raise CheckpointError(f"{where}: replay file name {replay_file!r} must be a plain name")
        try:
            self.memory = ReplayMemory.load(directory / replay_file, self.config.replay_capacity)
        except ReplayFormatError as exc:
            raise CheckpointError(f"{where}: its replay memory is unusable: {exc}") from None
        if self.memory.total_added != int(replay.get("total_added", -1)):
            raise CheckpointError(f"{where}: replay file holds {self.memory.total_added} experiences added, "
                                  f"checkpoint expects {replay.get('total_added')}")
        self.net.to(memory_format=torch.channels_last)
        self.sync_acting()
        return extra
