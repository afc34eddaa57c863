"""Cameras: each in its own capture thread, newest frame with its timestamp.

A V4L2 camera streams 640x480 at 30-60 fps while the control loop runs at 50 Hz, so the
loop takes whatever frame is newest instead of waiting for one: the camera never slows the
loop (the original records below its control rate when the cameras lag). A camera that
stops delivering is reported as stale by ``CameraGroup.read`` instead of its last frame
being repeated forever; ``CameraGroup`` counts the frames it hands to two consecutive
reads (reused, per camera, for the episode report). ``OpenCVCamera`` asks for the rig's
``[camera_settings]`` explicitly (pixel format, rate, size, fixed focus and exposure; a
property the camera refuses is a logged note) and measures the rate it delivers when opened:
a warning below 90 % of the rate asked, a refusal with the fix below 50 %.
``SyntheticCamera`` produces moving test frames at a set rate in the same kind of thread,
for tests, benchmarks and emulated rigs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from alohakit.hardware.camera_settings import SYNTHETIC_CAMERA, CameraSettings, resolve_device

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 640, 480
#: Frames timed when a camera opens (after one warm-up frame), and the limits on their rate.
RATE_BURST_FRAMES = 10
RATE_WARN, RATE_REFUSE = 0.9, 0.5
#: V4L2's exposure modes as OpenCV's V4L2 backend passes them (V4L2_CID_EXPOSURE_AUTO,
#: https://www.kernel.org/doc/html/latest/userspace-api/media/v4l/ext-ctrls-camera.html):
#: 1 manual, 3 aperture priority (the camera's auto exposure).
V4L2_EXPOSURE_MANUAL = 1
_RATE_FIX = ("give each camera its own USB 3 port or controller (not a USB 2 port or a shared hub), "
             "ask for MJPG rather than YUYV (format in [camera_settings]), and keep the exposure "
             "below the frame period in dim light (exposure in [camera_settings])")


class CameraRateError(ConnectionError):
    """A camera delivers less than half the frame rate asked of it."""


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
        self.fps = 0.0  # the rate asked (subclasses set it)
        self.measured_fps: float | None = None  # the rate timed when opened, where it was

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


def _fourcc_text(value: float) -> str:
    code = int(value)
    return "".join(chr((code >> 8 * i) & 0xFF) for i in range(4))


def apply_settings(cap, settings: CameraSettings, name: str) -> list[str]:
    """Ask an open capture for the rig's settings, the pixel format first (OpenCV's V4L2
    backend changes the format before size and rate). Returns a note per property the camera
    or the backend refused, each also logged: a camera without autofocus has nothing to fix.

    Properties: https://docs.opencv.org/4.x/d4/d15/group__videoio__flags__base.html
    (CAP_PROP_FOURCC, CAP_PROP_FRAME_WIDTH/HEIGHT, CAP_PROP_FPS, CAP_PROP_BUFFERSIZE,
    CAP_PROP_AUTOFOCUS, CAP_PROP_FOCUS, CAP_PROP_AUTO_EXPOSURE, CAP_PROP_EXPOSURE).
    """
    exposure = settings.exposure
    if exposure is None:  # fix it where the camera's auto exposure has it now
        exposure = cap.get(cv2.CAP_PROP_EXPOSURE)
    wanted = [
        (f"format {settings.format}", cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*settings.format)),
        (f"width {settings.width}", cv2.CAP_PROP_FRAME_WIDTH, settings.width),
        (f"height {settings.height}", cv2.CAP_PROP_FRAME_HEIGHT, settings.height),
        (f"fps {settings.fps:g}", cv2.CAP_PROP_FPS, settings.fps),
        ("buffer size 1", cv2.CAP_PROP_BUFFERSIZE, 1),  # newest frame, not a queue of old ones
        ("autofocus off", cv2.CAP_PROP_AUTOFOCUS, 0),
        *([(f"focus {settings.focus}", cv2.CAP_PROP_FOCUS, settings.focus)] if settings.focus is not None else []),
        ("manual exposure", cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_EXPOSURE_MANUAL),
        *([(f"exposure {exposure:g}", cv2.CAP_PROP_EXPOSURE, exposure)] if exposure and exposure > 0 else []),
    ]
    notes = [f"{label} refused" for label, prop, value in wanted if not cap.set(prop, value)]
    got = _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
    if got.strip("\0") and got != settings.format:
        notes.append(f"format {settings.format} asked, {got} given")
    for note in notes:
        log.info("camera %s: %s (a property the camera does not offer is left as it is)", name, note)
    return notes


class OpenCVCamera(_CaptureThread):
    """A V4L2 camera through OpenCV, converted to RGB, asked for the rig's settings and
    timed when opened.

    Args:
        name: camera name (cam_high, cam_low, cam_left_wrist, cam_right_wrist).
        device: the rig's entry: a device path (/dev/video0, a udev link such as /dev/CAM_HIGH,
            a /dev/v4l/by-id path) or ``serial:XXXX`` (camera_settings.resolve_device).
        settings: format, rate, size, focus and exposure to ask for.
        by_id_root: where ``serial:`` entries are looked up (tests), default /dev/v4l/by-id.
        capture: makes the capture object from the device path (tests pass a fake).
        rate_frames: frames timed at open (0: not timed).
        clock: the timer of that measurement (tests pass one their fake capture advances).
    """

    def __init__(self, name: str, device: str, settings: CameraSettings | None = None,
                 by_id_root: str | Path | None = None, capture: Callable | None = None,
                 rate_frames: int = RATE_BURST_FRAMES, clock: Callable[[], float] = time.perf_counter):
        super().__init__(name)
        self.entry, self.settings = device, settings or CameraSettings()
        self.device, self.by_id_root, self.rate_frames, self._clock = device, by_id_root, rate_frames, clock
        self.fps = float(self.settings.fps)
        self._capture = capture or (lambda path: cv2.VideoCapture(path, cv2.CAP_V4L2))
        self._cap = None
        self.notes: list[str] = []

    def _open(self) -> None:
        self.device = resolve_device(self.entry, self.by_id_root)
        cap = self._capture(self.device)
        if not cap.isOpened():
            raise ConnectionError(f"camera {self.name}: cannot open {self.device}; check the "
                                  f"device path under [cameras] in the rig file and that no "
                                  f"other program holds it")
        self._cap = cap
        self.notes = apply_settings(cap, self.settings, self.name)
        if self.rate_frames:
            try:
                self._check_rate()
            except ConnectionError:
                self._close()
                raise

    def _check_rate(self) -> None:
        """Time a short burst of frames: warn below 90 % of the rate asked, refuse below 50 %."""
        self._cap.read()  # the first frame may wait for the stream to start
        start, got = self._clock(), 0
        deadline = start + max(1.0, 3 * self.rate_frames / self.fps)
        while got < self.rate_frames and self._clock() < deadline:
            got += bool(self._cap.read()[0])
        rate = got / max(self._clock() - start, 1e-9)
        self.measured_fps = rate
        said = f"camera {self.name} ({self.device}) delivers {rate:.1f} fps of the {self.fps:g} asked"
        if rate < RATE_REFUSE * self.fps:
            raise CameraRateError(f"{said}, below half: {_RATE_FIX}")
        if rate < RATE_WARN * self.fps:
            log.warning("%s (below %d %%): %s", said, round(RATE_WARN * 100), _RATE_FIX)
        else:
            log.info("%s", said)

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
        self.width, self.height, self.period, self.fps = width, height, 1.0 / fps, float(fps)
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


def make_camera(name: str, device: str, fps: float | None = None, seed: int = 0,
                settings: CameraSettings | None = None, by_id_root: str | Path | None = None) -> _CaptureThread:
    """The camera a rig's ``[cameras]`` entry names: ``synthetic``, a device path or
    ``serial:XXXX``, asked for ``settings`` (``fps``, when given, replaces their rate)."""
    settings = settings or CameraSettings()
    if fps is not None:
        settings = CameraSettings(**{**settings.__dict__, "fps": fps})
    if device == SYNTHETIC_CAMERA:
        return SyntheticCamera(name, fps=settings.fps, seed=seed)
    return OpenCVCamera(name, device, settings, by_id_root)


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
        self.reused: dict[str, int] = {}  # per camera: reads handed the previous read's frame
        self._last_index: dict[str, int] = {}
        self.reset_reuse()

    def reset_reuse(self) -> None:
        """Start counting reused frames afresh (at each episode's start)."""
        self.reused = {c.name: 0 for c in self.cameras}
        self._last_index = {}

    def reuse_line(self, steps: int, loop_hz: float) -> str:
        """The episode's frames-reused line: per camera, the steps handed the previous step's
        frame, with the share a camera at its rate must repeat at the loop's rate."""
        parts = []
        for cam in self.cameras:
            n, fps = self.reused.get(cam.name, 0), cam.measured_fps or cam.fps
            expected = max(0.0, 1.0 - fps / loop_hz) if loop_hz > 0 else 0.0
            parts.append(f"{cam.name} {n}/{steps} ({100 * n / max(steps, 1):.0f} %, "
                         f"{100 * expected:.0f} % expected at {fps:.0f} fps)")
        return "frames reused: " + ", ".join(parts)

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
            if self._last_index.get(cam.name) == frame.index:
                self.reused[cam.name] += 1
            self._last_index[cam.name] = frame.index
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
                stale_after_s: float = 0.5, height: int = HEIGHT, width: int = WIDTH,
                settings: CameraSettings | None = None, by_id_root: str | Path | None = None) -> CameraGroup:
    """A CameraGroup of the rig's cameras (``names`` picks and orders a subset), each asked
    for ``settings`` (the rig's ``camera_settings``).

    Raises:
        ValueError: a name the rig does not list.
    """
    names = tuple(devices) if names is None else tuple(names)
    missing = [n for n in names if n not in devices]
    if missing:
        raise ValueError(f"cameras {missing} are not in the rig's [cameras] table "
                         f"(it has {sorted(devices)}); add them or choose others")
    cams = [make_camera(n, devices[n], seed=i, settings=settings, by_id_root=by_id_root)
            for i, n in enumerate(names)]
    return CameraGroup(cams, stale_after_s, height, width)
