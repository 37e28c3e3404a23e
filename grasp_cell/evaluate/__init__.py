"""`grasp_cell evaluate` (the benchmark) and `grasp_cell export-model`."""

# policy_node parameters of every frozen test: greedy, nothing learned or saved, and fp32 arithmetic, so that a
# network scores the same on every CPU (the node's precision 'auto' is bf16 where the CPU has native bf16)
FROZEN_POLICY_PARAMS = {"eval": "true", "checkpoint_every": 0, "precision": "fp32"}
