"""A checkpoint written on the learner thread (a fleet's, every `checkpoint_every` attempts) never stops acting:
decisions read the acting copy, which the checkpoint does not lock."""

import threading

import torch

from policy_node.agent import AgentConfig, DQNAgent
from policy_node.learner import Learner
from policy_node.loop import CellLoop, OnlineLoop
from test_policy_learner_thread import _drive
from test_policy_loop import GRID, scene

torch.set_num_threads(1)


def test_decisions_go_on_while_the_learner_writes_a_checkpoint(tmp_path):
    agent = DQNAgent(AgentConfig(network="shared", num_rotations=4, batch_size=2, seed=5, learn_threads=1, threads=1))
    agent.start_acting_copy()
    loop = OnlineLoop(agent, learn_in_loop=False)
    learner = Learner(loop, 1.0, lambda label, step: None, max_backlog=10**6)
    try:
        _drive(loop, CellLoop(GRID), 4, lambda step: learner.submit("cell_0", step))
        writing, release = threading.Event(), threading.Event()
        write_replay = agent.memory.save

        def held_write(path):  # the replay file is the checkpoint's large part: hold the learner inside it
            writing.set()
            release.wait(120)
            write_replay(path)

        agent.memory.save = held_write
        checkpoint = tmp_path / "checkpoints"
        learner.call_soon(lambda: agent.save(checkpoint))
        assert writing.wait(120), "the learner never started the checkpoint"
        decided = []
        acting = threading.Thread(target=lambda: decided.append(agent.decide(scene(50, 10_000))), daemon=True)
        acting.start()
        acting.join(120)
        written_before_decision = (checkpoint / "agent.pt").exists()
        release.set()
        assert decided and not written_before_decision  # decided while the checkpoint was half written
    finally:
        release.set()
        assert learner.close()
    assert (checkpoint / "agent.pt").is_file()
    assert len(agent.memory) == 4
