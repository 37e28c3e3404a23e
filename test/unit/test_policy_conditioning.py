"""policy_node's Conditioning: the target in force, and a fleet whose cells name different targets is told
that one target serves it. Pure: a stand-in for the node's parameters and logger."""

from types import SimpleNamespace

from std_msgs.msg import String

from policy_node.conditioning import Conditioning


class Logger:
    def __init__(self):
        self.lines = []

    def info(self, text, **_):
        self.lines.append(("info", text))

    def warn(self, text, **_):
        self.lines.append(("warn", text))

    def error(self, text, **_):
        self.lines.append(("error", text))


class Node:
    def __init__(self, **parameters):
        self.parameters = {"identifier": "", "target_shape": "", **parameters}
        self.logger = Logger()

    def get_logger(self):
        return self.logger

    def get_parameter(self, name):
        return SimpleNamespace(value=self.parameters[name])


def warnings(node, text):
    return [line for level, line in node.logger.lines if level == "warn" and text in line]


def test_the_sims_target_wins_and_an_outcome_names_it_only_without_the_topic():
    node = Node(target_shape="cube")
    conditioning = Conditioning(node, use_mask=False)
    assert conditioning.target() == "cube"
    conditioning.on_outcome_target("cylinder")
    assert conditioning.target() == "cylinder"
    conditioning.on_target_topic(String(data="arch"))
    conditioning.on_outcome_target("bar")  # the topic is heard: an outcome names its attempt's target only
    assert conditioning.target() == "arch"
    conditioning.on_target_topic(String(data="no such shape"))
    assert conditioning.target() == "arch" and warnings(node, "unknown target_shape")


def test_cells_with_different_targets_are_warned_that_one_target_serves_the_fleet():
    node = Node()
    conditioning = Conditioning(node, use_mask=False)
    conditioning.on_target_topic(String(data="cube"), "cell_0")
    conditioning.on_target_topic(String(data="cube"), "cell_1")
    conditioning.on_target_topic(String(data=""), "cell_2")
    conditioning.on_target_topic(String(data="x" * 10_000), "cell_2")  # refused: no shape, no second target
    assert not warnings(node, "different targets")
    conditioning.on_target_topic(String(data="cylinder"), "cell_1")
    assert warnings(node, "different targets ['cube', 'cylinder']") and conditioning.target() == "cylinder"
