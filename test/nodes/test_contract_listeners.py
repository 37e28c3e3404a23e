"""ListenerGate over real DDS participants: a command waits until its newest subscriber is known long enough."""

import uuid

from geometry_msgs.msg import PoseStamped
from ros_probe import RosProbe

from cell_contract.listeners import UNKNOWN_NODE, ListenerGate


def private_topic(name: str) -> str:
    """A topic no other test's (possibly lingering) nodes use on this domain."""
    return f"/gate_{uuid.uuid4().hex[:8]}/{name}"


class Clock:
    """The gate's notion of time, moved by hand: the test asserts on the gate's rule, not on wall time."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_a_new_subscriber_is_heard_only_after_the_grace_and_a_second_one_rearms_it():
    sender, sim, other = RosProbe("sender"), RosProbe("grasp_sim_node"), RosProbe("recorder")
    try:
        topic = private_topic("grasp_command")
        publisher = sender.publisher(topic, PoseStamped)
        clock = Clock()
        gate = ListenerGate(sender.node, grace_s=1.0, clock=clock)
        assert not gate.ready(publisher)  # nobody listens

        sim.subscribe(topic, PoseStamped)
        assert sender.wait_for(lambda: publisher.get_subscription_count() == 1, 20.0)
        assert sender.wait_for(lambda: len(gate.endpoints(publisher, "grasp_sim_node")) == 1, 20.0), \
            (publisher.get_subscription_count(), gate.nodes(publisher))
        assert not gate.ready(publisher), "matched this instant: the subscriber may not have matched back"
        clock.now += 0.5
        assert not gate.ready(publisher)
        clock.now += 0.6
        assert gate.ready(publisher)
        assert gate.ready(publisher, node="grasp_sim_node")
        assert not gate.ready(publisher, minimum=2), "one subscriber is not two"
        if UNKNOWN_NODE not in gate.nodes(publisher).values():  # (an unnamed reader might be any node)
            assert not gate.ready(publisher, node="some_other_sim"), "no subscriber of that node"

        other.subscribe(topic, PoseStamped)
        assert sender.wait_for(lambda: publisher.get_subscription_count() == 2, 20.0)
        assert not gate.ready(publisher), "a newcomer re-arms the grace"
        clock.now += 1.1
        assert gate.ready(publisher, minimum=2)
        assert len(gate.endpoints(publisher)) == 2
    finally:
        for probe in (sender, sim, other):
            probe.close()


def test_the_gate_reads_the_graph_only_when_the_count_changes():
    sender, sim = RosProbe("sender"), RosProbe("grasp_sim_node")
    try:
        topic = private_topic("push_command")
        publisher = sender.publisher(topic, PoseStamped)
        clock = Clock()
        gate = ListenerGate(sender.node, grace_s=1.0, clock=clock)
        sim.subscribe(topic, PoseStamped)
        assert sender.wait_for(lambda: publisher.get_subscription_count() == 1, 20.0)
        assert sender.wait_for(lambda: len(gate.endpoints(publisher)) == 1, 20.0)
        clock.now += 2.0
        gate.ready(publisher)  # may read once more while the reader's node has no name yet
        reads = []
        original = sender.node.get_subscriptions_info_by_topic
        sender.node.get_subscriptions_info_by_topic = lambda topic: reads.append(topic) or original(topic)
        for _ in range(20):  # the same instant for the gate: not even that now-and-then read is due
            gate.ready(publisher)
        assert reads == [], (publisher.get_subscription_count(), gate.nodes(publisher))
    finally:
        for probe in (sender, sim):
            probe.close()
