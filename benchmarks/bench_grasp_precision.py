"""Where an Insertion policy's grippers are just before they close, against the demonstrations.

At step ``--step`` (default 165: the scripted plan's descent around the objects ends at 170,
its close runs 170-220; alohakit.sim.waypoints.insertion_waypoints) it measures each finger
pair's midpoint relative to its object (left fingers - socket, right fingers - peg) in x, y
and the left's height, in millimetres, for three sets of starts:

* the run's training episodes replayed (the demonstrations themselves);
* the policy started from the training episodes' object poses (what it was fit to);
* the policy on new poses (seeds from 300000: neither the protocol's validation nor its
  test seeds, so nothing reported is chosen on them).

It prints the mean and the standard deviation across episodes of each offset and the
ratio of the new poses' spread to the training poses': a policy that interpolates between
its demonstrations keeps the ratio near 1; one that recalls them, far above.

    python benchmarks/bench_grasp_precision.py runs/insertion_push_cpu/train/<id>/run
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from alohakit.checkpoint import load_policy, load_run
from alohakit.data.hdf5 import EpisodeFile
from alohakit.evaluate import build_env
from alohakit.evaluate_run import training_data
from alohakit.sim import SimSpec

NEW_POSE_SEED = 300_000
COLUMNS = ("left x", "left y", "right x", "right y", "left z")


def finger_offsets(env) -> np.ndarray:
    """(5,) metres: left finger midpoint - socket (x, y), right - peg (x, y), left z - socket z."""
    data = env.unwrapped.data

    def fingers(arm):
        pair = [data.body(f"vx300s_{arm}/{side}_finger_link").xpos for side in ("left", "right")]
        return 0.5 * (pair[0] + pair[1])

    left, right = fingers("left") - data.body("socket").xpos, fingers("right") - data.body("peg").xpos
    return np.array([left[0], left[1], right[0], right[1], left[2]])


def replayed(env, episodes, step: int) -> np.ndarray:
    """(N, 5) offsets at ``step`` of the episodes' recorded actions replayed from their poses."""
    rows = []
    for ep in tqdm(episodes, desc="demonstrations", leave=False):
        env.reset(options={"object_pose": ep.env_state[0]})
        for action in ep.action[:step]:
            env.step(action)
        rows.append(finger_offsets(env))
    return np.array(rows)


def rolled_out(env, policy, starts: list[dict], step: int, desc: str) -> np.ndarray:
    """(N, 5) offsets at ``step`` of the policy started from each reset's keyword arguments."""
    rows = []
    for kwargs in tqdm(starts, desc=desc, leave=False):
        obs, _ = env.reset(**kwargs)
        policy.reset()
        for _ in range(step):
            obs, *_ = env.step(policy.select_action(obs))
        rows.append(finger_offsets(env))
    return np.array(rows)


def report(name: str, rows: np.ndarray) -> np.ndarray:
    mm = rows * 1000
    print(f"{name} ({len(rows)} starts)")
    print("  mean mm  " + "  ".join(f"{c} {v:6.1f}" for c, v in zip(COLUMNS, mm.mean(0), strict=True)))
    print("  std mm   " + "  ".join(f"{c} {v:6.1f}" for c, v in zip(COLUMNS, mm.std(0), strict=True)))
    return mm.std(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="an Insertion run directory (the --out of alohakit train)")
    parser.add_argument("--checkpoint", default="best", choices=("best", "last"))
    parser.add_argument("--temporal-ensemble", type=float, default=None, metavar="M",
                        help="ensembling weight m (default: chunked)")
    parser.add_argument("--step", type=int, default=165, help="the step measured (default 165)")
    parser.add_argument("--new-poses", type=int, default=50, help=f"seeds from {NEW_POSE_SEED}")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    run = load_run(args.run)
    task, size, _ = training_data(run)
    if task != "insertion":
        parser.error(f"{args.run} was trained on {task!r} episodes; this measures Insertion runs")
    cameras = tuple(run.config.cameras)
    height, width = size if cameras else (120, 160)
    env = build_env(SimSpec("insertion", cameras, height, width, episode_len=args.step + 1))
    # lazy files: only the actions and object poses are read, not the images
    episodes = [EpisodeFile(f"{run.data['dir']}/{name}") for name in run.data["train_episodes"]]
    policy = load_policy(args.run, checkpoint=args.checkpoint, temporal_ensemble_m=args.temporal_ensemble)

    print(f"{args.run}: {args.checkpoint}, {'chunked' if args.temporal_ensemble is None else f'te {args.temporal_ensemble}'},"
          f" finger midpoints at step {args.step}")
    report("demonstrations (training episodes replayed)", replayed(env, episodes, args.step))
    train = report("policy, training poses",
                   rolled_out(env, policy, [{"options": {"object_pose": e.env_state[0]}} for e in episodes],
                              args.step, "training poses"))
    seeds = range(NEW_POSE_SEED, NEW_POSE_SEED + args.new_poses)
    new = report(f"policy, new poses (seeds {seeds[0]}-{seeds[-1]})",
                 rolled_out(env, policy, [{"seed": s} for s in seeds], args.step, "new poses"))
    print("  spread on new poses / on training poses  "
          + "  ".join(f"{c} {v:4.1f}x" for c, v in zip(COLUMNS, new / train, strict=True)))


if __name__ == "__main__":
    main()
