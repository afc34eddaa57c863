"""alohakit's sim against gym-aloha's own env, measured: object pose sampling, and the same
joint-space action sequence (a scripted demonstration's) replayed in both from the same
object pose, compared step by step (reward stage, joints, objects).

    python benchmarks/compare_gym_aloha.py [--task transfer_cube] [--episodes 10] [--samples 2000]

No camera is rendered (physics and rewards do not depend on it), so it takes seconds.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from alohakit.gym_aloha_env import GymAlohaSpec, make_gym_aloha_env
from alohakit.scripted import mocap_rollout
from alohakit.sim import SimSpec, make_env


def their_pose(task: str, seed: int | None) -> np.ndarray:
    from gym_aloha.utils import sample_box_pose, sample_insertion_pose

    return sample_box_pose(seed) if task == "transfer_cube" else np.concatenate(sample_insertion_pose(seed))


def sampling(task: str, samples: int) -> None:
    env = make_env(SimSpec(task, cameras=()))
    ours = np.array([env.reset(seed=s)[0]["env_state"] for s in range(samples)])
    env.close()
    theirs = np.array([their_pose(task, s) for s in range(samples)])
    print(f"object pose sampling, seeds 0..{samples - 1} (xyz of each object; quaternion identity in both):")
    for name, poses in (("alohakit", ours), ("gym-aloha", theirs)):
        xyz = poses.reshape(samples, -1, 7)[:, :, :3]
        ranges = "; ".join(f"x {o[:, 0].min():.3f}..{o[:, 0].max():.3f} y {o[:, 1].min():.3f}..{o[:, 1].max():.3f} "
                           f"z {o[:, 2].min():.3f}..{o[:, 2].max():.3f}" for o in xyz.transpose(1, 0, 2))
        print(f"  {name:9s}: {ranges}; mean {np.round(xyz.mean(0), 3).tolist()}")
    same = np.all(np.isclose(ours, theirs), axis=1).mean()
    print(f"  same pose for the same seed: {100 * same:.0f}% (alohakit draws from gymnasium's np_random, "
          "gym-aloha from RandomState(seed))")


def replay(task: str, seed: int, episode_len: int) -> dict:
    spec = SimSpec(task, cameras=(), episode_len=episode_len)
    pose, actions, _ = mocap_rollout(spec, seed)
    envs = {"alohakit": make_env(spec, control="joint"),
            "gym-aloha": make_gym_aloha_env(GymAlohaSpec(task, cameras=(), episode_len=episode_len))}
    trace = {}
    for name, env in envs.items():
        obs, info = env.reset(seed=seed, options={"object_pose": pose})
        rows = [(info["reward"], obs["qpos"], obs["env_state"])]
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action)
            rows.append((reward, obs["qpos"], obs["env_state"]))
            if truncated:  # stepped on past gym-aloha's termination, to compare all the steps
                break
        trace[name] = rows
        env.close()
    ours, theirs = trace["alohakit"], trace["gym-aloha"]
    n = min(len(ours), len(theirs))
    rewards = np.array([[r for r, _, _ in t[:n]] for t in (ours, theirs)])
    first = {name: [int(np.argmax(r >= k)) if (r >= k).any() else None for k in range(1, 5)]
             for name, r in zip(("alohakit", "gym-aloha"), rewards)}
    ends = [next((t for t, (r, _, _) in enumerate(theirs) if r == 4), None)]
    return {"seed": seed, "steps": n - 1, "gym_aloha_terminates_at": ends[0], "first_step_of_stage": first,
            "reward_mismatch_steps": int((rewards[0] != rewards[1]).sum()), "compared": n,
            "max_stage": (int(rewards[0].max()), int(rewards[1].max())),
            "qpos_max_diff": float(max(np.abs(a[1] - b[1]).max() for a, b in zip(ours[:n], theirs[:n]))),
            "env_state_max_diff": float(max(np.abs(a[2] - b[2]).max() for a, b in zip(ours[:n], theirs[:n]))),
            "reset_reward": (ours[0][0], theirs[0][0])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="transfer_cube", choices=("transfer_cube", "insertion"))
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--episode-len", type=int, default=400)
    args = parser.parse_args()
    sampling(args.task, args.samples)
    print(f"scripted episodes replayed in both from the same object pose ({args.task}, {args.episode_len} steps; "
          "gym-aloha terminates at its first reward 4; stepped on past it here):")
    for seed in range(args.episodes):
        print(" ", replay(args.task, seed, args.episode_len))


if __name__ == "__main__":
    main()
