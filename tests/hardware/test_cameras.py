"""Cameras: newest-frame semantics with timestamps, stale detection, sizes, bad devices."""

import time

import numpy as np
import pytest

from alohakit.hardware.cameras import (
    CameraGroup, OpenCVCamera, StaleCameraError, SyntheticCamera, rig_cameras,
)


def test_newest_frame_with_timestamps():
    cam = SyntheticCamera("cam_high", fps=100)
    with CameraGroup([cam], stale_after_s=0.5) as group:
        first = cam.latest()
        time.sleep(0.08)
        second = cam.latest()
        assert second.index > first.index + 2  # frames in between were dropped, not queued
        assert second.timestamp > first.timestamp
        assert not np.array_equal(first.image, second.image)
        images, ages = group.read()
        assert images["cam_high"].shape == (480, 640, 3) and images["cam_high"].dtype == np.uint8
        assert 0 <= ages["cam_high"] < 0.5


def test_a_camera_that_stops_is_reported_not_repeated():
    good, bad = SyntheticCamera("cam_low", fps=100), SyntheticCamera("cam_left_wrist", fps=100, seed=1)
    with CameraGroup([good, bad], stale_after_s=0.05) as group:
        group.read()
        bad.paused.set()
        time.sleep(0.12)
        with pytest.raises(StaleCameraError, match="cam_left_wrist is stale"):
            group.read()
        bad.paused.clear()
        time.sleep(0.05)
        images, _ = group.read()  # delivering again: fresh frames pass
        assert set(images) == {"cam_low", "cam_left_wrist"}


def test_frames_are_resized_to_the_requested_size():
    with CameraGroup([SyntheticCamera("cam_high", fps=60)], height=120, width=160) as group:
        images, _ = group.read()
    assert images["cam_high"].shape == (120, 160, 3)


def test_rig_cameras_and_bad_devices():
    group = rig_cameras({"cam_high": "synthetic", "cam_low": "synthetic"}, names=("cam_low",))
    assert group.names == ("cam_low",)
    with pytest.raises(ValueError, match="cam_right_wrist"):
        rig_cameras({"cam_high": "synthetic"}, names=("cam_right_wrist",))
    with pytest.raises(ConnectionError, match="/dev/no_such_camera"):
        OpenCVCamera("cam_high", "/dev/no_such_camera").start()
