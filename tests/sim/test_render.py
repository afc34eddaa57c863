"""Cameras: any subset at any resolution, rendered only when asked; fast vs stock."""

from __future__ import annotations

import numpy as np
import pytest

from alohakit.sim import SIM_CAMERAS, SimSpec, make_env
from alohakit.sim.render import CameraRenderer


def test_camera_subset_and_resolution():
    env = make_env(SimSpec("insertion", cameras=("angle", "left_wrist"), height=36, width=52))
    obs, _ = env.reset(seed=0)
    assert list(obs["images"]) == ["angle", "left_wrist"]
    for image in obs["images"].values():
        assert image.shape == (36, 52, 3) and image.dtype == np.uint8
    assert not np.array_equal(obs["images"]["angle"], obs["images"]["left_wrist"])
    obs, *_ = env.step(obs["qpos"])
    assert list(obs["images"]) == ["angle", "left_wrist"]
    assert obs in env.observation_space
    env.close()


def test_every_camera_renders_a_scene():
    env = make_env(SimSpec("transfer_cube", cameras=SIM_CAMERAS, height=24, width=32))
    obs, _ = env.reset(seed=0)
    for cam in SIM_CAMERAS:
        assert obs["images"][cam].std() > 1.0, cam  # not a blank frame
    env.close()


def test_larger_than_default_buffer():
    env = make_env(SimSpec("transfer_cube", cameras=("top",), height=720, width=960))
    obs, _ = env.reset(seed=0)
    assert obs["images"]["top"].shape == (720, 960, 3)
    env.close()


def test_images_follow_the_state_and_are_deterministic():
    env = make_env(SimSpec("transfer_cube", cameras=("top",), height=48, width=64))
    a = env.reset(seed=0)[0]["images"]["top"]
    b = env.reset(seed=0)[0]["images"]["top"]
    c = env.reset(seed=1)[0]["images"]["top"]  # the cube elsewhere
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    env.close()


def test_fast_and_stock_settings():
    fast = make_env(SimSpec("transfer_cube", cameras=("top",), height=96, width=128, render="fast"))
    stock = make_env(SimSpec("transfer_cube", cameras=("top",), height=96, width=128, render="stock"))
    assert fast.model.vis.quality.offsamples == 0 and fast.model.vis.quality.shadowsize == 0
    assert stock.model.vis.quality.offsamples == 4 and stock.model.vis.quality.shadowsize == 4096
    f, s = fast.reset(seed=0)[0]["images"]["top"], stock.reset(seed=0)[0]["images"]["top"]
    # Same scene and camera, so mostly the same picture, but shadows and reflections only
    # in stock.
    diff = np.abs(f.astype(int) - s.astype(int)).mean(axis=2)
    assert 0.0 < (diff > 10).mean() < 0.5
    fast.close()
    stock.close()
    with pytest.raises(ValueError, match="unknown render mode"):
        CameraRenderer(fast.model, ("top",), 8, 8, "pretty")


def test_clear_error_when_no_gl_backend_works(monkeypatch):
    from alohakit.sim import render

    monkeypatch.setattr(render, "_working_backend", None)
    monkeypatch.setattr(render, "_backend_candidates", lambda: ("no_such_backend",))
    with pytest.raises(RuntimeError, match="no_such_backend.*libosmesa6.*cameras=\\(\\)"):
        make_env(SimSpec("transfer_cube", cameras=("top",), height=8, width=8))


def test_backend_choice_follows_mujoco_gl(monkeypatch):
    from alohakit.sim import render

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert render._backend_candidates() == ("osmesa",)
    monkeypatch.delenv("MUJOCO_GL")
    assert render._backend_candidates() == ("egl", "osmesa")


@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_a_process_that_renders_can_then_import_torchvision_and_exit_cleanly(backend):
    # Mesa's llvmpipe then triton's LLVM in one process segfaulted (torchvision imports
    # triton through torch._dynamo); with MUJOCO_GL=osmesa, importing mujoco loads Mesa.
    # At exit, a renderer left open must be freed before mujoco.egl terminates the display,
    # even when a weakref.finalize (the TemporaryDirectory) came before the first context.
    # A subprocess, since this test process has usually imported torch already.
    import os
    import subprocess
    import sys

    script = ("import tempfile; keep = tempfile.TemporaryDirectory()\n"
              "from alohakit.sim import SimSpec, make_env\n"
              "closed = make_env(SimSpec('transfer_cube', height=24, width=32)); closed.reset(seed=0); closed.close()\n"
              "left_open = make_env(SimSpec('transfer_cube', height=24, width=32)); left_open.reset(seed=0)\n"
              "import torchvision\n")
    # mujoco sets PYOPENGL_PLATFORM from MUJOCO_GL at import: this process's must not leak.
    env = {**{k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}, "MUJOCO_GL": backend}
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr[-2000:]
