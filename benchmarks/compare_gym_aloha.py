"""alohakit's sim against gym-aloha's own env, measured: object pose sampling, and the same
joint-space action sequence (a scripted demonstration's) replayed in both from the same
object pose, compared step by step (reward stage, joints, objects).

    python benchmarks/compare_gym_aloha.py [--task transfer_cube] [--episodes 10] [--samples 2000]
        [--rollouts 50] [--pixels 3]

--rollouts N: the scripted policy (it reads the object pose at reset, plans in our mocap env
and replays the joints) rolled out through alohakit.evaluate in each env on the seeds
100000.. (each env draws its own pose from a seed), so success and stages compare on each
env's own resets. --pixels N: the top camera at 480x640 from the same state, ours (fast and
stock) against theirs, and the time of a step with that camera. --run RUN --rollouts N: that
run's policy (one reading no camera) instead, both envs starting from gym-aloha's pose of each
seed, compared rollout by rollout. The rest renders nothing.
"""

from __future__ import annotations

import argparse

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


class ScriptedPolicy:
    """The task's scripted demonstration as a Policy: at the first step it plans from the
    observed object pose (env_state) in alohakit's mocap env, then replays the joints."""

    def __init__(self, task: str, episode_len: int) -> None:
        self.spec = SimSpec(task, cameras=(), episode_len=episode_len)

    def reset(self) -> None:
        self._plan, self._t = None, 0

    def select_action(self, obs) -> np.ndarray:
        if self._plan is None:
            self._plan = _plan_from_pose(self.spec, obs["env_state"])
        self._t += 1
        return self._plan[min(self._t - 1, len(self._plan) - 1)]


def _plan_from_pose(spec: SimSpec, pose: np.ndarray) -> np.ndarray:
    from alohakit.robot import GRIPPER_INDICES
    from alohakit.scripted import ScriptedPolicy as Waypoints

    env = make_env(spec, control="mocap")
    obs, _ = env.reset(options={"object_pose": pose})
    plan, joints = Waypoints(spec.task, pose, env.mocap_pose()), np.empty((spec.episode_len, 14))
    for t in range(spec.episode_len):
        action = plan.action(t)
        obs, *_ = env.step(action)
        joints[t] = obs["qpos"]
        joints[t, list(GRIPPER_INDICES)] = action[[7, 15]]
    env.close()
    return joints


def policy_rollouts(task: str, rollouts: int, episode_len: int, workers: int) -> None:
    import functools

    from alohakit import metrics
    from alohakit.evaluate import DEFAULT_EVAL_SEED, evaluate

    seeds = list(range(DEFAULT_EVAL_SEED, DEFAULT_EVAL_SEED + rollouts))
    factory = functools.partial(ScriptedPolicy, task, episode_len)
    print(f"scripted policy, {rollouts} rollouts per env, seeds {seeds[0]}..{seeds[-1]}, {episode_len} steps:")
    for name, spec in (("alohakit", SimSpec(task, cameras=(), episode_len=episode_len)),
                       ("gym-aloha", GymAlohaSpec(task, cameras=(), episode_len=episode_len))):
        res = metrics.results_dict(task, evaluate(factory, spec, seeds, workers=workers), {})
        low, high = res["success_ci95"]
        stages = ", ".join(f"{k} {100 * v:.0f}%" for k, v in res["stages"].items())
        steps = [r["steps"] for r in res["rollouts"]]
        print(f"  {name:9s}: success {res['successes']}/{rollouts} (95% CI {100 * low:.0f}-{100 * high:.0f}%); "
              f"{stages}; steps run {min(steps)}..{max(steps)}")


def _frames(name: str, task: str, n: int) -> tuple[list[np.ndarray], float]:
    """Top frames at reset and after 60 held steps for poses 0..n-1, and the median step time.
    One env at a time: dm_control's GL context and ours do not live side by side."""
    import time

    env = (make_gym_aloha_env(GymAlohaSpec(task, cameras=("top",), episode_len=100)) if name == "gym-aloha"
           else make_env(SimSpec(task, cameras=("top",), render=name)))
    frames, times = [], []
    for seed in range(n):
        obs, _ = env.reset(options={"object_pose": their_pose(task, seed)})
        hold = obs["qpos"].copy()
        frames.append(obs["images"]["top"])
        start = time.perf_counter()
        for _ in range(60):
            obs, *_ = env.step(hold)
        times.append((time.perf_counter() - start) / 60)
        frames.append(obs["images"]["top"])
    env.close()
    return frames, float(np.median(times))


class _TheirPoses:
    """Our env, reset to gym-aloha's object pose of the seed."""

    def __init__(self, env, task: str) -> None:
        self.env, self.task = env, task

    def reset(self, seed=None, options=None):
        return self.env.reset(seed=seed, options={"object_pose": their_pose(self.task, seed)})

    def step(self, action):
        return self.env.step(action)


def run_rollouts(run: str, task: str, rollouts: int, episode_len: int) -> None:
    from alohakit.checkpoint import load_policy
    from alohakit.evaluate import DEFAULT_EVAL_SEED, rollout

    seeds = range(DEFAULT_EVAL_SEED, DEFAULT_EVAL_SEED + rollouts)
    policy = load_policy(run, checkpoint="best")
    envs = {"alohakit": _TheirPoses(make_env(SimSpec(task, cameras=(), episode_len=episode_len)), task),
            "gym-aloha": make_gym_aloha_env(GymAlohaSpec(task, cameras=(), episode_len=episode_len))}
    out = {name: [rollout(env, policy, s, episode_len) for s in seeds] for name, env in envs.items()}
    print(f"{run}: {rollouts} rollouts per env from gym-aloha's poses of seeds {seeds[0]}..{seeds[-1]}:")
    for name, rs in out.items():
        stages = [sum(r.max_reward >= k for r in rs) for k in range(1, 5)]
        print(f"  {name:9s}: success {sum(r.success for r in rs)}/{rollouts}; rollouts reaching stage 1-4: {stages}")
    same = sum(a.max_reward == b.max_reward for a, b in zip(*out.values()))
    print(f"  same highest stage in both envs: {same}/{rollouts}")


def pixels(task: str, n: int) -> None:
    print(f"top camera 480x640 from the same state (reset and after 60 held steps), {n} poses:")
    shots = {name: _frames(name, task, n) for name in ("gym-aloha", "fast", "stock")}
    theirs = shots["gym-aloha"][0]
    for r in ("fast", "stock"):
        d = [np.abs(a.astype(np.int16) - b) for a, b in zip(shots[r][0], theirs)]
        print(f"  alohakit {r:5s} vs gym-aloha: mean |difference| {np.mean([x.mean() for x in d]):.2f}, "
              f"pixels differing {100 * np.mean([(x.max(axis=2) > 0).mean() for x in d]):.1f}%, "
              f"max {max(int(x.max()) for x in d)}")
    print("  ms per step with the top camera (shared machine): "
          + ", ".join(f"{k} {1000 * v[1]:.0f}" for k, v in shots.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="transfer_cube", choices=("transfer_cube", "insertion"))
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--episode-len", type=int, default=400)
    parser.add_argument("--rollouts", type=int, default=0)
    parser.add_argument("--pixels", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--run", help="with --rollouts: this run's policy (no camera) instead of the scripted one")
    args = parser.parse_args()
    if args.pixels:
        pixels(args.task, args.pixels)
    if args.rollouts and args.run:
        return run_rollouts(args.run, args.task, args.rollouts, args.episode_len)
    if args.rollouts:
        policy_rollouts(args.task, args.rollouts, args.episode_len, args.workers)
    sampling(args.task, args.samples)
    print(f"scripted episodes replayed in both from the same object pose ({args.task}, {args.episode_len} steps; "
          "gym-aloha terminates at its first reward 4; stepped on past it here):")
    for seed in range(args.episodes):
        print(" ", replay(args.task, seed, args.episode_len))


if __name__ == "__main__":
    main()
