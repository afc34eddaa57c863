"""Run in LeRobot's own venv (never imported by the test suite): open an alohakit LeRobot
export with LeRobotDataset (PyAV video backend) and write every frame's state, action and
top image to WORK (state.npy, action.npy, top.npy uint8 T x H x W x 3) and the dataset's
totals and frame keys to WORK/meta.json.

    python lerobot_dataset_load.py DATASET_DIR WORK
"""

import json
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, work = Path(sys.argv[1]), Path(sys.argv[2])
dataset = LeRobotDataset("local/alohakit-export", root=root, video_backend="pyav")
frames = [dataset[i] for i in range(len(dataset))]
np.save(work / "state.npy", np.stack([f["observation.state"].numpy() for f in frames]))
np.save(work / "action.npy", np.stack([f["action"].numpy() for f in frames]))
# LeRobot gives images as float C x H x W in [0, 1]
top = np.stack([f["observation.images.top"].numpy() for f in frames]).transpose(0, 2, 3, 1)
np.save(work / "top.npy", np.round(top * 255).astype(np.uint8))
(work / "meta.json").write_text(json.dumps({
    "num_episodes": dataset.num_episodes, "num_frames": dataset.num_frames, "fps": dataset.fps,
    "keys": sorted(frames[0]), "episode_index": [int(f["episode_index"]) for f in frames]}))
