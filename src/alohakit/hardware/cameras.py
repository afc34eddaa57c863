"""Cameras: each in its own capture thread, newest frame with its timestamp.

A V4L2 camera streams 640x480 at 30-60 fps while the control loop runs at 50 Hz, so the
loop takes whatever frame is newest instead of waiting for one: the camera never slows the
loop (the original records below its control rate when the cameras lag). A camera that
stops delivering is reported as stale by ``CameraGroup.read`` instead of its last frame
being repeated forever. ``SyntheticCamera`` produces moving test frames at a set rate in
the same kind of thread, for tests, benchmarks and emulated rigs.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from alohakit.hardware.rig import SYNTHETIC_CAMERA

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 640, 480


class StaleCameraError(RuntimeError):
    """A camera has delivered no new frame for longer than the rig allows."""


@dataclass(frozen=True)
class Frame:
    """One captured frame: (H, W, 3) uint8 RGB, capture time (time.perf_counter), index."""

    image: np.ndarray
    timestamp: float
    index: int


class _CaptureThread:
    """Owns a background thread that calls ``_grab()`` and keeps only the newest frame."""

    def __init__(self, name: str):
        self.name = name
        self._frame: Frame | None = None
        self._error: str | None = None
        self._lock = threading.Lock()
        self._running = threading.Event()
        self._thread: threading.Thread | None = None

    def _open(self) -> None:
        """Open the device (in the caller's thread, so errors reach it)."""

    def _grab(self) -> np.ndarray | None:
        """Block until the next image; None when the device delivered nothing."""
        raise NotImplementedError

    def _close(self) -> None:
        """Release the device."""

    def start(self) -> None:
        self._open()
        self._running.set()
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        index = 0
        while self._running.is_set():
            try:
                image = self._grab()
            except Exception as e:  # noqa: BLE001 - kept and reported through latest()
                self._error = f"{type(e).__name__}: {e}"
                log.error("camera %s failed: %s", self.name, self._error)
                return
            if image is None:
                continue  # stays stale; read() reports it once it is old enough
            frame = Frame(image, time.perf_counter(), index)
            index += 1
            with self._lock:
                self._frame = frame

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first one."""
        with self._lock:
            return self._frame

    @property
    def error(self) -> str | None:
        return self._error

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()


class OpenCVCamera(_CaptureThread):
    """A V4L2 camera through OpenCV, converted to RGB.

    Args:
        name: camera name (cam_high, cam_low, cam_left_wrist, cam_right_wrist).
        device: device path, e.g. /dev/video0 or a udev link such as /dev/CAM_HIGH.
        width, height, fps: requested capture format.
    """

    def __init__(self, name: str, device: str, width: int = WIDTH, height: int = HEIGHT,
                 fps: int = 30):
        super().__init__(name)
        self.device, self.width, self.height, self.fps = device, width, height, fps
        self._cap: cv2.VideoCapture | None = None

    def _open(self) -> None:
        cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise ConnectionError(f"camera {self.name}: cannot open {self.device}; check the "
                                  f"device path under [cameras] in the rig file and that no "
                                  f"other program holds it")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # newest frame, not a queue of old ones
        self._cap = cap

    def _grab(self) -> np.ndarray | None:
        ok, bgr = self._cap.read()
        if not ok:
            time.sleep(0.005)
            return None
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SyntheticCamera(_CaptureThread):
    """Test frames at a fixed rate: a gradient with a bar that moves one step per frame,
    so consecutive frames differ. Each frame is a fresh array, as from a real camera.

    Args:
        name: camera name.
        width, height: frame size.
        fps: frames per second.
        seed: varies the colours between cameras.
    """

    def __init__(self, name: str, width: int = WIDTH, height: int = HEIGHT, fps: float = 30.0,
                 seed: int = 0):
        super().__init__(name)
        self.width, self.height, self.period = width, height, 1.0 / fps
        rng = np.random.default_rng(seed)
        colour = rng.integers(60, 200, size=3)
        ramp = np.linspace(0, 55, width, dtype=np.float32)[None, :, None]  # (1, W, 1)
        self._base = np.broadcast_to(colour + ramp, (height, width, 3)).astype(np.uint8)
        self._count = 0
        self._next = 0.0
        self.paused = threading.Event()  # set: deliver nothing (a camera that hangs)

    def _grab(self) -> np.ndarray | None:
        now = time.perf_counter()
        if self._next == 0.0:
            self._next = now
        if self._next > now:
            time.sleep(self._next - now)
        self._next += self.period
        if self.paused.is_set():
            return None
        image = self._base.copy()  # (H, W, 3)
        x = (self._count * 8) % self.width
        image[:, x : x + 8] = 255
        self._count += 1
        return image


def make_camera(name: str, device: str, fps: float = 30.0, seed: int = 0) -> _CaptureThread:
    """The camera a rig's ``[cameras]`` entry names: ``synthetic`` or a device path."""
    if device == SYNTHETIC_CAMERA:
        return SyntheticCamera(name, fps=fps, seed=seed)
    return OpenCVCamera(name, device)


class CameraGroup:
    """The rig's cameras, started together, read together.

    Args:
        cameras: the capture threads (not yet started).
        stale_after_s: ``read`` raises StaleCameraError when a camera's newest frame is
            older than this (the original's ImageRecorder, aloha_scripts/robot_utils.py,
            hands back its last image however old it is).
        height, width: ``read`` resizes frames of another size to this.
    """

    def __init__(self, cameras: list[_CaptureThread], stale_after_s: float = 0.5,
                 height: int = HEIGHT, width: int = WIDTH):
        self.cameras = cameras
        self.stale_after_s, self.height, self.width = stale_after_s, height, width

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def start(self, first_frame_timeout_s: float = 5.0) -> None:
        """Start every camera and wait for each one's first frame."""
        for cam in self.cameras:
            cam.start()
        deadline = time.perf_counter() + first_frame_timeout_s
        for cam in self.cameras:
            while cam.latest() is None:
                if cam.error or time.perf_counter() > deadline:
                    self.stop()
                    raise StaleCameraError(
                        f"camera {cam.name} delivered no frame within {first_frame_timeout_s} s"
                        f" ({cam.error or 'no error reported'}); check its cable and device path")
                time.sleep(0.005)

    def read(self) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """Newest frame of every camera.

        Returns:
            ({name: (H, W, 3) uint8}, {name: age of that frame in seconds}).

        Raises:
            StaleCameraError: a camera's newest frame is older than ``stale_after_s``,
                or its thread failed.
        """
        now = time.perf_counter()
        images, ages = {}, {}
        for cam in self.cameras:
            frame = cam.latest()
            age = now - frame.timestamp if frame is not None else float("inf")
            if cam.error or age > self.stale_after_s:
                raise StaleCameraError(
                    f"camera {cam.name} is stale: newest frame {age * 1e3:.0f} ms old "
                    f"(limit {self.stale_after_s * 1e3:.0f} ms){'; ' + cam.error if cam.error else ''}"
                    f"; check its USB connection (camera_stale_ms in the rig's [safety])")
            image = frame.image
            if image.shape[:2] != (self.height, self.width):
                image = cv2.resize(image, (self.width, self.height), interpolation=cv2.INTER_AREA)
            images[cam.name], ages[cam.name] = image, age
        return images, ages

    def stop(self) -> None:
        for cam in self.cameras:
            cam.stop()

    def __enter__(self) -> CameraGroup:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def rig_cameras(devices: dict[str, str], names: tuple[str, ...] | None = None,
                stale_after_s: float = 0.5, height: int = HEIGHT, width: int = WIDTH) -> CameraGroup:
    """A CameraGroup of the rig's cameras (``names`` picks and orders a subset).

    Raises:
        ValueError: a name the rig does not list.
    """
    names = tuple(devices) if names is None else tuple(names)
    missing = [n for n in names if n not in devices]
    if missing:
        raise ValueError(f"cameras {missing} are not in the rig's [cameras] table "
                         f"(it has {sorted(devices)}); add them or choose others")
    cams = [make_camera(n, devices[n], seed=i) for i, n in enumerate(names)]
    return CameraGroup(cams, stale_after_s, height, width)
