"""ACT-layout HDF5 episode files: the one module that owns the on-disk format.

Layout (tonyzhaozh/act ``record_sim_episodes.py`` writes it, ``utils.py`` reads it), which any
reader of the original ACT datasets loads:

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
on load instead (``hdf5_checks._check_values``): finite numbers, joint angles and grippers in loose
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
from alohakit.data.hdf5_checks import (  # noqa: F401 (re-exported: the module callers import)
    _H5_ERRORS,
    ACTION_KEY,
    COMPRESS_ATTR,
    COMPRESS_LEN_KEY,
    EFFORT_KEY,
    ENV_STATE_KEY,
    IMAGES_KEY,
    QPOS_KEY,
    QVEL_KEY,
    SIM_ATTR,
    VERSION_ATTR,
    EpisodeFormatError,
    _check_values,
    _decode_jpeg,
    _Layout,
)
from alohakit.robot import FPS

COMPRESSIONS = ("none", "lzf", "gzip")
#: Chosen with benchmarks/bench_compression.py (its figures are in the README, "Data"): gzip
#: at level 1 is smaller than lzf for a little more write time, reads a frame as fast, and
#: unlike lzf (an h5py extra) is built into every HDF5 library; level 4 (h5py's default)
#: doubles the write time for little less size.
DEFAULT_COMPRESSION = "gzip"
GZIP_LEVEL = 1

_FLOAT_DTYPE = np.float32  # the original ACT's datasets are h5py's default float32
#: Oldest HDF5 object formats the writer uses: 1.8's, the first with metadata checksums.
LIBVER = ("v108", "latest")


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
    def name(self) -> str:
        """The episode's key in a run's config.json: the file name."""
        return self.path.name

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
