"""`grasp_cell view`: the cell in Rerun (see view.py)."""
