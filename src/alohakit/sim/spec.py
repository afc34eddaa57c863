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


class FieldError(ValueError):
    """A setting that is wrong, with the name of the field it came from, so that a command
    can name its own option instead (``f"--{e.field} {e.reason}"``).

    Attributes:
        field: the field's name, as in the dataclass ("cameras", "episode_len", ...).
        reason: what is wrong, phrased to follow the name ("must be at least 1, got 0").
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field} {reason}")
        self.field, self.reason = field, reason

    def renamed(self, name: str) -> ValueError:
        """The same error under another name, e.g. the command-line option's."""
        return ValueError(f"{name} {self.reason}")


def _check_count(field: str, value: Any, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise FieldError(field, f"must be a whole number of {unit}, got {value!r}")
    if value < 1:
        raise FieldError(field, f"must be at least 1 {unit[:-1]}, got {value}")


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

    Raises:
        FieldError: (a ValueError) naming the field that is wrong and the valid values.
    """

    task: str
    cameras: tuple[str, ...] = ("top",)
    height: int = 480
    width: int = 640
    render: str = "fast"
    episode_len: int | None = None

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise FieldError("task", f"names no sim task: {self.task!r}; valid: {', '.join(TASK_NAMES)}")
        object.__setattr__(self, "cameras", _checked_cameras(self.cameras))
        if self.render not in RENDER_MODES:
            raise FieldError("render", f"names no render mode: {self.render!r}; valid: {', '.join(RENDER_MODES)}")
        _check_count("height", self.height, "pixels")
        _check_count("width", self.width, "pixels")
        if self.episode_len is None:
            object.__setattr__(self, "episode_len", task_info(self.task).episode_len)
        _check_count("episode_len", self.episode_len, "steps")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimSpec:
        return cls(**{**d, "cameras": tuple(d.get("cameras", ()))})


def _checked_cameras(cameras: Any) -> tuple[str, ...]:
    # A bare string would otherwise pass as a sequence of one-letter names.
    if isinstance(cameras, str):
        raise FieldError("cameras", f"must be a sequence of names, e.g. ('top',), got the string {cameras!r}")
    cameras = tuple(cameras)
    unknown = [c for c in cameras if c not in SIM_CAMERAS]
    if unknown:
        raise FieldError("cameras", f"includes unknown camera(s) {', '.join(map(str, unknown))}; "
                                    f"valid: {', '.join(SIM_CAMERAS)}")
    if len(set(cameras)) != len(cameras):
        raise FieldError("cameras", f"must be distinct, got {', '.join(cameras)}")
    return cameras


__all__ = ["FieldError", "SIM_CAMERAS", "SimSpec", "TASK_NAMES"]
