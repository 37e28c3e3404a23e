"""`grasp_cell evaluate` (the benchmark) and `grasp_cell export-model`."""
