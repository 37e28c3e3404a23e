"""image_transport's compressed camera images from the real sim over DDS, and bags of them:
`grasp_cell record --compressed` beside a raw recorder on the same run."""

import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image

from cell_contract import names
from cell_contract.compressed import JPEG_FORMAT, decode_color, decode_depth
from cell_contract.dds import private_domain_id
from cell_contract.images import image_to_numpy
from cell_contract.sim_time import to_nanoseconds
from grasp_cell.bags.dataset import load_bag, load_camera_frames
from grasp_cell.bags.record import COMPRESSED_TOPICS
from grasp_cell.cell.run import BackgroundRecorder, RunSpec, run_cell
from node_process import node_process
from ros_probe import RosProbe


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def by_stamp(messages) -> dict:
    return {to_nanoseconds(m.header.stamp): m for m in messages}


def test_compressed_topics_decode_to_the_raw_frames(tmp_path):
    with node_process("grasp_sim_node.node", params={"seed": 6, "camera_rate": 5.0}, log_path=tmp_path / "sim.log"):
        probe = RosProbe("compressed_probe")
        try:
            for topic, msg_type in ((names.COLOR_IMAGE, Image), (names.DEPTH_IMAGE, Image),
                                    (names.COLOR_IMAGE_COMPRESSED, CompressedImage),
                                    (names.DEPTH_IMAGE_COMPRESSED, CompressedImage)):
                probe.subscribe(topic, msg_type)
            assert probe.wait_for(lambda: len(probe.messages[names.DEPTH_IMAGE_COMPRESSED]) >= 4, 60), \
                (tmp_path / "sim.log").read_text()[-2000:]
            probe.spin(0.5)
            raw_color, raw_depth = by_stamp(probe.messages[names.COLOR_IMAGE]), by_stamp(probe.messages[names.DEPTH_IMAGE])
            color, depth = (by_stamp(probe.messages[names.COLOR_IMAGE_COMPRESSED]),
                            by_stamp(probe.messages[names.DEPTH_IMAGE_COMPRESSED]))
        finally:
            probe.close()
    stamps = sorted(set(raw_color) & set(raw_depth) & set(color) & set(depth))
    assert len(stamps) >= 3
    for stamp in stamps:
        jpeg, png = color[stamp], depth[stamp]
        assert jpeg.format == JPEG_FORMAT and png.format == "32FC1; compressedDepth png"
        assert jpeg.header.frame_id == png.header.frame_id == names.CAMERA_OPTICAL_FRAME
        assert psnr(decode_color(jpeg), image_to_numpy(raw_color[stamp])) >= 35.0
        metres, _ = decode_depth(png)
        truth = image_to_numpy(raw_depth[stamp])
        assert np.array_equal(np.isnan(metres), np.isnan(truth))
        assert np.nanmax(np.abs(metres - truth)) <= 0.001


@pytest.fixture(scope="module")
def two_bags_of_one_run(tmp_path_factory):
    """One run of the cell recorded twice at once: raw (grasp_cell run --record) and compressed."""
    out = tmp_path_factory.mktemp("compressed_runs")
    domain = private_domain_id()
    compressed = BackgroundRecorder(out / "compressed_bag", domain, COMPRESSED_TOPICS)
    try:
        spec = RunSpec(name="both", attempts=6, out=out, record=True, domain_id=domain, node_params={
            "grasp_sim_node": {"seed": 7, "camera_rate": 0.5}, "heightmap_node": {},
            # the sim, the run's raw recorder and the compressed one
            "scripted_policy": {"mode": "heuristic", "command_listeners": 3}})
        summary = run_cell(spec, show_progress=False)
    finally:
        counts = compressed.stop()
    assert summary["error"] is None, summary["error"]
    return spec.run_dir / "bag", out / "compressed_bag", summary, counts


def bag_bytes(path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def test_compressed_bag_is_five_times_smaller_for_the_same_attempts(two_bags_of_one_run):
    raw_bag, compressed_bag, summary, counts = two_bags_of_one_run
    raw, compressed = load_bag([raw_bag]), load_bag([compressed_bag])
    assert compressed.summary()["camera_transport"] == "compressed" and raw.summary()["camera_transport"] == "raw"
    # the same attempts in both: same outcomes, same states
    assert [t.outcome for t in compressed.transitions] == [t.outcome for t in raw.transitions]
    assert len(raw.transitions) >= 5
    for a, b in zip(raw.transitions, compressed.transitions):
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth, equal_nan=True)
    assert counts[names.absolute(names.COLOR_IMAGE_COMPRESSED)] >= summary["attempts"]
    ratio = bag_bytes(raw_bag) / bag_bytes(compressed_bag)
    print(f"raw {bag_bytes(raw_bag)} B, compressed {bag_bytes(compressed_bag)} B: {ratio:.1f}x")
    assert ratio >= 5.0


def test_compressed_bag_frames_decode_to_the_raw_bag_frames(two_bags_of_one_run):
    raw_bag, compressed_bag, _, _ = two_bags_of_one_run
    raw, compressed = load_camera_frames([raw_bag]), load_camera_frames([compressed_bag])
    stamps = [s for s in sorted(set(raw) & set(compressed)) if len(raw[s]) == len(compressed[s]) == 2]
    assert len(stamps) >= 6  # a frame per attempt at least
    for stamp in stamps:
        assert psnr(compressed[stamp]["color"], raw[stamp]["color"]) >= 35.0
        truth, decoded = raw[stamp]["depth"], compressed[stamp]["depth"]
        assert np.array_equal(np.isnan(truth), np.isnan(decoded))
        assert np.nanmax(np.abs(truth - decoded)) <= 0.001


def test_frames_are_encoded_only_while_someone_subscribes(monkeypatch):
    """The node in this process, a subscriber joining and leaving over DDS: JPEG/PNG work only between."""
    import rclpy

    import grasp_sim_node.node as sim_node

    encoded = []
    for name in ("compressed_color", "compressed_depth"):
        real = getattr(sim_node, name)
        monkeypatch.setattr(sim_node, name, lambda *a, _real=real, _name=name, **k: encoded.append(_name) or _real(*a, **k))
    rclpy.init(args=["--ros-args", "-p", "camera_rate:=0.0"])
    node = sim_node.GraspSimNode()
    probe = RosProbe("encoding_probe")
    try:
        def publish_frames(count):
            for _ in range(count):
                with node._lock:
                    node._publish_state()

        publish_frames(3)
        assert encoded == []
        probe.subscribe(names.COLOR_IMAGE_COMPRESSED, CompressedImage)
        assert probe.wait_for(lambda: node.color_compressed_pub.get_subscription_count() > 0, 30)
        publish_frames(3)
        assert encoded.count("compressed_color") == 3 and "compressed_depth" not in encoded
        assert len(probe.wait_for_messages(names.COLOR_IMAGE_COMPRESSED, 3, 30)) == 3
        probe.close()
        probe = None
        assert wait_until(lambda: node.color_compressed_pub.get_subscription_count() == 0, 30)
        publish_frames(3)
        assert encoded.count("compressed_color") == 3
    finally:
        if probe is not None:
            probe.close()
        node.on_shutdown()
        node.destroy_node()
        rclpy.shutdown()


def wait_until(predicate, timeout: float) -> bool:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.05)
    return predicate()
