"""record-sim: scripted demonstrations into a folder of ACT-format episodes.

Attempt ``i`` of a folder uses seed ``seed + i``, so a folder's content depends only on its
settings, never on the number of workers or on how often it was interrupted. Kept
episodes are numbered consecutively (``episode_0.hdf5``, ...) in seed order.
``manifest.json`` lists every attempt (seed, success, stage reached, file) and is rewritten
atomically after each one; it is what a rerun resumes from.

Crash safety (issue 2, part 5): a worker writes its episode to ``seed_<s>.hdf5.tmp``
(itself written atomically), the main process renames it to ``episode_<i>.hdf5`` and only
then records it in the manifest. An interruption therefore loses at most the attempts in
flight; their ``*.tmp`` files are removed on exit and on the next start. Should the process
die between the rename and the manifest update, the next run redoes that seed, which
rewrites the same file.
"""

from __future__ import annotations

import functools
import json
import logging
import multiprocessing
import os
import platform
import signal
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

from alohakit import __version__
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION, write_episode

logger = logging.getLogger(__name__)

TASKS = ("transfer_cube", "insertion")
RENDER_MODES = ("fast", "stock")
MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1

#: produce(seed) -> (episode, info with "success" and "max_reward").
Producer = Callable[[int], tuple[Episode, dict[str, Any]]]


@dataclass(frozen=True)
class RecordConfig:
    """What a recorded folder contains; every field but ``episodes`` and ``max_attempts``
    must match when a rerun resumes a folder.

    Attributes:
        task: "transfer_cube" or "insertion".
        episodes: number of episodes the folder should hold when done.
        cameras: cameras rendered and stored each step.
        height: image height in pixels.
        width: image width in pixels.
        render: "fast" (no shadows, reflections or multisampling) or "stock".
        seed: seed of the folder's first attempt; attempt i uses seed + i.
        keep_failed: keep episodes that did not reach the final stage.
        compression: HDF5 filter for the images ("none", "lzf", "gzip").
        episode_len: steps per episode (400 in the paper's sim datasets).
        max_attempts: give up after this many attempts in one run (None: 4 per episode
            still needed, plus 10), so a broken setup cannot loop forever.
    """

    task: str
    episodes: int
    cameras: tuple[str, ...] = ("top",)
    height: int = 480
    width: int = 640
    render: str = "fast"
    seed: int = 0
    keep_failed: bool = False
    compression: str = DEFAULT_COMPRESSION
    episode_len: int = 400
    max_attempts: int | None = None

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"RecordConfig.task must be one of {TASKS}, got {self.task!r}")
        if self.render not in RENDER_MODES:
            raise ValueError(f"RecordConfig.render must be one of {RENDER_MODES}, got {self.render!r}")
        if self.compression not in COMPRESSIONS:
            raise ValueError(f"RecordConfig.compression must be one of {COMPRESSIONS}, got {self.compression!r}")
        for name in ("episodes", "height", "width", "episode_len"):
            if getattr(self, name) < 1:
                raise ValueError(f"RecordConfig.{name} must be at least 1, got {getattr(self, name)}")
        if self.max_attempts is not None and self.max_attempts < 1:
            raise ValueError(f"RecordConfig.max_attempts must be at least 1 or None, got {self.max_attempts}")
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"RecordConfig.cameras must be distinct names, at least one, got {self.cameras}")
        object.__setattr__(self, "cameras", tuple(self.cameras))

    def settings(self) -> dict[str, Any]:
        """The fields that define a folder's content (as stored in the manifest)."""
        s = asdict(self)
        del s["episodes"], s["max_attempts"]
        s["cameras"] = list(self.cameras)
        return s


def scripted_producer(
    seed: int, *, task: str, cameras: tuple[str, ...], height: int, width: int, render: str, episode_len: int
) -> tuple[Episode, dict[str, Any]]:
    """The paper's pipeline: mocap rollout of the scripted policy, then the joint-space
    replay of its trajectory, which is what gets recorded (REFERENCE section 1)."""
    from alohakit.scripted import scripted_episode  # imports MuJoCo: only in the workers

    return scripted_episode(task, seed, cameras=cameras, height=height, width=width, render=render, episode_len=episode_len)


def default_producer(config: RecordConfig) -> Producer:
    """``scripted_producer`` bound to ``config`` (picklable, for spawned workers)."""
    return functools.partial(
        scripted_producer,
        task=config.task,
        cameras=config.cameras,
        height=config.height,
        width=config.width,
        render=config.render,
        episode_len=config.episode_len,
    )


@dataclass(frozen=True)
class _Attempt:
    seed: int
    success: bool
    max_reward: int
    tmp_path: str | None  # the written episode, None if it was not kept


def _attempt(produce: Producer, seed: int, out_dir: str, task: str, keep_failed: bool, compression: str) -> _Attempt:
    """One seed, in a worker: produce the episode and, if it is kept, write it to a temp file."""
    episode, info = produce(seed)
    success, max_reward = bool(info["success"]), int(info["max_reward"])
    if not (success or keep_failed):
        return _Attempt(seed, success, max_reward, None)
    episode.attrs.update(task=task, seed=seed, max_reward=max_reward, success=success)
    tmp = os.path.join(out_dir, f"seed_{seed}.hdf5.tmp")
    write_episode(tmp, episode, compression=compression)
    return _Attempt(seed, success, max_reward, tmp)


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; the main process alone handles it (by
    # terminating the pool), so workers do not each print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def record(
    out_dir: str | os.PathLike,
    config: RecordConfig,
    workers: int | None = None,
    produce: Producer | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Record (or resume recording) ``config.episodes`` episodes into ``out_dir``.

    Args:
        out_dir: the dataset folder; created if needed, resumed if it holds a manifest.
        config: what to record.
        workers: worker processes (default: all CPU cores); 1 runs in this process. The
            files do not depend on it.
        produce: ``produce(seed) -> (Episode, info)``; default the scripted pipeline.
        progress: show a tqdm bar with episodes kept and the success count.

    Returns:
        The manifest (as written to ``out_dir/manifest.json``).

    Raises:
        ValueError: ``out_dir`` holds a different recording, or episodes without a manifest.
        RuntimeError: ``max_attempts`` reached before enough episodes succeeded.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    produce = default_producer(config) if produce is None else produce
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    manifest = _open_manifest(out, config)
    _remove_temp_files(out)
    kept = manifest["kept"]
    needed = config.episodes - kept
    if needed <= 0:
        return manifest
    first_seed = config.seed + manifest["attempts"]
    max_attempts = 4 * needed + 10 if config.max_attempts is None else config.max_attempts
    seeds = iter(range(first_seed, first_seed + max_attempts))
    args = (str(out), config.task, config.keep_failed, config.compression)

    pool = None
    if workers > 1:
        # spawn: a forked child would inherit the parent's state, and an OpenGL context
        # does not survive fork.
        pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init)
    bar = tqdm(total=config.episodes, initial=kept, unit="episode", desc=f"record {config.task}", disable=not progress)
    try:
        bar.set_postfix(successes=f"{manifest['successes']}/{manifest['attempts']}")
        pending: deque = deque()
        while kept < config.episodes:
            # Keep every worker busy (a queue of up to two attempts each, fewer near the
            # end, where attempts past the last needed are wasted); results are consumed
            # strictly in seed order, so the files are those of a serial run.
            window = min(2 * workers, max(workers, config.episodes - kept))
            while pool is not None and len(pending) < window and (seed := next(seeds, None)) is not None:
                pending.append(pool.apply_async(_attempt, (produce, seed, *args)))
            if pool is not None:
                if not pending:
                    break
                result = pending.popleft().get()
            else:
                seed = next(seeds, None)
                if seed is None:
                    break
                result = _attempt(produce, seed, *args)
            if result.tmp_path is not None:
                name = f"episode_{kept}.hdf5"
                os.replace(result.tmp_path, out / name)
                kept += 1
            else:
                name = None
            _add_attempt(manifest, result, name)
            _write_manifest(out, manifest)
            bar.set_postfix(successes=f"{manifest['successes']}/{manifest['attempts']}")
            bar.update(kept - bar.n)
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()  # attempts past the last one needed, or in flight at Ctrl-C
            pool.join()
        _remove_temp_files(out)
    if kept < config.episodes:
        raise RuntimeError(
            f"{out}: only {kept} of {config.episodes} episodes after {max_attempts} attempts in this run "
            f"({manifest['successes']} successes in {manifest['attempts']} attempts so far). The scripted policy "
            "is failing on this setup: check the sim, or rerun with --max-attempts or --keep-failed "
            "(the folder resumes where it stopped)"
        )
    return manifest


# -- manifest -----------------------------------------------------------------------------


def _versions() -> dict[str, str]:
    versions = {"alohakit": __version__, "python": platform.python_version()}
    for package in ("mujoco", "numpy", "h5py"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


def _new_manifest(config: RecordConfig) -> dict[str, Any]:
    return {
        "format": MANIFEST_FORMAT,
        **config.settings(),
        "versions": _versions(),
        "attempts": 0,
        "successes": 0,
        "kept": 0,
        "seeds": [],  # one entry per attempt, in seed order
    }


def _add_attempt(manifest: dict[str, Any], result: _Attempt, file: str | None) -> None:
    manifest["seeds"].append(
        {"seed": result.seed, "success": result.success, "max_reward": result.max_reward, "file": file}
    )
    manifest["attempts"] += 1
    manifest["successes"] += int(result.success)
    manifest["kept"] += int(file is not None)


def _write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    tmp = out / f"{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, out / MANIFEST)


def read_manifest(out_dir: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a recorded folder."""
    return json.loads((Path(out_dir) / MANIFEST).read_text())


def _open_manifest(out: Path, config: RecordConfig) -> dict[str, Any]:
    path = out / MANIFEST
    if not path.exists():
        if any(out.glob("episode_*.hdf5")):
            raise ValueError(
                f"{out} holds episode files but no {MANIFEST}, so it was not made by record-sim and cannot "
                "be resumed; record into an empty or new folder"
            )
        # Written after the first attempt, so that settings the sim rejects (an unknown
        # camera, say) do not pin the folder to them.
        return _new_manifest(config)
    manifest = read_manifest(out)
    if manifest.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{path}: manifest format {manifest.get('format')!r} is not {MANIFEST_FORMAT}")
    wanted = config.settings()
    differ = [f"{k}: folder has {manifest.get(k)!r}, asked for {v!r}" for k, v in wanted.items() if manifest.get(k) != v]
    if differ:
        raise ValueError(
            f"{out} holds a different recording ({'; '.join(differ)}). Rerun with the folder's settings to "
            "resume it, or record into a new folder"
        )
    for entry in manifest["seeds"]:
        if entry["file"] is not None and not (out / entry["file"]).exists():
            raise ValueError(
                f"{out}: {MANIFEST} lists {entry['file']} (seed {entry['seed']}) but the file is missing; "
                "restore it or record into a new folder"
            )
    if manifest["versions"] != _versions():
        logger.warning(
            "%s was recorded with %s; now running %s: new episodes may differ from a fresh recording",
            out, manifest["versions"], _versions(),
        )
    return manifest


def _remove_temp_files(out: Path) -> None:
    for tmp in out.glob("*.tmp"):  # includes the hidden ones write_episode makes
        tmp.unlink(missing_ok=True)
