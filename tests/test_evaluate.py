"""Evaluation: statistics against brute force, and the rollout machinery in the real sim
with policies that must succeed (replaying a scripted episode) or must fail (standing still).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
import pytest

from alohakit import evaluate as ev
from alohakit import metrics
from alohakit.robot import start_qpos
from alohakit.sim.spec import SimSpec


# --- statistics -----------------------------------------------------------------------


def _wilson_brute_force(k: int, n: int, z: float = metrics.Z_95) -> tuple[float, float]:
    """Invert the score test on a fine grid: the p with (k/n - p)^2 <= z^2 p (1-p) / n."""
    p = np.linspace(0.0, 1.0, 2_000_001)
    inside = p[(k / n - p) ** 2 <= z * z * p * (1 - p) / n]
    return float(inside.min()), float(inside.max())


@pytest.mark.parametrize("k,n", [(0, 50), (1, 50), (25, 50), (43, 50), (49, 50), (50, 50), (0, 1), (1, 1), (3, 7)])
def test_wilson_interval_matches_score_test_inversion(k, n):
    low, high = metrics.wilson_interval(k, n)
    bf_low, bf_high = _wilson_brute_force(k, n)
    assert low == pytest.approx(bf_low, abs=2e-6)
    assert high == pytest.approx(bf_high, abs=2e-6)
    assert 0.0 <= low <= k / n <= high <= 1.0


@pytest.mark.parametrize("k,n", [(-1, 5), (6, 5), (0, 0)])
def test_wilson_interval_rejects_bad_counts(k, n):
    with pytest.raises(ValueError, match="successes"):
        metrics.wilson_interval(k, n)


def _rollout(seed: int, max_reward: int, ret: float, latencies_ms: list[float]) -> metrics.Rollout:
    lat = np.array(latencies_ms) / 1e3
    return metrics.Rollout(seed, max_reward, max_reward == 4, ret, len(lat), lat)


@pytest.mark.parametrize(
    "task,expected",
    [
        ("transfer_cube", {"Touched": 0.8, "Lifted": 0.6, "Transfer": 0.2}),
        ("insertion", {"Grasp": 0.6, "Contact": 0.4, "Insert": 0.2}),
    ],
)
def test_summarize_maps_stages_to_table1_columns(task, expected):
    rollouts = [
        _rollout(0, 0, 0.0, [1.0, 2.0]),
        _rollout(1, 1, 10.0, [3.0]),
        _rollout(2, 2, 20.0, [4.0, 5.0]),
        _rollout(3, 3, 30.0, [6.0]),
        _rollout(4, 4, 40.0, [7.0, 8.0, 9.0, 10.0]),
    ]
    s = metrics.summarize(task, rollouts)
    assert s["stages"] == pytest.approx(expected)
    assert s["reward_reached"] == pytest.approx({"1": 0.8, "2": 0.6, "3": 0.4, "4": 0.2})
    assert (s["episodes"], s["successes"], s["success_rate"]) == (5, 1, 0.2)
    assert s["success_ci95"] == pytest.approx(list(metrics.wilson_interval(1, 5)))
    assert s["mean_return"] == pytest.approx(20.0)
    all_ms = np.arange(1.0, 11.0)
    assert s["latency_ms"]["mean"] == pytest.approx(all_ms.mean())
    assert s["latency_ms"]["p99"] == pytest.approx(np.percentile(all_ms, 99))
    assert s["latency_ms"]["max"] == pytest.approx(10.0)


def test_summarize_gives_no_stages_for_a_real_task_and_rejects_empty_input():
    judged = _rollout(0, 0, 0.0, [1.0])
    judged.success = True  # the operator's verdict; the robot reports no reward
    s = metrics.summarize("slot_battery", [judged, _rollout(1, 0, 0.0, [1.0])])
    assert (s["successes"], s["stages"], s["reward_reached"]) == (1, {}, {})
    with pytest.raises(ValueError, match="sim task"):
        SimSpec("slot_battery")
    with pytest.raises(ValueError, match="at least one"):
        metrics.summarize("transfer_cube", [])


def test_rollout_seeds_are_consecutive_and_disjoint_from_training():
    assert ev.rollout_seeds(100, 3, training_seeds=range(50)) == [100, 101, 102]
    with pytest.raises(ValueError, match="include 2 seeds of the training episodes"):
        ev.rollout_seeds(48, 5, training_seeds=range(50))
    with pytest.raises(ValueError, match="episodes must be"):
        ev.rollout_seeds(0, 0)


# --- the machinery in the real sim ------------------------------------------------------
# Policies are module-level classes so spawned workers can unpickle their factories.

TASK = "transfer_cube"
SEED = 7
SMALL = dict(height=48, width=64)


class ReplayPolicy:
    """Replays a fixed action sequence, closed to nothing: the scripted episode's joint
    targets for one seed, which succeed when the env is reset with that seed."""

    def __init__(self, actions: np.ndarray):
        self._actions = actions
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def select_action(self, obs) -> np.ndarray:
        assert obs["qpos"].shape == (14,)
        action = self._actions[min(self._t, len(self._actions) - 1)]
        self._t += 1
        return action


@dataclass(frozen=True)
class ReplayFactory:
    task: str
    seed: int
    episode_len: int

    def __call__(self) -> ReplayPolicy:
        from alohakit.scripted import scripted_episode

        episode, info = scripted_episode(SimSpec(self.task, cameras=(), episode_len=self.episode_len), self.seed)
        assert info["success"], "the scripted demonstration itself failed; the test needs one that succeeds"
        return ReplayPolicy(episode.action)


class StandStill:
    """Holds the start pose: never touches anything."""

    def reset(self) -> None:
        pass

    def select_action(self, obs) -> np.ndarray:
        return start_qpos()


def test_replaying_the_scripted_actions_succeeds_and_standing_still_fails():
    spec = SimSpec(TASK, cameras=(), episode_len=400, **SMALL)
    (replay,) = ev.evaluate(ReplayFactory(TASK, SEED, 400), spec, [SEED])
    assert replay.success and replay.max_reward == 4 and replay.steps == 400
    assert replay.latencies_s.shape == (400,)
    (still,) = ev.evaluate(StandStill, spec, [SEED])
    assert not still.success and still.max_reward == 0 and still.episode_return == 0.0
    # The return is the sum of per-step rewards: at most 4 per step, and a success
    # holds reward 4 for a while after the hand-over.
    assert 4 * 10 < replay.episode_return <= 4 * 400


class DivergeAt:
    """Holds the start pose, and at one step drives the sim's state beyond MuJoCo's limits
    (as a policy whose commands blow the physics up would)."""

    def __init__(self, env, step: int):
        self._env, self._step, self._t = env, step, 0

    def reset(self) -> None:
        self._t = 0

    def select_action(self, obs) -> np.ndarray:
        if self._t == self._step:
            self._env.data.qvel[0] = 1e11
        self._t += 1
        return start_qpos()


def test_a_rollout_whose_sim_diverged_is_counted_in_the_results():
    from alohakit.sim import make_env

    env = make_env(SimSpec(TASK, cameras=(), episode_len=20))
    diverged = ev.rollout(env, DivergeAt(env, 5), SEED, 20)
    calm = ev.rollout(env, StandStill(), SEED, 20)
    env.close()
    assert (diverged.unstable_steps, diverged.steps, calm.unstable_steps) == (1, 20, 0)
    results = metrics.results_dict(TASK, [diverged, calm], {})
    assert results["unstable_rollouts"] == 1
    assert [r["unstable_steps"] for r in results["rollouts"]] == [1, 0]


class EveryThirdStep:
    """Reads the camera every third step, as a chunked policy reads it when it queries."""

    def __init__(self):
        self.frames = []

    def reset(self) -> None:
        self.frames = []

    def select_action(self, obs) -> np.ndarray:
        if len(self.frames) % 3 == 0:
            self.frames.append(np.array(obs["images"]["top"]))
        else:
            self.frames.append(None)
        return start_qpos()


def test_rollouts_render_only_the_images_a_policy_reads_and_time_the_policy_alone(monkeypatch):
    from alohakit.sim.render import CameraRenderer

    clock = [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])  # the rollout's and the images' clock
    render = CameraRenderer.render

    def slow_render(self, data):
        clock[0] += 5.0  # a render: the env's time
        return render(self, data)

    monkeypatch.setattr(CameraRenderer, "render", slow_render)
    spec = SimSpec(TASK, cameras=("top",), episode_len=7, **SMALL)
    env, policy = ev.build_env(spec), EveryThirdStep()
    try:
        result = ev.rollout(env, policy, SEED, 7)
    finally:
        env.close()
    assert clock[0] == 5.0 * 3  # steps 0, 3 and 6 rendered, the other four did not
    np.testing.assert_array_equal(result.latencies_s, np.zeros(7))  # not the renders' 5 s
    from alohakit.sim import make_env

    eager = make_env(spec)
    try:  # the frames read are the eager env's at those steps
        obs, _ = eager.reset(seed=SEED)
        for t in range(7):
            if policy.frames[t] is not None:
                np.testing.assert_array_equal(policy.frames[t], obs["images"]["top"])
            obs = eager.step(start_qpos())[0]
    finally:
        eager.close()


def test_a_judge_gives_the_verdict_before_progress_sees_the_rollout():
    spec = SimSpec(TASK, cameras=(), episode_len=3, **SMALL)
    seen = []
    (judged,) = ev.evaluate(StandStill, spec, [SEED], judge=lambda r: r.steps == 3,
                            progress=lambda r: seen.append(r.success))
    assert judged.success and seen == [True] and judged.max_reward == 0
    assert ev.with_cameras(spec, ("top", "angle")).cameras == ("top", "angle")


def test_parallel_rollouts_equal_serial_ones_and_videos_and_json(tmp_path):
    import imageio.v3 as iio

    # The replay of seed 7 run on seeds 7, 8, 9: success on 7, other object poses on the
    # others, so the seeds give different outcomes that must match exactly.
    spec = SimSpec(TASK, cameras=(), episode_len=250, **SMALL)
    factory = ReplayFactory(TASK, SEED, 250)
    seeds = [SEED, SEED + 1, SEED + 2]
    serial = ev.evaluate(factory, spec, seeds, workers=1)
    parallel = ev.evaluate(factory, spec, seeds, workers=2, video_dir=tmp_path / "v", videos=2)
    key = [(r.seed, r.max_reward, r.episode_return, r.steps) for r in serial]
    assert [(r.seed, r.max_reward, r.episode_return, r.steps) for r in parallel] == key
    assert len({(r.max_reward, r.episode_return) for r in serial}) > 1, "seeds gave identical rollouts"

    # Videos of the first two rollouts only: the top camera (the policy reads none), one
    # frame per observation including the reset one.
    assert [r.video is not None for r in parallel] == [True, True, False]
    frames = iio.imread(parallel[0].video)
    assert frames.shape == (251, SMALL["height"], SMALL["width"], 3)

    results = metrics.results_dict(TASK, parallel, {"workers": 2})
    metrics.write_results(tmp_path / "r.json", results)
    loaded = json.loads((tmp_path / "r.json").read_text())
    assert loaded["videos"] == [parallel[0].video, parallel[1].video]
    assert [r["seed"] for r in loaded["rollouts"]] == seeds
    assert loaded["successes"] == sum(r.success for r in serial)


# --- alohakit eval on a real (tiny) run -------------------------------------------------

EPISODE_LEN = 60


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Two short scripted episodes (seeds 0, 1; too short to succeed, kept anyway) and a
    tiny state-preset ACT trained 2 steps: the real recorder, trainer and checkpoint files,
    at a size that takes seconds."""
    import torch

    from alohakit.record_sim import RecordConfig, record
    from alohakit.policies.config import make_config
    from alohakit.train import TrainConfig, train

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("tiny_run")
    config = RecordConfig(SimSpec(TASK, cameras=("top",), height=32, width=32, episode_len=EPISODE_LEN), 2,
                          keep_failed=True)
    record(root / "data", config, workers=1, progress=False)
    policy = make_config("state", d_model=32, dim_feedforward=64, n_heads=2, enc_layers=1, dec_layers=1,
                         vae_enc_layers=1, chunk_size=10, batch_size=4)
    train(policy, TrainConfig(data_dir=str(root / "data"), steps=2, val_every=1, val_fraction=0.5, device="cpu"),
          root / "run")
    return root / "run"


def test_eval_command_writes_results_and_video(tiny_run, tmp_path):
    import imageio.v3 as iio

    from alohakit.cli import main

    out = tmp_path / "results.json"
    argv = ["eval", "--run", str(tiny_run), "--episodes", "2", "--workers", "1", "--episode-len",
            str(EPISODE_LEN), "--temporal-ensemble", "0.01", "--videos", "1", "--video-size", "48x64",
            "--out", str(out)]
    assert main(argv) == 0
    results = json.loads(out.read_text())
    assert results["task"] == TASK  # read from the training episodes
    assert results["settings"]["mode"] == "te0.01"
    assert results["settings"]["seeds"] == [ev.DEFAULT_EVAL_SEED, ev.DEFAULT_EVAL_SEED + 1]
    assert [r["steps"] for r in results["rollouts"]] == [EPISODE_LEN, EPISODE_LEN]
    (video,) = results["videos"]
    assert iio.imread(video).shape == (EPISODE_LEN + 1, 48, 64, 3)


def test_eval_rejects_training_seeds_and_another_task(tiny_run):
    from alohakit.evaluate_run import run_eval

    with pytest.raises(ValueError, match="seeds of the training episodes"):
        run_eval(tiny_run, episodes=3, seed=0, videos=0)
    with pytest.raises(ValueError, match="trained on transfer_cube"):
        run_eval(tiny_run, task="insertion", episodes=1, videos=0)


def test_eval_inherits_the_recorded_setting_and_refuses_another(tiny_run, tmp_path):
    from alohakit.data.hdf5 import EpisodeFile
    from alohakit.evaluate_run import recorded, run_eval
    from alohakit.checkpoint import load_run

    attrs = EpisodeFile(tiny_run.parent / "data" / "episode_0.hdf5").attrs
    assert (attrs["render"], attrs["episode_len"], attrs["cameras"], attrs["height"], attrs["width"]) == (
        "fast", EPISODE_LEN, "top", 32, 32)
    setting = recorded(load_run(tiny_run))
    assert (setting.render, setting.episode_len, setting.source["episode_len"]) == ("fast", EPISODE_LEN, "attributes")
    results = run_eval(tiny_run, episodes=1, videos=0, out=tmp_path / "r.json")  # no length given: the data's
    assert results["rollouts"][0]["steps"] == EPISODE_LEN and results["settings"]["render"] == "fast"
    with pytest.raises(ValueError, match=rf"--episode-len 400 but .* --episode-len {EPISODE_LEN} .*drop --episode-len"):
        run_eval(tiny_run, episodes=1, videos=0, episode_len=400)
    with pytest.raises(ValueError, match="--render stock but .* --render fast"):
        run_eval(tiny_run, episodes=1, videos=0, render="stock")


def test_old_episodes_take_the_setting_from_the_manifest(tmp_path, write_episodes):
    from alohakit.data.hdf5 import EpisodeFile
    from alohakit.data.recorded import recorded_setting

    (path,) = write_episodes(tmp_path, [7], cameras=("top",), image_hw=(32, 40))
    (tmp_path / "manifest.json").write_text(json.dumps({"render": "stock", "episode_len": 300, "cameras": ["top"],
                                                         "height": 32, "width": 40, "task": "insertion"}))
    setting = recorded_setting(EpisodeFile(path), tmp_path, "top", [])
    assert (setting.render, setting.episode_len, setting.image_size) == ("stock", 300, (32, 40))
    assert setting.source["render"] == "manifest.json" and setting.task == "synthetic"  # the file's own attribute
    (tmp_path / "manifest.json").unlink()
    bare = recorded_setting(EpisodeFile(path), tmp_path, "top", [])
    assert (bare.render, bare.episode_len, bare.source["episode_len"]) == (None, 7, "length")


def test_act_rollouts_equal_across_worker_counts(tiny_run, tmp_path):
    from alohakit.evaluate_run import run_eval

    kwargs = dict(episodes=3, videos=0, episode_len=EPISODE_LEN, query_every=3)
    serial = run_eval(tiny_run, workers=1, out=tmp_path / "s.json", **kwargs)
    parallel = run_eval(tiny_run, workers=2, out=tmp_path / "p.json", **kwargs)
    key = lambda res: [(r["seed"], r["max_reward"], r["return"]) for r in res["rollouts"]]  # noqa: E731
    assert key(parallel) == key(serial)


def test_eval_overlap_runs_the_model_in_the_background_at_the_robot_rate(tiny_run, tmp_path, capsys):
    from alohakit.cli import main

    out = tmp_path / "results.json"
    argv = ["eval", "--run", str(tiny_run), "--episodes", "1", "--workers", "1",
            "--overlap", "--temporal-ensemble", "0.01", "--videos", "0", "--out", str(out)]
    assert main(argv) == 0
    results = json.loads(out.read_text())
    assert results["settings"]["mode"] == "overlap_te0.01" and results["settings"]["overlap"]
    (stats,) = [r["policy_stats"] for r in results["rollouts"]]
    assert stats["steps"] == EPISODE_LEN and stats["chunks"] >= 10 and stats["missed"] == 0
    assert 40 < stats["rate_hz"] < 51  # the sim stepped on the robot's 50 Hz clock
    assert "overlapped inference: loop" in capsys.readouterr().out
    assert main(["eval", "--run", str(tiny_run), "--overlap", "--query-every", "2"]) != 0
    assert "drop --query-every" in capsys.readouterr().err


def test_act_policy_tells_which_steps_queried_the_model(tiny_run):
    from alohakit.train import load_policy

    policy = load_policy(tiny_run, "last", query_every=3)
    obs = {"qpos": np.zeros(14), "env_state": np.zeros(7), "images": {}}
    policy.reset()
    for _ in range(7):
        policy.select_action(obs)
    assert policy.queried == [True, False, False, True, False, False, True]
    assert len(policy.query_latencies_s) == 3 and len(policy.latencies_s) == 7


def test_results_say_which_seed_set_what_was_chosen_on_what_and_time_queries_apart(tiny_run, tmp_path):
    from alohakit.evaluate_run import format_summary, run_eval
    from alohakit.protocol import check_seed_set
    from alohakit.train_config import VALIDATION_ROLLOUT_SEED

    res = run_eval(tiny_run, episodes=1, videos=0, query_every=5, seed_set="validation", out=tmp_path / "v.json")
    settings = res["settings"]
    assert settings["seed_set"] == "validation" and settings["seeds"] == [VALIDATION_ROLLOUT_SEED] * 2
    assert settings["selection"]["checkpoint"]["chosen_by"] == "validation loss (posterior z)"
    assert settings["selection"]["mode"]["chosen_by"] == "given by the caller"
    timing = res["timing"]
    assert timing["workers"] == 1 and timing["control_budget_ms"] == pytest.approx(20.0)
    assert timing["per_query_ms"]["count"] == EPISODE_LEN // 5 and timing["per_step_ms"]["count"] == EPISODE_LEN
    assert timing["per_query_ms"]["p50"] >= timing["per_step_ms"]["p50"]  # most steps only read the chunk
    assert "per model query (12)" in format_summary(res)
    assert res["unstable_rollouts"] == 0 and "diverged" not in format_summary(res)
    assert "the sim diverged in 2 rollout(s)" in format_summary({**res, "unstable_rollouts": 2})
    with pytest.raises(ValueError, match="validation rollouts the run chose its checkpoint on"):
        check_seed_set([VALIDATION_ROLLOUT_SEED + 3], "test", range(VALIDATION_ROLLOUT_SEED, VALIDATION_ROLLOUT_SEED + 5))


def test_success_during_training_selects_the_checkpoint(tiny_run, tmp_path):
    import json as json_module

    from alohakit.evaluate_run import run_eval
    from alohakit.policies.config import make_config
    from alohakit.protocol import success_probe
    from alohakit.train import TrainConfig, train

    run = tmp_path / "run"
    policy = make_config("state", d_model=32, dim_feedforward=64, n_heads=2, enc_layers=1, dec_layers=1,
                         vae_enc_layers=1, chunk_size=10, batch_size=4)
    cfg = TrainConfig(data_dir=str(tiny_run.parent / "data"), steps=2, val_every=1, val_fraction=0.5, device="cpu",
                      precision="fp32", eval_every=1, eval_episodes=2, select="success")
    with pytest.raises(ValueError, match="needs a probe"):
        train(policy, cfg, run)
    result = train(policy, cfg, run, probe=success_probe(run, cfg.eval_episodes))
    assert [row[0] for row in result.history["success"]] == [1, 2]
    assert result.best_success == max(row[1] for row in result.history["success"])
    assert (run / "success.png").is_file() and (run / "best.safetensors").is_file()
    assert "validation success: best" in result.summary()
    res = run_eval(run, episodes=1, videos=0, timing=False, out=tmp_path / "t.json")
    chosen = res["settings"]["selection"]["checkpoint"]
    assert chosen["chosen_by"] == "validation success" and "200000..200001" in chosen["on"]
    assert json_module.loads((run / "config.json").read_text())["train"]["select"] == "success"
    with pytest.raises(ValueError, match="validation rollouts the run chose its checkpoint on"):
        run_eval(run, episodes=1, videos=0, seed=200_001)
