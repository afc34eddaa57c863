"""record-sim: scripted demonstrations into a folder of ACT-format episodes.

Attempt ``i`` of a folder uses seed ``seed + i``, so a folder's content depends only on its
settings, never on the number of workers or on how often it was interrupted. Kept
episodes are numbered consecutively (``episode_0.hdf5``, ...) in seed order.
``manifest.json`` lists every attempt (seed, success, stage reached, file) and is rewritten
atomically after each one; it is what a rerun resumes from.

Crash safety: a worker writes its episode to ``seed_<s>.hdf5.tmp`` (itself written
atomically), the main process renames it to ``episode_<i>.hdf5`` and only then records it
in the manifest, with Ctrl-C and SIGTERM held back between the two. An interruption
therefore loses at most the attempts in flight; their ``*.tmp`` files are removed on exit
and on the next start. Should the process die between the rename and the manifest update
(SIGKILL), the next run redoes that seed, which rewrites the same file.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import multiprocessing
import os
import platform
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

from alohakit import __version__
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION, write_episode
from alohakit.data.recorded import MANIFEST, recording_attrs
from alohakit.sim.human_operator import OPERATORS, pushing_tasks
from alohakit.sim.spec import FieldError, SimSpec

logger = logging.getLogger(__name__)

MANIFEST_FORMAT = 1

#: produce(seed) -> (episode, info with "success" and "max_reward").
Producer = Callable[[int], tuple[Episode, dict[str, Any]]]


@dataclass(frozen=True)
class RecordConfig:
    """What a recorded folder contains; every field but ``episodes`` and ``max_attempts``
    must match when a rerun resumes a folder.

    Attributes:
        sim: the task, cameras (at least one), image size, render mode and episode length.
        episodes: number of episodes the folder should hold when done.
        seed: seed of the folder's first attempt; attempt i uses seed + i.
        keep_failed: keep episodes that did not reach the final stage.
        compression: HDF5 filter for the images ("none", "lzf", "gzip").
        max_attempts: give up after this many attempts in one run (None: 4 per episode
            still needed, plus 10), so a broken setup cannot loop forever.
        operator: "scripted" (the paper's scripted policy), "scripted-push" (the same,
            the hands pressed together after the insertion; insertion only) or "human" (the
            stochastic operator model, ``alohakit.sim.human_operator``, drawn per seed).

    Raises:
        FieldError: (a ValueError) naming the field, which record-sim's options share.
    """

    sim: SimSpec
    episodes: int
    seed: int = 0
    keep_failed: bool = False
    compression: str = DEFAULT_COMPRESSION
    max_attempts: int | None = None
    operator: str = "scripted"

    def __post_init__(self) -> None:
        if self.operator not in OPERATORS:
            raise FieldError("operator", f"must be one of {', '.join(OPERATORS)}, got {self.operator!r}")
        if not isinstance(self.sim, SimSpec):
            raise FieldError("sim", f"must be a SimSpec, e.g. SimSpec('transfer_cube'), got {self.sim!r}")
        if self.operator == "scripted-push" and self.sim.task not in pushing_tasks():
            raise FieldError("operator", f"scripted-push changes only {', '.join(pushing_tasks())}, "
                                         f"not {self.sim.task}; use scripted")
        if not self.sim.cameras:
            raise FieldError("cameras", "must name at least one camera: an episode without images trains nothing")
        if self.compression not in COMPRESSIONS:
            raise FieldError("compression", f"must be one of {', '.join(COMPRESSIONS)}, got {self.compression!r}")
        if self.episodes < 1:
            raise FieldError("episodes", f"must be at least 1, got {self.episodes}")
        if self.max_attempts is not None and self.max_attempts < 1:
            raise FieldError("max_attempts", f"must be at least 1, got {self.max_attempts}")

    def settings(self) -> dict[str, Any]:
        """The fields that define a folder's content, as the manifest stores them (the
        keys of the first manifests, so that their folders still resume)."""
        sim = self.sim.to_dict()
        return {
            **{key: sim[key] for key in ("task", "cameras", "height", "width", "render")},
            "seed": self.seed,
            "keep_failed": self.keep_failed,
            "compression": self.compression,
            "episode_len": sim["episode_len"],
            # only when not scripted, so that the first manifests (scripted) still resume
            **({"operator": self.operator} if self.operator != "scripted" else {}),
        }


def scripted_producer(seed: int, *, spec: SimSpec, operator: str = "scripted") -> tuple[Episode, dict[str, Any]]:
    """The paper's pipeline (Section 5): mocap rollout of the scripted policy (or of the
    human operator model), then the joint-space replay of its trajectory, which is what
    gets recorded (as tonyzhaozh/act ``record_sim_episodes.py`` does)."""
    from alohakit.scripted import scripted_episode  # imports MuJoCo: only in the workers

    if operator == "scripted":
        return scripted_episode(spec, seed)
    return scripted_episode(spec, seed, operator)


def default_producer(spec: SimSpec, operator: str = "scripted") -> Producer:
    """``scripted_producer`` bound to ``spec`` (picklable, for spawned workers)."""
    return functools.partial(scripted_producer, spec=spec, operator=operator)


@dataclass(frozen=True)
class _Attempt:
    seed: int
    success: bool
    max_reward: int
    tmp_path: str | None  # the written episode, None if it was not kept


def _attempt(produce: Producer, seed: int, out_dir: str, task: str, keep_failed: bool, compression: str,
             recording: dict[str, Any] | None = None) -> _Attempt:
    """One seed, in a worker: produce the episode and, if it is kept, write it to a temp file."""
    episode, info = produce(seed)
    success, max_reward = bool(info["success"]), int(info["max_reward"])
    if not (success or keep_failed):
        return _Attempt(seed, success, max_reward, None)
    # the recording's settings too (data.recorded): evaluation renders as the data was rendered
    episode.attrs.update(task=task, seed=seed, max_reward=max_reward, success=success, **(recording or {}))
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
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise FieldError("workers", f"must be at least 1, got {workers}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = _open_manifest(out, config)
    _remove_temp_files(out)
    needed = config.episodes - manifest["kept"]
    if needed <= 0:
        return manifest
    first = config.seed + manifest["attempts"]
    budget = 4 * needed + 10 if config.max_attempts is None else config.max_attempts
    attempt = functools.partial(_attempt, produce or default_producer(config.sim, config.operator), out_dir=str(out),
                                task=config.sim.task, keep_failed=config.keep_failed,
                                recording=recording_attrs(config.sim.to_dict()),
                                compression=config.compression)
    seeds = iter(range(first, first + budget))

    def missing() -> int:  # episodes still to keep, read as the run goes
        return config.episodes - manifest["kept"]

    results = _serial(attempt, seeds) if workers == 1 else _parallel(attempt, seeds, workers, missing)
    try:
        _keep_results(out, manifest, results, config, progress)
    finally:
        results.close()  # stops the pool: attempts past the last one needed, or in flight at Ctrl-C
        _remove_temp_files(out)
    if missing() > 0:
        raise RuntimeError(_too_few_message(out, config, manifest, budget))
    return manifest


def _serial(attempt: Callable[..., _Attempt], seeds: Iterator[int]) -> Iterator[_Attempt]:
    for seed in seeds:
        yield attempt(seed=seed)


def _parallel(attempt: Callable[..., _Attempt], seeds: Iterator[int], workers: int,
              missing: Callable[[], int]) -> Iterator[_Attempt]:
    """The attempts in seed order, computed ahead in ``workers`` processes: the files are
    those of a serial run."""
    # spawn: a forked child would inherit the parent's state, and an OpenGL context does
    # not survive fork.
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init)
    pending: deque = deque()
    try:
        while True:
            # Keep every worker busy (a queue of up to two attempts each, fewer near the
            # end, where attempts past the last needed are wasted).
            window = min(2 * workers, max(workers, missing()))
            while len(pending) < window and (seed := next(seeds, None)) is not None:
                pending.append(pool.apply_async(attempt, kwds={"seed": seed}))
            if not pending:
                return
            yield pending.popleft().get()
    finally:
        pool.terminate()
        pool.join()


def _keep_results(out: Path, manifest: dict[str, Any], results: Iterator[_Attempt], config: RecordConfig,
                  progress: bool) -> None:
    """Renames each kept attempt into place and records it, until the folder is full."""
    bar = tqdm(total=config.episodes, initial=manifest["kept"], unit="episode", desc=f"record {config.sim.task}",
               disable=not progress)
    with bar:
        bar.set_postfix(successes=f"{manifest['successes']}/{manifest['attempts']}")
        for result in results:
            name = None
            with _signals_held():  # a Ctrl-C here waits until the episode is in the manifest
                if result.tmp_path is not None:
                    name = f"episode_{manifest['kept']}.hdf5"
                    os.replace(result.tmp_path, out / name)
                _add_attempt(manifest, result, name)
                _write_manifest(out, manifest)
            bar.set_postfix(successes=f"{manifest['successes']}/{manifest['attempts']}")
            bar.update(manifest["kept"] - bar.n)
            if manifest["kept"] >= config.episodes:
                return


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM blocked (left pending) inside, delivered on leaving; only the
    main thread handles signals, so elsewhere this holds nothing."""
    held = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _too_few_message(out: Path, config: RecordConfig, manifest: dict[str, Any], budget: int) -> str:
    return (
        f"{out}: only {manifest['kept']} of {config.episodes} episodes after {budget} attempts in this run "
        f"({manifest['successes']} successes in {manifest['attempts']} attempts so far). The scripted policy "
        "is failing on this setup: check the sim, or rerun with --max-attempts or --keep-failed "
        "(the folder resumes where it stopped)"
    )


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
        # Written after the first attempt, so that settings the sim rejects do not pin the
        # folder to them.
        return _new_manifest(config)
    manifest = read_manifest(out)
    if manifest.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{path}: manifest format {manifest.get('format')!r} is not {MANIFEST_FORMAT}")
    _check_same_recording(out, manifest, config)
    if manifest["versions"] != _versions():
        logger.warning(
            "%s was recorded with %s; now running %s: new episodes may differ from a fresh recording",
            out, manifest["versions"], _versions(),
        )
    return manifest


def _check_same_recording(out: Path, manifest: dict[str, Any], config: RecordConfig) -> None:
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


def _remove_temp_files(out: Path) -> None:
    for tmp in out.glob("*.tmp"):  # includes the hidden ones write_episode makes
        tmp.unlink(missing_ok=True)
