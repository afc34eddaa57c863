"""The stochastic operator model (alohakit.sim.human_operator), record-sim --operator human, and the
scripted plan with its push (--operator scripted-push)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from alohakit.commands.record_sim import add_arguments, config_from_args
from alohakit.data.hdf5 import EpisodeFile
from alohakit.record_sim import RecordConfig, record
from alohakit.robot import FPS
from alohakit.sim import SimSpec
from alohakit.scripted import scripted_episode
from alohakit.sim import task_info
from alohakit.sim.human_operator import (LAYOUTS, MODES, TREMOR_BAND_HZ, TREMOR_STD_M, HumanOperator, _tremor,
                                         pressed)
from alohakit.sim.spec import FieldError

CUBE = np.array([0.05, 0.5, 0.05, 1, 0, 0, 0])
PEG_SOCKET = np.array([0.15, 0.5, 0.05, 1, 0, 0, 0, -0.15, 0.5, 0.05, 1, 0, 0, 0])
START = np.array([[-0.31, 0.5, 0.29, 1, 0, 0, 0], [0.31, 0.5, 0.29, 1, 0, 0, 0]])


def actions(task, seed, pose):
    op = HumanOperator(task, pose, START, seed)
    return op, np.stack([op.action(t) for t in range(op.episode_len)])


@pytest.mark.parametrize("task,pose,length", [("transfer_cube", CUBE, 400), ("insertion", PEG_SOCKET, 500)])
def test_each_seed_draws_its_own_episode_and_the_same_seed_the_same(task, pose, length):
    op, a = actions(task, 3, pose)
    assert a.shape == (length, 16) and np.isfinite(a).all()
    np.testing.assert_array_equal(a, actions(task, 3, pose)[1])
    assert np.abs(a - actions(task, 4, pose)[1]).max() > 0.01
    # both modes of the task appear among 20 episodes
    assert {HumanOperator(task, pose, START, s).mode for s in range(20)} == set(MODES[task])


def test_time_warp_is_monotone_and_ends_the_plan_inside_the_episode():
    for seed in range(10):
        op = HumanOperator("transfer_cube", CUBE, START, seed)
        times = np.array([op.plan_time(t) for t in range(op.episode_len)])
        assert times[0] == 0 and (np.diff(times) >= 0).all()
        assert times[-1] == op.knots[-1] == 400  # the scripted plan's last waypoint is reached
        assert 0 < op.pauses.sum() or seed  # pauses are drawn (0-2 per episode)


def test_tremor_is_band_limited_at_its_amplitude():
    noise = _tremor(np.random.default_rng(0), 400)
    assert noise.shape == (400, 2, 3) and noise.std() == pytest.approx(TREMOR_STD_M)
    power = np.abs(np.fft.rfft(noise, axis=0)) ** 2
    freqs = np.fft.rfftfreq(400, 1 / FPS)
    outside = (freqs < TREMOR_BAND_HZ[0]) | (freqs > TREMOR_BAND_HZ[1])
    assert power[outside].sum() < 1e-9 * power.sum()


def test_the_transfer_carries_the_cube_no_faster_than_the_script():
    """Lift, carry and hand-over at >= CAREFUL_STRETCH x the plan's duration (at the drawn pace
    8 of 20 replays dropped the cube after the hand-over); the plan still ends in the episode."""
    from alohakit.sim.human_operator import CAREFUL_STRETCH, LAYOUTS

    lo, hi = LAYOUTS["transfer_cube"].careful
    for seed in range(10):
        op = HumanOperator("transfer_cube", CUBE, START, seed)
        slow = (op.knots[:-1] >= lo) & (op.knots[1:] <= hi)
        assert slow.sum() == 4
        assert (op.durations[slow] >= CAREFUL_STRETCH * np.diff(op.knots)[slow] - 1e-9).all()
        assert (op.durations > 0).all() and op.starts[-1] + op.pauses[-1] + op.durations[-1] < op.episode_len


@pytest.mark.parametrize("task,pose", [("transfer_cube", CUBE), ("insertion", PEG_SOCKET)])
def test_the_hands_steady_for_the_fine_phase(task, pose):
    """Full tremor in free space, STEADY_SHARE of it from the hand-over / insertion on (at
    full amplitude the peg missed the hole in 7 of 20 insertions)."""
    from alohakit.sim.human_operator import LAYOUTS, STEADY_RAMP, STEADY_SHARE

    op = HumanOperator(task, pose, START, 3)
    steady = LAYOUTS[task].steady
    assert op.tremor_scale(0) == op.tremor_scale(steady) == 1.0
    assert op.tremor_scale(steady + STEADY_RAMP / 2) == pytest.approx((1 + STEADY_SHARE) / 2)
    assert op.tremor_scale(steady + STEADY_RAMP) == op.tremor_scale(10_000) == STEADY_SHARE


def test_handover_point_differs_between_the_modes():
    ends = {}
    for seed in range(20):
        op = HumanOperator("transfer_cube", CUBE, START, seed)
        ends.setdefault(op.mode, []).append(op.arms[1][0][5].xyz)  # right hand at the hand-over
    (a, b) = (np.mean(v, axis=0) for v in ends.values())
    assert np.linalg.norm(a - b) > 0.05


def test_options_default_the_human_episode_length_and_check_the_operator():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--task", "insertion", "--episodes", "1", "--out", "x", "--operator", "human"])
    assert config_from_args(args).sim.episode_len == 500 and config_from_args(args).operator == "human"
    args = parser.parse_args(["--task", "insertion", "--episodes", "1", "--out", "x"])
    assert config_from_args(args).sim.episode_len == 400 and config_from_args(args).operator == "scripted"
    with pytest.raises(FieldError, match="operator"):
        RecordConfig(SimSpec("insertion"), episodes=1, operator="robot")


def test_records_a_human_episode_that_succeeds_after_the_replay(tmp_path):
    spec = SimSpec("transfer_cube", cameras=("top",), height=24, width=32)
    manifest = record(tmp_path, RecordConfig(spec, episodes=1, operator="human"), workers=1, progress=False)
    assert manifest["operator"] == "human" and manifest["kept"] == 1
    with EpisodeFile(tmp_path / "episode_0.hdf5") as f:
        assert f.length == 400 and f.attrs["operator"] == "human" and f.attrs["success"]
    assert json.loads((tmp_path / "manifest.json").read_text())["operator"] == "human"


def test_scripted_push_presses_only_the_insertion_from_its_push_waypoint():
    plans = task_info("insertion").waypoints(PEG_SOCKET, START)
    pushed = pressed("insertion", plans)
    index, amount = LAYOUTS["insertion"].push
    for arm, sign in ((0, 1.0), (1, -1.0)):  # the left hand moves +x, the right -x: together
        for i, (w, p) in enumerate(zip(plans[arm], pushed[arm])):
            dx = sign * amount if i >= index else 0.0
            np.testing.assert_allclose(np.subtract(p.xyz, w.xyz), (dx, 0.0, 0.0), atol=1e-12)
            assert (p.t, p.quat, p.gripper) == (w.t, w.quat, w.gripper)
    with pytest.raises(ValueError, match="only insertion"):
        pressed("transfer_cube", task_info("transfer_cube").waypoints(CUBE, START))
    with pytest.raises(FieldError, match="operator"):
        RecordConfig(SimSpec("transfer_cube"), episodes=1, operator="scripted-push")


def test_a_scripted_push_insertion_holds_the_pin_to_the_last_step_where_the_plain_script_springs_back():
    spec = SimSpec("insertion", cameras=())
    plain, plain_info = scripted_episode(spec, 0)
    episode, info = scripted_episode(spec, 0, "scripted-push")
    assert plain_info["max_reward"] == 4 and plain_info["final_reward"] < 4  # seed 0 touches, then springs back
    assert info["success"] and info["final_reward"] == 4 and episode.attrs["operator"] == "scripted-push"
    assert len(episode) == 400
