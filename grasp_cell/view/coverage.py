"""What the viewer has had from each topic, and what it says about the ones that are missing or went silent."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from cell_contract import names

# Topics a cell may well lack: said once as a note, not as a problem
OPTIONAL_TOPICS = {
    names.COLOR_IMAGE_COMPRESSED: "the compressed camera transport (raw images are read instead)",
    names.DEPTH_IMAGE_COMPRESSED: "the compressed camera transport (raw images are read instead)",
    names.TF: "tf2_msgs was not built here, or the sim publishes no /tf",
    names.TF_STATIC: "tf2_msgs was not built here, or the sim publishes no /tf_static",
}
WHAT = {  # topic -> what the viewer cannot show without it
    names.Q_MAPS: "Q maps", names.POINT_CLOUD: "the point cloud", names.COLOR_IMAGE: "camera colour",
    names.DEPTH_IMAGE: "camera depth", names.COLOR_CAMERA_INFO: "the camera model", names.CAMERA_POSE: "the camera pose",
    names.SCENE: "the scene markers", names.HEIGHTMAP_COLOR: "heightmap colour", names.HEIGHTMAP_DEPTH: "heightmap depth",
    names.HEIGHTMAP_METADATA: "the grid (the default workspace is drawn)", names.GRASP_COMMAND: "grasp actions",
    names.PUSH_COMMAND: "push actions", names.OUTCOME: "outcomes", names.POLICY_METRICS: "loss and epsilon",
}


@dataclass
class TopicCoverage:
    """Per (cell, topic): messages logged, bad ones, and when the last came (monotonic seconds)."""

    counts: dict = field(default_factory=dict)
    bad: dict = field(default_factory=dict)  # (cell, topic) -> the last reason
    last: dict = field(default_factory=dict)
    silent_said: set = field(default_factory=set)
    clock: object = time.monotonic

    def logged(self, cell: str, topic: str) -> None:
        key = (cell, topic)
        self.counts[key] = self.counts.get(key, 0) + 1
        self.last[key] = self.clock()
        self.silent_said.discard(key)

    def rejected(self, cell: str, topic: str, reason: str) -> bool:
        """A bad message; True the first time (the caller says so once)."""
        first = (cell, topic) not in self.bad
        self.bad[(cell, topic)] = reason
        return first

    def missing(self, cells, topics) -> dict[str, list[str]]:
        """cell -> the topics without a single message (optional ones left out)."""
        found = {}
        for cell in cells:
            lacking = [t for t in topics if (cell, t) not in self.counts and t not in OPTIONAL_TOPICS]
            if lacking:
                found[cell] = lacking
        return found

    def newly_silent(self, after_s: float, topics) -> list[tuple[str, str, float]]:
        """(cell, topic, seconds) for topics that had messages and then none for `after_s`, each said once until
        it speaks again (a stopped cell, a stopped policy)."""
        now, found = self.clock(), []
        for key, last in self.last.items():
            if key[1] in topics and now - last > after_s and key not in self.silent_said:
                self.silent_said.add(key)
                found.append((key[0], key[1], now - last))
        return found


def missing_lines(missing: dict[str, list[str]], where: str = "") -> list[str]:
    """Lines for a person: per cell, the topics that had nothing and what is not shown for it."""
    lines = []
    for cell, topics in missing.items():
        shown = ", ".join(f"/{t} ({WHAT.get(t, 'not shown')})" for t in topics)
        lines.append(f"{where}{cell + ': ' if cell else ''}no messages on {shown}")
    return lines
