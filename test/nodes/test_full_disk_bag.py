"""A bag that fills its disk: the recorder (real DDS, real camera-sized images) stops with the disk's error and
keeps running; the MCAP file it leaves is read by the independent reader (mcap + mcap-ros2-support) up to its
last complete chunk, each image byte for byte as published."""

from __future__ import annotations

import errno

import numpy as np
from sensor_msgs.msg import Image

from cell_contract import names
from grasp_cell.bags.record import BagRecorder
from ros_probe import RosProbe
from small_disk import small_disk

IMAGES = 16  # 0.9 MB each: rosbags closes a chunk past 1 MiB, so two a chunk, and a 4 MB disk fills at the third


def image(i: int) -> Image:
    msg = Image()
    msg.header.frame_id = "camera_color_optical_frame"
    msg.header.stamp.sec = i
    msg.height, msg.width, msg.encoding, msg.step = 480, 640, "rgb8", 640 * 3
    msg.data = np.random.default_rng(i).integers(0, 256, 480 * 640 * 3, dtype=np.uint8).tobytes()
    return msg


def read_until_the_tear(path) -> tuple[list[Image], str]:
    """The decoded images of a bag with no summary, read in sequence, and what stopped the reading."""
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    images = []
    with open(path, "rb") as handle:
        reader = NonSeekingReader(handle, decoder_factories=[DecoderFactory()])  # in file order: read as it goes
        try:
            for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=False):
                if channel.topic == names.absolute(names.COLOR_IMAGE):
                    images.append(decoded)
        except Exception as error:  # the torn chunk at the end: what mcap raises there is its own
            return images, f"{type(error).__name__}: {error}"
    return images, "read to the end"


def test_a_bag_that_fills_its_disk_keeps_every_complete_chunk(tmp_path):
    with small_disk(tmp_path / "disk", "4m") as disk:
        bag = disk / "bag"
        probe = RosProbe("full_disk_bag_probe")
        recorder = BagRecorder(bag, "mcap", topics=[names.absolute(names.COLOR_IMAGE)], domain_id=None)
        try:
            camera = probe.publisher(names.COLOR_IMAGE, Image)
            assert probe.wait_for_subscribers(camera, 30)
            for i in range(IMAGES):
                camera.publish(image(i))
                # one at a time, so the recorder takes each before the next (and the failure lands at a known image)
                done = recorder.counts[names.absolute(names.COLOR_IMAGE)]
                for _ in range(200):
                    recorder.spin_for(0.05)
                    if recorder.failure is not None or recorder.counts[names.absolute(names.COLOR_IMAGE)] > done:
                        break
            assert recorder.failure is not None and recorder.failure.errno == errno.ENOSPC
            recorder.spin_for(0.5)  # still spinning: later messages are dropped, nothing raises
        finally:
            counts = recorder.close()
            probe.close()
        recorded = counts[names.absolute(names.COLOR_IMAGE)]
        assert 2 <= recorded < IMAGES, counts

        files = list(bag.glob("*.mcap"))
        assert len(files) == 1
        images, stopped_by = read_until_the_tear(files[0])
        print(f"{recorded} images written before the disk filled; {len(images)} read back ({stopped_by})")
        # every complete chunk (two images each) reads back: at most the last chunk, the one being written, is lost
        assert len(images) >= 2 and len(images) % 2 == 0 and recorded - len(images) <= 2, (recorded, len(images))
        for i, decoded in enumerate(images):
            sent = image(i)
            assert (decoded.header.stamp.sec, decoded.width, decoded.height, decoded.encoding) == (i, 640, 480, "rgb8")
            assert bytes(decoded.data) == bytes(sent.data)
