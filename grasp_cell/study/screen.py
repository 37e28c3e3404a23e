"""Screen learner settings offline on a finished run's experiences (`grasp_cell screen`).

A 2000-attempt cell run takes 14 minutes alone on 2 cores, so trying hyper-parameters in the cell is
slow. This replays a run's own experiences, in the order they happened, through a fresh agent per
setting: before the agent trains on an experience (online step + its replay strategy, exactly as
`DQNAgent.learn`), it predicts Q at the executed pixel. For grasps that prediction is scored against the
outcome: AUC (does Q rank the successful grasps above the failed ones?) and the Brier score of Q clipped
to [0, 1], per window of experiences.

What it does not measure: the actions are the recorded run's, not the setting's own, so exploration and
the policy's choice of what to try are not tested. It ranks how fast and how well a learner fits grasp
outcomes; the cell (`grasp_cell experiment`) still decides.

Labels are the recorded ones: r + gamma * max Q(s') with the recorded run's max Q(s').
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cell_contract.files import atomic_write_json
from cell_contract.names import PRIMITIVES

WINDOW = 500  # experiences per scored window


def parse_setting(text: str) -> dict:
    """'lr=3e-4,batch_size=8' -> {'lr': 0.0003, 'batch_size': 8}, typed by AgentConfig's fields."""
    from policy_node.agent import AgentConfig

    types = {f.name: type(f.default) for f in fields(AgentConfig)}
    setting = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise ValueError(f"setting {item!r}: expected NAME=VALUE with NAME an agent parameter "
                             f"({', '.join(sorted(types))})")
        kind = types[key]
        value = value.strip()
        if kind is bool:
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"setting {key}: expected true or false, got {value!r}")
            setting[key] = value.lower() in ("true", "1")
        else:
            setting[key] = kind(float(value)) if kind is int else kind(value)
    return setting


def find_replay(path: str | Path) -> tuple[Path, Path | None]:
    """(replay file, agent.pt or None) from a run directory, a checkpoint directory or a replay .npz."""
    path = Path(path)
    if path.is_file():
        agent_pt = path.parent / "agent.pt"
        return path, (agent_pt if agent_pt.is_file() else None)
    for directory in (path / "checkpoints", path):
        replays = sorted(directory.glob("replay-*.npz"))
        if replays:
            agent_pt = directory / "agent.pt"
            return replays[-1], (agent_pt if agent_pt.is_file() else None)
    raise FileNotFoundError(f"{path}: no replay-*.npz (give a run directory, its checkpoints/ or a replay file)")


def auc(scores, outcomes) -> float:
    """Probability that a random success scores above a random failure (ties count half); NaN without both."""
    scores, outcomes = np.asarray(scores, dtype=float), np.asarray(outcomes, dtype=bool)
    pos, neg = scores[outcomes], scores[~outcomes]
    if pos.size == 0 or neg.size == 0:
        return math.nan
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


def brier(scores, outcomes) -> float:
    scores, outcomes = np.asarray(scores, dtype=float), np.asarray(outcomes, dtype=float)
    return float(np.mean((np.clip(scores, 0.0, 1.0) - outcomes) ** 2)) if scores.size else math.nan


def _finite(value: float) -> float | None:
    return None if math.isnan(value) else round(value, 4)  # JSON has no NaN


def score(indices, predictions, successes, total: int, window: int = WINDOW) -> dict:
    """Per-window and overall (all but the first window: the cold start) AUC and Brier of grasp predictions."""
    indices, predictions, successes = np.asarray(indices), np.asarray(predictions), np.asarray(successes, bool)
    windows = []
    for start in range(0, total, window):
        inside = (indices >= start) & (indices < start + window)
        windows.append({"experiences": [start, min(total, start + window)], "grasps": int(inside.sum()),
                        "success": float(successes[inside].mean()) if inside.any() else None,
                        "auc": _finite(auc(predictions[inside], successes[inside])),
                        "brier": _finite(brier(predictions[inside], successes[inside]))})
    warm = indices >= window
    return {"grasps": int(indices.size), "auc_after_first_window": _finite(auc(predictions[warm], successes[warm])),
            "brier_after_first_window": _finite(brier(predictions[warm], successes[warm])), "windows": windows}


def screen_one(replay_file: str, base_config: dict, setting: dict, experiences: int, window: int,
               position: int = 0) -> dict:
    """Replay the file's first `experiences` through a fresh agent with `setting`; returns its scores."""
    import torch

    from policy_node.agent import AgentConfig, Decision, DQNAgent, Transition
    from policy_node.actions import GRASP
    from policy_node.replay import ReplayMemory

    torch.set_num_threads(1)
    config = replace(AgentConfig.from_dict(base_config), **setting, threads=1, learn_threads=1)
    agent = DQNAgent(config)
    recorded = ReplayMemory.load(replay_file)
    total = min(experiences, len(recorded)) if experiences > 0 else len(recorded)
    indices, predictions, successes = [], [], []
    label = ",".join(f"{k}={v}" for k, v in setting.items()) or "recorded config"
    for k in tqdm(range(total), desc=label, position=position, unit="exp", dynamic_ncols=True, leave=True):
        s = recorded.get([k])[0]
        q = agent.q_value(s.state, s.primitive, s.rotation, s.row, s.col)
        if s.primitive == GRASP:
            indices.append(k)
            predictions.append(q)
            successes.append(s.reward > 0)
        decision = Decision(PRIMITIVES[s.primitive], s.rotation, s.row, s.col, q_value=q, max_q=math.nan,
                            explored=False, epsilon=0.0, decision_ms=0.0)
        agent.learn(Transition(s.state, decision, s.reward, s.future, s.next_state, s.next_value))
    return {"setting": setting, "config": {k: getattr(config, k) for k in sorted(setting)},
            **score(indices, predictions, successes, total, window)}


def screen(path, settings: list[dict], experiences: int = 0, window: int = WINDOW, parallel: int = 1) -> dict:
    """Screen every setting (one process each, `parallel` at once) on one recorded run."""
    from policy_node.agent import AgentConfig, DQNAgent

    replay_file, agent_pt = find_replay(path)
    base = AgentConfig().to_dict()
    if agent_pt is not None:  # the recorded run's own learner is the baseline an empty setting gives
        base = DQNAgent.read_checkpoint(agent_pt)["config"]  # validated, weights_only
    jobs = [(str(replay_file), base, setting, experiences, window, position) for position, setting in enumerate(settings)]
    if parallel <= 1 or len(jobs) == 1:
        results = [screen_one(*job) for job in jobs]
    else:
        with ProcessPoolExecutor(max_workers=parallel, mp_context=multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(screen_one, *zip(*jobs)))
    return {"replay": str(replay_file), "base_config": base, "window": window, "results": results}


def _cell(value) -> str:
    return "–" if value is None else f"{value:.3f}"


def table(report: dict) -> str:
    lines = ["| setting | grasps | AUC after first window | Brier after first window | AUC per window |",
             "|---|---|---|---|---|"]
    for r in report["results"]:
        setting = ", ".join(f"{k}={v}" for k, v in r["setting"].items()) or "(recorded config)"
        per_window = " ".join(_cell(w["auc"]) for w in r["windows"])
        lines.append(f"| {setting} | {r['grasps']} | {_cell(r['auc_after_first_window'])} | "
                     f"{_cell(r['brier_after_first_window'])} | {per_window} |")
    return "\n".join(lines)


def add_arguments(parser) -> None:
    parser.add_argument("run", help="run directory (its checkpoints/ replay file), checkpoint directory or replay-*.npz")
    parser.add_argument("--setting", action="append", metavar="NAME=VALUE,...",
                        help="agent parameters to change, e.g. lr=3e-4,batch_size=8; repeat to compare several; "
                        "an empty string = the recorded run's own config (default: only that)")
    parser.add_argument("--experiences", type=int, default=0, help="replay only the first N experiences (default 0: all)")
    parser.add_argument("--window", type=int, default=500, help="experiences per scored window (default 500)")
    parser.add_argument("--parallel", type=int, default=1, help="settings screened at once, one process (1 thread) each (default 1)")
    parser.add_argument("--out", help="also write the full report as JSON")


def main(args) -> int:
    settings = [parse_setting(text) for text in (args.setting or [""])]
    report = screen(args.run, settings, args.experiences, args.window, args.parallel)
    if args.out:
        atomic_write_json(Path(args.out), report)
    print(table(report))
    return 0
