"""The policy core before and after a change, interleaved in one process: decide and learn, CPU time
(process_time: what a loaded machine distorts least) and wall time, medians, and whether both make the
same decisions.

    git archive 310c920 policy_node | tar -x -C /tmp/before && mv /tmp/before/policy_node /tmp/before/policy_node_before
    .venv/bin/python results/policy-speed/ab.py /tmp/before THREADS REPEATS [grasp_only]

Run from the repository root (the "after" is the working tree's policy_node).
"""
import sys
import statistics
import time

import torch

sys.path.insert(0, ".")
sys.path.insert(1, sys.argv[1])
import policy_node_before.agent as B  # noqa: E402
import policy_node.agent as A  # noqa: E402
from policy_node.policy_bench import synthetic_tabletop  # noqa: E402

threads, reps = int(sys.argv[2]), int(sys.argv[3])
what = sys.argv[4].split(",") if len(sys.argv) > 4 else []
torch.set_num_threads(threads)
scenes = [synthetic_tabletop(s) for s in range(8)]
kw = dict(grasp_only=("grasp_only" in what))
a = A.DQNAgent(A.AgentConfig(seed=0, threads=threads, learn_threads=threads, **kw))
b = B.DQNAgent(B.AgentConfig(seed=0, threads=threads, learn_threads=threads, **kw))
T = {(n, p, c): [] for n in "AB" for p in ("decide", "learn") for c in ("cpu", "wall")}
same = True
for k in range(reps):
    s, s2 = scenes[k % 8], scenes[(k + 1) % 8]
    out = {}
    for agent, mod, name in ([(a, A, "A"), (b, B, "B")] if k % 2 else [(b, B, "B"), (a, A, "A")]):
        c0, w0 = time.process_time(), time.perf_counter()
        d = agent.decide(s)
        c1, w1 = time.process_time(), time.perf_counter()
        agent.learn(mod.Transition(s, d, float(k % 2), bool(k % 2), s2, d.max_q))
        c2, w2 = time.process_time(), time.perf_counter()
        out[name] = (d.primitive, d.rotation, d.row, d.col)
        if k >= 3:
            spans = {("decide", "cpu"): c1 - c0, ("decide", "wall"): w1 - w0, ("learn", "cpu"): c2 - c1, ("learn", "wall"): w2 - w1}
            for key, v in spans.items():
                T[(name,) + key].append(v * 1e3)
    same &= out["A"] == out["B"]
weights_a = torch.cat([p.detach().flatten() for p in a.net.parameters()])
weights_b = torch.cat([p.detach().flatten() for p in b.net.parameters()])
print("threads", threads, "reps", reps, what, "same decisions:", same,
      "weights max abs diff:", float((weights_a - weights_b).abs().max()))
for p in ("decide", "learn"):
    for c in ("cpu", "wall"):
        ma, mb = statistics.median(T[("A", p, c)]), statistics.median(T[("B", p, c)])
        print(f"  {p:6s} {c:4s}: after {ma:7.1f} ms  before {mb:7.1f} ms  ratio {ma / mb:.3f}")
