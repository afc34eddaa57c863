"""Recording human demonstrations on the real robot (issue 3 part 6, REFERENCE section 4
"Recording").

Per step: the followers' qpos, qvel and effort, the leader action (six joints and the
normalized leader gripper angle per arm) and the newest frame of every camera, written as
an ACT-format episode by the same writer as the sim (alohakit.data.hdf5, atomic). After
each episode the loop-rate diagnosis is shown and the operator keeps it, redoes it or
stops; an episode whose mean rate fell below the rig's ``min_rate_hz`` is offered for a
redo first. Episodes are numbered after the highest existing one and never overwritten.
Ctrl-C, a motor error or a stale camera holds the followers and loses at most the episode
in progress.

Operator controls (keys are lines on stdin; gestures use the leader grippers, which are
released while the robot waits):

=============================  ==============  ===================================
what                           key             gesture
=============================  ==============  ===================================
start an episode               Enter           close both leader grippers
stop an episode early          s               -
keep the episode               Enter (k)       open, then close both grippers
redo the episode               r               close the left gripper alone, 1 s
keep it and stop recording     q               close the right gripper alone, 1 s
=============================  ==============  ===================================
"""

from __future__ import annotations

import logging
import queue
import re
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alohakit.data.episode import Episode
from alohakit.data.hdf5 import write_episode
from alohakit.hardware import ceremony
from alohakit.hardware.cameras import CameraGroup
from alohakit.hardware.loop import DeadlineLoop, LoopSummary
from alohakit.hardware.safety import GuardedArm, stop_safely
from alohakit.hardware.teleop import Teleop

log = logging.getLogger(__name__)

GESTURE_HOLD_S = 1.0
_EPISODE_NAME = re.compile(r"episode_(\d+)\.hdf5$")


class StdinKeys:
    """Lines typed on stdin, read by a background thread; ``poll`` never blocks."""

    def __init__(self, stream=sys.stdin):
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True, name="keys").start()

    def _read(self, stream) -> None:
        for line in stream:
            self._lines.put(line.strip().lower())

    def poll(self) -> str | None:
        """The next line typed ('' for a bare Enter), or None."""
        try:
            return self._lines.get_nowait()
        except queue.Empty:
            return None


@dataclass(frozen=True)
class RecordSettings:
    """What to record.

    Attributes:
        task: task name, stored in each episode's attributes.
        episodes: how many episodes to keep.
        steps: steps per episode (T).
        out_dir: the folder of ``episode_<i>.hdf5`` files.
        min_rate_hz: below this mean rate a redo is offered (the rig's safety setting).
        compression: image filter of the HDF5 writer.
    """

    task: str
    episodes: int
    steps: int
    out_dir: Path
    min_rate_hz: float = 42.0
    compression: str = "lzf"

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"record needs episodes >= 1 and steps >= 1, got {self.episodes}, {self.steps}")


@dataclass
class RecordResult:
    """What a session wrote: the kept files and every episode's loop statistics."""

    paths: list[Path] = field(default_factory=list)
    summaries: list[LoopSummary] = field(default_factory=list)
    redone: int = 0


def next_index(out_dir: Path) -> int:
    """One past the highest ``episode_<i>.hdf5`` in ``out_dir`` (0 when there is none)."""
    found = [int(m.group(1)) for p in out_dir.glob("episode_*.hdf5") if (m := _EPISODE_NAME.search(p.name))]
    return max(found, default=-1) + 1


def record_episode(teleop: Teleop, cameras: CameraGroup, steps: int, task: str,
                   keys=None) -> tuple[Episode, LoopSummary]:
    """Teleoperate for ``steps`` cycles (or until the key 's') and collect the episode.

    Returns:
        The episode (real, effort included) and its loop statistics.
    """
    qpos, qvel, effort, action = [], [], [], []
    frames: dict[str, list[np.ndarray]] = {name: [] for name in cameras.names}
    for g in teleop.followers:
        g.set_watchdog(True)
    loop = DeadlineLoop(cycles=steps)
    for _ in loop:
        sample = teleop.step()
        images, _ = cameras.read()
        qpos.append(sample.qpos), qvel.append(sample.qvel)
        effort.append(sample.effort), action.append(sample.action)
        for name, image in images.items():
            frames[name].append(image)
        if keys is not None and keys.poll() == "s":
            loop.stop()
    for g in teleop.followers:
        g.set_watchdog(False)
    summary = loop.stats.summary()
    episode = Episode(
        qpos=np.array(qpos), qvel=np.array(qvel), action=np.array(action), effort=np.array(effort),
        images={name: np.stack(f) for name, f in frames.items()}, sim=False,
        attrs={"task": task, "mean_rate_hz": round(summary.rate_hz, 3),
               "p99_period_ms": round(summary.p99_period_ms, 3), "missed_deadlines": summary.missed},
    )
    return episode, summary


def closed_sides(leaders: list[GuardedArm]) -> frozenset[str]:
    """The sides whose leader gripper is closed past its gesture threshold."""
    return frozenset(g.arm.spec.side for g in leaders if ceremony.gripper_closed(g))


def decide(leaders: list[GuardedArm], keys, slow: bool, timeout_s: float | None = None) -> str:
    """Wait for the operator's verdict on an episode: "keep", "redo" or "quit".

    Keys: Enter keeps (redoes when ``slow``), ``k`` keeps, ``r`` redoes, ``q`` keeps and
    quits.
    Gestures (the leader grippers are released meanwhile): open then close both keeps;
    the left alone closed for GESTURE_HOLD_S redoes; the right alone quits.
    """
    for g in leaders:
        g.arm.torque(False, ceremony.GRIPPER)
    seen_open, held, last = False, 0, frozenset()
    hold_cycles = round(GESTURE_HOLD_S * 50)
    cycles = None if timeout_s is None else round(timeout_s * 50)
    for _ in DeadlineLoop(cycles=cycles):
        key = keys.poll() if keys is not None else None
        if key is not None:
            verdict = {"": "redo" if slow else "keep", "k": "keep", "r": "redo", "q": "quit"}.get(key)
            if verdict:
                return verdict
        closed = closed_sides(leaders) if leaders else frozenset()
        held = held + 1 if closed == last else 0
        last = closed
        if not closed:
            seen_open = True
        elif closed == {"left", "right"} and seen_open:
            return "keep"
        elif held >= hold_cycles and len(closed) == 1:
            return "redo" if "left" in closed else "quit"
    raise TimeoutError(f"no decision on the episode within {timeout_s} s")


def diagnosis(summary: LoopSummary, min_rate_hz: float) -> str:
    """The rate line shown after each episode."""
    verdict = (f"BELOW {min_rate_hz:g} Hz: redo recommended" if summary.rate_hz < min_rate_hz
               else f"ok (>= {min_rate_hz:g} Hz)")
    return f"loop: {summary.line()}; {verdict}"


def record_session(leaders: list[GuardedArm], followers: list[GuardedArm], cameras: CameraGroup,
                   settings: RecordSettings, current_limit: int, keys=None,
                   say: Callable[[str], None] = log.info) -> RecordResult:
    """Record ``settings.episodes`` kept episodes (see the module docstring).

    Args:
        leaders, followers: (left, right) arms on open buses.
        cameras: started cameras.
        settings: what to record.
        current_limit: follower gripper Current_Limit for the opening.
        keys: a key source with ``poll()`` (StdinKeys), or None for gestures only.
        say: where operator messages go (the CLI prints them).

    Returns:
        The files written and every episode's statistics.

    Raises:
        SafeStop: Ctrl-C, a motor error or a stale camera; the files already written
            are complete (each is written atomically).
    """
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    result = RecordResult()
    teleop = None
    with stop_safely([*leaders, *followers]):
        while len(result.paths) < settings.episodes:
            index = next_index(settings.out_dir)
            say(f"episode {index} ({len(result.paths) + 1}/{settings.episodes}): close both "
                f"leader grippers (or press Enter) to start; 's' Enter stops early")
            pressed: list[str] = []

            def start_requested() -> bool:
                key = keys.poll() if keys is not None else None
                if key is not None:
                    pressed.append(key)
                return key is not None

            ceremony.opening(leaders, followers, current_limit, start_requested)
            if pressed and pressed[-1] == "q":
                break
            teleop = Teleop(leaders, followers)
            episode, summary = record_episode(teleop, cameras, settings.steps, settings.task, keys)
            ceremony.end_episode(leaders, followers)
            result.summaries.append(summary)
            slow = summary.rate_hz < settings.min_rate_hz
            say(diagnosis(summary, settings.min_rate_hz))
            clamps = teleop.clamp_report()
            if clamps:
                say(f"goals clamped: {clamps}")
            say("keep: Enter/k or open+close both grippers; redo: r or left gripper 1 s; "
                "quit: q or right gripper 1 s" + (" (Enter redoes: the rate was low)" if slow else ""))
            verdict = decide(leaders, keys, slow)
            if verdict == "redo":
                result.redone += 1
                say(f"episode {index} discarded; recording it again")
                continue
            path = settings.out_dir / f"episode_{index}.hdf5"
            if path.exists():  # a second recorder in the same folder: never overwrite
                raise FileExistsError(f"{path} appeared while recording; not overwriting it. "
                                      f"Use another --out folder per recorder")
            write_episode(path, episode, compression=settings.compression)
            result.paths.append(path)
            say(f"wrote {path} ({len(episode)} steps)")
            if verdict == "quit":
                break
        ceremony.closing(leaders, followers)
    return result
