"""Checks of ACT-layout HDF5 episode files: the layout (datasets, shapes, dtypes, lengths),
plausibility of the values in files without checksums, and the mapping of h5py's errors to
``EpisodeFormatError`` (one clear message that names the file and the key).

``alohakit.data.hdf5`` (the writer and the lazy reader) is the module to import; it
re-exports what callers use from here. Key names and attributes live here because both the
checks and the writer name them.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from alohakit.robot import GRIPPER_INDICES, STATE_DIM

SIM_ATTR = "sim"
COMPRESS_ATTR = "compress"
VERSION_ATTR = "alohakit_version"
QPOS_KEY = "/observations/qpos"
QVEL_KEY = "/observations/qvel"
EFFORT_KEY = "/observations/effort"
ENV_STATE_KEY = "/observations/env_state"
IMAGES_KEY = "/observations/images"
ACTION_KEY = "/action"
COMPRESS_LEN_KEY = "/compress_len"

#: What h5py and the HDF5 library raise on a damaged file: OSError for a failed read or a
#: checksum mismatch, RuntimeError for broken metadata ("actual len exceeds EOA"), KeyError,
#: ValueError and TypeError for undecodable object headers or attributes.
_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError, UnicodeDecodeError)

#: Loose plausibility bands for files without checksums: a damaged float is often NaN, inf or
#: astronomically large. Joint angles of the ViperX arms stay well within a few turns; the
#: gripper entries are normalized (0 closed, 1 open); velocities and object poses are bounded
#: by far more than any recording reaches.
MAX_ABS_ANGLE = 4 * np.pi
GRIPPER_BAND = (-1.0, 2.0)
MAX_ABS_VELOCITY = 1e3
MAX_ABS_OTHER = 1e6


class EpisodeFormatError(ValueError):
    """An episode file that is missing a dataset, has a wrong shape or dtype, is truncated
    or corrupt, or whose arrays disagree in length. The message names the file and key."""




def _decode_jpeg(buffer: np.ndarray, path: Path, key: str, t: int) -> np.ndarray:
    import cv2  # only the compressed layout needs OpenCV

    # act-plus-plus passes its RGB arrays straight to cv2.imencode and reads them back with
    # cv2.imdecode, so the decoded array is already in the order that was recorded (RGB);
    # swapping channels here would turn its red into blue. Trailing zero padding is
    # ignored by the decoder.
    image = cv2.imdecode(np.ascontiguousarray(buffer, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.ndim != 3 or image.shape[2] != 3:
        raise EpisodeFormatError(f"{path}: frame {t} of {key!r} is not a decodable JPEG")
    return image


class _Layout:
    """The checked structure of one file: length, cameras and their storage, attrs."""

    def __init__(self, length: int, cameras: dict[str, str], compressed: bool, attrs: dict, optional: set[str],
                 checksummed: bool = False):
        self.length = length
        self.cameras = cameras  # name -> "raw" (T, H, W, 3) or "jpeg" (T, padded_len)
        self.compressed = compressed
        self.attrs = attrs
        self.optional = optional  # optional datasets present
        self.checksummed = checksummed  # every dataset has the Fletcher-32 filter

    def __setstate__(self, state: dict) -> None:  # layouts pickled before ``checksummed``
        self.__dict__.update({"checksummed": False, **state})

    @classmethod
    def check(cls, f: h5py.File, path: Path) -> _Layout:
        try:
            layout = cls._check(f, path)
            layout.checksummed = all(ds.fletcher32 for ds in _datasets(f))
            return layout
        except EpisodeFormatError:
            raise
        except _H5_ERRORS as e:
            raise EpisodeFormatError(f"{path}: cannot read the file's structure (corrupt file?): {e}") from e

    @classmethod
    def _check(cls, f: h5py.File, path: Path) -> _Layout:
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
        if SIM_ATTR not in attrs:
            raise EpisodeFormatError(f"{path}: missing attribute attrs[{SIM_ATTR!r}] (not an ACT episode file?)")
        compressed = bool(attrs.get(COMPRESS_ATTR, False))

        qpos = _dataset(f, QPOS_KEY, path)
        _check_state(qpos, QPOS_KEY, path)
        length = qpos.shape[0]
        for key in (QVEL_KEY, ACTION_KEY):
            ds = _dataset(f, key, path)
            _check_state(ds, key, path)
            _check_length(ds, key, length, path)
        optional = set()
        if EFFORT_KEY in f:
            ds = _dataset(f, EFFORT_KEY, path)
            _check_state(ds, EFFORT_KEY, path)
            _check_length(ds, EFFORT_KEY, length, path)
            optional.add(EFFORT_KEY)
        if ENV_STATE_KEY in f:
            ds = _dataset(f, ENV_STATE_KEY, path)
            if ds.ndim != 2 or ds.dtype.kind != "f":
                raise EpisodeFormatError(f"{path}: {ENV_STATE_KEY!r} must be (T, S) float, got {ds.shape} {ds.dtype}")
            _check_length(ds, ENV_STATE_KEY, length, path)
            optional.add(ENV_STATE_KEY)

        cameras: dict[str, str] = {}
        if IMAGES_KEY in f:
            for cam, ds in f[IMAGES_KEY].items():
                key = f"{IMAGES_KEY}/{cam}"
                if not isinstance(ds, h5py.Dataset) or ds.dtype != np.uint8:
                    raise EpisodeFormatError(f"{path}: {key!r} must be a uint8 dataset, got {_describe(ds)}")
                if ds.ndim == 4 and ds.shape[3] == 3:
                    cameras[cam] = "raw"  # (T, H, W, 3)
                elif compressed and ds.ndim == 2:
                    cameras[cam] = "jpeg"  # (T, padded_len)
                else:
                    expected = "(T, padded_len) JPEG bytes or (T, H, W, 3)" if compressed else "(T, H, W, 3)"
                    raise EpisodeFormatError(f"{path}: {key!r} must be {expected} uint8, got shape {ds.shape}")
                _check_length(ds, key, length, path)
        n_jpeg = sum(kind == "jpeg" for kind in cameras.values())
        if n_jpeg:
            ds = _dataset(f, COMPRESS_LEN_KEY, path)
            if ds.shape != (n_jpeg, length):
                raise EpisodeFormatError(
                    f"{path}: {COMPRESS_LEN_KEY!r} must be (n_cams, T) = ({n_jpeg}, {length}), got {ds.shape}"
                )
        return cls(length, cameras, compressed, attrs, optional)


def _datasets(f: h5py.File) -> list[h5py.Dataset]:
    found: list[h5py.Dataset] = []
    f.visititems(lambda _, obj: found.append(obj) if isinstance(obj, h5py.Dataset) else None)
    return found


def _check_values(array: np.ndarray, key: str, path: Path) -> None:
    """Plausibility of a float array from a file without checksums; names the first bad step."""
    bad = ~np.isfinite(array)
    what = "not a finite number"
    if not bad.any():
        if key in (QPOS_KEY, ACTION_KEY):
            limits = np.full(array.shape[1], MAX_ABS_ANGLE)
            joints = np.ones(array.shape[1], bool)
            joints[list(GRIPPER_INDICES)] = False
            low, high = GRIPPER_BAND
            grip = array[:, list(GRIPPER_INDICES)]
            bad = np.zeros(array.shape, bool)
            bad[:, joints] = np.abs(array[:, joints]) > limits[joints]
            bad[:, list(GRIPPER_INDICES)] = (grip < low) | (grip > high)
            what = f"outside the plausible range (|joint| <= {MAX_ABS_ANGLE:.4g} rad, gripper in {GRIPPER_BAND})"
        else:
            limit = MAX_ABS_VELOCITY if key == QVEL_KEY else MAX_ABS_OTHER
            bad = np.abs(array) > limit
            what = f"outside the plausible range |x| <= {limit:g}"
    if bad.any():
        step, dim = (int(i[0]) for i in np.nonzero(bad))
        raise EpisodeFormatError(
            f"{path}: {key!r}[{step}, {dim}] = {array[step, dim]!r} is {what}; the file has no checksums, "
            "so this is the first sign of damage (or of a recording fault)"
        )


def _dataset(f: h5py.File, key: str, path: Path) -> h5py.Dataset:
    if key not in f:
        raise EpisodeFormatError(f"{path}: missing dataset {key!r}")
    ds = f[key]
    if not isinstance(ds, h5py.Dataset):
        raise EpisodeFormatError(f"{path}: {key!r} must be a dataset, got {_describe(ds)}")
    return ds


def _check_state(ds: h5py.Dataset, key: str, path: Path) -> None:
    if ds.ndim != 2 or ds.shape[1] != STATE_DIM or ds.dtype.kind != "f":
        raise EpisodeFormatError(f"{path}: {key!r} must be (T, {STATE_DIM}) float, got {ds.shape} {ds.dtype}")


def _check_length(ds: h5py.Dataset, key: str, length: int, path: Path) -> None:
    if ds.shape[0] != length:
        raise EpisodeFormatError(
            f"{path}: {key!r} has {ds.shape[0]} steps but {QPOS_KEY!r} has {length}; the arrays of an "
            "episode must have the same length"
        )


def _describe(obj) -> str:
    if isinstance(obj, h5py.Dataset):
        return f"dataset {obj.shape} {obj.dtype}"
    return type(obj).__name__
