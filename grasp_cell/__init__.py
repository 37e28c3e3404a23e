"""The top layer of grasp_cell: the umbrella CLI and tools that span several nodes."""
