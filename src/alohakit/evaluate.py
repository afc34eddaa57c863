"""Policy evaluation: rollouts in the sim (in parallel) or on the robot.

One rollout loop (:func:`rollout`) serves the sim and the real env, which share one
interface (docs/ARCHITECTURE.md, "Env"). :func:`evaluate` runs many sim rollouts in
parallel worker processes, each building its own env and policy with one torch thread, so
the results do not depend on the number of workers. ``alohakit.metrics`` turns rollouts
into the figures the paper reports.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import multiprocessing
import multiprocessing.util
import signal
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from alohakit.data.video import tile
from alohakit.gym_aloha_env import GymAlohaSpec, make_gym_aloha_env
from alohakit.metrics import Rollout
from alohakit.policies.base import PolicyClock
from alohakit.robot import FPS, MAX_REWARD
from alohakit.sim.spec import SimSpec

logger = logging.getLogger(__name__)

#: Rollout seeds start here by default: far from the recorder's seeds (0, 1, ...), so
#: evaluation never replays an object pose seen in training.
DEFAULT_EVAL_SEED = 100_000


@dataclass(frozen=True)
class RigSpec:
    """The real robot's env of a rollout: what `make_real_env` opens.

    Attributes:
        rig: path of the rig file.
        cameras: cameras the policy reads (may be empty for a state-only policy).
        height: image height of every camera.
        width: image width of every camera.
        episode_len: steps per rollout.
    """

    rig: str
    cameras: tuple[str, ...] = ()
    height: int = 480
    width: int = 640
    episode_len: int = 400

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.episode_len < 1:
            raise ValueError(f"episode length must be at least 1 step, got {self.episode_len}")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")


#: The env a rollout runs in: our sim (SimSpec), gym-aloha's (GymAlohaSpec) or the real robot.
EnvSpec = SimSpec | GymAlohaSpec | RigSpec


def with_cameras(spec: EnvSpec, cameras: Sequence[str]) -> EnvSpec:
    """The same spec with ``cameras`` added (order kept, no duplicates)."""
    return dataclasses.replace(spec, cameras=tuple(dict.fromkeys((*spec.cameras, *cameras))))


def build_env(spec: EnvSpec):
    """The sim env of a `SimSpec`, gym-aloha's of a `GymAlohaSpec`, or the robot's of a `RigSpec`.

    The hardware package is imported only for the real robot, so sim evaluation never
    needs it.
    """
    if isinstance(spec, RigSpec):
        from alohakit.hardware.session.real_env import make_real_env

        return make_real_env(spec.rig, cameras=spec.cameras, height=spec.height, width=spec.width,
                             episode_len=spec.episode_len)
    if isinstance(spec, GymAlohaSpec):
        return make_gym_aloha_env(spec)
    from alohakit.sim import make_env

    return make_env(spec, control="joint", lazy_images=True)  # a chunked policy's cache steps render nothing


class RealTimeEnv:
    """A sim env stepped on the robot's clock: ``step`` returns at the next robot.FPS slot
    of the deadline timer (hardware/loop.py), as the real env does, so a policy whose
    timing is counted in steps (`alohakit.policies.overlapped`) sees the robot's steps."""

    def __init__(self, env):
        self.env = env
        self._ticks = None

    def __getattr__(self, name: str):
        return getattr(self.env, name)

    def reset(self, **kwargs):
        from alohakit.hardware.loop import DeadlineLoop

        out = self.env.reset(**kwargs)
        self._ticks = iter(DeadlineLoop())
        next(self._ticks)
        return out

    def step(self, action):
        out = self.env.step(action)
        next(self._ticks)
        return out

    def close(self) -> None:
        self.env.close()


FrameSink = Callable[[dict[str, np.ndarray]], None]


def rollout(env, policy, seed: int, episode_len: int, on_frame: FrameSink | None = None) -> Rollout:
    """Run ``policy`` in ``env`` for one episode; the loop shared by sim and real robot.

    The whole episode runs (the ACT protocol has no early stop, ARCHITECTURE "Env"),
    unless the env truncates or terminates first. The real env paces itself at 50 Hz, so
    nothing here sleeps.

    Args:
        env: an env with the alohakit interface.
        policy: a ``Policy`` (``reset()``, ``select_action(obs) -> (14,)``).
        seed: reset seed.
        episode_len: the most steps to run.
        on_frame: called with ``obs["images"]`` for every observation, the reset one
            included (for videos).

    Returns:
        The rollout's outcome.
    """
    obs, info = env.reset(seed=seed)
    policy.reset()
    if on_frame is not None:
        on_frame(obs["images"])
    latencies = np.zeros(episode_len)
    total = 0.0
    max_reward = int(info["max_reward"])
    steps = 0
    while steps < episode_len:
        clock = PolicyClock(obs)  # the sim's lazy images render at the policy's first read: the env's time
        action = policy.select_action(obs)
        latencies[steps] = clock.seconds()
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += float(reward)
        max_reward = max(max_reward, int(info["max_reward"]))
        if on_frame is not None:
            on_frame(obs["images"])
        if terminated or truncated:
            break
    stats = getattr(policy, "rollout_stats", None)
    return Rollout(
        seed=seed,
        max_reward=max_reward, success=max_reward >= MAX_REWARD,
        episode_return=total,
        steps=steps,
        latencies_s=latencies[:steps],
        policy_stats=stats() if callable(stats) else None,
        unstable_steps=int(info.get("unstable_steps", 0)),
    )


def rollout_seeds(seed: int, episodes: int, training_seeds: Iterable[int] = ()) -> list[int]:
    """The seeds ``seed .. seed + episodes - 1``, checked disjoint from the training data's.

    Raises:
        ValueError: when a rollout would reuse a training episode's seed (and so its
            object pose).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    seeds = list(range(seed, seed + episodes))
    overlap = sorted(set(seeds) & {int(s) for s in training_seeds})
    if overlap:
        raise ValueError(
            f"rollout seeds {seed}..{seed + episodes - 1} include {len(overlap)} seeds of the "
            f"training episodes (first: {overlap[:5]}); pick another --seed, e.g. "
            f"{DEFAULT_EVAL_SEED} or above the largest training seed"
        )
    return seeds


class VideoSink:
    """Streams a rollout's frames to an mp4, the cameras tiled as ``alohakit video`` tiles
    an episode's, at 50 fps (the control rate: the video plays in real time). Streaming
    keeps memory flat: 400 steps at 480x640 would be 370 MB per camera."""

    def __init__(self, path: str | Path, cameras: Sequence[str]):
        if not cameras:
            raise ValueError(f"a video needs at least one camera ({path})")
        self._path = str(path)
        self._cameras = tuple(cameras)
        self._writer = None

    def __enter__(self) -> VideoSink:
        import imageio.v2 as imageio

        # The settings of alohakit.data.video: tile() makes the sides even, so keep them.
        self._writer = imageio.get_writer(self._path, fps=FPS, codec="libx264", quality=8, macro_block_size=1,
                                          pixelformat="yuv420p")
        return self

    def __call__(self, images: dict[str, np.ndarray]) -> None:
        missing = [c for c in self._cameras if c not in images]
        if missing:
            raise ValueError(f"video {self._path}: observation lacks cameras {missing}, has {sorted(images)}")
        self._writer.append_data(tile([images[c] for c in self._cameras]))

    def __exit__(self, *exc) -> None:
        self._writer.close()


PolicyFactory = Callable[[], Any]


class _RolloutWorker:
    """A policy and its env(s), built once per process and reused for every rollout.

    Rollouts that write a video need ``video_cameras`` rendered even when the policy reads
    none (a state-only policy); those run in a second env with the cameras added. Physics
    does not depend on rendering, so both envs give the same rollout for a seed.
    """

    def __init__(self, policy_factory: PolicyFactory, spec: EnvSpec, video_cameras: Sequence[str]):
        self._video_spec = with_cameras(spec, video_cameras)
        # A robot is opened once: its one env serves the rollouts with and without video.
        self._spec = self._video_spec if isinstance(spec, RigSpec) else spec
        self._policy = policy_factory()
        self._envs: dict[EnvSpec, Any] = {}

    def _env(self, spec: EnvSpec):
        if spec not in self._envs:
            env = build_env(spec)
            if getattr(self._policy, "needs_real_time", False) and not isinstance(spec, RigSpec):
                env = RealTimeEnv(env)  # the robot paces itself
            self._envs[spec] = env
        return self._envs[spec]

    def run(self, seed: int, video_path: str | None) -> Rollout:
        if video_path is None:
            return rollout(self._env(self._spec), self._policy, seed, self._spec.episode_len)
        cameras = self._video_spec.cameras
        with VideoSink(video_path, cameras) as sink:
            result = rollout(self._env(self._video_spec), self._policy, seed, self._spec.episode_len, sink)
        result.video = video_path
        return result

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        if callable(getattr(self._policy, "close", None)):
            self._policy.close()


# One worker per pool process, set by the pool's initializer (the standard way to keep
# state across a ProcessPoolExecutor's tasks).
_worker: _RolloutWorker | None = None


def _set_torch_threads(n: int) -> int | None:
    """Set torch's intra-op threads to ``n`` and return the previous count (None if the
    policy never imported torch, which is then left unimported).

    One thread per worker keeps parallel workers from oversubscribing the cores and makes
    a rollout's arithmetic the same whichever process runs it.
    """
    torch = sys.modules.get("torch")
    if torch is None:
        return None
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    return previous


def _init_pool_worker(policy_factory: PolicyFactory, spec: EnvSpec, video_cameras: Sequence[str]) -> None:
    global _worker
    # Ctrl-C is the main process's to handle: it cancels the queued rollouts (see _parallel).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker = _RolloutWorker(policy_factory, spec, video_cameras)
    _set_torch_threads(1)
    # Close the envs when the worker exits, before the interpreter's atexit hooks tear
    # down EGL (a renderer freed after that fails with EGL_NOT_INITIALIZED).
    multiprocessing.util.Finalize(_worker, _worker.close, exitpriority=10)


def _pool_run(seed: int, video_path: str | None) -> Rollout:
    assert _worker is not None, "pool worker used before its initializer ran"
    return _worker.run(seed, video_path)


def evaluate(
    policy_factory: PolicyFactory,
    spec: EnvSpec,
    seeds: Sequence[int],
    workers: int = 1,
    video_dir: str | Path | None = None,
    videos: int = 0,
    video_cameras: Sequence[str] = ("top",),
    progress: Callable[[Rollout], None] | None = None,
    judge: Callable[[Rollout], bool] | None = None,
) -> list[Rollout]:
    """Roll out a policy once per seed, in ``workers`` processes.

    Each worker calls ``policy_factory()`` once and builds its own env; torch runs one
    thread per worker (also in the serial case for the sim), so the rollouts are the
    same for any number of workers. The real robot (a `RigSpec`) runs serially in this
    process with torch's default threads, as its latency matters.

    Args:
        policy_factory: picklable callable returning a fresh ``Policy`` (for example
            ``functools.partial(alohakit.train.load_policy, run_dir)``).
        spec: the env to build: a ``SimSpec`` or a `RigSpec`.
        seeds: one rollout per seed, results in this order.
        workers: processes to use (1 = in this process).
        video_dir: folder for the videos (created if missing).
        videos: write a video of the first ``videos`` rollouts.
        video_cameras: cameras in the videos if the policy reads none; otherwise the
            policy's cameras are shown.
        progress: called with each finished rollout (in seed order), after ``judge``.
        judge: the verdict on each finished rollout, replacing its ``success`` (the robot
            reports no reward: the operator judges); None keeps the env's verdict.

    Returns:
        One :class:`Rollout` per seed.
    """
    seeds = [int(s) for s in seeds]
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if isinstance(spec, RigSpec) and workers != 1:
        raise ValueError(f"the real robot ({spec.rig}) runs one rollout at a time; use --workers 1")
    cams = spec.cameras or tuple(video_cameras)
    paths = _video_paths(seeds, video_dir, videos)
    workers = min(workers, len(seeds))
    results: list[Rollout] = []
    tasks = (_serial(policy_factory, spec, cams, seeds, paths) if workers == 1
             else _parallel(policy_factory, spec, cams, seeds, paths, workers))
    for result in tasks:
        if judge is not None:
            result.success = bool(judge(result))
        diverged = f"; diverged in {result.unstable_steps} step(s), no later stage counts" if result.unstable_steps else ""
        logger.log(logging.WARNING if diverged else logging.INFO, "rollout seed %d: max reward %d, return %.0f%s",
                   result.seed, result.max_reward, result.episode_return, diverged)
        if progress is not None:
            progress(result)
        results.append(result)
    return results


def _video_paths(seeds: list[int], video_dir: str | Path | None, videos: int) -> list[str | None]:
    """The video file of each rollout, None for those without one (the folder is made)."""
    if videos > 0:
        if video_dir is None:
            raise ValueError("videos > 0 needs a video_dir")
        Path(video_dir).mkdir(parents=True, exist_ok=True)
    return [str(Path(video_dir) / f"rollout_{seed}.mp4") if i < videos else None for i, seed in enumerate(seeds)]


def _serial(policy_factory, spec, cams, seeds, paths):
    worker = _RolloutWorker(policy_factory, spec, cams)
    previous = None if isinstance(spec, RigSpec) else _set_torch_threads(1)
    try:
        for seed, path in zip(seeds, paths):
            yield worker.run(seed, path)
    finally:
        worker.close()
        if previous is not None:
            _set_torch_threads(previous)


def _parallel(policy_factory, spec, cams, seeds, paths, workers):
    # spawn, not fork: a forked child would inherit the parent's torch thread pool and any
    # GL context, neither of which survives a fork.
    ctx = multiprocessing.get_context("spawn")
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_pool_worker,
        initargs=(policy_factory, spec, cams),
    )
    try:
        yield from pool.map(_pool_run, seeds, paths)
    except BaseException:
        # Ctrl-C or a failed rollout: drop the queued rollouts instead of running them all;
        # the ones in flight (one per worker) finish before the process exits.
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
