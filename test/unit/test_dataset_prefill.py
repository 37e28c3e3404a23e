"""`grasp_cell dataset --prefill` on transitions built in memory (no bag, no processes): each recorded command
lands in the replay memory as the action the policy would have taken."""

import math

import numpy as np

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import Outcome
from grasp_cell.bags.dataset import Dataset, RecordedTransition, prefill_checkpoint
from policy_node.agent import AgentConfig
from policy_node.replay import ReplayMemory

GRID = HeightmapGrid(Workspace(0.3, 0.364, -0.032, 0.032), 0.002)  # 32 x 32 cells


def failed_grasp(x: float, y: float, yaw: float) -> RecordedTransition:
    """A grasp that lifted nothing and moved nothing: no future term, so no forward pass is needed to label it."""
    color = np.full((*GRID.shape, 3), 120, np.uint8)
    depth = np.zeros(GRID.shape, np.float32)
    return RecordedTransition("grasp", x, y, 0.0, yaw, Outcome("grasp", True), color, depth, color.copy(), depth.copy())


def test_prefill_maps_command_yaws_to_the_agents_own_rotation_count(tmp_path):
    # with 4 rotations a quarter turn is rotation 1; the default 16 would make it 4, past the agent's last rotation
    yaws = [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7, -2.5]
    x, y = GRID.cell_center(np.arange(6) + 5, np.arange(6) + 10)  # cells (5, 10), (6, 11), ...
    dataset = Dataset([failed_grasp(float(a), float(b), yaw) for a, b, yaw in zip(x, y, yaws)], grid=GRID)
    config = AgentConfig(network="small", num_rotations=4, threads=1, learn_threads=1, seed=0)
    _, added = prefill_checkpoint(dataset, tmp_path / "prefill", config)
    assert added == 6
    (replay_file,) = (tmp_path / "prefill").glob("replay-*.npz")
    memory = ReplayMemory.load(replay_file)
    assert memory.column("rotation").tolist() == [0, 1, 2, 3, 0, 2]  # -2.5 rad is nearest to pi
    assert memory.column("row").tolist() == list(range(5, 11)) and memory.column("col").tolist() == list(range(10, 16))
    assert memory.column("reward").tolist() == [0.0] * 6 and not memory.column("future").any()
