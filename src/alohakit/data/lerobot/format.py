"""The LeRobot dataset layout, v3.0 (written and read) and v2.1 (read): names and paths.

Facts from huggingface/lerobot, ``src/lerobot/datasets/utils.py`` (path templates,
``DatasetInfo``), ``utils/constants.py`` (``DEFAULT_FEATURES``, ``observation.*`` keys),
``datasets/io_utils.py`` (``write_tasks``/``load_tasks``, ``load_episodes``),
``datasets/compute_stats.py`` (statistics and quantiles) and
``scripts/convert_dataset_v21_to_v30.py`` (the per-episode columns and the v2.1 layout):

    meta/info.json                          codebase_version, fps, features, totals, templates
    meta/stats.json                         feature -> min/max/mean/std/count/q01..q99
    meta/tasks.parquet                      task (pandas index) | task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode: episode_index, tasks, length,
                                            data/chunk_index, data/file_index,
                                            dataset_from_index, dataset_to_index,
                                            videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp},
                                            meta/episodes/{chunk_index,file_index}, stats/<key>/<stat>
    data/chunk-000/file-000.parquet         one row per frame: feature columns, timestamp,
                                            frame_index, episode_index, index, task_index
    videos/<key>/chunk-000/file-000.mp4     many episodes per file, each a time range

v2.1 had one parquet and one mp4 per episode, ``meta/episodes.jsonl`` and ``meta/tasks.jsonl``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from alohakit.robot import STATE_NAMES

CODEBASE_VERSION = "v3.0"
LEGACY_VERSION = "v2.1"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
LEGACY_EPISODES_PATH = "meta/episodes.jsonl"
LEGACY_TASKS_PATH = "meta/tasks.jsonl"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_FILES_SIZE_MB = 100  # LeRobot's DEFAULT_DATA_FILE_SIZE_IN_MB
VIDEO_FILES_SIZE_MB = 200  # LeRobot's DEFAULT_VIDEO_FILE_SIZE_IN_MB

#: Feature keys (lerobot/utils/constants.py) and the Episode field each maps to.
STATE = "observation.state"
VELOCITY = "observation.velocity"
EFFORT = "observation.effort"
ENV_STATE = "observation.environment_state"
ACTION = "action"
IMAGE_PREFIX = "observation.images."
ARRAY_FEATURES = {STATE: "qpos", VELOCITY: "qvel", EFFORT: "effort", ENV_STATE: "env_state", ACTION: "action"}
#: Per-frame bookkeeping columns every LeRobot dataset has (constants.DEFAULT_FEATURES).
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: Extra per-episode column (ignored by LeRobot) that keeps the ACT attributes for the way back.
ATTRS_COLUMN = "alohakit/attrs"

#: Video encoding. LeRobot's default (configs/video.py, VideoEncoderConfig) is AV1 through
#: SVT-AV1, yuv420p, a keyframe every 2 frames (fast random access) and CRF 30; we keep it,
#: so that the files decode wherever LeRobot's do (torchcodec or PyAV with dav1d).
VIDEO_CODEC = "libsvtav1"
VIDEO_PIX_FMT = "yuv420p"
VIDEO_OPTIONS = {"g": "2", "crf": "30", "preset": "12"}
#: Decoders this reader accepts: the codecs LeRobot writes (configs/video.py VALID_VIDEO_CODECS).
KNOWN_CODECS = ("av1", "h264", "hevc")

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # compute_stats.DEFAULT_QUANTILES


def camera_key(cam: str) -> str:
    return IMAGE_PREFIX + cam


def array_feature(width: int, key: str) -> dict:
    names = list(STATE_NAMES) if width == len(STATE_NAMES) and key != ENV_STATE else None
    return {"dtype": "float32", "shape": [width], "names": names}


def video_feature(height: int, width: int, fps: int) -> dict:
    return {
        "dtype": "video",
        "shape": [height, width, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height, "video.width": width, "video.codec": "av1",
            "video.pix_fmt": VIDEO_PIX_FMT, "video.is_depth_map": False, "video.fps": fps,
            "video.channels": 3, "has_audio": False,
        },
    }


def make_info(features: dict, fps: int, robot_type: str, totals: dict) -> dict:
    """meta/info.json of a v3.0 dataset (the fields of LeRobot's ``DatasetInfo``)."""
    for key, ft in features.items():
        if ft["dtype"] != "video":
            ft["fps"] = fps  # as convert_dataset_v21_to_v30.convert_info sets it
    has_video = any(ft["dtype"] == "video" for ft in features.values())
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, **totals,
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": fps, "splits": {"train": f"0:{totals['total_episodes']}"},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if has_video else None, "features": features,
    }


def write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4) + "\n")


def tasks_table(tasks: list[str]):
    """meta/tasks.parquet as pandas writes it: ``task`` is the DataFrame's index, which
    LeRobot's ``load_tasks`` reads back with ``pd.read_parquet`` (the pandas metadata in the
    schema says which column is the index), ``task_index`` its one column."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"], "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }
    schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    return pa.table({"task_index": list(range(len(tasks))), "task": tasks}, schema=schema)


class RunningStats:
    """Per-feature min/max/mean/std/count/quantiles over a stream of episodes, aggregated
    as LeRobot's ``aggregate_feature_stats`` does (count-weighted means and variances;
    quantiles the count-weighted mean of the episodes' quantiles)."""

    def __init__(self) -> None:
        self.episodes: dict[str, list[dict]] = {}

    def add(self, key: str, stats: dict) -> None:
        self.episodes.setdefault(key, []).append(stats)

    def result(self) -> dict:
        out = {}
        for key, eps in self.episodes.items():
            counts = np.array([s["count"][0] for s in eps], dtype=np.float64)
            w = counts.reshape(-1, *[1] * np.ndim(eps[0]["mean"])) / counts.sum()
            mean = sum(wi * s["mean"] for wi, s in zip(w, eps))
            var = sum(wi * (s["std"] ** 2 + (s["mean"] - mean) ** 2) for wi, s in zip(w, eps))
            agg = {"min": np.min([s["min"] for s in eps], axis=0), "max": np.max([s["max"] for s in eps], axis=0),
                   "mean": mean, "std": np.sqrt(var), "count": np.array([int(counts.sum())])}
            for q in quantile_names():
                agg[q] = sum(wi * s[q] for wi, s in zip(w, eps))
            out[key] = {k: np.asarray(v).tolist() for k, v in agg.items()}
        return out


def quantile_names() -> list[str]:
    return [f"q{int(q * 100):02d}" for q in QUANTILES]


def feature_stats(array: np.ndarray, image: bool = False) -> dict[str, np.ndarray]:
    """One episode's stats of one feature: per dimension for vectors, per channel (shape
    (3, 1, 1), values scaled to [0, 1]) for images, as compute_stats.compute_episode_stats."""
    if image:  # (N, H, W, 3) uint8 -> (N*H*W, 3) in [0, 1]
        flat = array.reshape(-1, 3).astype(np.float32) / 255.0
        shape = (3, 1, 1)
    else:
        flat = np.asarray(array, dtype=np.float64)
        shape = flat.shape[1:]
    stats = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0, dtype=np.float64), "std": flat.std(0, dtype=np.float64)}
    for name, q in zip(quantile_names(), QUANTILES):
        stats[name] = np.quantile(flat, q, axis=0)
    stats = {k: np.asarray(v, dtype=np.float64).reshape(shape) for k, v in stats.items()}
    stats["count"] = np.array([len(array)])
    return stats
