"""cell_executor: an external executor that drives the cell through the policy's GetActionCandidates service."""
