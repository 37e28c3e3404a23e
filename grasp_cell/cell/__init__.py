"""Run one cell: its nodes as processes on a private DDS domain, the outcome monitor and the run directory."""
