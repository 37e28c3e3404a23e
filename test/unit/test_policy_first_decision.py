"""The first decision held for its Q-map listeners (policy_node.first_decision), on a hand-driven clock."""

from policy_node.first_decision import WARN_AFTER_S, FirstDecisionHold


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def hold_and_lines():
    clock, warnings, infos = Clock(), [], []
    return FirstDecisionHold(warnings.append, infos.append, clock), clock, warnings, infos


def test_the_default_holds_nothing_and_never_asks_for_listeners():
    hold, _, warnings, infos = hold_and_lines()
    asked = []
    assert not hold.holds(0, 30.0, lambda n: asked.append(n) or False)
    assert asked == [] and warnings == [] and infos == []


def test_the_first_decision_waits_for_its_listeners_says_so_once_then_never_waits_again():
    hold, clock, warnings, infos = hold_and_lines()
    listening = {"count": 0}

    def enough(minimum: int) -> bool:
        return listening["count"] >= minimum

    for _ in range(3):
        assert hold.holds(2, 30.0, enough)
        clock.now += 1.0
    listening["count"] = 1
    assert hold.holds(2, 30.0, enough), "one listener of the two asked for"
    assert len(infos) == 1 and "waits for 2 subscriber(s)" in infos[0] and warnings == []
    listening["count"] = 2
    clock.now += 0.5
    assert not hold.holds(2, 30.0, enough)
    assert infos[1:] == ["2 Q-map listener(s) after 3.5 s: deciding"] and warnings == []
    listening["count"] = 0  # the viewer died: later decisions do not wait
    assert not hold.holds(2, 30.0, enough)
    assert len(infos) == 2 and warnings == []


def test_a_long_wait_is_warned_of_once_and_the_time_out_makes_the_decision_with_a_warning():
    hold, clock, warnings, infos = hold_and_lines()
    never = lambda minimum: False  # noqa: E731
    assert hold.holds(1, 12.0, never)  # the clock starts at the first state it could act on
    clock.now += WARN_AFTER_S - 0.1
    assert hold.holds(1, 12.0, never) and warnings == []
    for _ in range(3):
        clock.now += 0.1
        assert hold.holds(1, 12.0, never)
    assert len(warnings) == 1 and "has waited 5 s" in warnings[0] and "7 s from now" in warnings[0]
    clock.now = 100.0 + 11.9
    assert hold.holds(1, 12.0, never)
    clock.now += 0.1
    assert not hold.holds(1, 12.0, never)
    assert len(warnings) == 2 and "after 12 s: deciding without them" in warnings[1] and len(infos) == 1
    assert not hold.holds(1, 12.0, never)
    assert len(warnings) == 2


def test_listeners_already_there_release_the_first_decision_silently():
    hold, _, warnings, infos = hold_and_lines()
    assert not hold.holds(1, 30.0, lambda minimum: True)
    assert warnings == [] and infos == []
