# The protocol of this study (commit a015d0c, before the wrist fix), for
# `grasp_cell experiment --protocol results/study2000-lr3e-4-b8/protocol.yaml --parallel 2 --out runs/study2000-lr3e-4-b8`
attempts: 2000
seeds: [0]
strategies: [tail_prioritized, prioritized]
floors: []
policy_params: {lr: 0.0003, batch_size: 8}
