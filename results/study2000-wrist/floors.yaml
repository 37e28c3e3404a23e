# The two floors of the study after the wrist fix (commit daa1111), seed 0:
# `grasp_cell experiment --protocol results/study2000-wrist/floors.yaml --out runs/study2000-wrist`
attempts: 2000
seeds: [0]
strategies: []
floors: [random, heuristic]
