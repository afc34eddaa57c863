"""Overlapped inference (alohakit.policies.overlapped) on a pure-python env whose clock is
its step count at 50 Hz, with fake models that the env releases a set number of steps after
their observation: every action comes from the chunks a brute force says had arrived (each
at its true offset), the loop never waits for the model, the soft start is monotone from the
present pose, misses hold the last action, and the same arrivals give the same actions.
No figure here depends on how fast this machine runs the threads."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from alohakit.policies.overlapped import OverlappedPolicy
from alohakit.robot import DT

A = 14
HANG_S = 10.0  # a worker that has not answered a released query by then is a failure, not a wait


class SteppedModel:
    """Chunk of the observation at step s: row i = 1000 s + i in every entry (or a constant
    target). Each call blocks until the env releases it (`release`), so a chunk arrives at
    the step the test chooses, whatever the machine's speed."""

    def __init__(self, k: int, target: np.ndarray | None = None):
        self.k, self.target = k, target
        self.threads: set[str] = set()
        self._released = threading.Semaphore(0)

    def predict_chunk(self, obs: dict) -> np.ndarray:
        self.threads.add(threading.current_thread().name)
        if not self._released.acquire(timeout=HANG_S):
            raise TimeoutError("the env never released this query")
        s = int(obs["step"])
        return (np.tile(self.target, (self.k, 1)) if self.target is not None
                else 1000.0 * s + np.arange(self.k)[:, None] + np.zeros((self.k, A)))

    def release(self, policy: OverlappedPolicy) -> None:
        """Let the oldest waiting call return, and wait until its chunk is in the policy's queue."""
        self._released.release()
        done = threading.Event()
        for _ in range(int(HANG_S / 1e-3)):
            if not policy._results.empty():
                return
            done.wait(1e-3)
        raise AssertionError("the worker did not hand its chunk back")


class SteppedEnv:
    """Steps like the real env (send, then observe), its clock at step * DT; the query in
    flight is released `latency_steps` steps after its observation, so it arrives at that
    step. qpos holds the step number in its first entry so a fake model knows which
    observation it got."""

    def __init__(self, model: SteppedModel, latency_steps: int, start_pose: np.ndarray | None = None):
        self.model, self.latency_steps = model, latency_steps
        self.start_pose = np.zeros(A) if start_pose is None else start_pose
        self.actions: list[np.ndarray] = []
        self.now = 0.0

    def clock(self) -> float:
        return self.now

    def _obs(self, t: int) -> dict:
        qpos = self.start_pose.copy()
        qpos[0] = t if not self.start_pose.any() else qpos[0]
        return {"qpos": qpos, "images": {}, "env_state": np.zeros(0), "step": t}

    def run(self, policy: OverlappedPolicy, steps: int) -> np.ndarray:
        policy.reset()
        for t in range(steps):
            self.now = t * DT
            pending = policy._pending
            if pending is not None and t >= pending.step + self.latency_steps:
                self.model.release(policy)
            self.actions.append(policy.select_action(self._obs(t)))
        return np.array(self.actions)


def overlapped(model: SteppedModel, env_latency: int, **kw) -> tuple[OverlappedPolicy, SteppedEnv]:
    env = SteppedEnv(model, env_latency, start_pose=kw.pop("start_pose", None))
    return OverlappedPolicy(model, clock=env.clock, **kw), env


def brute_force(policy: OverlappedPolicy, model: SteppedModel, steps: int, m: float | None):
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
    k, steps, ramp, latency = 20, 60, 3, 4  # 4 periods: the paper preset's control step on a CPU
    model = SteppedModel(k)
    policy, env = overlapped(model, latency, temporal_ensemble_m=m, ramp_steps=ramp)
    actions = env.run(policy, steps)

    # The model ran in the worker thread, never in the control loop's.
    assert model.threads == {"overlapped-inference"}
    # A chunk is taken in at the step it arrived, and the planned delay is the first one's.
    arrived = [r for r in policy.records if r.arrived is not None]
    assert len(arrived) == (steps - 1) // latency and all(r.arrived == r.step + latency for r in arrived)
    # A new query goes out at the step its predecessor arrived: one in flight at a time.
    assert [r.step for r in policy.records[1:]] == [r.arrived for r in policy.records[:-1]]
    sources, expected = brute_force(policy, model, steps, m)
    assert policy.sources == sources
    first = next(t for t, e in enumerate(expected) if e is not None)
    assert first == policy.stats().delay_steps == latency and policy.stats().startup == first
    for t in range(first + ramp - 1, steps):  # after the soft start: exactly the brute force
        np.testing.assert_allclose(actions[t], expected[t], rtol=0, atol=1e-9)


def test_the_loop_never_waits_for_a_model_slower_than_planned_and_counts_its_late_steps():
    steps, latency, delay = 100, 4, 2
    model = SteppedModel(50)  # blocks until released: a loop that waited for it would hang
    policy, env = overlapped(model, latency, temporal_ensemble_m=0.01, delay_steps=delay)
    env.run(policy, steps)
    stats = policy.stats()
    assert stats.steps == steps and stats.queries == steps // latency and stats.chunks == stats.queries - 1
    assert stats.missed == 0 and stats.startup == latency
    # late: a step after the first use whose planned chunk (observed d steps before) was in flight
    late = sum(1 for t in range(latency, steps) for r in policy.records
               if r.step + delay <= t < (r.arrived if r.arrived is not None else steps))
    assert stats.late == late > 0
    assert stats.rate_hz == pytest.approx(1 / DT)  # the rate on the env's clock


def test_soft_start_ramps_monotonically_from_the_present_pose():
    rng = np.random.default_rng(0)
    present, target = rng.normal(size=A), rng.normal(size=A)
    ramp, latency = 5, 3
    policy, env = overlapped(SteppedModel(40, target=target), latency, ramp_steps=ramp, start_pose=present)
    actions = env.run(policy, 20)
    first = policy.stats().startup
    assert first == latency
    np.testing.assert_array_equal(actions[:first], np.tile(present, (first, 1)))  # hold until usable
    ramp_part = actions[first - 1 : first + ramp]  # present pose .. target
    steps = np.diff(ramp_part, axis=0)
    direction = np.sign(target - present)
    assert np.all(steps * direction >= -1e-12)  # every joint moves towards the target, never back
    np.testing.assert_allclose(steps, np.tile((target - present) / ramp, (ramp, 1)), atol=1e-12)
    np.testing.assert_allclose(actions[first + ramp - 1 :], np.tile(target, (20 - first - ramp + 1, 1)))


def test_a_step_no_chunk_covers_holds_the_last_action_and_counts_a_miss():
    model = SteppedModel(8)  # chunks of 8 steps, 6 steps apart, used from their arrival: 2 steps each
    policy, env = overlapped(model, 6, delay_steps=5, ramp_steps=0)
    actions = env.run(policy, 40)
    stats = policy.stats()
    assert stats.missed > 0
    for t in range(1, 40):
        if not policy.sources[t] and t > stats.startup:
            np.testing.assert_array_equal(actions[t], actions[t - 1])
    assert stats.missed + stats.startup == sum(1 for s in policy.sources if not s)


def test_the_same_arrivals_give_the_same_actions_every_run():
    k, steps, m = 10, 30, 0.05
    runs = []
    for _ in range(2):
        model = SteppedModel(k)
        policy, env = overlapped(model, 1, temporal_ensemble_m=m, delay_steps=1, ramp_steps=2)
        runs.append(env.run(policy, steps))
        stats = policy.stats()
        assert stats.late == 0 and stats.missed == 0 and stats.startup == 1
        # every step's chunk arrived at the next step: all of the last k-1 are used
        assert policy.sources[5] == (0, 1, 2, 3, 4) and policy.sources[20] == tuple(range(11, 20))
        model.release(policy)  # the last query's, so that the worker can stop
        policy.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_policy_without_chunks_and_a_failing_model_are_refused():
    class OneStep:
        def select_action(self, obs):
            return np.zeros(A)

    with pytest.raises(ValueError, match="predict_chunk"):
        OverlappedPolicy(OneStep())
    with pytest.raises(ValueError, match="delay_steps"):
        OverlappedPolicy(SteppedModel(5), delay_steps=0)

    class Broken(SteppedModel):
        def predict_chunk(self, obs):
            super().predict_chunk(obs)
            raise KeyError("no camera")

    model = Broken(5)
    policy = OverlappedPolicy(model)
    obs = {"qpos": np.zeros(A), "step": 0}
    policy.select_action(obs)
    model.release(policy)
    with pytest.raises(RuntimeError, match="step 0") as info:
        policy.select_action(obs)
    assert isinstance(info.value.__cause__, KeyError)


def test_a_chunk_of_the_previous_rollout_is_dropped_at_reset():
    model = SteppedModel(10)
    policy, env = overlapped(model, 1, delay_steps=1)
    policy.select_action({"qpos": np.zeros(A), "step": 70})  # in flight when the rollout ends
    actions = env.run(policy, 12)  # its release comes first: it arrives during this rollout
    assert all(s < 12 for sources in policy.sources for s in sources)
    assert np.abs(actions).max() < 70_000  # no row of the stale chunk (70 000 + i) was executed
    assert actions.shape == (12, A) and policy.stats().chunks == len(policy.records) - 1
