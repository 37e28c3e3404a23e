"""`grasp_cell dataset <bag>`: a recorded bag as (s, action, outcome, s') transitions.

Stamp rules (docs/architecture.md): a command's state s is the heightmap pair whose stamp equals the
command's header stamp (the policy stamps a command with the state it decided on), else the
last pair logged before the command; its outcome is the first unused outcome with the same
primitive and the same x, y (outcomes echo the command); s' is the first heightmap pair stamped at or after the outcome's stamp.
Outcomes are read from the typed /grasp_cell/action_outcome (grasp_cell_interfaces/msg/ActionOutcome) where the
bag has it, else from /grasp_cell/outcome (DiagnosticArray: bags recorded before the typed outcome); the sim
publishes both, and reading both would count every outcome twice.

The camera frames are read from either kind of bag: raw (`grasp_cell record`) or image_transport's
compressed images (`grasp_cell record --compressed`); `load_camera_frames` decodes them.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cell_contract import names
from cell_contract.compressed import decode_color, decode_depth
from cell_contract.files import atomic_write
from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid
from cell_contract.images import color_to_rgb, depth_to_metres, image_to_numpy
from cell_contract.messages import grid_from_metadata
from cell_contract.outcome import Outcome, from_action_outcome, outcome_from_values
from cell_contract.sim_time import to_nanoseconds

HEIGHTMAP_TOPICS = (names.HEIGHTMAP_COLOR, names.HEIGHTMAP_DEPTH)
CAMERA_TOPICS = {  # topic -> (image, transport)
    names.COLOR_IMAGE: ("color", "raw"), names.DEPTH_IMAGE: ("depth", "raw"),
    names.COLOR_IMAGE_COMPRESSED: ("color", "compressed"), names.DEPTH_IMAGE_COMPRESSED: ("depth", "compressed"),
}


@dataclass
class RecordedTransition:
    """One command read back from a bag: what was sent, what came of it, s and s'."""

    primitive: str
    x: float
    y: float
    z: float
    yaw: float
    outcome: Outcome
    color: np.ndarray  # s: (H, W, 3) uint8
    depth: np.ndarray  # s: (H, W) float32, height above z_min, NaN empty
    next_color: np.ndarray | None  # s', None when the bag ends first
    next_depth: np.ndarray | None


@dataclass
class Dataset:
    transitions: list[RecordedTransition] = field(default_factory=list)
    rejected: int = 0
    grid: HeightmapGrid | None = None  # from /heightmap/metadata, when the bag has it
    camera_messages: dict[str, int] = field(default_factory=dict)  # camera topic -> messages in the bag
    outcome_topic: str | None = None  # the topic the outcomes were read from (None: the bag has none)

    def summary(self) -> dict:
        grasps = [t for t in self.transitions if t.primitive == "grasp"]
        shapes = sorted({t.outcome.object_shape for t in self.transitions if t.outcome.object_shape})
        return {
            "transitions": len(self.transitions), "grasp_attempts": len(grasps),
            "grasp_success_rate": round(sum(t.outcome.success for t in grasps) / len(grasps), 4) if grasps else None,
            "pushes": len(self.transitions) - len(grasps), "rejected_commands": self.rejected,
            "shapes_lifted": shapes,
            "with_next_state": sum(t.next_depth is not None for t in self.transitions),
            "camera_transport": "+".join(sorted({CAMERA_TOPICS[t][1] for t, n in self.camera_messages.items() if n}))
                                or None,
            "camera_messages": dict(self.camera_messages),
            "outcomes_from": self.outcome_topic,
        }

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Stacked arrays (transitions without s' are left out). `primitive` indexes `primitives`."""
        complete = [t for t in self.transitions if t.next_depth is not None]
        return {
            "color": np.stack([t.color for t in complete]) if complete else np.zeros((0,), np.uint8),
            "depth": np.stack([t.depth for t in complete]) if complete else np.zeros((0,), np.float32),
            "next_color": np.stack([t.next_color for t in complete]) if complete else np.zeros((0,), np.uint8),
            "next_depth": np.stack([t.next_depth for t in complete]) if complete else np.zeros((0,), np.float32),
            # the index into PRIMITIVES (grasp 0, push 1, as in the Q tensors), named by `primitives`
            "primitive": np.array([names.PRIMITIVES.index(t.primitive) for t in complete], dtype=np.int8),
            "primitives": np.array(names.PRIMITIVES, dtype=str),
            "pose": np.array([[t.x, t.y, t.z, t.yaw] for t in complete], dtype=np.float64).reshape(-1, 4),
            "success": np.array([t.outcome.success for t in complete], dtype=bool),
            "target_hit": np.array([t.outcome.target_hit for t in complete], dtype=bool),
            "scene_reset": np.array([t.outcome.scene_reset for t in complete], dtype=bool),
            "object_shape": np.array([t.outcome.object_shape for t in complete], dtype=str),
        }


def _image_array(msg) -> np.ndarray:
    if msg.encoding == "rgb8":
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3).copy()
    if msg.encoding == "32FC1":
        return np.frombuffer(msg.data, np.float32).reshape(msg.height, msg.width).copy()
    raise ValueError(f"heightmap encoding {msg.encoding!r} is not rgb8/32FC1")


def _cell_name(topic: str) -> str:
    """A root-namespace cell's recorded topic ('/heightmap/color') as the contract names it."""
    return topic.lstrip("/")


def load_bag(paths) -> Dataset:
    """Read one or more bags (MCAP or sqlite3) into transitions."""
    from rosbags.highlevel import AnyReader

    colors, depths = {}, {}
    commands, outcomes, typed_outcomes = [], [], []  # (log time, ...)
    wanted = set(HEIGHTMAP_TOPICS) | {names.GRASP_COMMAND, names.PUSH_COMMAND, names.OUTCOME, names.ACTION_OUTCOME,
                                      names.HEIGHTMAP_METADATA}
    grid = None
    camera_messages = {}
    with AnyReader([Path(p) for p in paths]) as reader:
        for connection in reader.connections:
            topic = _cell_name(connection.topic)
            if topic in CAMERA_TOPICS:
                camera_messages[topic] = camera_messages.get(topic, 0) + connection.msgcount
        connections = [c for c in reader.connections if _cell_name(c.topic) in wanted]
        for connection, log_time, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            topic = _cell_name(connection.topic)
            if topic == names.HEIGHTMAP_COLOR:
                colors[to_nanoseconds(msg.header.stamp)] = (log_time, msg)
            elif topic == names.HEIGHTMAP_DEPTH:
                depths[to_nanoseconds(msg.header.stamp)] = (log_time, msg)
            elif topic == names.HEIGHTMAP_METADATA:
                grid = grid_from_metadata(msg)
            elif topic == names.OUTCOME:
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    try:
                        outcome = outcome_from_values(status.name, status.level == 0, status.message, values,
                                                      to_nanoseconds(msg.header.stamp))
                    except ValueError:
                        continue
                    outcomes.append((log_time, outcome))
            elif topic == names.ACTION_OUTCOME:
                try:
                    typed_outcomes.append((log_time, from_action_outcome(msg)[0]))
                except ValueError:
                    continue
            else:
                primitive = "grasp" if topic == names.GRASP_COMMAND else "push"
                commands.append((log_time, primitive, msg))
    outcome_topic = names.ACTION_OUTCOME if typed_outcomes else names.OUTCOME if outcomes else None
    outcomes = typed_outcomes or outcomes
    pairs = sorted(set(colors) & set(depths))
    pair_logged = [max(colors[s][0], depths[s][0]) for s in pairs]

    def state(stamp):
        return _image_array(colors[stamp][1]), _image_array(depths[stamp][1])

    dataset = Dataset(grid=grid, camera_messages=camera_messages, outcome_topic=outcome_topic)
    used = set()
    for log_time, primitive, msg in sorted(commands, key=lambda c: c[0]):
        # The outcome echoes the command's pose; log times alone can invert under load (the
        # recorder's callbacks for two topics run in either order).
        p = msg.pose.position
        outcome_index = next((i for i, (_, o) in enumerate(outcomes)
                              if i not in used and o.primitive == primitive
                              and math.isclose(o.x, p.x, abs_tol=1e-9) and math.isclose(o.y, p.y, abs_tol=1e-9)), None)
        if outcome_index is None:
            continue
        used.add(outcome_index)
        outcome = outcomes[outcome_index][1]
        if not outcome.executed:
            dataset.rejected += 1
            continue
        stamp = to_nanoseconds(msg.header.stamp)
        if stamp not in colors or stamp not in depths:
            before = bisect.bisect_right(pair_logged, log_time) - 1
            if before < 0:
                continue
            stamp = pairs[before]
        after = bisect.bisect_left(pairs, outcome.stamp_ns)
        next_state = state(pairs[after]) if after < len(pairs) else (None, None)
        q = msg.pose.orientation
        dataset.transitions.append(RecordedTransition(
            primitive, msg.pose.position.x, msg.pose.position.y, msg.pose.position.z,
            quaternion_to_yaw(q.x, q.y, q.z, q.w), outcome, *state(stamp), *next_state))
    return dataset


def load_camera_frames(paths) -> dict[int, dict[str, np.ndarray]]:
    """Camera frames by stamp (ns): {"color": (H, W, 3) uint8 RGB, "depth": (H, W) float32 metres, NaN
    invalid}, decoded from raw images or from image_transport's compressed ones, whichever the bag has."""
    from rosbags.highlevel import AnyReader

    frames: dict[int, dict[str, np.ndarray]] = {}
    with AnyReader([Path(p) for p in paths]) as reader:
        connections = [c for c in reader.connections if _cell_name(c.topic) in CAMERA_TOPICS]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            image, transport = CAMERA_TOPICS[_cell_name(connection.topic)]
            if transport == "raw":
                array = image_to_numpy(msg)
                value = color_to_rgb(array, msg.encoding) if image == "color" else depth_to_metres(array, msg.encoding)
            elif image == "color":
                value = decode_color(msg)
            else:
                depth, encoding = decode_depth(msg)
                value = depth_to_metres(depth, encoding)
            frames.setdefault(to_nanoseconds(msg.header.stamp), {})[image] = value
    return frames


def save_npz(dataset: Dataset, path: Path) -> Path:
    """Atomic .npz export (arrays only: loads with allow_pickle=False)."""
    return atomic_write(path, lambda handle: np.savez_compressed(handle, **dataset.to_arrays()))


def prefill_checkpoint(dataset: Dataset, directory: Path, config=None) -> tuple[Path, int]:
    """A fresh policy_node checkpoint whose replay memory holds the dataset's transitions.

    Start the policy from it with `-p init_checkpoint:=DIR` (offline data, then online
    training). Rewards and labels follow the policy's own rules (policy_node.rewards), with
    max Q(s') from the fresh network, as the online loop would have labelled them.
    """
    from policy_node.agent import AgentConfig, DQNAgent
    from policy_node.actions import primitive_index, yaw_to_rotation
    from policy_node.rewards import change_detected, compute_reward, label
    from policy_node.state import Observation

    if dataset.grid is None:
        raise ValueError("the bag has no /heightmap/metadata: cannot map commands to heightmap cells")
    agent = DQNAgent(config or AgentConfig())
    added = 0
    for t in dataset.transitions:
        if t.next_depth is None:
            continue
        row, col = (int(v) for v in dataset.grid.cell_of(t.x, t.y))
        if not dataset.grid.in_grid(row, col):
            continue
        state, next_state = Observation(t.color, t.depth), Observation(t.next_color, t.next_depth)
        result = compute_reward(t.primitive, True, t.outcome.success, change_detected(t.depth, t.next_depth),
                                targeted=bool(t.outcome.target_shape), target_hit=t.outcome.target_hit,
                                scene_reset=t.outcome.scene_reset)
        next_value = agent.max_q(next_state) if result.future else 0.0
        agent.memory.add(state, primitive_index(t.primitive), yaw_to_rotation(t.yaw, agent.config.num_rotations), row, col, result.reward,
                         label(result.reward, next_value, agent.config.gamma, result.future),
                         next_state=next_state, next_value=next_value, future=result.future,
                         scene_reset=t.outcome.scene_reset)
        added += 1
    return agent.save(directory), added


def add_arguments(parser) -> None:
    parser.add_argument("bags", nargs="+", help="bag directories (MCAP or sqlite3)")
    parser.add_argument("--npz", help="also export the transitions as a compressed .npz")
    parser.add_argument("--prefill", metavar="DIR", help="write a policy checkpoint whose replay memory holds the "
                         "transitions (start policy_node with -p init_checkpoint:=DIR)")


def main(args) -> int:
    dataset = load_bag(args.bags)
    print(json.dumps(dataset.summary(), indent=2))
    if args.npz:
        print(f"wrote {save_npz(dataset, Path(args.npz))}")
    if args.prefill:
        path, added = prefill_checkpoint(dataset, Path(args.prefill))
        print(f"wrote {path} with {added} experiences; start the policy with -p init_checkpoint:={args.prefill}")
    return 0
