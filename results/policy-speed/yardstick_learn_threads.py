"""Yardstick for ab.py's weight differences: the code before against itself, learn_threads 1 vs 2 (a setting
that differs between machines), the same steps; prints the weights' largest difference along the way.

    .venv/bin/python results/policy-speed/yardstick_learn_threads.py /tmp/before 150
"""
import sys

import torch

sys.path.insert(0, ".")
sys.path.insert(1, sys.argv[1])
import policy_node_before.agent as B  # noqa: E402
from policy_node.policy_bench import synthetic_tabletop  # noqa: E402

reps = int(sys.argv[2])
scenes = [synthetic_tabletop(s) for s in range(8)]
a = B.DQNAgent(B.AgentConfig(seed=0, threads=1, learn_threads=1))
b = B.DQNAgent(B.AgentConfig(seed=0, threads=1, learn_threads=2))
same = True
for k in range(reps):
    s, s2 = scenes[k % 8], scenes[(k + 1) % 8]
    da, db = a.decide(s), b.decide(s)
    same &= (da.primitive, da.rotation, da.row, da.col) == (db.primitive, db.rotation, db.row, db.col)
    a.learn(B.Transition(s, da, float(k % 2), bool(k % 2), s2, da.max_q))
    b.learn(B.Transition(s, db, float(k % 2), bool(k % 2), s2, db.max_q))
    if k in (15, 49, reps - 1):
        wa = torch.cat([p.detach().flatten() for p in a.net.parameters()])
        wb = torch.cat([p.detach().flatten() for p in b.net.parameters()])
        print(k + 1, "steps: decisions identical", same, "weights max abs diff", float((wa - wb).abs().max()), flush=True)
