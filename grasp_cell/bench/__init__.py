"""Performance figures (`grasp_cell bench`): the parts, the whole cell, DDS transport and the soak."""
