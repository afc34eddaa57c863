"""How an episode was recorded: the settings an evaluation must reproduce (cameras, image
size, render mode, episode length), from the episode's own attributes or, for episodes
recorded before record-sim wrote them, the folder's manifest.json.

record-sim writes `recording_attrs` of its SimSpec into every episode; `recorded_setting`
reads them back for a run's training episodes (alohakit.evaluate_run).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: record-sim's per-folder record of its settings and attempts (alohakit.record_sim).
MANIFEST = "manifest.json"


def recording_attrs(sim: dict[str, Any]) -> dict[str, Any]:
    """The episode attributes of a recording's SimSpec (`SimSpec.to_dict()`): render mode,
    episode length, cameras (comma-separated: an HDF5 attribute holds one string), height
    and width."""
    return {"render": str(sim["render"]), "episode_len": int(sim["episode_len"]),
            "cameras": ",".join(sim["cameras"]), "height": int(sim["height"]), "width": int(sim["width"])}


@dataclass
class RecordedSetting:
    """What a run's training episodes say about how they were recorded; None where they do
    not say. ``source`` names where each field came from ("attributes", "manifest.json",
    "frames" for the size read off a frame, "length" for the episode's own length)."""

    task: str | None = None
    cameras: tuple[str, ...] | None = None
    image_size: tuple[int, int] | None = None
    render: str | None = None
    episode_len: int | None = None
    seeds: list[int] = field(default_factory=list)
    source: dict[str, str] = field(default_factory=dict)


def _manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST
    try:
        return json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        return {}


def _pick(setting: RecordedSetting, name: str, *candidates: tuple[str, Any]) -> None:
    for source, value in candidates:
        if value is not None and value != "":
            setattr(setting, name, value)
            setting.source[name] = source
            return


def recorded_setting(reader: Any | None, folder: Path, camera: str | None, seeds: list[int]) -> RecordedSetting:
    """The recording settings of a run's first training episode (`reader`, None when the data
    folder is gone), read from its attributes, then the folder's manifest, then the data itself
    (`camera`'s frame size, the episode's length)."""
    setting = RecordedSetting(seeds=seeds)
    if reader is None:
        return setting
    manifest = _manifest(folder)
    with reader as f:
        attrs = f.attrs
        frame = f.image(camera, 0).shape[:2] if camera is not None and camera in f.cameras else None
        length = int(f.length)
    cams = attrs.get("cameras")
    _pick(setting, "task", ("attributes", attrs.get("task")), (MANIFEST, manifest.get("task")))
    _pick(setting, "cameras", ("attributes", tuple(str(cams).split(",")) if cams else None),
          (MANIFEST, tuple(manifest["cameras"]) if manifest.get("cameras") else None))
    size = (int(attrs["height"]), int(attrs["width"])) if "height" in attrs and "width" in attrs else None
    listed = (int(manifest["height"]), int(manifest["width"])) if "height" in manifest and "width" in manifest else None
    _pick(setting, "image_size", ("frames", tuple(frame) if frame else None), ("attributes", size), (MANIFEST, listed))
    _pick(setting, "render", ("attributes", attrs.get("render")), (MANIFEST, manifest.get("render")))
    _pick(setting, "episode_len", ("attributes", attrs.get("episode_len")), (MANIFEST, manifest.get("episode_len")),
          ("length", length))
    setting.task = None if setting.task is None else str(setting.task)
    setting.render = None if setting.render is None else str(setting.render)
    setting.episode_len = None if setting.episode_len is None else int(setting.episode_len)
    return setting
