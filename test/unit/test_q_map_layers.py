"""/policy/q_maps's layers from a decision's Q maps (policy_node.visual.q_map_layers) and their trip through an Image."""

import numpy as np
import pytest

from cell_contract import names
from cell_contract.images import image_to_numpy, numpy_to_image
from policy_node.visual import q_map_layers


def test_layers_are_the_best_rotation_of_each_primitive_and_the_chosen_rotation():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 4, 6, 5)).astype(np.float32)
    layers = q_map_layers(q, primitive_index=1, rotation=2)
    assert layers.shape == (6, 5, 3) and layers.dtype == np.float32
    assert len(names.Q_MAPS_LAYERS) == layers.shape[2]
    np.testing.assert_array_equal(layers[..., 0], q[0].max(axis=0))
    np.testing.assert_array_equal(layers[..., 1], q[1].max(axis=0))
    np.testing.assert_array_equal(layers[..., 2], q[1, 2])
    assert (layers[..., 1] >= layers[..., 2]).all()


def test_a_head_not_computed_is_nan_and_survives_the_image():
    q = np.zeros((2, 3, 4, 4), np.float32)
    q[1] = -np.inf  # a grasp-only policy's push head
    layers = q_map_layers(q, primitive_index=0, rotation=0)
    assert np.isnan(layers[..., 1]).all() and np.isfinite(layers[..., 0]).all()
    back = image_to_numpy(numpy_to_image(layers, "32FC3"))
    np.testing.assert_array_equal(np.isnan(back), np.isnan(layers))


def test_a_choice_outside_the_maps_is_refused():
    with pytest.raises(ValueError, match="rotation 7"):
        q_map_layers(np.zeros((2, 3, 4, 4)), 0, 7)
