"""Overlapped inference (alohakit.policies.overlapped) on a pure-python env paced at 50 Hz
by the robot's deadline timer, with fake models that sleep: the loop keeps its period,
every action comes from the chunks a brute force says had arrived (each at its true
offset), the soft start is monotone from the present pose, misses hold the last action,
and an instant model gives the same actions every run."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from alohakit.hardware.loop import DeadlineLoop
from alohakit.policies.overlapped import OverlappedPolicy

A = 14


class PacedEnv:
    """Steps at 50 Hz like the real env (send, wait for the slot, observe); qpos holds the
    step number in its first entry so a fake model knows which observation it got."""

    def __init__(self, start_pose: np.ndarray | None = None):
        self.start_pose = np.zeros(A) if start_pose is None else start_pose
        self.actions: list[np.ndarray] = []

    def _obs(self, t: int) -> dict:
        qpos = self.start_pose.copy()
        qpos[0] = t if not self.start_pose.any() else qpos[0]
        return {"qpos": qpos, "images": {}, "env_state": np.zeros(0), "step": t}

    def run(self, policy, steps: int) -> np.ndarray:
        policy.reset()
        ticks = iter(DeadlineLoop())
        next(ticks)
        obs = self._obs(0)
        for t in range(steps):
            self.actions.append(policy.select_action(obs))
            next(ticks)
            obs = self._obs(t + 1)
        return np.array(self.actions)


class FakeChunks:
    """Chunk of the observation at step s: row i = 1000 s + i in every entry (or a
    constant target), after ``latency_s`` of sleep; records when each chunk was done."""

    def __init__(self, k: int, latency_s: float, target: np.ndarray | None = None):
        self.k, self.latency_s, self.target = k, latency_s, target
        self.done: dict[int, float] = {}
        self.threads: set[str] = set()

    def predict_chunk(self, obs: dict) -> np.ndarray:
        self.threads.add(threading.current_thread().name)
        if self.latency_s:
            time.sleep(self.latency_s)
        s = int(obs["step"])
        chunk = (np.tile(self.target, (self.k, 1)) if self.target is not None
                 else 1000.0 * s + np.arange(self.k)[:, None] + np.zeros((self.k, A)))
        self.done[s] = time.perf_counter()
        return chunk


def brute_force(policy: OverlappedPolicy, model: FakeChunks, steps: int, m: float | None):
    """The chunk sources and actions of every step, from the records alone: chunk s is usable
    at step t when it had arrived, t >= s + d and t < s + k; its row t - s is used."""
    d, k = policy.stats().delay_steps, model.k
    arrived = {r.step: r.arrived for r in policy.records if r.arrived is not None}
    sources, actions = [], []
    for t in range(steps):
        used = [s for s, a in sorted(arrived.items()) if max(s + d, a) <= t < s + k]
        sources.append(tuple(used))
        if not used:
            actions.append(None)
            continue
        rows = np.array([1000.0 * s + (t - s) for s in used])
        if m is None:
            actions.append(rows[-1])
        else:
            w = np.exp(-m * (np.array(used) - used[0]))
            actions.append((w * rows).sum() / w.sum())
    return sources, actions


@pytest.mark.parametrize("m", [None, 0.1])
def test_actions_come_from_the_chunks_that_had_arrived_at_their_true_offsets(m):
    k, steps, ramp = 20, 60, 3
    model = FakeChunks(k, latency_s=0.07)  # 3.5 periods: the paper preset's control step on a CPU
    policy = OverlappedPolicy(model, temporal_ensemble_m=m, ramp_steps=ramp)
    actions = PacedEnv().run(policy, steps)
    times = policy._times

    # The model ran in the worker thread, never in the control loop's.
    assert model.threads == {"overlapped-inference"}
    # A chunk is taken in at the first step after the worker finished it (2 ms of slack
    # for the hand-over between the threads).
    for r in policy.records:
        if r.arrived is not None:
            assert model.done[r.step] <= times[r.arrived] + 2e-3
            assert model.done[r.step] > times[r.arrived - 1] - 2e-3
    # A new query goes out at the step its predecessor arrived: one in flight at a time.
    assert [r.step for r in policy.records[1:]] == [r.arrived for r in policy.records[:-1]]
    sources, expected = brute_force(policy, model, steps, m)
    assert policy.sources == sources
    first = next(t for t, e in enumerate(expected) if e is not None)
    assert first == policy.stats().delay_steps and policy.stats().startup == first
    for t in range(first + ramp - 1, steps):  # after the soft start: exactly the brute force
        np.testing.assert_allclose(actions[t], expected[t], rtol=0, atol=1e-9)


def test_the_loop_keeps_its_period_while_a_slow_model_runs():
    model = FakeChunks(50, latency_s=0.08)
    policy = OverlappedPolicy(model, temporal_ensemble_m=0.01)
    PacedEnv().run(policy, 100)
    stats = policy.stats()
    assert stats.chunks >= 15  # one every 4-5 steps
    assert max(policy.latencies_s) < 0.02  # select_action never waited for an 80 ms model
    assert stats.rate_hz > 48 and stats.missed == 0
    assert stats.late <= 10  # only when the machine delays the worker past the planned step
    assert stats.steps == 100 and stats.queries == stats.chunks + (1 if policy._pending else 0)


def test_soft_start_ramps_monotonically_from_the_present_pose():
    rng = np.random.default_rng(0)
    present, target = rng.normal(size=A), rng.normal(size=A)
    ramp = 5
    policy = OverlappedPolicy(FakeChunks(40, 0.05, target=target), ramp_steps=ramp)
    actions = PacedEnv(start_pose=present).run(policy, 20)
    first = policy.stats().startup
    assert first >= 1
    np.testing.assert_array_equal(actions[:first], np.tile(present, (first, 1)))  # hold until usable
    ramp_part = actions[first - 1 : first + ramp]  # present pose .. target
    steps = np.diff(ramp_part, axis=0)
    direction = np.sign(target - present)
    assert np.all(steps * direction >= -1e-12)  # every joint moves towards the target, never back
    np.testing.assert_allclose(steps, np.tile((target - present) / ramp, (ramp, 1)), atol=1e-12)
    np.testing.assert_allclose(actions[first + ramp - 1 :], np.tile(target, (20 - first - ramp + 1, 1)))


def test_a_step_no_chunk_covers_holds_the_last_action_and_counts_a_miss():
    model = FakeChunks(8, latency_s=0.1)  # chunks of 8 steps, 5 or more steps apart
    policy = OverlappedPolicy(model, delay_steps=5, ramp_steps=0)
    actions = PacedEnv().run(policy, 40)
    stats = policy.stats()
    assert stats.missed > 0
    for t in range(1, 40):
        if not policy.sources[t] and t > stats.startup:
            np.testing.assert_array_equal(actions[t], actions[t - 1])
    assert stats.missed + stats.startup == sum(1 for s in policy.sources if not s)


def test_an_instant_model_gives_the_same_actions_every_run():
    k, steps, m = 10, 30, 0.05
    runs = []
    for _ in range(2):
        policy = OverlappedPolicy(FakeChunks(k, 0.0), temporal_ensemble_m=m, delay_steps=1, ramp_steps=2)
        runs.append(PacedEnv().run(policy, steps))
        stats = policy.stats()
        assert stats.late == 0 and stats.missed == 0 and stats.startup == 1
        # every step's chunk arrived before the next step: all of the last k-1 are used
        assert policy.sources[5] == (0, 1, 2, 3, 4) and policy.sources[20] == tuple(range(11, 20))
        policy.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_policy_without_chunks_and_a_failing_model_are_refused():
    class OneStep:
        def select_action(self, obs):
            return np.zeros(A)

    with pytest.raises(ValueError, match="predict_chunk"):
        OverlappedPolicy(OneStep())
    with pytest.raises(ValueError, match="delay_steps"):
        OverlappedPolicy(FakeChunks(5, 0), delay_steps=0)

    class Broken(FakeChunks):
        def predict_chunk(self, obs):
            raise KeyError("no camera")

    policy = OverlappedPolicy(Broken(5, 0))
    obs = {"qpos": np.zeros(A), "step": 0}
    policy.select_action(obs)
    time.sleep(0.05)
    with pytest.raises(RuntimeError, match="step 0") as info:
        policy.select_action(obs)
    assert isinstance(info.value.__cause__, KeyError)


def test_a_chunk_of_the_previous_rollout_is_dropped_at_reset():
    model = FakeChunks(10, latency_s=0.05)
    policy = OverlappedPolicy(model, delay_steps=1)
    policy.select_action({"qpos": np.zeros(A), "step": 7})  # in flight when the rollout ends
    policy.reset()
    actions = PacedEnv().run(policy, 12)
    assert all(r.step != 7 for r in policy.records)
    assert all(s != (7,) for s in policy.sources)
    assert actions.shape == (12, A)
