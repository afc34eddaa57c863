"""Recording human demonstrations on the real robot, as the original ALOHA's
``aloha_scripts/record_episodes.py`` does (github.com/tonyzhaozh/aloha), in the operator
session of session/episodes.py.

Per step: the followers' qpos, qvel and effort, the leader action (six joints and the
normalized leader gripper angle per arm) and the newest frame of every camera, written as
an ACT-format episode by the same writer as the sim (alohakit.data.hdf5, atomic). After
each episode the loop-rate diagnosis is shown and the operator keeps it, redoes it or
stops; an episode whose mean rate fell below the rig's ``min_rate_hz`` is offered for a
redo first, and after it how many steps each camera handed the previous step's frame (the
episode attribute ``frames_reused``, JSON {camera: count}). A follower gripper's overload shutdown does not stop the session: the episode's
``gripper_fault`` attribute names the arms (empty when none) and the opening reboots the
gripper before the next one. Ctrl-C, another motor error or a stale camera holds the
followers and loses at most the episode in progress.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

from alohakit.data.episode import EpisodeBuilder
from alohakit.hardware.cameras import CameraGroup
from alohakit.hardware.loop import DeadlineLoop
from alohakit.hardware.safety import GuardedArm
from alohakit.hardware.session.episodes import RecordResult, RecordSettings, Take, run_session
from alohakit.hardware.session.teleop import Teleop

log = logging.getLogger(__name__)


def record_episode(teleop: Teleop, cameras: CameraGroup, steps: int, task: str, keys=None) -> Take:
    """Teleoperate for ``steps`` cycles (or until the key 's') and collect the episode.

    Returns:
        The episode (real, effort included) and its loop statistics.
    """
    builder = EpisodeBuilder(sim=False)
    for g in teleop.followers:
        g.set_watchdog(True)
    cameras.reset_reuse()
    loop = DeadlineLoop(cycles=steps)
    for _ in loop:
        sample = teleop.step()
        images, _ = cameras.read()
        builder.add(sample.qpos, sample.qvel, sample.action, images=images, effort=sample.effort)
        if keys is not None and keys.poll() == "s":
            loop.stop()
    for g in teleop.followers:
        g.set_watchdog(False)
    summary = loop.stats.summary()
    faulted = [g.name for g in teleop.followers if g.gripper_fault]
    episode = builder.build({"task": task, "mean_rate_hz": round(summary.rate_hz, 3),
                             "p99_period_ms": round(summary.p99_period_ms, 3), "missed_deadlines": summary.missed,
                             "gripper_fault": ",".join(faulted),
                             "frames_reused": json.dumps(cameras.reused, sort_keys=True)})
    clamps = teleop.clamp_report()
    report = [cameras.reuse_line(summary.cycles, summary.rate_hz)] + ([f"goals clamped: {clamps}"] if clamps else [])
    if faulted:
        report.append(f"gripper overload on {', '.join(faulted)}: the episode is flagged (attribute gripper_fault); "
                      f"the gripper reboots before the next one")
    return Take(episode, summary, tuple(report))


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

    Raises:
        SafeStop: Ctrl-C, a motor error or a stale camera; the files already written
            are complete (each is written atomically).
    """
    for g in followers:  # an overloaded gripper flags the episode instead of ending the session
        g.tolerate_gripper_overload()

    def record_one(index: int) -> Take:
        return record_episode(Teleop(leaders, followers), cameras, settings.steps, settings.task, keys)

    def prompt(index: int, kept: int) -> str:
        return (f"episode {index} ({kept + 1}/{settings.episodes}): close both leader grippers "
                f"(or press Enter) to start; 's' Enter stops early")

    return run_session(settings, leaders, followers, current_limit, record_one, prompt, keys, say=say)
