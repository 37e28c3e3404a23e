"""A frozen policy's episodes on the env and what they score: the checkpoint evaluations (test run r starts from
`reset(seed=EVAL_SEED_BASE + r)`) and the targeted test on the test seeds, scored as `grasp_cell
targeted-benchmark` scores the nodes' test (grasp_cell.targeted.scoring)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from cell_contract.shapes import BLOCK_SHAPES
from grasp_cell.targeted.targeted_metrics import Episode
from grasp_cell.targeted.scoring import aggregate, fresh_scene_chance, seed_scores
from grasp_sim_node.objects import TARGET_SHAPES_OF_SET

from .actors import Actor
from .config import EVAL_SEED_BASE, BaselineConfig, test_env_options


@dataclass
class EpisodeResult:
    success: bool  # target (or, untargeted, any object) lifted
    lifted_other: bool  # a wrong object was lifted (targeted mode)
    sim_seconds: float
    actions: int
    target: str = ""  # the episode's target shape ('' untargeted)
    lifted_shape: str = ""  # '' when nothing was lifted

    def scored(self, index: int, attempts_before: int) -> Episode:
        """The episode as the targeted scoring reads the cell's (grasp_cell.targeted.targeted_metrics.Episode)."""
        end = "target" if self.success else "other" if self.lifted_other else "reset"
        return Episode(index=index, target_shape=self.target, end=end, lifted_shape=self.lifted_shape,
                       end_attempt=attempts_before + self.actions, actions=self.actions, grasps=self.actions,
                       rejected=0, sim_s=self.sim_seconds)


def play_episode(env, actor: Actor, seed: int | None = None) -> EpisodeResult:
    obs, info = env.reset(seed=seed)
    target = env.unwrapped.target_shape
    actor.begin_episode()
    while True:
        obs, _, terminated, truncated, info = actor.step(env, obs, info)
        if terminated or truncated:
            return EpisodeResult(bool(info["success"]), bool(info["lifted"] and not info["success"]),
                                 float(info["sim_seconds"]), int(info["actions"]), target,
                                 str(info["object_shape"]) if info["lifted"] else "")


def evaluate(env, actor: Actor, episodes: int, runs: int) -> list[list[EpisodeResult]]:
    """`runs` test runs of `episodes` episodes; run r starts from reset(seed=EVAL_SEED_BASE + r)."""
    return [[play_episode(env, actor, EVAL_SEED_BASE + run if episode == 0 else None) for episode in range(episodes)]
            for run in range(runs)]


def checkpoint_summary(ts: int, results: list[list[EpisodeResult]]) -> dict:
    ratios = [sum(e.success for e in run) / len(run) for run in results]
    successes = [e for run in results for e in run if e.success]
    wrong = [e for run in results for e in run if e.lifted_other]
    return {
        "ts": ts,
        "runs": len(results),
        "episodes_per_run": len(results[0]),
        "success_ratios": ratios,
        "success_mean": float(np.mean(ratios)),
        "success_std": float(np.std(ratios)),
        "wrong_object_ratio": len(wrong) / sum(len(run) for run in results),
        "successful_episodes": len(successes),
        "time_to_grasp_sim_s_mean": float(np.mean([e.sim_seconds for e in successes])) if successes else None,
        "actions_per_grasp_mean": float(np.mean([e.actions for e in successes])) if successes else None,
    }


def targeted_test(env, actor: Actor, seeds, episodes: int, progress: bool = False) -> dict[int, dict]:
    """Per test seed: `episodes` episodes from reset(seed), scored (grasp_cell.targeted.scoring.seed_scores)."""
    per_seed = {}
    with tqdm(total=len(seeds) * episodes, desc="test", unit="episode", disable=not progress, dynamic_ncols=True) as bar:
        for seed in seeds:
            scored, attempts = [], 0
            for index in range(episodes):
                result = play_episode(env, actor, seed if index == 0 else None)
                scored.append(result.scored(index, attempts))
                attempts += result.actions
                bar.update(1)
            per_seed[int(seed)] = seed_scores(scored, episodes)
    return per_seed


def test_document(config: BaselineConfig, per_seed: dict[int, dict], wall_s: float) -> dict:
    shapes = TARGET_SHAPES_OF_SET.get(config.object_set, BLOCK_SHAPES)
    return {
        "what": "targeted test in GraspCell-v0: the frozen policy, a fresh scene per episode"
                + (", every object a random colour" if config.random_colours else ""),
        "episodes_per_seed": config.test_episodes, "max_actions": test_env_options(config)["max_actions"],
        "seeds": {"test": list(config.test_seeds), **config.recorded_seeds},
        "model": config.test_model or None,
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "summary": aggregate(per_seed),
        "chance_random_object": fresh_scene_chance(config.num_objects, len(shapes)),
        "wall_s": round(wall_s, 1),
    }
