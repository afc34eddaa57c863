"""The operator's episode session, shared by real recording (session/recording.py) and sim
teleoperation (session/sim_teleop.py): number the next episode, run the opening, record
one attempt, show the loop-rate diagnosis, take the keep / redo / quit verdict and write
the kept episode. Episodes are numbered after the highest existing one and never
overwritten; each file is written atomically (alohakit.data.hdf5), so a safe stop loses at
most the episode in progress.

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

from alohakit.data.episode import Episode
from alohakit.data.hdf5 import write_episode
from alohakit.hardware.loop import DeadlineLoop, LoopSummary
from alohakit.hardware.safety import GuardedArm, stop_safely
from alohakit.hardware.session import ceremony
from alohakit.robot import FPS

log = logging.getLogger(__name__)

GESTURE_HOLD_S = 1.0
_EPISODE_NAME = re.compile(r"episode_(\d+)\.hdf5$")
_VERDICT_HINT = ("keep: Enter/k or open+close both grippers; redo: r or left gripper 1 s; "
                 "quit: q or right gripper 1 s")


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


@dataclass(frozen=True)
class Take:
    """One recorded attempt at an episode.

    Attributes:
        episode: what was recorded.
        summary: its loop statistics.
        report: lines for the operator after the rate diagnosis (clamps, task reward).
    """

    episode: Episode
    summary: LoopSummary
    report: tuple[str, ...] = ()


def next_index(out_dir: Path) -> int:
    """One past the highest ``episode_<i>.hdf5`` in ``out_dir`` (0 when there is none)."""
    found = [int(m.group(1)) for p in out_dir.glob("episode_*.hdf5") if (m := _EPISODE_NAME.search(p.name))]
    return max(found, default=-1) + 1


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
    hold_cycles = round(GESTURE_HOLD_S * FPS)
    cycles = None if timeout_s is None else round(timeout_s * FPS)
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


class _StartKeys:
    """The opening's start request from the key source: any line starts; 'q' then quits."""

    def __init__(self, keys):
        self.keys, self.last = keys, None

    def __call__(self) -> bool:
        key = self.keys.poll() if self.keys is not None else None
        if key is not None:
            self.last = key
        return key is not None


def run_session(settings: RecordSettings, leaders: list[GuardedArm], followers: list[GuardedArm],
                current_limit: int, record_one: Callable[[int], Take], prompt: Callable[[int, int], str],
                keys=None, record: bool = True, say: Callable[[str], None] = log.info) -> RecordResult:
    """Episodes until ``settings.episodes`` are kept (the module docstring).

    Args:
        settings: what to record and where.
        leaders, followers: (left, right) arms on open buses; followers may be [] (sim).
        current_limit: follower gripper Current_Limit for the opening.
        record_one: records one attempt at episode ``index`` once the opening is done.
        prompt: the start message for (index, episodes kept so far).
        keys: a key source with ``poll()`` (StdinKeys), or None for gestures only.
        record: False only teleoperates, attempt after attempt, until Ctrl-C; nothing
            is written.
        say: where operator messages go (the CLI prints them).

    Raises:
        SafeStop: Ctrl-C, a motor error or a stale camera; the files already written
            are complete.
    """
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    result = RecordResult()
    with stop_safely([*leaders, *followers]):
        while not record or len(result.paths) < settings.episodes:
            index = next_index(settings.out_dir)
            say(prompt(index, len(result.paths)))
            start = _StartKeys(keys)
            # Modes and limits are set once; between episodes only the grippers reboot.
            ceremony.opening(leaders, followers, current_limit, start,
                             configure_motors=not result.summaries)
            if start.last == "q":
                break
            take = record_one(index)
            ceremony.end_episode(leaders, followers)
            result.summaries.append(take.summary)
            slow = take.summary.rate_hz < settings.min_rate_hz
            for line in (diagnosis(take.summary, settings.min_rate_hz), *take.report):
                say(line)
            if not record:
                continue
            say(_VERDICT_HINT + (" (Enter redoes: the rate was low)" if slow else ""))
            verdict = decide(leaders, keys, slow)
            if verdict == "redo":
                result.redone += 1
                say(f"episode {index} discarded; recording it again")
                continue
            result.paths.append(_write(settings, index, take.episode))
            say(f"wrote {result.paths[-1]} ({len(take.episode)} steps)")
            if verdict == "quit":
                break
        ceremony.closing(leaders, followers)
    return result


def _write(settings: RecordSettings, index: int, episode: Episode) -> Path:
    path = settings.out_dir / f"episode_{index}.hdf5"
    if path.exists():  # a second recorder in the same folder: never overwrite
        raise FileExistsError(f"{path} appeared while recording; not overwriting it. "
                              f"Use another --out folder per recorder")
    write_episode(path, episode, compression=settings.compression)
    return path
