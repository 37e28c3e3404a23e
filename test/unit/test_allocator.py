"""cell_contract.allocator: with freed memory kept, a decision reuses the pages of the last one's tensors instead
of having the kernel map and zero them again (about 7 000-10 000 minor page faults a decision with glibc's own
setting on the 2-core AMD EPYC). Counted in page faults, not time."""

import platform
import resource

import pytest

from cell_contract.allocator import keep_freed_memory
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.policy_bench import synthetic_tabletop

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")


def test_decisions_with_freed_memory_kept_page_fault_almost_nothing():
    assert keep_freed_memory()
    scenes = [synthetic_tabletop(seed) for seed in range(4)]
    agent = DQNAgent(AgentConfig(threads=2, seed=0), eval_mode=True)
    for scene in scenes + scenes[:1]:  # the heap grows to one decision's peak
        agent.decide(scene)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for k in range(8):
        agent.decide(scenes[k % 4])
    per_decision = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 8
    # one decision's Q maps alone are 1600 pages: without the setting every decision faults several times that
    assert per_decision < 1000
