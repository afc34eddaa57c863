"""Scripted against human-like demonstrations (record-sim --operator scripted|human): kept
episodes after the joint replay, mean length, action spread across episodes at matched task
phase, and the modes of the hand-over (transfer) or of the arrival order (insertion).

    MUJOCO_GL=egl python benchmarks/bench_operator.py [--task transfer_cube|insertion|both] [--episodes 20] [--workers 2]

Episodes are recorded at 24x32 (the images play no part in the figures); seeds 0..N-1, as
record-sim draws them.

Measures (the same code for both operators, on the kept episodes):

* matched phase: each episode's time axis is cut at its task events and every segment
  between two events is resampled at `SEG_SAMPLES` points, so sample k of every episode
  is the same moment of the task whatever the pace and pauses. Events: the gripper
  commands crossing 0.5 (transfer: right opens, right closes on the cube, left opens, left
  closes on it = the hand-over, right lets go; insertion: both open, both close) and, for
  insertion, from env_state, each object arriving at the meeting point (the end of its
  transport: slower than `ARRIVE_SPEED_M` per step after its fastest, y and z within
  `ARRIVE_M` of where it ends) and the peg going in (x within `INSERT_M` of where it ends).
  Checked against the operator model's own draws on 20 human insertion seeds: the arrival
  order came out right in 18, "together" in the other 2.
* action std at matched phase: per joint, the std across episodes at each phase sample,
  averaged over the samples and the 12 arm joints (rad; the grippers, in normalized units,
  are left out). The wrist joints are first put in one of their two equivalent
  configurations (forearm roll r, wrist angle w, wrist rotate q and r -+ pi, -w, q +- pi give
  the same gripper pose): the mocap rollout lands on either per episode (the wrist passes
  through w = 0 on the way to the cube, where r and q are free), and a flip adds ~pi to two
  joints' spread, which swamped every other difference in the raw figure (also printed, with
  the count of flipped episodes).
* kept, final stage 4: kept episodes whose last step still scores the last stage (transfer:
  the left gripper holds the cube in the air; insertion: the peg touches the pin). Kept
  means the paper's rule, the highest stage reached at any step.
* modes: transfer: single-linkage clusters (gap `GAP_M`) of the cube's position at the
  moment the left gripper closes; insertion: the clusters of the meeting point (the two
  objects' mean position when the later one arrives) times the arrival order (socket first,
  peg first, or together within `TOGETHER_STEPS`). On transfer the operator model's two
  hand-over points (6.4 cm apart as drawn) arrive 4-5 cm apart in the replay, and the
  clustering split the smaller one in two on seeds 0-19 (README, "Data").

Seeds 0-19, both tasks (the README's table): about 6 minutes with 2 workers on the shared
2-core machine.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing

import numpy as np

SEG_SAMPLES = 20
GAP_M = 0.03  # hand-over points farther apart than this (single linkage) are different modes
ARRIVE_M = 0.02
ARRIVE_SPEED_M = 0.0015
INSERT_M = 0.005
TOGETHER_STEPS = 5
LEFT_GRIP, RIGHT_GRIP = 6, 13
ARM_JOINTS = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]


def one(seed: int, task: str, operator: str):
    from alohakit.scripted import scripted_episode
    from alohakit.sim import SimSpec
    from alohakit.sim.human_operator import human_episode_len

    length = human_episode_len(task) if operator == "human" else None
    episode, info = scripted_episode(SimSpec(task, cameras=("top",), height=24, width=32, episode_len=length), seed,
                                     operator)
    return episode.action, episode.env_state, info["success"], info["final_reward"]


def crossing(signal: np.ndarray, rising: bool, after: int = 0) -> int:
    """First step >= after at which ``signal`` crosses 0.5 upwards (rising) or downwards."""
    hits = np.flatnonzero(signal[after:] > 0.5 if rising else signal[after:] < 0.5)
    if not hits.size:
        raise ValueError("gripper event not found")
    return after + int(hits[0])


def _arrival(pos: np.ndarray, after: int) -> int:
    """The end of the object's transport: the first step after its fastest (5-step mean)
    after ``after`` at which it moves less than ARRIVE_SPEED_M per step with its y, z within
    ARRIVE_M of where it ends (the insertion afterwards is a slow push along x)."""
    speed = np.convolve(np.linalg.norm(np.diff(pos, axis=0), axis=1), np.ones(5) / 5, mode="same")
    peak = after + int(np.argmax(speed[after:]))
    near = np.linalg.norm(pos[:-1, 1:3] - pos[-1, 1:3], axis=1) < ARRIVE_M
    hits = np.flatnonzero((speed[peak:] < ARRIVE_SPEED_M) & near[peak:])
    return peak + int(hits[0]) if hits.size else len(pos) - 1


def events(action: np.ndarray, env_state: np.ndarray, task: str) -> dict[str, int]:
    """Named event steps in task order (see the module docstring)."""
    left, right = action[:, LEFT_GRIP], action[:, RIGHT_GRIP]
    if task == "transfer_cube":
        r_open = crossing(right, True)
        r_close = crossing(right, False, r_open)
        l_open = crossing(left, True)
        l_close = crossing(left, False, l_open)
        return {"right opens": r_open, "left opens": l_open, "right grasps": r_close, "handover": l_close,
                "right lets go": crossing(right, True, r_close)}
    l_open, r_open = crossing(left, True), crossing(right, True)
    l_close, r_close = crossing(left, False, l_open), crossing(right, False, r_open)
    peg, socket = env_state[:, :3], env_state[:, 7:10]
    peg_at, socket_at = _arrival(peg, r_close), _arrival(socket, l_close)
    met = max(peg_at, socket_at)
    ins = np.flatnonzero(np.abs(peg[met:, 0] - peg[-1, 0]) < INSERT_M)
    return {"left opens": l_open, "right opens": r_open, "left grasps": l_close, "right grasps": r_close,
            "socket arrives": socket_at, "peg arrives": peg_at,
            "peg in": met + int(ins[0]) if ins.size else len(peg) - 1}


def phase_samples(length: int, ev: dict[str, int]) -> np.ndarray:
    """Step indices of the matched-phase grid: SEG_SAMPLES per segment between 0, the events
    (sorted, so that a pair that swaps order across episodes still gives a valid warp) and
    the last step."""
    knots = np.concatenate([[0.0], np.sort(list(ev.values())).astype(float), [length - 1.0]])
    fracs = np.arange(SEG_SAMPLES) / SEG_SAMPLES
    grid = [a + f * (b - a) for a, b in zip(knots, knots[1:]) for f in fracs] + [knots[-1]]
    return np.round(grid).astype(int)


def canonical_wrists(action: np.ndarray) -> tuple[np.ndarray, bool]:
    """``action`` with each arm's (roll, wrist angle, wrist rotate) in the configuration with
    |roll| <= pi / 2, and whether any step was flipped."""
    out = action.copy()
    flipped = False
    for base in (0, 7):
        roll = out[:, base + 3]
        flip = np.abs(roll) > np.pi / 2
        flipped |= bool(flip.any())
        sign = np.sign(roll[flip])
        out[flip, base + 3] -= sign * np.pi
        out[flip, base + 4] *= -1
        out[flip, base + 5] += sign * np.pi
    return out, flipped


def clusters(points: np.ndarray, gap: float = GAP_M) -> np.ndarray:
    """Single-linkage cluster label per point at distance ``gap``."""
    n = len(points)
    label = np.arange(n)
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(points[i] - points[j]) < gap:
                label[label == label[j]] = label[i]
    return np.unique(label, return_inverse=True)[1]


def modes(kept: list[tuple[np.ndarray, np.ndarray]], evs: list[dict[str, int]], task: str) -> list[tuple[str, int, float]]:
    """[(mode description, episodes, spread cm: max axis std within the mode)], largest first."""
    if task == "transfer_cube":
        points = np.stack([s[e["handover"], :3] for (_, s), e in zip(kept, evs)])
        keys = [f"cluster {c}" for c in clusters(points)]
    else:
        points, keys = [], []
        for (_, s), e in zip(kept, evs):
            met = max(e["peg arrives"], e["socket arrives"])
            points.append((s[met, :3] + s[met, 7:10]) / 2)
            lead = e["peg arrives"] - e["socket arrives"]
            keys.append("together" if abs(lead) <= TOGETHER_STEPS else "socket first" if lead > 0 else "peg first")
        points = np.stack(points)
        keys = [f"cluster {c}, {k}" for c, k in zip(clusters(points), keys)]
    out = []
    for key in dict.fromkeys(keys):
        members = points[[k == key for k in keys]]
        centre = ", ".join(f"{100 * v:.0f}" for v in members.mean(axis=0))
        out.append((f"{key} at ({centre}) cm", len(members), 100 * float(members.std(axis=0).max())))
    return sorted(out, key=lambda m: -m[1])


def stats(task: str, operator: str, episodes: int, workers: int) -> dict:
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        runs = pool.map(functools.partial(one, task=task, operator=operator), range(episodes))
    out = measure([(a, s) for a, s, ok, _ in runs if ok], task, episodes)
    out["final4"] = sum(ok and final == 4 for _, _, ok, final in runs)
    return out


def measure(kept: list[tuple[np.ndarray, np.ndarray]], task: str, attempts: int) -> dict:
    evs = [events(a, s, task) for a, s in kept]
    raw = np.stack([a[phase_samples(len(a), e)] for (a, _), e in zip(kept, evs)])
    canon = [canonical_wrists(a) for a, _ in kept]
    matched = np.stack([c[phase_samples(len(c), e)] for (c, _), e in zip(canon, evs)])
    return {"kept": f"{len(kept)}/{attempts}", "length": float(np.mean([len(a) for a, _ in kept])),
            "std": float(matched[..., ARM_JOINTS].std(axis=0).mean()),
            "raw_std": float(raw[..., ARM_JOINTS].std(axis=0).mean()),
            "flipped": sum(f for _, f in canon), "modes": modes(kept, evs, task),
            "events": {k: float(np.mean([e[k] for e in evs])) for k in evs[0]}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="both", choices=("transfer_cube", "insertion", "both"))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    tasks = ("transfer_cube", "insertion") if args.task == "both" else (args.task,)
    for task in tasks:
        print(f"\n{task}, seeds 0..{args.episodes - 1} per operator")
        print("| operator | kept after replay | mean length | action std at matched phase (rad) | "
              "raw (wrist flips left in) | wrist-flipped episodes | kept, final stage 4 | modes | "
              "modes: episodes, spread (cm) |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
        for operator in ("scripted", "human"):
            s = stats(task, operator, args.episodes, args.workers)
            found = "; ".join(f"{name}: {n}, {spread:.1f}" for name, n, spread in s["modes"])
            print(f"| {operator} | {s['kept']} | {s['length']:.0f} | {s['std']:.3f} | {s['raw_std']:.3f} | "
                  f"{s['flipped']} | {s['final4']} | {len(s['modes'])} | {found} |")
            print("  mean event steps: " + ", ".join(f"{k} {v:.0f}" for k, v in s["events"].items()))


if __name__ == "__main__":
    main()
