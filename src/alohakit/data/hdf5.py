"""ACT-layout HDF5 episode files: the one module that owns the on-disk format.

Layout (REFERENCE section 2), which any reader of the original ACT datasets loads:

    attrs['sim']                      bool
    /observations/qpos                (T, 14) float32
    /observations/qvel                (T, 14) float32
    /observations/images/<cam>        (T, H, W, 3) uint8, chunks (1, H, W, 3)
    /action                           (T, 14) float32
    /observations/effort              (T, 14) float32, real robot only

Extras that old readers ignore: the other scalar attributes (``task``, ``seed``,
``max_reward``, ``success``, ``fps``, ``alohakit_version``) and
``/observations/env_state`` (T, S) float32.

Images may pass through an HDF5 filter (gzip, the default, or lzf), which every h5py
reader decodes transparently. Every dataset is chunked and carries HDF5's Fletcher-32
checksum filter (h5py docs, "Filter pipeline": ``fletcher32=True``; it is applied after
compression, so it covers the stored bytes), which the HDF5 library verifies on every read
and which readers of the original layout decode without knowing of it. The file is written
with the HDF5 1.8 object formats (``libver=("v108", "latest")``, h5py docs "Version
bounding"), whose object headers and superblock carry checksums of their own (HDF5 File
Format Specification, version 2 object headers), so the attributes are covered too. Files
without checksums (the original ACT's, older alohakit recordings) get plausibility checks
on load instead (``_check_values``): finite numbers, joint angles and grippers in loose
bands. The reader also loads the act-plus-plus compressed layout:
``attrs['compress'] = True``, each image dataset (T, padded_len) uint8 holding one JPEG per
frame zero-padded to the longest, and ``/compress_len`` (n_cams, T).

The reader never loads more than it is asked for: ``EpisodeFile.image(cam, t)`` reads (and
for the compressed layout decodes) one frame. It opens the file on first use and reopens it
in a forked or spawned child, so one ``EpisodeFile`` can be handed to DataLoader workers.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from alohakit import __version__
from alohakit.data.episode import Episode
from alohakit.robot import FPS, GRIPPER_INDICES, STATE_DIM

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

COMPRESSIONS = ("none", "lzf", "gzip")
#: Chosen with benchmarks/bench_compression.py (README, "Recording"): on a 400-step 480x640
#: episode, gzip at level 1 writes ~10 MB instead of 369 MB, 1.6x smaller than lzf for about
#: 1.25x its write time, reads a random frame as fast or faster, and unlike lzf (an h5py
#: extra) is built into every HDF5 library. Level 4 (h5py's default) took twice as long to
#: write for 20 % less size.
DEFAULT_COMPRESSION = "gzip"
GZIP_LEVEL = 1

_FLOAT_DTYPE = np.float32  # the original ACT's datasets are h5py's default float32
#: Oldest HDF5 object formats the writer uses: 1.8's, the first with metadata checksums.
LIBVER = ("v108", "latest")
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


def write_episode(path: str | os.PathLike, episode: Episode, compression: str = DEFAULT_COMPRESSION) -> None:
    """Write ``episode`` to ``path`` in the ACT layout, atomically.

    The data goes to a temporary ``*.tmp`` file in the same folder, which is renamed over
    ``path`` only once complete, so a reader (or a crash) never sees a partial episode.

    Args:
        path: destination, conventionally ``episode_<i>.hdf5``.
        episode: the episode; float arrays are stored as float32.
        compression: HDF5 filter for the images: "none", "lzf" or "gzip" (deflate level 1).

    Raises:
        ValueError: unknown compression or an attribute that HDF5 cannot store as a scalar.
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    path = Path(path)
    attrs = {"fps": FPS, **episode.attrs, VERSION_ATTR: __version__}
    for key, value in attrs.items():
        if key in (SIM_ATTR, COMPRESS_ATTR) or not isinstance(value, (bool, int, float, str, np.generic)):
            raise ValueError(
                f"episode attribute {key!r}={value!r} cannot be written to {path}: attributes "
                f"must be scalars (bool, int, float, str) and not named {SIM_ATTR!r} or {COMPRESS_ATTR!r}"
            )
    # A unique hidden name next to the target (os.replace must not cross file systems);
    # not mkstemp, whose 0600 mode would stay on the renamed file.
    tmp_name = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with h5py.File(tmp_name, "w", libver=LIBVER) as f:
            # Attributes in a fixed order so that equal episodes give byte-identical files.
            f.attrs[SIM_ATTR] = bool(episode.sim)
            for key in sorted(attrs):
                f.attrs[key] = attrs[key]
            _write_array(f, QPOS_KEY, episode.qpos)
            _write_array(f, QVEL_KEY, episode.qvel)
            if episode.effort is not None:
                _write_array(f, EFFORT_KEY, episode.effort)
            if episode.env_state is not None:
                _write_array(f, ENV_STATE_KEY, episode.env_state)
            images = f.create_group(IMAGES_KEY)
            for cam in sorted(episode.images):
                frames = episode.images[cam]  # (T, H, W, 3) uint8
                images.create_dataset(
                    cam,
                    data=frames,
                    chunks=(1, *frames.shape[1:]),  # one frame per chunk: random access
                    fletcher32=True,
                    compression=None if compression == "none" else compression,
                    compression_opts=GZIP_LEVEL if compression == "gzip" else None,
                )
            _write_array(f, ACTION_KEY, episode.action)
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def _write_array(f: h5py.File, key: str, array: np.ndarray) -> None:
    data = np.asarray(array, dtype=_FLOAT_DTYPE)
    # Fletcher-32 needs a chunked dataset; one chunk holds the whole (small) array.
    chunked = data.size > 0  # HDF5 has no chunks for an empty dataset
    f.create_dataset(key, data=data, chunks=data.shape if chunked else None, fletcher32=chunked)


def read_episode(path: str | os.PathLike) -> Episode:
    """Read a whole episode file (original or compressed layout) into an ``Episode``."""
    with EpisodeFile(path) as ef:
        return ef.to_episode()


class EpisodeFile:
    """Lazy reader of one ACT-family episode file (original or act-plus-plus compressed).

    The file is opened and its layout checked on first use; the small arrays (qpos, qvel,
    action, effort, env_state) are read once and cached; images are read one frame at a
    time. Pickling keeps only the path, and a child process reopens the file itself
    rather than using a handle inherited through fork.

    Usable as a context manager (closes the file at exit) or without one.

    Raises:
        EpisodeFormatError: on first use, if the file is missing, truncated or corrupt, or
            its layout is wrong (the message names the file and the key).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._pid: int | None = None
        self._layout: _Layout | None = None
        self._cache: dict[str, np.ndarray | None] = {}

    # -- opening, closing, pickling -------------------------------------------------------

    def _h5(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            # A handle inherited through fork must not be used (nor closed) in the child:
            # drop the reference to it without touching it and open our own.
            self._file = None
            try:
                self._file = h5py.File(self.path, "r")
            except FileNotFoundError as e:
                raise EpisodeFormatError(f"{self.path}: no such episode file") from e
            except _H5_ERRORS as e:
                raise EpisodeFormatError(
                    f"{self.path}: cannot open as HDF5 (truncated or corrupt file?): {e}"
                ) from e
            self._pid = os.getpid()
            if self._layout is None:
                try:
                    self._layout = _Layout.check(self._file, self.path)
                except EpisodeFormatError:
                    self.close()
                    raise
        return self._file

    @property
    def _checked(self) -> _Layout:
        self._h5()  # sets self._layout on first open
        return self._layout

    def close(self) -> None:
        """Close the HDF5 handle (the object stays usable: the next access reopens)."""
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None

    def __enter__(self) -> EpisodeFile:
        self._h5()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "layout": self._layout, "cache": self._cache}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.path = state["path"]
        self._file = None
        self._pid = None
        self._layout = state["layout"]
        self._cache = state["cache"]

    def __repr__(self) -> str:
        return f"EpisodeFile({str(self.path)!r})"

    # -- metadata and small arrays --------------------------------------------------------

    @property
    def length(self) -> int:
        """T, the number of steps."""
        return self._checked.length

    @property
    def cameras(self) -> tuple[str, ...]:
        """Camera names, in the file's (alphabetical) order."""
        return tuple(self._checked.cameras)

    @property
    def compressed(self) -> bool:
        """True for the act-plus-plus JPEG layout."""
        return self._checked.compressed

    @property
    def attrs(self) -> dict[str, Any]:
        """All file attributes as plain Python scalars (``sim`` and the extras)."""
        return dict(self._checked.attrs)

    @property
    def sim(self) -> bool:
        return bool(self._checked.attrs[SIM_ATTR])

    @property
    def qpos(self) -> np.ndarray:
        """(T, 14) joint positions."""
        return self._array(QPOS_KEY)

    @property
    def qvel(self) -> np.ndarray:
        """(T, 14) joint velocities."""
        return self._array(QVEL_KEY)

    @property
    def action(self) -> np.ndarray:
        """(T, 14) commanded joint targets."""
        return self._array(ACTION_KEY)

    @property
    def effort(self) -> np.ndarray | None:
        """(T, 14) motor currents, or None (sim files have none)."""
        return self._array(EFFORT_KEY) if EFFORT_KEY in self._checked.optional else None

    @property
    def env_state(self) -> np.ndarray | None:
        """(T, S) object poses per step, or None (files not written by alohakit)."""
        return self._array(ENV_STATE_KEY) if ENV_STATE_KEY in self._checked.optional else None

    @property
    def checksummed(self) -> bool:
        """True if every dataset carries a Fletcher-32 checksum (files alohakit writes)."""
        return self._checked.checksummed

    def _array(self, key: str) -> np.ndarray:
        if key not in self._cache:
            array = self._read(key, ())
            if not self._checked.checksummed:
                _check_values(array, key, self.path)
            self._cache[key] = array
        return self._cache[key]

    def _read(self, key: str, selection) -> np.ndarray:
        try:
            return self._h5()[key][selection]
        except EpisodeFormatError:
            raise
        except _H5_ERRORS as e:
            # A damaged chunk, a short read or a Fletcher-32 mismatch ("Data error (checksum
            # failed)" in HDF5's H5Zfletcher32.c) all surface here.
            raise EpisodeFormatError(f"{self.path}: cannot read {key!r} (truncated or corrupt file?): {e}") from e

    # -- images ---------------------------------------------------------------------------

    def image(self, cam: str, t: int) -> np.ndarray:
        """Frame ``t`` of camera ``cam`` as (H, W, 3) uint8 RGB, reading only that frame.

        Raises:
            ValueError: unknown camera. IndexError: t outside [0, T).
            EpisodeFormatError: the frame cannot be read or decoded.
        """
        layout = self._checked
        if cam not in layout.cameras:
            raise ValueError(f"{self.path}: no camera {cam!r}; the file has {layout.cameras}")
        if not -layout.length <= t < layout.length:
            raise IndexError(f"{self.path}: step {t} out of range for an episode of {layout.length} steps")
        t = int(t) % layout.length
        key = f"{IMAGES_KEY}/{cam}"
        data = self._read(key, t)
        if layout.cameras[cam] == "jpeg":
            return _decode_jpeg(data, self.path, key, t)
        return data

    def images(self, cam: str) -> np.ndarray:
        """All frames of one camera, (T, H, W, 3) uint8."""
        layout = self._checked
        if cam not in layout.cameras:
            raise ValueError(f"{self.path}: no camera {cam!r}; the file has {layout.cameras}")
        key = f"{IMAGES_KEY}/{cam}"
        if layout.cameras[cam] == "raw":
            return self._read(key, ())
        frames = [self.image(cam, t) for t in range(layout.length)]
        shapes = {f.shape for f in frames}
        if len(shapes) != 1:
            raise EpisodeFormatError(f"{self.path}: frames of {key!r} decode to different shapes {sorted(shapes)}")
        return np.stack(frames)

    def to_episode(self, cameras: tuple[str, ...] | list[str] | None = None) -> Episode:
        """The whole episode in memory; ``cameras`` selects a subset (default all)."""
        cams = self.cameras if cameras is None else tuple(cameras)
        extras = {k: v for k, v in self.attrs.items() if k not in (SIM_ATTR, COMPRESS_ATTR)}
        return Episode(
            qpos=self.qpos,
            qvel=self.qvel,
            action=self.action,
            images={cam: self.images(cam) for cam in cams},
            effort=self.effort,
            env_state=self.env_state,
            sim=self.sim,
            attrs=extras,
        )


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
