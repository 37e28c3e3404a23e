"""Partition and heal: a learner and a cell on two "hosts" (network namespaces joined by a veth pair,
198.18.0.0/15 only, removed afterwards: grasp_cell/bench/partition.py), the link down for 12 s mid-run, then up.

Both sides notice within a few seconds (DDS liveliness: the learner logs `cell_0: grasp_sim_node: no DDS
liveliness`, the cell's sim `policy_node: no DDS liveliness`) and log the other back after the heal; neither
crashes; the command in flight when the link drops is forgotten once DDS drops the cell (its participant lease,
6 s here: the cut outlasts it as the bench's 120 s cut outlasts the default 20 s) and its outcome, published into
the cut, is lost to the learner: the cell counts it, the learner learns it not (at most one attempt per cut); after
the heal the learner's runner, whose monitor reads the transient-local outcome topic, hears the cell's outcomes
again, and counts none twice; the cell is commanded again within seconds of the heal.
Every step learnt is one outcome the cell's sim published, none twice, s and s' on either side of it.
The fixes this guards: the liveliness watches (no side logged the cut before), and a time-out that no longer acts
on a state that may predate the command (the command in flight ran in the cut and its outcome was lost: the
next command was decided on the scene before it, and `assert_learnt_once_and_in_order` failed).
`grasp_cell bench --partition` runs the same with a 120 s cut and the default lease.
"""

from __future__ import annotations

import pytest

from fault_checks import assert_learnt_once_and_in_order, outcomes_from_rows, read_rows
from grasp_cell.bench.partition import cannot_create_namespaces, partition_run

CUT_S = 12.0
PARTICIPANT_LEASE_S = 6  # twice as long in the cut: DDS drops the cell mid-cut, with a margin for a loaded machine


def test_a_12_s_partition_is_noticed_on_both_sides_and_healed_without_counting_twice(tmp_path):
    reason = cannot_create_namespaces()
    if reason:
        pytest.skip(f"partition test skipped: {reason}")
    # idle frames at 5 Hz: one reaches the learner between its decision and the primitive cut off in flight
    figures = partition_run(tmp_path, CUT_S, attempts=8, cut_after=3, timeout_s=600, camera_rate=5.0,
                            participant_lease_s=PARTICIPANT_LEASE_S)
    print(figures)
    assert "error" not in figures, figures
    assert figures["namespaces_removed"], figures
    assert figures["exit_codes"] == [0, 0], figures
    assert not figures["learner_error"] and not figures["cell_error"], figures
    assert all(code == 0 for code in figures["learner_exit_codes"].values()), figures
    assert all(code == 0 for code in figures["cell_exit_codes"].values()), figures
    # each side noticed, within a few lease periods (2 s) under load, and saw the other back
    for key in ("learner_noticed_s", "cell_noticed_s"):
        assert figures[key] is not None and figures[key] < 15, (key, figures)
    for key in ("learner_saw_cell_back_s", "cell_saw_learner_back_s"):
        assert figures[key] is not None and figures[key] < 30, (key, figures)
    # commanded again after the heal (generous: only guards against a hang; the figure is in docs/reliability.md)
    assert figures["commanded_again_after_heal_s"] is not None and figures["commanded_again_after_heal_s"] < 60, figures
    # the command in flight at the cut: forgotten once DDS dropped the cell (the cut outlasts its lease)
    assert isinstance(figures["command_in_flight"], list), figures
    assert any("its sim left" in entry["log"] or "no outcome for" in entry["log"]
               for entry in figures["command_in_flight"]), figures
    assert figures["learnt_twice"] == 0
    assert 0 <= figures["attempts_lost_to_learner"] <= 1, figures
    outcomes = outcomes_from_rows(read_rows(tmp_path / "cell_host" / "fleet" / "outcomes.csv"))
    rows = read_rows(tmp_path / "learner_host" / "fleet" / "attempts.csv", cell="cell_0")
    assert_learnt_once_and_in_order(rows, outcomes)
    # the learner's own record of the cell's outcomes holds each once, though some were heard again after the heal
    heard = read_rows(tmp_path / "learner_host" / "fleet" / "outcomes.csv")
    keys = [(r["stamp_ns"], r["primitive"], r["x"], r["y"]) for r in heard]
    assert len(keys) == len(set(keys)), "the learner's outcomes.csv counts an outcome twice"
