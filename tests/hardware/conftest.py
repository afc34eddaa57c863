"""Shared fixtures: the shipped rig emulated on real pseudo-terminals."""

import contextlib

import pytest

from alohakit.hardware.session import ceremony
from alohakit.hardware.arm import open_arms
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig
from alohakit.hardware.safety import GuardedArm


@contextlib.contextmanager
def _guarded_rig(trajectory=None, timeout_ms=100, retries=3, time_constant_s=0.03, **options):
    """(emulated rig, {name: emulator}, [leader_l, leader_r], [follower_l, follower_r]).

    The bus timeout is longer than the 10 ms default: the emulator threads share two
    loaded cores with other work while the tests run. The motors respond with a 30 ms
    lag, so the 5 degree step clamp allows them about 3 rad/s.
    """
    with emulated_rig(load_rig(), trajectory, time_constant_s=time_constant_s, **options) as (rig, emus):
        specs = [*rig.pair("leader"), *rig.pair("follower")]
        with open_arms(specs, timeout_ms=timeout_ms, retries=retries) as arms:
            g = [GuardedArm(a, rig.safety) for a in arms]
            yield rig, emus, g[:2], g[2:]


@pytest.fixture
def guarded_rig():
    """The context manager that emulates the shipped rig: ``with guarded_rig(...) as ...``."""
    return _guarded_rig


@pytest.fixture
def quick_ceremony(monkeypatch):
    """Shorter ceremony moves than the opening's 1.5 s / 0.5 s (START_MOVE_S, GRIPPER_MOVE_S), to keep the tests short."""
    monkeypatch.setattr(ceremony, "START_MOVE_S", 0.3)
    monkeypatch.setattr(ceremony, "GRIPPER_MOVE_S", 0.1)
    monkeypatch.setattr(ceremony, "REST_MOVE_S", 0.3)
