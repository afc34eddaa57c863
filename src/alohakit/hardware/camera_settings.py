"""A rig's cameras as its file names them: ``[cameras]`` entries and ``[camera_settings]``.

A camera entry is a device path (``/dev/video0``, a udev link such as ``/dev/CAM_HIGH``), a
V4L2 persistent path (``/dev/v4l/by-id/usb-<vendor>_<model>_<serial>-video-index0``, made by
udev's own 60-persistent-v4l.rules; ``-index0`` is a UVC camera's capture node), ``serial:XXXX``
(that by-id path, found by the camera's USB serial when the camera is opened) or ``synthetic``.
``[camera_settings]`` is what every camera is asked for: the pixel format (MJPG, compressed,
keeps four 640x480 streams within USB 2 bandwidth; YUYV is uncompressed), the frame rate and
size, and a fixed focus and exposure (cameras.OpenCVCamera applies them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

#: Pixel formats a rig may ask for (V4L2 fourcc codes).
FORMATS = ("MJPG", "YUYV")
SERIAL_PREFIX = "serial:"
#: Where udev keeps a link per V4L2 node named by the device's vendor, model and serial.
BY_ID_ROOT = Path("/dev/v4l/by-id")
SYNTHETIC_CAMERA = "synthetic"


@dataclass(frozen=True)
class CameraSettings:
    """What every camera of the rig is asked for (``[camera_settings]``).

    Attributes:
        format: pixel format, one of FORMATS.
        fps, width, height: frame rate and size.
        focus: fixed focus value (the camera's units); None: autofocus off, focus left where it is.
        exposure: fixed exposure (V4L2: units of 100 us, so at most 10000 / fps to keep the rate);
            None: manual exposure at the value the camera reports when opened.
    """

    format: str = "MJPG"
    fps: int = 30
    width: int = 640
    height: int = 480
    focus: int | None = None
    exposure: int | None = None


def parse_cameras(top) -> tuple[dict[str, str], dict[str, str], CameraSettings]:
    """``[cameras]``, ``[camera_serials]`` and ``[camera_settings]`` of a rig table.

    Args:
        top: the rig file's top table (rig._Fields: ``get``, ``sub``, ``error`` naming the file
            and key).

    Raises:
        RigError: through ``top.error``, naming the file and key.
    """
    cameras = top.get("cameras", dict, {})
    for cam, device in cameras.items():
        if not isinstance(device, str) or not device or device == SERIAL_PREFIX:
            raise top.error(f"cameras.{cam}", f"must be a device path, {SERIAL_PREFIX}<serial> or "
                            f"{SYNTHETIC_CAMERA!r}, got {device!r}")
    serials = top.get("camera_serials", dict, {})
    for cam, serial in serials.items():
        if cam not in cameras or not isinstance(serial, str) or not serial:
            raise top.error(f"camera_serials.{cam}", f"must be the serial (a string) of a camera under "
                            f"[cameras] ({', '.join(cameras) or 'none'}), got {serial!r}")
    settings = CameraSettings()
    if "camera_settings" in top.table:
        f = top.sub("camera_settings")
        d = settings
        settings = CameraSettings(f.get("format", str, d.format), f.get("fps", int, d.fps),
                                  f.get("width", int, d.width), f.get("height", int, d.height),
                                  f.get("focus", int, None), f.get("exposure", int, None))
        f.finish()
        if settings.format not in FORMATS:
            raise f.error("format", f"must be one of {FORMATS}, got {settings.format!r}")
        if min(settings.fps, settings.width, settings.height) <= 0:
            raise f.error("fps", "and width, height must be positive")
    return dict(cameras), dict(serials), settings


def settings_to_dict(settings: CameraSettings) -> dict:
    """The ``[camera_settings]`` table (unset focus and exposure left out)."""
    return {k: v for k, v in settings.__dict__.items() if v is not None}


def resolve_device(entry: str, by_id_root: str | Path | None = None) -> str:
    """The device path of a camera entry: ``serial:XXXX`` becomes the by-id capture node whose
    name ends in ``_XXXX-video-index0``; any other entry is returned as it is.

    Raises:
        ConnectionError: no node, or several, carry that serial (the message lists what is there).
    """
    if not entry.startswith(SERIAL_PREFIX):
        return entry
    serial = entry[len(SERIAL_PREFIX):]
    root = Path(by_id_root or BY_ID_ROOT)
    nodes = sorted(p.name for p in root.glob("*-video-index0")) if root.is_dir() else []
    found = [n for n in nodes if n.endswith(f"_{serial}-video-index0")]
    if len(found) == 1:
        return str(root / found[0])
    what = "several cameras" if found else "no camera"
    raise ConnectionError(f"{what} with serial {serial} under {root} (capture nodes there: "
                          f"{', '.join(nodes) or 'none'}); check that it is plugged in and the serial "
                          f"in [cameras] (`ls -l {root}` shows each camera's)")
