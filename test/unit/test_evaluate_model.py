"""`grasp_cell evaluate`'s network-only model: export, load back into an agent that decides alike, and the hash
an evaluation records of it."""

import hashlib
import json

import pytest
import torch

from grasp_cell.evaluate.evaluate import model_sha256
from policy_node.agent import CHECKPOINT_FILE, MODEL_FILE, MODEL_FORMAT, CheckpointError, DQNAgent

from test_policy_agent import parameters, run_steps, scene, small_config


def test_model_export_load_round_trip(tmp_path):
    trained = DQNAgent(small_config())
    run_steps(trained, [1, 2, 3, 4, 5, 6])
    checkpoint = trained.save(tmp_path / "checkpoint")
    path = trained.export_model(tmp_path / "model", {"training_attempts": 5})
    assert path == tmp_path / "model" / MODEL_FILE
    assert sorted(p.name for p in path.parent.iterdir()) == [MODEL_FILE]  # no replay memory beside it
    assert path.stat().st_size <= 5 * 1024 * 1024 < checkpoint.stat().st_size + 5 * 1024 * 1024
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == MODEL_FORMAT and "optimizer" not in payload and "replay" not in payload
    for source in (path.parent, path):  # the directory or the file
        back, extra = DQNAgent.load(source, small_config(), eval_mode=True)
        assert extra == {} and len(back.memory) == 0 and back.steps == trained.steps
        for a, b in zip(parameters(trained), parameters(back)):
            assert torch.equal(a, b)
        state = scene(11)
        trained.eval_mode = True
        assert torch.equal(back.q_maps(state), trained.q_maps(state))
        decision, again = back.decide(state), trained.decide(state)
        assert (decision.primitive, decision.rotation, decision.row, decision.col) == \
            (again.primitive, again.rotation, again.row, again.col)
    assert DQNAgent.read_model_description(path) == {"training_attempts": 5}
    assert DQNAgent.read_model_description(checkpoint.parent) == {}
    # a checkpoint directory still loads as a checkpoint (agent.pt wins when both are there)
    trained.export_model(checkpoint.parent)
    assert DQNAgent.read_checkpoint(checkpoint.parent)["path"].endswith(CHECKPOINT_FILE)
    with pytest.raises(CheckpointError, match="network differs"):
        DQNAgent.load(path, small_config(use_target_mask=True))


def test_model_sha256_hashes_the_network_file_a_model_directory_names(tmp_path):
    (tmp_path / "net.pt").write_bytes(b"weights")
    (tmp_path / "model.json").write_text(json.dumps({"file": "net.pt"}))
    expected = hashlib.sha256(b"weights").hexdigest()
    assert model_sha256(tmp_path) == model_sha256(tmp_path / "net.pt") == expected
    assert model_sha256(None) is None and model_sha256(tmp_path / "missing.pt") is None
