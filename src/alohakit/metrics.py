"""Success statistics of rollouts: the figures the paper reports and the results JSON.

Success rate with its 95 % Wilson interval, the success of each stage (the paper's
Table 1 columns, which the task registry ``alohakit.sim.suite`` lists as each task's
milestones), mean return and the policy's latency per step.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from alohakit.robot import MAX_REWARD

#: Two-sided 95 % normal quantile.
Z_95 = 1.959963984540054


@dataclass
class Rollout:
    """The outcome of one rollout.

    Attributes:
        seed: the env's reset seed (sets the object pose in the sim).
        max_reward: highest reward stage reached (0..MAX_REWARD).
        success: ``max_reward == MAX_REWARD`` in the sim; the operator's verdict on the robot.
        episode_return: sum of the per-step rewards.
        steps: steps executed.
        latencies_s: (steps,) wall time of each ``policy.select_action`` call.
        video: path of the rollout's video, if one was written.
        policy_stats: the policy's own figures of the rollout, when it reports them
            (``policy.rollout_stats()``; `alohakit.policies.overlapped`: loop rate, late
            chunks, misses).
        unstable_steps: steps in which the sim diverged and MuJoCo reset its state (the
            env's ``info["unstable_steps"]``; no stage counts after the first). 0 for an
            env that does not report it (the real robot).
    """

    seed: int
    max_reward: int
    success: bool
    episode_return: float
    steps: int
    latencies_s: np.ndarray
    video: str | None = None
    policy_stats: dict | None = None
    unstable_steps: int = 0


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    The interval is the set of p for which the score test does not reject:
    ``(k/n - p)**2 <= z**2 * p * (1 - p) / n``. Unlike the normal approximation it stays
    inside [0, 1] and is not empty at 0 or n successes, which matter at 50 rollouts.

    Args:
        successes: k, 0 <= k <= n.
        n: number of trials, > 0.
        z: normal quantile (1.96 for 95 %).

    Returns:
        (low, high).
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n and n >= 1, got {successes}/{n}")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # Clip rounding noise at k = 0 or n, where the exact bound is 0 or 1.
    return max(0.0, center - half), min(1.0, center + half)


def summarize(task: str, rollouts: Sequence[Rollout]) -> dict[str, Any]:
    """The figures of a set of rollouts, as written to the results JSON.

    Args:
        task: the task; the stage figures exist only for the sim tasks, whose rewards
            count stages. A real task's rollouts carry the operator's verdict in
            ``success`` and no stages.
        rollouts: at least one.

    Returns:
        A dict with ``episodes``, ``successes``, ``success_rate``, ``success_ci95``
        (Wilson, [low, high]), ``stages`` (Table 1 column -> fraction of rollouts that
        reached it), ``reward_reached`` (stage 1..MAX_REWARD -> fraction), ``mean_return``,
        ``unstable_rollouts`` (rollouts in which the sim diverged), ``latency_ms`` (``mean``
        and ``p99`` over all steps of all rollouts, and ``max``).
    """
    if not rollouts:
        raise ValueError("summarize needs at least one rollout")
    # The registry imports MuJoCo; only a summary needs it, not the readers of Rollout.
    from alohakit.sim.suite import SUITE

    info = SUITE.get(task)
    n = len(rollouts)
    max_rewards = np.array([r.max_reward for r in rollouts])
    successes = int(sum(r.success for r in rollouts))
    low, high = wilson_interval(successes, n)
    latencies_ms = np.concatenate([r.latencies_s for r in rollouts]) * 1e3
    return {
        "episodes": n,
        "successes": successes,
        "success_rate": successes / n,
        "success_ci95": [low, high],
        "stages": {name: float(np.mean(max_rewards >= stage)) for name, stage in (info.milestones if info else ())},
        "reward_reached": (
            {str(s): float(np.mean(max_rewards >= s)) for s in range(1, MAX_REWARD + 1)} if info else {}
        ),
        "mean_return": float(np.mean([r.episode_return for r in rollouts])),
        "unstable_rollouts": sum(r.unstable_steps > 0 for r in rollouts),
        "latency_ms": {
            "mean": float(latencies_ms.mean()) if latencies_ms.size else 0.0,
            "p99": float(np.percentile(latencies_ms, 99)) if latencies_ms.size else 0.0,
            "max": float(latencies_ms.max()) if latencies_ms.size else 0.0,
        },
    }


def results_dict(task: str, rollouts: Sequence[Rollout], settings: dict[str, Any]) -> dict[str, Any]:
    """The results JSON: ``settings`` (what was evaluated and how), the summary figures
    (:func:`summarize`), the video paths and one entry per rollout."""
    return {
        "task": task,
        "settings": settings,
        **summarize(task, rollouts),
        "videos": [r.video for r in rollouts if r.video is not None],
        "rollouts": [
            {
                "seed": r.seed,
                "success": r.success,
                "max_reward": r.max_reward,
                "return": r.episode_return,
                "steps": r.steps,
                "unstable_steps": r.unstable_steps,
                "latency_ms_mean": float(r.latencies_s.mean() * 1e3) if r.steps else 0.0,
                **({"policy_stats": r.policy_stats} if r.policy_stats is not None else {}),
            }
            for r in rollouts
        ],
    }


def write_results(path: str | Path, results: dict[str, Any]) -> None:
    """Write ``results`` as indented JSON, atomically (temporary file renamed in place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(path)
