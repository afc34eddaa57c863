"""Cameras: newest-frame semantics with timestamps, stale detection, sizes, bad devices; the rig's
camera settings asked of a fake capture, the delivered rate measured at open, serial entries, reused frames."""

import logging
import time

import cv2
import numpy as np
import pytest

from alohakit.hardware.camera_settings import CameraSettings, resolve_device
from alohakit.hardware.cameras import (
    CameraGroup, CameraRateError, Frame, OpenCVCamera, StaleCameraError, SyntheticCamera, rig_cameras,
)
from alohakit.hardware.rig import RigError, load_rig, rig_to_dict, save_rig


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


class Clock:
    """Virtual seconds, advanced by FakeCapture.read: rates measured without real sleeps,
    which a loaded machine stretches."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class FakeCapture:
    """A cv2.VideoCapture stand-in: records every property set, refuses those in ``refuse``,
    reports ``exposure`` until one is set, and delivers BGR frames at ``fps`` of ``clock``
    (each read advances it by one frame period, as a camera with a one-frame buffer blocks)."""

    def __init__(self, path, fps=30.0, refuse=(), exposure=156.0, clock=None):
        self.path, self.period, self.refuse, self.clock = path, 1.0 / fps, set(refuse), clock or Clock()
        self.props = {cv2.CAP_PROP_EXPOSURE: exposure}
        self.sets = []
        self.released = False

    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop, value):
        self.sets.append((prop, value))
        if prop in self.refuse:
            return False
        self.props[prop] = value
        return True

    def get(self, prop):
        return float(self.props.get(prop, 0.0))

    def read(self):
        self.clock.t += self.period
        return True, np.zeros((48, 64, 3), np.uint8)

    def release(self):
        self.released = True


def _camera(device="/dev/video7", settings=CameraSettings(), **fake):
    made, clock = [], Clock()

    def capture(path):
        made.append(FakeCapture(path, clock=clock, **fake))
        return made[-1]

    return OpenCVCamera("cam_high", device, settings, capture=capture, clock=clock), made


def test_the_rig_settings_are_asked_for_and_a_refused_property_is_a_note(caplog):
    caplog.set_level(logging.INFO)
    cam, made = _camera(settings=CameraSettings(format="YUYV", fps=30, width=320, height=240, focus=0,
                                                exposure=100), refuse={cv2.CAP_PROP_AUTOFOCUS, cv2.CAP_PROP_FOCUS})
    cam._open()  # no error: a camera without autofocus simply has none to turn off
    sets = dict(made[0].sets)
    assert made[0].sets[0] == (cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"YUYV"))  # the format first
    assert sets[cv2.CAP_PROP_FRAME_WIDTH] == 320 and sets[cv2.CAP_PROP_FRAME_HEIGHT] == 240
    assert sets[cv2.CAP_PROP_FPS] == 30 and sets[cv2.CAP_PROP_BUFFERSIZE] == 1
    assert sets[cv2.CAP_PROP_AUTO_EXPOSURE] == 1 and sets[cv2.CAP_PROP_EXPOSURE] == 100  # V4L2 manual
    assert sets[cv2.CAP_PROP_AUTOFOCUS] == 0 and sets[cv2.CAP_PROP_FOCUS] == 0
    assert cam.notes == ["autofocus off refused", "focus 0 refused"]
    assert any("autofocus off refused" in r.message and r.levelno == logging.INFO for r in caplog.records)
    assert cam.measured_fps == pytest.approx(30)
    cam._close()
    assert made[0].released


def test_without_an_exposure_the_camera_is_fixed_at_its_own_and_mjpg_is_the_default():
    cam, made = _camera(exposure=250.0)
    cam._open()
    sets = dict(made[0].sets)
    assert sets[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"MJPG")
    assert sets[cv2.CAP_PROP_AUTO_EXPOSURE] == 1 and sets[cv2.CAP_PROP_EXPOSURE] == 250.0
    assert cv2.CAP_PROP_FOCUS not in sets and sets[cv2.CAP_PROP_AUTOFOCUS] == 0
    cam._close()


def test_the_delivered_rate_is_measured_warned_below_90_and_refused_below_50_percent(caplog):
    caplog.set_level(logging.INFO)
    cam, made = _camera(fps=20.0)  # two thirds of the 30 asked
    cam._open()
    assert cam.measured_fps == pytest.approx(20)
    assert any(r.levelno == logging.WARNING and "of the 30 asked" in r.message for r in caplog.records)
    cam._close()
    cam, made = _camera(fps=6.0)
    with pytest.raises(CameraRateError, match=r"delivers \d+\.\d fps of the 30 asked, below half: .*USB 3"):
        cam._open()
    assert made[0].released and isinstance(CameraRateError("x"), ConnectionError)


def test_a_serial_entry_opens_the_by_id_node_with_that_serial(tmp_path):
    for name in ("usb-Logitech_C922_Pro_Stream_Webcam_ABC123-video-index0",
                 "usb-Logitech_C922_Pro_Stream_Webcam_ABC123-video-index1",
                 "usb-Logitech_C922_Pro_Stream_Webcam_XYZ9-video-index0"):
        (tmp_path / name).touch()
    assert resolve_device("serial:ABC123", tmp_path) == str(
        tmp_path / "usb-Logitech_C922_Pro_Stream_Webcam_ABC123-video-index0")
    assert resolve_device("/dev/v4l/by-id/usb-X_Y_Z-video-index0", tmp_path) == "/dev/v4l/by-id/usb-X_Y_Z-video-index0"
    with pytest.raises(ConnectionError, match=r"no camera with serial C123 .*XYZ9-video-index0"):
        resolve_device("serial:C123", tmp_path)  # a suffix of ABC123 is not that serial
    made = []
    cam = OpenCVCamera("cam_low", "serial:XYZ9", by_id_root=tmp_path, rate_frames=0,
                       capture=lambda path: made.append(FakeCapture(path)) or made[-1])
    cam._open()
    assert made[0].path.endswith("usb-Logitech_C922_Pro_Stream_Webcam_XYZ9-video-index0")


def test_camera_settings_and_serial_entries_in_the_rig_file(tmp_path):
    text = load_rig().source.read_text().replace('cam_low = "/dev/CAM_LOW"', 'cam_low = "serial:ABC123"')
    path = tmp_path / "rig.toml"
    path.write_text(text + '\n[camera_settings]\nformat = "YUYV"\nfps = 60\nexposure = 120\n')
    rig = load_rig(path)
    assert rig.cameras["cam_low"] == "serial:ABC123"
    assert rig.camera_settings == CameraSettings(format="YUYV", fps=60, exposure=120)
    assert load_rig(save_rig(rig, tmp_path / "again.toml")).camera_settings == rig.camera_settings
    assert "camera_settings" not in rig_to_dict(load_rig())  # the defaults stay out of the file
    path.write_text(text + '\n[camera_settings]\nformat = "H264"\n')
    with pytest.raises(RigError, match=r"camera_settings.format must be one of \('MJPG', 'YUYV'\)"):
        load_rig(path)


class ScriptedCamera:
    """A started camera whose newest frame, read after read, has the scripted indices."""

    def __init__(self, name, indices, fps):
        self.name, self.indices, self.fps, self.measured_fps, self.error = name, list(indices), fps, None, None

    def latest(self):
        return Frame(np.zeros((480, 640, 3), np.uint8), time.perf_counter(), self.indices.pop(0))


def test_frames_handed_to_two_consecutive_reads_are_counted_as_reused():
    slow = ScriptedCamera("cam_high", [0, 0, 1, 1, 1, 2, 4, 4], fps=25)  # reads 2, 4, 5, 8 repeat
    fast = ScriptedCamera("cam_low", range(8), fps=60)
    group = CameraGroup([slow, fast])
    for _ in range(8):
        group.read()
    assert group.reused == {"cam_high": 4, "cam_low": 0}
    assert group.reuse_line(8, 50.0) == ("frames reused: cam_high 4/8 (50 %, 50 % expected at 25 fps), "
                                         "cam_low 0/8 (0 %, 0 % expected at 60 fps)")
    group.reset_reuse()  # each episode counts afresh
    assert group.reused == {"cam_high": 0, "cam_low": 0}
