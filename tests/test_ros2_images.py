"""Camera frames of a vision run in both log formats: sensor_msgs/CompressedImage in the ROS 2
bag, foxglove.CompressedImage in the Foxglove log, decimated by the image period."""

import base64
import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from omniform.io import write_run_logs
from omniform.io.images import camera_images
from omniform.io.recording import recording_from_result
from omniform.io.schemas import SCHEMAS
from omniform.scenarios import load_scenario
from omniform.simulation import simulate


@pytest.fixture(scope="module")
def vision_run():
    return simulate(load_scenario("paper-experiment", ["duration=2"]))


def test_frames_every_period_with_the_kept_ones_as_they_were(vision_run):
    res = vision_run
    rec = recording_from_result(res, 0)
    imgs = camera_images(rec, every=0.5, kept=res.frames)
    ks = sorted({im.k for im in imgs})
    assert ks == [0, 5, 10, 15, 20]  # T_c = 0.1 s
    assert [im.robot for im in imgs[:2]] == ["leader", "follower_1"]
    # the frame the run kept at t = 0 is logged as it was, with the detections drawn on
    from omniform.vision.annotate import annotated_views
    from omniform.simulation import make_sensor
    from omniform.simulation.params import LoopParams

    sc = load_scenario("paper-experiment", ["duration=2"])
    drawn = annotated_views(make_sensor(sc, LoopParams.from_scenario(sc)), res.frames[0.0])[0]
    logged = cv2.imdecode(np.frombuffer(imgs[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert logged.shape == res.frames[0.0][0].shape
    raw = res.frames[0.0][0].astype(int)
    mask = (drawn.astype(int) != raw).any(axis=-1)
    assert mask.sum() > 100  # something is drawn: rays, circles, labels
    # the logged (JPEG) frame is the kept frame with the detections drawn, not a new render
    to_drawn = np.abs(logged.astype(int) - drawn.astype(int))
    assert to_drawn[mask].mean() < 0.3 * np.abs(logged.astype(int) - raw)[mask].mean()
    assert to_drawn.mean() < 8
    assert camera_images(rec, every=0, kept=res.frames)[0].k == 0 and len(camera_images(rec, every=0)) == 0


def test_no_frames_without_vision():
    res = simulate(load_scenario("paper-sim", ["duration=0.5"]), trials=1)
    assert camera_images(recording_from_result(res, 0), every=0.1) == []


def test_frames_in_the_ros2_bag_and_the_foxglove_log(vision_run, tmp_path):
    res = vision_run
    bag, = write_run_logs(res, tmp_path, [0], "ros2", image_every=1.0)
    fox, = write_run_logs(res, tmp_path, [0], "mcap", image_every=1.0)
    with open(bag / "log.ros2_0.mcap", "rb") as f:
        ros = [(c.topic, s.name, m.log_time, r) for s, c, m, r in
               make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                   topics=["/leader/camera/image/compressed", "/follower_1/camera/image/compressed"])]
    assert [(t, lt) for t, _, lt, _ in ros] == [(f"/{who}/camera/image/compressed", k * 10**9)
                                               for k in (0, 1, 2) for who in ("leader", "follower_1")]
    assert {n for _, n, _, _ in ros} == {"sensor_msgs/msg/CompressedImage"}
    with open(fox, "rb") as f:
        reader = make_reader(f)
        fx = [(c.topic, s.name, json.loads(s.data), json.loads(m.data)) for s, c, m in
              reader.iter_messages(topics=["/leader/camera/image", "/follower_1/camera/image"])]
    assert len(fx) == len(ros) == 6
    for (topic, name, schema, msg), (_, _, _, r) in zip(fx, ros):
        assert name == "foxglove.CompressedImage" and schema == SCHEMAS[name]
        assert set(schema["required"]) <= set(msg) and msg["format"] == r.format == "jpeg"
        data = base64.b64decode(msg["data"])
        assert data == bytes(r.data)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (240, 320, 3)
        assert r.header.frame_id == f"{msg['frame_id']}/base_link"
