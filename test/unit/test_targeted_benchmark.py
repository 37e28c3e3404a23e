"""The targeted benchmark's bookkeeping: test seeds disjoint from the training and selection seeds a run's
summary and its identifier record (refused before any cell starts otherwise), the per-seed figures, the
interval over seeds and the random-object chance rate."""

import argparse
import json

import pytest

from grasp_cell.cell.run_directory import RunDirectory, executed_grasps
from grasp_cell.evaluate import targeted_benchmark as benchmark
from grasp_cell.evaluate.targeted_benchmark import recorded_seeds
from grasp_cell.targeted.scoring import SeedOverlap, check_disjoint, random_pick_chance, seed_scores, t_interval
from grasp_cell.targeted.targeted_metrics import Episode
from policy_node.shape_identifier import ShapeSegmenter, save_identifier

TRAIN_SUMMARY = {"node_params": {"grasp_sim_node": {"seed": 0, "object_set": "blocks"}, "policy_node": {"seed": 3}}}
IDENTIFIER_META = {"protocol": {"train_seed": 1001, "heldout_seed": 2002}, "command": "grasp_cell identify --steps 1"}


def test_recorded_seeds_come_from_the_run_summary_and_the_identifier():
    assert recorded_seeds(TRAIN_SUMMARY, IDENTIFIER_META) == {"training": [0, 3, 1001], "selection": [2002]}
    # a node without a seed parameter ran with its default, 0
    assert recorded_seeds({"node_params": {"grasp_sim_node": {}, "policy_node": {}}}) == {"training": [0], "selection": []}


@pytest.mark.parametrize("test_seeds, message", [
    ([5101, 5102, 3], "[3] are training seeds"),
    ([2002, 5101], "[2002] are selection seeds"),
    ([1001, 2002], "training seeds"),
    ([5101, 5101], "5101 repeated"),
])
def test_overlapping_test_seeds_are_refused(test_seeds, message):
    with pytest.raises(SeedOverlap, match=message.replace("[", r"\[").replace("]", r"\]")):
        check_disjoint(test_seeds, recorded_seeds(TRAIN_SUMMARY, IDENTIFIER_META))


def test_the_default_test_seeds_are_disjoint_from_every_seed_the_shipped_recipe_uses():
    check_disjoint(benchmark.DEFAULT_TEST_SEEDS, recorded_seeds(TRAIN_SUMMARY, IDENTIFIER_META))


def test_the_command_refuses_a_training_seed_before_starting_a_cell(tmp_path):
    run = tmp_path / "train-run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(TRAIN_SUMMARY))
    identifier = save_identifier(tmp_path / "identifier.pt", ShapeSegmenter(), IDENTIFIER_META)
    args = argparse.Namespace(policy="learned", model=str(tmp_path / "no-model"), train_run=str(run), identifier=str(identifier),
                              seeds=[5101, 1001], episodes=50, attempts=90, object_set="blocks", num_objects=8,
                              fixed_colours=False, target_blind=False, label="x", out=str(tmp_path / "out"))
    with pytest.raises(SystemExit, match=r"test seeds \[1001\] are training seeds"):
        benchmark.main(args)
    assert not (tmp_path / "out").exists()


def test_a_rule_takes_no_model_and_a_learned_policy_needs_one(tmp_path):
    base = dict(identifier=None, seeds=[5101], episodes=1, attempts=1, object_set="blocks", num_objects=8,
                fixed_colours=False, target_blind=False, label="x", out=str(tmp_path / "out"))
    with pytest.raises(SystemExit, match="takes no model"):
        benchmark.main(argparse.Namespace(policy="colour", model="targeted", train_run=None, **base))
    with pytest.raises(SystemExit, match="needs --model and --train-run"):
        benchmark.main(argparse.Namespace(policy="learned", model="targeted", train_run=None, **base))
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # one cell over DDS
def test_the_colour_only_policy_grasps_the_object_of_the_target_colour_over_dds(tmp_path):
    """Through the real nodes: four blocks apart in their shapes' own colours, the target the lowest of them
    (a flat bar), so the oracle's top-first rule would never take it first; the colour rule takes it every
    time (a lifted target clears the targets, and the scene file comes back)."""
    from cell_contract.shapes import SHAPE_COLOURS
    from grasp_cell.cell.run import RunSpec, run_cell

    scene = tmp_path / "apart.txt"
    lines = [("cube", 0.40, -0.12, 0.0255, 0.0), ("cylinder", 0.40, 0.12, 0.0255, 0.0),
             ("triangular_prism", 0.60, 0.12, 0.0255, 0.0), ("flat_bar", 0.60, -0.12, 0.0130, 0.9)]
    scene.write_text("".join(f"{shape} {' '.join(f'{c:.2f}' for c in SHAPE_COLOURS[shape][:3])} {x} {y} {z} 0 0 {yaw}\n"
                             for shape, x, y, z, yaw in lines))
    spec = RunSpec(name="colour", attempts=3, out=tmp_path / "runs", node_params={
        "grasp_sim_node": {"scene_file": str(scene), "target_shape": "flat_bar", "camera_rate": 0.5},
        "heightmap_node": {}, "scripted_policy": {"mode": "colour", "seed": 0}})
    summary = run_cell(spec, show_progress=False)
    assert not summary.get("error"), summary.get("error")
    rows = executed_grasps(RunDirectory(spec.run_dir).read_outcomes())
    lifted = [r["object_shape"] for r in rows if r["success"] == "true"]
    # a rule grasps ten times a second here: a few more than 3 may land before the cell stops
    assert len(rows) >= 3 and len(lifted) >= 2 and set(lifted) == {"flat_bar"}, rows
    assert all(r["target_hit"] == "true" for r in rows if r["success"] == "true")


def episode(index, end, target="cube", lifted="", grasps=1, sim_s=2.0):
    return Episode(index, target, end, lifted, index, grasps, grasps, 0, sim_s)


def test_seed_scores_count_per_episode_and_per_grasp():
    episodes = [episode(0, "target", "cube", "cube", grasps=2), episode(1, "other", "bar", "cube"),
                episode(2, "target", "bar", "bar"), episode(3, "reset", "plate", grasps=3),
                episode(4, "target", "cube", "cube")]  # beyond the count
    scores = seed_scores(episodes, 4)
    assert scores["episodes"] == 4 and scores["grasps"] == 7
    assert scores["success_ratio"] == 0.5 and scores["target_hit_per_grasp"] == round(2 / 7, 4)
    assert scores["wrong_lifts_per_grasp"] == round(1 / 7, 4) and scores["resets_without_lift"] == 1
    assert scores["by_target"] == {"bar": [1, 2], "cube": [1, 1], "plate": [0, 1]}
    assert scores["actions_per_success"] == 3.5  # 7 actions for 2 successes


def test_t_interval_over_seeds():
    interval = t_interval([0.8, 0.9, 1.0, 0.9, 0.9])
    assert interval["mean"] == 0.9 and interval["n"] == 5
    low, high = interval["ci95"]
    assert low == pytest.approx(0.9 - 2.776 * 0.0707107 / 5 ** 0.5, abs=1e-3) and high > 0.9
    assert t_interval([0.5])["ci95"] is None


def test_random_pick_chance():
    assert random_pick_chance(1, 8, 2000) == 1.0  # the only object is the target
    assert random_pick_chance(8, 1, 2000) == 1.0  # every object has the target shape
    chance = random_pick_chance(8, 8, 50_000)
    # at least the first episode's (1 + 7/8) / 8 of a fresh scene, below a coin
    assert 0.2 < chance < 0.35


def test_a_targeted_model_ships_with_its_identifier_and_brings_it_to_eval_from(tmp_path):
    from grasp_cell.cell.run import targeted_policy_params
    from grasp_cell.evaluate import export
    from policy_node.agent import SHIPPED_MODELS_DIR, AgentConfig, DQNAgent, shipped_model
    from policy_node.shape_identifier import BUNDLED_IDENTIFIER_FILE, bundled_identifier, load_identifier

    assert shipped_model("targeted") == SHIPPED_MODELS_DIR / "targeted"
    assert shipped_model(str(tmp_path)) == tmp_path
    identifier = save_identifier(tmp_path / "id.pt", ShapeSegmenter(), IDENTIFIER_META)
    agent = DQNAgent(AgentConfig(network="small", num_rotations=4, use_target_mask=True, threads=1, learn_threads=1))
    agent.save(tmp_path / "run" / "checkpoints", extra={"attempts": 1, "actions": 1, "pushes": 0})
    (tmp_path / "run" / "summary.json").write_text(json.dumps(
        {"node_params": {"policy_node": {"identifier": str(identifier)}}}))
    out = tmp_path / "model"
    export.main(argparse.Namespace(source=str(tmp_path / "run"), out=str(out), training_command="t", identifier=None))
    shipped = out / BUNDLED_IDENTIFIER_FILE
    assert bundled_identifier(out) == shipped and bundled_identifier(out / "policy.pt") == shipped
    assert load_identifier(shipped).metadata["protocol"] == IDENTIFIER_META["protocol"]
    description = json.loads((out / "model.json").read_text())
    # the description names the shipped file and how it was trained, never the path it was exported from
    assert description["identifier"] == BUNDLED_IDENTIFIER_FILE
    assert description["identifier_commands"] == [IDENTIFIER_META["command"]]
    chained = {"command": "grasp_cell identify --continue-from a.pt", "continued_from": {"command": "grasp_cell identify"}}
    assert export.identifier_commands(chained) == ["grasp_cell identify", "grasp_cell identify --continue-from a.pt"]
    params = targeted_policy_params(argparse.Namespace(target_shape="cube", retarget=True, eval_from=str(out)))
    assert params["identifier"] == str(shipped.resolve()) and params["eval"] == "true"
    # an untargeted model has none
    assert bundled_identifier(tmp_path / "run" / "checkpoints") is None
