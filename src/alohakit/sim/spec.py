"""What a sim env renders and how long it runs: one frozen, picklable value that recording,
replay, evaluation and sim teleoperation pass whole (to ``make_env`` and to worker
processes) instead of re-listing its fields.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from alohakit.sim.render import RENDER_MODES
from alohakit.sim.suite import TASK_NAMES, task_info

#: The cameras of gym-aloha's ViperX scene (``bimanual_viperx_*.xml``), in the files'
#: order; a test checks this list against the loaded models.
SIM_CAMERAS = ("left_pillar", "right_pillar", "top", "angle", "front_close", "left_wrist", "right_wrist")


@dataclass(frozen=True)
class SimSpec:
    """A sim env's task and rendering.

    Attributes:
        task: a name of ``alohakit.sim.suite.SUITE``.
        cameras: cameras rendered each step, a subset of ``SIM_CAMERAS``; () renders none.
        height: image height in pixels.
        width: image width in pixels.
        render: "fast" (no shadows, reflections or multisampling) or "stock".
        episode_len: steps after which an episode is truncated; None takes the task's
            length from the registry.
    """

    task: str
    cameras: tuple[str, ...] = ("top",)
    height: int = 480
    width: int = 640
    render: str = "fast"
    episode_len: int | None = None

    def __post_init__(self) -> None:
        info = task_info(self.task)  # ValueError naming the valid tasks
        if isinstance(self.cameras, str):
            raise ValueError(f"cameras must be a sequence of names, e.g. ('top',), got the string {self.cameras!r}")
        object.__setattr__(self, "cameras", tuple(self.cameras))
        unknown = [c for c in self.cameras if c not in SIM_CAMERAS]
        if unknown:
            raise ValueError(f"unknown sim camera(s) {', '.join(unknown)}; valid: {', '.join(SIM_CAMERAS)}")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras must be distinct, got {', '.join(self.cameras)}")
        if self.render not in RENDER_MODES:
            raise ValueError(f"unknown render mode {self.render!r}; valid: {', '.join(RENDER_MODES)}")
        for name in ("height", "width"):
            if getattr(self, name) < 1:
                raise ValueError(f"image {name} must be at least 1 pixel, got {getattr(self, name)}")
        if self.episode_len is None:
            object.__setattr__(self, "episode_len", info.episode_len)
        elif self.episode_len < 1:
            raise ValueError(f"episode length must be at least 1 step, got {self.episode_len}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimSpec:
        return cls(**{**d, "cameras": tuple(d.get("cameras", ()))})


__all__ = ["SIM_CAMERAS", "SimSpec", "TASK_NAMES"]
