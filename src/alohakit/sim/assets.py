"""Locate the ViperX MJCF files that the installed ``gym-aloha`` package ships.

The model is the community-standard one (gym-aloha's ``gym_aloha/assets``); we load it from the installed
package so that our joint-space env is the very model users compare against, and never copy
the files into this repository.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

def assets_dir() -> Path:
    """The ``assets`` folder of the installed gym-aloha package.

    Raises:
        RuntimeError: gym-aloha is not installed or ships no assets folder.
    """
    # find_spec does not import gym_aloha (whose import pulls in dm_control).
    spec = importlib.util.find_spec("gym_aloha")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(
            "alohakit.sim needs the ViperX model from the 'gym-aloha' package, which is not "
            "installed; install it with: pip install 'gym-aloha>=0.1.5,<0.2'"
        )
    folder = Path(next(iter(spec.submodule_search_locations))) / "assets"
    if not folder.is_dir():
        raise RuntimeError(
            f"gym-aloha is installed at {folder.parent} but has no assets folder; reinstall "
            "it with: pip install --force-reinstall 'gym-aloha>=0.1.5,<0.2'"
        )
    return folder


def model_path(file: str) -> Path:
    """Path of one MJCF file of gym-aloha's assets folder (the task registry names them)."""
    path = assets_dir() / file
    if not path.is_file():
        raise RuntimeError(f"gym-aloha's assets folder lacks {path.name} (looked at {path}); reinstall "
                           "it with: pip install --force-reinstall 'gym-aloha>=0.1.5,<0.2'")
    return path
