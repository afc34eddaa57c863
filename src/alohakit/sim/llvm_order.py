"""The load order of the two LLVMs a process that renders and trains may hold.

Mesa's software renderer (llvmpipe, behind EGL and OSMesa here) and triton's ``libtriton``
each bring their own LLVM. Loaded in the order Mesa, then triton, the process dies with a
segmentation fault when triton is imported (torchvision imports it through torch._dynamo),
so a script that renders and then trains crashes; loaded in the other order both work.
Mesa is loaded at the first EGL context, or, with MUJOCO_GL=osmesa, as soon as mujoco is
imported (PyOpenGL's OSMesa platform), so both places call this first.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import sys

logger = logging.getLogger(__name__)


def load_triton_before_mesa() -> None:
    """Imports triton, where installed (torch's CUDA wheels pull it in) and not yet loaded."""
    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        importlib.import_module("triton")
    except Exception as error:  # noqa: BLE001 - a broken triton is torch's problem, not the renderer's
        logger.debug("triton did not import (%s); rendering goes on", error)
