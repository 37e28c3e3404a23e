"""The shape identifier: it learns shapes from the sim's ground truth (real PyBullet scenes, real torch
training), its files round-trip, and bad files are refused with a reason."""

import pickle

import numpy as np
import pytest
import torch

from cell_contract.shapes import BLOCK_SHAPES, SHAPES

from grasp_cell.targeted.identify import (IdentifierProtocol, LabelledSet, cached_set, class_weights, colour_only_label,
                                          evaluate, generate_set, mask_component_hits, recolour_objects, set_cache_key,
                                          split_validation, train_identifier)
from policy_node.shape_identifier import (BACKGROUND, CLASSES, IdentifierConfig, IdentifierError, ShapeIdentifier,
                                          ShapeSegmenter, blob_labels, class_index, keep_blobs, load_identifier,
                                          save_identifier)

# A short protocol: 8 training-set objects per scene, separate sim seeds for training and held-out scenes.
SHORT = IdentifierProtocol(object_set="train", num_objects=8, train_scenes=8, heldout_scenes=3, snapshots_per_scene=1,
                           train_seed=11, heldout_seed=12, steps=150, batch_size=4, crop_cells=96, lr=5e-3,
                           recolour_probability=0.0)


@pytest.fixture(scope="module")
def short_training():
    train = generate_set(SHORT.train_scenes, SHORT.train_seed, SHORT, progress=False)
    heldout = generate_set(SHORT.heldout_scenes, SHORT.heldout_seed, SHORT, progress=False)
    model, losses = train_identifier(train, SHORT, progress=False)
    return ShapeIdentifier(model), heldout, losses


@pytest.mark.slow  # trains
def test_the_identifier_beats_chance_on_held_out_scenes(short_training):
    identifier, heldout, losses = short_training
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:5]), "training lowers the loss"
    scores = evaluate(identifier, heldout, SHORT)
    assert scores["blobs"] >= 15, "enough held-out objects to score"
    chance = scores["blob_chance_majority_class"]  # always answering the most frequent shape
    assert scores["blob_accuracy"] >= chance + 0.25, scores
    assert scores["cell_accuracy_on_objects"] >= 0.5, scores
    # the blob confusion matrix accounts for every scored object
    assert sum(map(sum, scores["blob_confusion"]["counts"])) == scores["blobs"]


@pytest.mark.slow  # trains
def test_the_class_map_and_target_mask_have_the_heightmap_shape(short_training):
    identifier, heldout, _ = short_training
    classes = identifier.predict(heldout.color[0], heldout.depth[0])
    assert classes.shape == heldout.depth[0].shape and classes.min() >= 0 and classes.max() < len(CLASSES)
    mask = identifier.target_mask(heldout.color[0], heldout.depth[0], "cube")
    assert mask.dtype == bool and mask.shape == heldout.depth[0].shape
    assert not (mask & (classes != class_index("cube"))).any(), "the mask only holds cells labelled with the target"
    with pytest.raises(ValueError, match="unknown shape"):
        identifier.target_mask(heldout.color[0], heldout.depth[0], "sphere")


def test_recolouring_changes_only_object_cells_and_defeats_the_colour_table():
    rng = np.random.default_rng(0)
    color = np.full((20, 20, 3), 120, np.uint8)
    color[5:10, 5:10] = (217, 38, 38)  # the cube's colour
    ids = np.full((20, 20), -1, np.int32)
    ids[5:10, 5:10] = 3
    recoloured = recolour_objects(color, ids, rng, 1.0)
    assert (recoloured[ids < 0] == color[ids < 0]).all()
    assert colour_only_label(color[ids == 3].mean(0), 0.06) == class_index("cube")
    hues = [colour_only_label(recolour_objects(color, ids, rng, 1.0)[ids == 3].mean(0), 0.06) for _ in range(20)]
    assert sum(h == class_index("cube") for h in hues) < 10, "a random hue is rarely still the cube's colour"


def test_blob_labels_are_majority_votes_and_small_fragments_are_dropped():
    classes = np.zeros((10, 10), np.int64)
    ids = np.full((10, 10), -1)
    ids[0:4, 0:4] = 7
    classes[0:4, 0:4] = class_index("cube")
    classes[0, 0:3] = class_index("cylinder")  # 3 of 16 cells disagree
    assert blob_labels(classes, ids) == {7: class_index("cube")}
    assert blob_labels(classes, ids, min_cells=17) == {}
    mask = np.zeros((10, 10), bool)
    mask[0:4, 0:4] = True
    mask[8, 8] = True  # a one-cell fragment
    kept = keep_blobs(mask, 5)
    assert kept[0:4, 0:4].all() and not kept[8, 8]


def test_target_mask_components_are_scored_against_the_objects_they_cover():
    truth = np.zeros((12, 12), np.uint8)
    ids = np.full((12, 12), -1, np.int32)
    ids[0:4, 0:4], truth[0:4, 0:4] = 1, class_index("cube")
    ids[6:10, 6:10], truth[6:10, 6:10] = 2, class_index("cuboid")
    mask = np.zeros((12, 12), bool)
    mask[0:4, 0:3] = True  # most of the cube
    mask[6:9, 6:9] = True  # part of the cuboid: a wrong component
    mask[11, 0:3] = True  # table: wrong
    assert mask_component_hits(mask, ids, truth, class_index("cube")) == (3, 1)
    assert mask_component_hits(np.zeros_like(mask), ids, truth, class_index("cube")) == (0, 0)


def test_identifier_files_round_trip(tmp_path):
    torch.manual_seed(3)
    model = ShapeSegmenter(IdentifierConfig(stem_width=8, trunk_width=16, dilations=(1, 2), min_blob_cells=5))
    path = save_identifier(tmp_path / "id.pt", model, {"heldout_blob_accuracy": 0.5})
    assert [p.name for p in tmp_path.iterdir()] == ["id.pt"], "no temporary file is left behind"
    loaded = load_identifier(path)
    assert loaded.config == model.config and loaded.metadata == {"heldout_blob_accuracy": 0.5}
    rng = np.random.default_rng(1)
    color = rng.integers(0, 256, (40, 48, 3), dtype=np.uint8)
    depth = rng.uniform(0, 0.05, (40, 48)).astype(np.float32)
    depth[0, :5] = np.nan
    np.testing.assert_array_equal(loaded.predict(color, depth), ShapeIdentifier(model).predict(color, depth))


def test_corrupt_foreign_and_unsafe_files_are_refused(tmp_path):
    good = save_identifier(tmp_path / "good.pt", ShapeSegmenter(), {})
    data = good.read_bytes()
    cases = {  # file content -> what the error says
        "missing.pt": (None, "no identifier file"),
        "truncated.pt": (data[: len(data) // 2], "corrupt or truncated"),
        "garbage.pt": (b"\x00not a torch file" * 50, "corrupt or truncated|not a shape identifier"),
    }
    for name, (content, reason) in cases.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
        with pytest.raises(IdentifierError, match=reason):
            load_identifier(tmp_path / name)
    torch.save({"format": "grasp_cell.policy/1", "network": {}}, tmp_path / "checkpoint.pt")
    with pytest.raises(IdentifierError, match="foreign file"):
        load_identifier(tmp_path / "checkpoint.pt")
    payload = torch.load(good, weights_only=True)
    torch.save(dict(payload, classes=["background", "sphere"]), tmp_path / "classes.pt")
    with pytest.raises(IdentifierError, match="trained for classes"):
        load_identifier(tmp_path / "classes.pt")
    torch.save(dict(payload, weights={"stem.weight": torch.zeros(1)}), tmp_path / "weights.pt")
    with pytest.raises(IdentifierError, match="weights unusable"):
        load_identifier(tmp_path / "weights.pt")
    torch.save(dict(payload, evil=pickle.loads(pickle.dumps(IdentifierProtocol()))), tmp_path / "code.pt")
    with pytest.raises(IdentifierError, match="safe loader"):
        load_identifier(tmp_path / "code.pt")


def test_class_names():
    # The old training shapes keep their indices (new names go after them, `novel` last), so the class map's
    # meaning for those shapes never moves; identifier files record the list and refuse another one.
    assert CLASSES[BACKGROUND] == "background" and CLASSES[1:] == SHAPES
    assert CLASSES[1:6] == ("cube", "cuboid", "cylinder", "triangular_prism", "half_cylinder") and CLASSES[-1] == "novel"
    assert set(BLOCK_SHAPES) <= set(CLASSES)


def test_a_deeper_network_with_batch_norm_round_trips_and_old_files_still_load(tmp_path):
    torch.manual_seed(4)
    deep = IdentifierConfig(inputs="depth", stem_width=8, stem_convs=2, trunk_width=16, dilations=(1,), deep_width=24,
                            deep_dilations=(1, 2), batch_norm=True)
    model = ShapeSegmenter(deep)
    model.train()
    model(torch.randn(2, 4, 64, 64))  # batch-norm running statistics move away from their initial values
    loaded = load_identifier(save_identifier(tmp_path / "deep.pt", model, {}))
    assert loaded.config == deep
    rng = np.random.default_rng(2)
    color = rng.integers(0, 256, (56, 40, 3), dtype=np.uint8)
    depth = rng.uniform(0, 0.05, (56, 40)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(color, depth), ShapeIdentifier(model).predict(color, depth))
    # a file written before these fields existed holds neither them nor batch-norm weights: it loads as the small network
    payload = torch.load(save_identifier(tmp_path / "small.pt", ShapeSegmenter(), {}), weights_only=True)
    for name in ("stem_convs", "deep_width", "deep_dilations", "batch_norm", "symmetries"):
        del payload["config"][name]
    torch.save(payload, tmp_path / "old.pt")
    assert load_identifier(tmp_path / "old.pt").config == IdentifierConfig()


def test_averaging_over_symmetries_makes_the_class_map_turn_and_mirror_with_the_scene():
    torch.manual_seed(5)
    identifier = ShapeIdentifier(ShapeSegmenter(IdentifierConfig(inputs="depth", symmetries=8)))
    plain = ShapeIdentifier(ShapeSegmenter(IdentifierConfig(inputs="depth")))
    rng = np.random.default_rng(3)
    color = rng.integers(0, 256, (48, 48, 3), dtype=np.uint8)
    depth = rng.uniform(0, 0.05, (48, 48)).astype(np.float32)
    logits = identifier.logits(color, depth)
    turned = identifier.logits(np.ascontiguousarray(np.rot90(color)), np.ascontiguousarray(np.rot90(depth)))
    mirrored = identifier.logits(np.ascontiguousarray(color[:, ::-1]), np.ascontiguousarray(depth[:, ::-1]))
    torch.testing.assert_close(torch.rot90(logits, 1, (1, 2)), turned, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(torch.flip(logits, (2,)), mirrored, atol=1e-5, rtol=1e-5)
    # a single pass has no such guarantee (random weights are not symmetric)
    single = plain.logits(color, depth)
    assert not torch.allclose(torch.rot90(single, 1, (1, 2)),
                              plain.logits(np.ascontiguousarray(np.rot90(color)), np.ascontiguousarray(np.rot90(depth))),
                              atol=1e-4)
    with pytest.raises(ValueError, match="symmetries"):
        IdentifierConfig(symmetries=9)


def test_class_weights_balance_the_object_classes_and_validation_scenes_come_first():
    labels = np.zeros((4, 10, 10), np.uint8)
    labels[:, :2, :2] = class_index("cube")  # 16 cells
    labels[:, 5:, 5:] = class_index("bar")  # 100 cells
    data = LabelledSet(np.zeros((4, 10, 10, 3), np.uint8), np.zeros((4, 10, 10), np.float32), labels,
                       np.arange(4)[:, None, None] * np.ones((4, 10, 10), np.int32))
    balanced = class_weights(data, IdentifierProtocol(class_weighting="balanced", background_weight=0.3))
    cube, bar = balanced[class_index("cube")], balanced[class_index("bar")]
    assert float(cube * 16) == pytest.approx(float(bar * 100)) and float(cube + bar) == pytest.approx(2.0)
    assert float(balanced[BACKGROUND]) == pytest.approx(0.3) and float(balanced[class_index("arch")]) == 1.0
    assert float(class_weights(data, IdentifierProtocol())[class_index("cube")]) == 1.0
    with pytest.raises(ValueError, match="class_weighting"):
        class_weights(data, IdentifierProtocol(class_weighting="inverse"))
    train, validation = split_validation(data, IdentifierProtocol(train_scenes=4, validation_scenes=1, snapshots_per_scene=1))
    assert list(validation.object_ids[:, 0, 0]) == [0] and list(train.object_ids[:, 0, 0]) == [1, 2, 3]
    assert split_validation(data, IdentifierProtocol(train_scenes=4))[1] is None


def test_a_cached_set_serves_any_shorter_request_as_its_first_scenes(tmp_path):
    protocol = IdentifierProtocol(object_set="train", num_objects=3, snapshots_per_scene=2)
    generated = generate_set(3, 21, protocol, progress=False, cache=tmp_path)
    key = set_cache_key(21, protocol)
    assert [p.name for p in tmp_path.iterdir()] == [f"{key}-3scenes.npz"]
    shorter = generate_set(2, 21, protocol, progress=False, cache=tmp_path)  # from the file, no sim
    assert len(shorter) == 4
    np.testing.assert_array_equal(shorter.depth, generated.depth[:4])
    np.testing.assert_array_equal(shorter.object_ids, generated.object_ids[:4])
    fresh = generate_set(2, 21, protocol, progress=False)  # the sim again: the same first scenes
    np.testing.assert_array_equal(fresh.labels, shorter.labels)
    assert cached_set(tmp_path, 4, 21, protocol) is None and cached_set(tmp_path, 2, 22, protocol) is None


def test_training_can_continue_from_an_identifiers_weights():
    rng = np.random.default_rng(6)
    labels = np.zeros((3, 40, 40), np.uint8)
    labels[:, 10:20, 10:20] = class_index("cube")
    data = LabelledSet(rng.integers(0, 256, (3, 40, 40, 3), dtype=np.uint8), rng.uniform(0, 0.05, (3, 40, 40)).astype(np.float32),
                       labels, np.where(labels > 0, 0, -1).astype(np.int32))
    protocol = IdentifierProtocol(steps=2, batch_size=2, crop_cells=32, lr=1e-9, lr_final_fraction=1.0,
                                  architecture=IdentifierConfig(inputs="depth", trunk_width=8, stem_width=4, dilations=(1,)))
    torch.manual_seed(7)
    start = ShapeSegmenter(protocol.architecture)
    continued, _ = train_identifier(data, protocol, progress=False, start=start)
    fresh, _ = train_identifier(data, protocol, progress=False)
    # a learning rate of 1e-9 leaves the weights where they started: at `start`'s, not at a new initialisation
    for name, value in start.state_dict().items():
        torch.testing.assert_close(continued.state_dict()[name], value, atol=1e-6, rtol=0)
    assert not torch.allclose(fresh.state_dict()["stem.weight"], start.state_dict()["stem.weight"])
