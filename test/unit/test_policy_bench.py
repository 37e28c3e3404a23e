"""bench_figures: structure and references (speed itself is reported, never asserted)."""

import json

import pytest

from policy_node.policy_bench import DECISION_TARGET_MS, bench_figures, synthetic_tabletop
from policy_node.state import encode_state


@pytest.mark.slow  # times the network on full-size heightmaps
def test_bench_figures_are_json_and_carry_their_references():
    figures = bench_figures(repeats=2, allocator_rounds=1)
    json.dumps(figures)
    for key in ("decision_ms", "decision_ms_grasp_only", "decision_ms_kept_memory", "update_ms", "online_update_ms",
                "replay_bytes_per_experience"):
        assert figures[key]["value"] > 0 and "reference_name" in figures[key]
    kept = figures["decision_ms_kept_memory"]  # each setting timed in its own child process
    assert kept["reference"] == figures["decision_ms_glibc_allocator"]["value"] > 0
    assert kept["page_faults_per_decision"] < kept["reference_page_faults_per_decision"]
    assert figures["decision_ms"]["reference"] == DECISION_TARGET_MS
    assert figures["replay_bytes_per_experience"]["reference"] == 100_000
    assert figures["setup"]["threads"] == 2 and figures["setup"]["rotations"] == 16


def test_synthetic_tabletop_compresses_like_a_rendered_scene():
    assert encode_state(synthetic_tabletop(0)).nbytes < 100_000


def test_the_networks_decisions_run_on_the_threads_named_whatever_torch_was_left_on():
    """An update timed before leaves torch on the learn threads (1); the by-network decisions must still run on the
    bench's 2, as their JSON says."""
    import torch

    from policy_node.policy_bench import _fp32_decisions

    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        _fp32_decisions("narrow", "cpu", 1, [synthetic_tabletop(seed) for seed in range(3)], threads=2)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)
