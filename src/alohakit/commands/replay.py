"""``alohakit replay EPISODE.hdf5``: replay an episode's recorded actions in the sim.

The joint-control env of the file's task is reset to the recorded object pose
(``env_state[0]``) and driven by ``/action``; the command prints whether the replay
succeeds, the stage it reaches, for how many steps it holds it and the stage of the last
step (a touch of a step or two is a success that a policy imitating it can easily miss),
and how far its joint positions drift from the recorded ones. Exit code 0 if the replay succeeds, 1 if it does not, 2 if the file cannot be
replayed (not a sim episode, no object pose, unknown task).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from alohakit.data.hdf5 import ENV_STATE_KEY, EpisodeFile
from alohakit.robot import MAX_REWARD
from alohakit.sim import TASK_NAMES, SimSpec, make_env, task_info


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of one replay.

    Attributes:
        success: the replay reached the final stage.
        max_reward: highest stage reached (0..MAX_REWARD).
        qpos: (T, 14) joint positions observed before each recorded action (the replay's
            counterpart of the file's ``/observations/qpos``).
        stages: (T,) the stage after each recorded action.
    """

    success: bool
    max_reward: int
    qpos: np.ndarray
    stages: np.ndarray


def replay_episode(ef: EpisodeFile, task: str | None = None) -> ReplayResult:
    """Replay ``ef``'s actions in the joint-control sim, without rendering.

    Args:
        ef: a sim episode with ``/observations/env_state`` (alohakit writes it; the
            original ACT files lack it).
        task: the sim task; default the file's ``task`` attribute.

    Raises:
        ValueError: not a sim episode, no object pose in the file, or no sim task given
            or recorded.
    """
    task = _replay_task(ef, task)
    actions = ef.action
    env = make_env(SimSpec(task, cameras=(), episode_len=ef.length), control="joint")
    try:
        # The recorded pose is float32; the float64 it came from differs by < 1e-7 m.
        obs, info = env.reset(seed=0, options={"object_pose": ef.env_state[0].astype(np.float64)})
        qpos, stages = [], []
        for action in actions:
            qpos.append(obs["qpos"])
            obs, stage, _, _, info = env.step(action)
            stages.append(stage)
    finally:
        env.close()
    return ReplayResult(bool(info["is_success"]), int(info["max_reward"]), np.stack(qpos), np.array(stages))


def _replay_task(ef: EpisodeFile, task: str | None) -> str:
    """The sim task to replay ``ef`` in; ValueError where the file cannot be replayed."""
    if not ef.sim:
        raise ValueError(
            f"{ef.path} was recorded on a real robot (attribute sim is False); only sim episodes replay, "
            "since the sim can reproduce only its own object poses and physics"
        )
    task = task or ef.attrs.get("task")
    if task is None:
        raise ValueError(f"{ef.path} records no task attribute; pass --task {'|'.join(TASK_NAMES)}")
    task_info(task)  # ValueError naming the valid tasks
    if ef.env_state is None:
        raise ValueError(
            f"{ef.path} has no {ENV_STATE_KEY!r}, so the object pose it started from is unknown "
            "(files of the original ACT do not store it); only sim episodes recorded by alohakit replay"
        )
    return task


def stage_name(task: str, max_reward: int) -> str:
    """The last of the paper's Table 1 columns that ``max_reward`` reaches, or "none"."""
    reached = [name for name, stage in task_info(task).milestones if max_reward >= stage]
    return reached[-1] if reached else "none"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("episode", metavar="EPISODE.hdf5", help="a sim episode recorded by alohakit")
    parser.add_argument("--task", choices=TASK_NAMES, default=None,
                        help="sim task (default: the file's 'task' attribute)")


def run(args: argparse.Namespace) -> int:
    with EpisodeFile(args.episode) as ef:
        result = replay_episode(ef, args.task)
        task = args.task or ef.attrs["task"]
        recorded = ef.attrs.get("max_reward")
        drift = float(np.abs(result.qpos - ef.qpos).max())
    print(
        f"{args.episode} ({task}, {len(result.qpos)} steps): replay "
        f"{'succeeds' if result.success else 'fails'}, stage reached {result.max_reward}/{MAX_REWARD} "
        f"({stage_name(task, result.max_reward)})"
    )
    top = np.flatnonzero(result.stages == result.max_reward)
    if len(top):
        print(f"stage {result.max_reward} held for {len(top)} of {len(result.stages)} steps (first at step "
              f"{top[0]}); the last step is at stage {result.stages[-1]}")
    if recorded is not None:
        print(f"recorded: stage {recorded}/{MAX_REWARD}; max |replayed qpos - recorded qpos| = {drift:.2e}")
    return 0 if result.success else 1
