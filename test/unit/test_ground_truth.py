"""grasp_cell.targeted.ground_truth: sim object ids projected into the heightmap grid."""

import numpy as np

from grasp_cell.targeted.ground_truth import NO_OBJECT, decode_ids, encode_ids, labelled_heightmaps
from grasp_sim_node.cell import CellConfig, GraspCell


def test_id_encoding_round_trips():
    ids = np.array([[-1, 0, 1], [255, 256, 70000]], dtype=np.int32)
    assert (decode_ids(encode_ids(ids)) == ids).all()


def test_object_cells_stand_above_the_table_and_carry_their_shape():
    cell = GraspCell(CellConfig(seed=0, object_set="mixed", target_shape="cube"))
    try:
        hm = labelled_heightmaps(cell)
    finally:
        cell.close()
    assert hm.object_ids.shape == hm.depth.shape == hm.color.shape[:2]
    on_objects = hm.object_ids != NO_OBJECT
    assert np.nanmin(hm.depth[on_objects]) > 0.001  # every labelled cell is above the table
    bare = ~on_objects & np.isfinite(hm.depth)
    assert np.nanmax(hm.depth[bare]) < 0.001
    assert set(np.unique(hm.object_ids[on_objects])) <= set(hm.shapes)
    assert hm.shape_mask("cube").sum() > 100  # the targeted scene holds a cube, seen from above
