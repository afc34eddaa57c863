"""PolicyClock: a policy's timings leave out the sim's render of the lazy camera images,
which happens inside the policy's first read of them (sim.render.LazyImages)."""

from __future__ import annotations

import types
from collections.abc import Mapping

import numpy as np
import pytest
import torch

import alohakit.policies.base as base
from alohakit.policies.act import build_act
from alohakit.policies.act_policy import ACTPolicy
from alohakit.policies.base import PolicyClock
from alohakit.policies.baselines.configs import make_baseline_config
from alohakit.policies.baselines.convmlp import ConvMLPPolicy, build_convmlp

RENDER_S = 3600.0  # far above any real work, so that a render left in shows


class FakeTime:
    """A clock only the test moves."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


class RenderingImages(Mapping):
    """LazyImages' contract: the first read renders (here: moves the fake clock by RENDER_S)
    and sets render_seconds."""

    def __init__(self, images: dict[str, np.ndarray], clock: FakeTime) -> None:
        self._images, self._clock, self.render_seconds = images, clock, 0.0

    def __getitem__(self, camera: str) -> np.ndarray:
        if self.render_seconds == 0.0:
            self._clock.now += RENDER_S
            self.render_seconds = RENDER_S
        return self._images[camera]

    def __iter__(self):
        return iter(self._images)

    def __len__(self) -> int:
        return len(self._images)


@pytest.fixture
def clock(monkeypatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(base, "time", types.SimpleNamespace(perf_counter=fake.perf_counter))
    return fake


def _obs(cameras, size, clock: FakeTime, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    images = {cam: rng.integers(0, 256, (*size, 3), dtype=np.uint8) for cam in cameras}
    return {"qpos": rng.normal(size=14), "qvel": np.zeros(14), "images": RenderingImages(images, clock)}


def test_the_clock_counts_the_policy_and_not_the_render(clock):
    obs = _obs(("top",), (8, 8), clock)
    timer = PolicyClock(obs)
    clock.now += 2.5  # the policy's own work
    obs["images"]["top"]  # the render, inside the policy's time
    clock.now += 0.5
    assert timer.seconds() == 3.0
    assert PolicyClock({"qpos": np.zeros(14), "images": {}}).seconds() == 0.0  # real cameras: nothing to take out


def test_act_and_the_chunked_baselines_time_their_queries_without_the_render(clock, tiny_config):
    torch.manual_seed(0)
    act_cfg = tiny_config(chunk_size=3, cameras=("top",))
    stats = {key: {"mean": [0.0] * 14, "std": [1.0] * 14} for key in ("qpos", "action")}
    act = ACTPolicy(build_act(act_cfg), act_cfg, stats)
    mlp_cfg = make_baseline_config("convmlp", "cpu", cameras=("top",), image_size=(32, 32), chunk_size=3,
                                   hidden_dim=16)
    mlp = ConvMLPPolicy(build_convmlp(mlp_cfg), mlp_cfg, stats)
    for policy, size in ((act, act_cfg.image_size), (mlp, mlp_cfg.image_size)):
        policy.reset()
        for t in range(4):  # queries at t = 0 and 3
            obs = _obs(("top",), size, clock, seed=t)
            policy.select_action(obs)
            assert obs["images"].render_seconds == (RENDER_S if t % 3 == 0 else 0.0)  # read only to query
        assert policy.query_latencies_s == [0.0, 0.0] and policy.latencies_s == [0.0] * 4
