"""Scripted demonstrations for the sim tasks (the paper's method, Section 5: a scripted
policy in the end-effector space, then its joint trajectory replayed).

The task's waypoint plan (``alohakit.sim.waypoints``, named by the task registry) runs open
loop in the mocap env; its joint trajectory, with the commanded gripper values, is then
replayed in the joint-control env, and the replay is the episode.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from alohakit.data.episode import Episode, EpisodeBuilder
from alohakit.robot import FPS, GRIPPER_INDICES
from alohakit.sim import SimSpec, make_env, task_info
from alohakit.sim.human_operator import OPERATORS, HumanOperator, pressed
from alohakit.sim.waypoints import interpolate


class ScriptedPolicy:
    """Open-loop waypoint policy for the mocap env: ``action(t)`` -> (16,) per arm xyz,
    quat wxyz, gripper; left first.

    Args:
        task: a name of the task registry.
        object_pose: env_state at t = 0.
        start: (2, 7) mocap poses at t = 0 (``env.mocap_pose()`` after reset).
        press: the hands pressed together after the insertion, as the operator model does
            (``alohakit.sim.human_operator.pressed``; operator "scripted-push").
    """

    def __init__(self, task: str, object_pose: np.ndarray, start: np.ndarray, press: bool = False) -> None:
        plans = task_info(task).waypoints(np.asarray(object_pose), np.asarray(start))
        self.left, self.right = pressed(task, plans) if press else plans

    def action(self, t: int) -> np.ndarray:
        return np.concatenate([interpolate(self.left, t), interpolate(self.right, t)])


# ------------------------------------------------------------------------------ episodes


def mocap_rollout(spec: SimSpec, seed: int, operator: str = "scripted") -> tuple[np.ndarray, np.ndarray, dict]:
    """Runs the scripted policy of ``spec.task`` in the mocap env (physics only, no camera);
    ``operator="human"``: the stochastic operator model drawn from ``seed``
    (``alohakit.sim.human_operator.HumanOperator``) instead; ``"scripted-push"``: the
    scripted plan pressed together after the insertion.

    Returns:
        object_pose: (S,) env_state at t = 0 (drawn from ``seed``).
        joint_traj: (T, 14) joint targets for the replay: the qpos the mocap arms reached
            at the end of each step, with the gripper entries replaced by the normalized
            gripper commands of that step. The public pipeline (tonyzhaozh/act
            ``record_sim_episodes.py``) sends the qpos from the start of the step instead,
            which makes the replay trail the rollout by one more step.
        info: the mocap env's final info.
    """
    env = make_env(dataclasses.replace(spec, cameras=()), control="mocap")
    try:
        obs, info = env.reset(seed=seed)
        object_pose = obs["env_state"].copy()
        if operator in ("scripted", "scripted-push"):
            policy = ScriptedPolicy(spec.task, object_pose, env.mocap_pose(), press=operator == "scripted-push")
        elif operator == "human":
            policy = HumanOperator(spec.task, object_pose, env.mocap_pose(), seed, spec.episode_len)
        else:
            raise ValueError(f"unknown operator {operator!r}; valid: {', '.join(OPERATORS)}")
        joint_traj = np.empty((spec.episode_len, 14))
        for t in range(spec.episode_len):
            action = policy.action(t)
            obs, _, _, _, info = env.step(action)
            joint_traj[t] = obs["qpos"]
            joint_traj[t, list(GRIPPER_INDICES)] = action[[7, 15]]
    finally:
        env.close()
    return object_pose, joint_traj, info


def scripted_episode(spec: SimSpec, seed: int, operator: str = "scripted") -> tuple[Episode, dict]:
    """One scripted demonstration (or, ``operator="human"``, one of the stochastic operator
    model; ``"scripted-push"``, the scripted plan pressed together after the insertion):
    mocap rollout, then its joint-space replay, recorded.

    Returns:
        The replay as an Episode (in ``alohakit.data.episode``'s step alignment), and a dict
        with ``success`` (the paper's rule, the last stage reached at some step; for the other
        operators also still at the last step), ``max_reward``, ``final_reward`` (the stage at
        the last step: 4 for a transfer means the left gripper still holds the cube in the
        air) of the replay and ``mocap_success``, ``mocap_max_reward`` of the rollout.
    """
    object_pose, joint_traj, mocap_info = mocap_rollout(spec, seed, operator)
    env = make_env(spec, control="joint")
    builder = EpisodeBuilder(sim=True)
    try:
        obs, info = env.reset(seed=seed, options={"object_pose": object_pose})
        for action in joint_traj:
            builder.add(obs["qpos"], obs["qvel"], action, obs["images"], env_state=obs["env_state"])
            obs, _, _, _, info = env.step(action)
    finally:
        env.close()
    success = bool(info["is_success"])
    if operator != "scripted":
        # A teleoperator redoes a demonstration that botches the end (transfer: the cube falls
        # after the left gripper touched it, which the max-stage rule still scores a success;
        # 8-9 of 20 human transfers did): kept only if the last step still scores the last
        # stage. For scripted-push that is its point: an insertion that holds to the end.
        success = success and int(info["reward"]) == int(info["max_reward"])
    result = {
        "success": success,
        "max_reward": int(info["max_reward"]),
        "final_reward": int(info["reward"]),
        "mocap_success": bool(mocap_info["is_success"]),
        "mocap_max_reward": int(mocap_info["max_reward"]),
    }
    attrs = {"task": spec.task, "seed": int(seed), "max_reward": result["max_reward"],
             "success": result["success"], "fps": FPS}
    if operator != "scripted":  # scripted files stay as they were
        attrs["operator"] = operator
    episode = builder.build(attrs)
    return episode, result
