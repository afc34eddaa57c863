"""Headless offscreen rendering of named cameras, with the model's stock look or fast settings.

On a CPU renderer most of a frame's time goes to the stock settings' shadow map (4096),
4x multisampling, shadows and reflections (the README has the timings), so "fast" turns
exactly those off and nothing else (same lights, same materials, same cameras).
"""

from __future__ import annotations

import atexit
import importlib
import logging
import os
import time
import weakref
from collections.abc import Callable, Iterator, Mapping

import mujoco
import numpy as np

from alohakit.sim.llvm_order import load_triton_before_mesa

logger = logging.getLogger(__name__)

RENDER_MODES = ("stock", "fast")

# Headless backends tried in order when MUJOCO_GL does not name one: EGL (GPU or Mesa
# llvmpipe), then OSMesa (pure software; Debian package libosmesa6).
_HEADLESS_BACKENDS = ("egl", "osmesa")
_KNOWN_BACKENDS = ("egl", "osmesa", "glfw")
_working_backend: str | None = None  # the first backend that created a context


def _backend_candidates() -> tuple[str, ...]:
    forced = os.environ.get("MUJOCO_GL", "").strip().lower()
    if forced in _KNOWN_BACKENDS:
        return (forced,)
    return _HEADLESS_BACKENDS


def create_gl_context(width: int, height: int):
    """An OpenGL context made current on this thread: the backend MUJOCO_GL names, else
    the first of EGL and OSMesa that works.

    Raises:
        RuntimeError: no backend could create a context; the message lists each failure.
    """
    global _working_backend
    if _working_backend is None:
        load_triton_before_mesa()
    candidates = (_working_backend,) if _working_backend else _backend_candidates()
    failures = []
    for name in candidates:
        try:
            module = importlib.import_module(f"mujoco.{name}")
            context = module.GLContext(width, height)
            context.make_current()
        except Exception as error:  # noqa: BLE001 - any failure means: try the next backend
            failures.append(f"{name}: {type(error).__name__}: {error}")
            continue
        if _working_backend is None:
            logger.info("rendering with the %s OpenGL backend", name)
            _working_backend = name
        return context
    raise RuntimeError(
        "alohakit.sim could not create an OpenGL context for offscreen rendering ("
        + "; ".join(failures)
        + "). Fix: install EGL (Debian/Ubuntu: apt-get install libegl1 libgl1) or OSMesa "
        "(apt-get install libosmesa6), or set MUJOCO_GL=egl|osmesa to pick one; "
        "use cameras=() to run the physics without rendering."
    )


def headless_backend() -> str:
    """The backend name create_gl_context uses in this process ("egl" or "osmesa"; a 1x1
    context is created and freed to find it the first time)."""
    if _working_backend is None:
        create_gl_context(1, 1).free()
    return _working_backend


class CameraRenderer:
    """Renders a fixed list of the model's cameras at one resolution.

    Args:
        model: the compiled model; its offscreen buffer size and, for "fast", its
            multisampling and shadow-map size are set here (visual settings only, the
            physics is untouched).
        cameras: camera names, each one of the model's cameras.
        height, width: image size in pixels.
        mode: a name of RENDER_MODES: "stock" (the model's look) or "fast" (no shadows,
            reflections or multisampling).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: tuple[str, ...],
        height: int,
        width: int,
        mode: str = "fast",
    ) -> None:
        if mode not in RENDER_MODES:
            raise ValueError(f"unknown render mode {mode!r}; valid: {', '.join(RENDER_MODES)}")
        if height < 1 or width < 1:
            raise ValueError(f"image size must be positive, got height={height} width={width}")
        names = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in names]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; this model has: {', '.join(names)}")
        self._model = model
        self._camera_ids = {cam: names.index(cam) for cam in cameras}
        self._height, self._width = height, width
        # The offscreen framebuffer must hold the requested image.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        if mode == "fast":
            model.vis.quality.offsamples = 0
            model.vis.quality.shadowsize = 0
        self._gl = create_gl_context(model.vis.global_.offwidth, model.vis.global_.offheight)
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        if mode == "fast":
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)
        # Free the GL objects when the renderer is collected or closed, and at interpreter
        # exit before the EGL display is terminated: mujoco.egl registers that atexit hook
        # with the process's first EGL context, and atexit runs the last-registered hook
        # first, so ours is registered after it. weakref.finalize's own exit hook is not
        # enough: it dates from the process's first finalize (any TemporaryDirectory), which
        # may come before the display's hook and so run after it.
        self._finalizer = weakref.finalize(self, _free_gl, self._context, self._gl)
        _open_renderers.add(self)
        _register_exit_hook()

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self._camera_ids)

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Renders every camera of this renderer for the state in ``data``.

        Returns:
            camera name -> (H, W, 3) uint8 RGB image (a fresh array per call).
        """
        self._gl.make_current()  # several renderers may share this thread
        images = {}
        for cam, cam_id in self._camera_ids.items():
            self._camera.fixedcamid = cam_id
            mujoco.mjv_updateScene(
                self._model, data, self._option, self._perturb, self._camera,
                mujoco.mjtCatBit.mjCAT_ALL, self._scene,
            )
            mujoco.mjr_render(self._rect, self._scene, self._context)
            mujoco.mjr_readPixels(self._pixels, None, self._rect, self._context)
            images[cam] = self._pixels[::-1].copy()  # OpenGL rows run bottom-up
        return images

    def close(self) -> None:
        """Frees the GL resources; the renderer is unusable afterwards."""
        self._finalizer()
        # The last references: the contexts' own __del__ runs now, while the modules it
        # calls still exist (mujoco.osmesa's free is not idempotent: at interpreter teardown
        # it would call into a module already set to None).
        self._gl = self._context = None


#: renderers whose GL objects have not been freed yet, for the exit hook.
_open_renderers: weakref.WeakSet[CameraRenderer] = weakref.WeakSet()
_exit_hook_registered = False


def _register_exit_hook() -> None:
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_free_open_renderers)
        _exit_hook_registered = True


def _free_open_renderers() -> None:
    for renderer in list(_open_renderers):
        try:
            renderer.close()
        except Exception as error:  # noqa: BLE001 - at exit, a context that cannot be freed is gone already
            # Another library's exit hook ran first and terminated the shared EGL display
            # (dm_control's EGL renderer registers one, gym-aloha's env uses it), which
            # released its contexts with it. Nothing is left to free; mujoco.egl's
            # GLContext.__del__ must not try again at teardown (it checks its _context).
            logger.debug("renderer's GL context already released at exit (%s)", error)
            renderer._gl._context = None
            renderer._gl = renderer._context = None


def _free_gl(context: mujoco.MjrContext, gl) -> None:
    gl.make_current()
    context.free()
    gl.free()


class LazyImages(Mapping):
    """Camera name -> (H, W, 3) uint8 image of one state of the sim, rendered at the first
    read (every camera at once), so that a policy that reads its cameras only when it
    queries its model (a chunked policy: every k-th step) pays no render on the other
    steps. A read after the env has moved on raises instead of rendering another state.

    Args:
        renderer: the env's CameraRenderer.
        data: the env's MjData, holding the state these images are of.
        current: True while `data` still holds that state (the env has not stepped or reset).

    Attributes:
        render_seconds: wall time of the render, 0 until the first read (a rollout takes
            it out of the policy's latency: it is the env's cost).
    """

    def __init__(self, renderer: CameraRenderer, data: mujoco.MjData, current: Callable[[], bool]) -> None:
        self._renderer, self._data, self._current = renderer, data, current
        self._images: dict[str, np.ndarray] | None = None
        self.render_seconds = 0.0

    def _rendered(self) -> dict[str, np.ndarray]:
        if self._images is None:
            if not self._current():
                raise RuntimeError("these camera images are of an earlier step of the sim: read an observation's "
                                   "images before the env's next step() or reset(), or copy them (dict(images))")
            start = time.perf_counter()
            self._images = self._renderer.render(self._data)
            self.render_seconds = time.perf_counter() - start
        return self._images

    def __getitem__(self, camera: str) -> np.ndarray:
        if camera not in self._renderer.cameras:
            raise KeyError(camera)
        return self._rendered()[camera]

    def __contains__(self, camera: object) -> bool:  # no render: the cameras are known
        return camera in self._renderer.cameras

    def __iter__(self) -> Iterator[str]:
        return iter(self._renderer.cameras)

    def __len__(self) -> int:
        return len(self._renderer.cameras)
