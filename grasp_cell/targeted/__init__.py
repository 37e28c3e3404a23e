"""Targeted grasping: the shape identifier's training, the sim's ground truth in the grid, the success-ratio metrics."""
