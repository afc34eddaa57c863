"""Does the training data pipeline keep the model busy?

Measures, in one process, samples per second of the loader alone (in-memory frames, and
frames read lazily from the HDF5 files by 0 and N worker processes) against samples per
second of a training step (forward, backward, fused AdamW) of a preset, on the same batches.

    python benchmarks/bench_loader.py                    # synthetic 480x640 episodes
    python benchmarks/bench_loader.py --data DIR --preset cpu --batches 30

The loader keeps up when its samples/s is well above the training step's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from alohakit.data.dataset import ChunkDataset, collate_batch, compute_dataset_stats, list_episodes
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import write_episode
from alohakit.data.sampler import StepBatchSampler
from alohakit.policies.act import act_loss, build_act
from alohakit.policies.config import PRESETS, make_config


def write_synthetic(folder: Path, episodes: int, steps: int, cameras: tuple[str, ...]) -> None:
    """Episodes of camera-sized frames with smooth content (so lzf compresses as on sim data)."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640]
    base = np.stack([xx % 256, yy % 256, (xx + yy) % 256], axis=-1).astype(np.uint8)  # (480, 640, 3)
    for e in range(episodes):
        qpos = rng.normal(size=(steps, 14))
        images = {c: np.stack([np.roll(base, t, axis=1) for t in range(steps)]) for c in cameras}
        write_episode(folder / f"episode_{e}.hdf5",
                      Episode(qpos=qpos, qvel=qpos, action=qpos, images=images), compression="lzf")


def loader_rate(dataset: ChunkDataset, batch_size: int, batches: int, workers: int) -> float:
    """Samples per second of iterating the DataLoader alone (after a warm-up batch)."""
    sampler = StepBatchSampler(len(dataset), batch_size, seed=0, steps=batches + 1)
    loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_batch, num_workers=workers,
                        prefetch_factor=4 if workers else None)
    it = iter(loader)
    next(it)  # workers started, first batch ready
    start = time.perf_counter()
    n = sum(len(b["qpos"]) for b in it)
    return n / (time.perf_counter() - start)


def train_rate(dataset: ChunkDataset, preset_cfg, batch_size: int, steps: int) -> float:
    """Samples per second of training steps of the preset's model on the dataset's batches."""
    torch.manual_seed(0)
    model = build_act(preset_cfg)
    opt = torch.optim.AdamW(model.param_groups(preset_cfg.lr, preset_cfg.lr_backbone,
                                               preset_cfg.weight_decay), fused=True)
    batch = dataset.__getitems__(list(range(batch_size)))
    times = []
    for _ in range(steps + 1):
        start = time.perf_counter()
        loss, _ = act_loss(model(batch), batch, preset_cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - start)
    return batch_size / float(np.median(times[1:]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="episode folder (default: write synthetic episodes)")
    parser.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    parser.add_argument("--episodes", type=int, default=4, help="synthetic episodes to write")
    parser.add_argument("--steps", type=int, default=100, help="steps per synthetic episode")
    parser.add_argument("--batches", type=int, default=40, help="batches timed per loader mode")
    parser.add_argument("--train-steps", type=int, default=5, help="training steps timed")
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the lazy mode")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = make_config(args.preset)

    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = Path(tmp)
            write_synthetic(data, episodes=args.episodes, steps=args.steps, cameras=cfg.cameras)
        paths = list_episodes(data)
        stats = compute_dataset_stats(paths, use_env_state=cfg.env_state_dim > 0)
        common = dict(cameras=cfg.cameras, image_size=cfg.image_size, chunk_size=cfg.chunk_size, stats=stats,
                      use_env_state=cfg.env_state_dim > 0)
        start = time.perf_counter()
        eager = ChunkDataset(paths, in_memory=True, **common)
        decode_s = time.perf_counter() - start
        start = time.perf_counter()
        ChunkDataset(paths, in_memory=True, decode_workers=0, **common)
        serial_s = time.perf_counter() - start
        lazy = ChunkDataset(paths, in_memory=False, **common)
        b = cfg.batch_size
        rates = {
            "in memory, 0 workers": loader_rate(eager, b, args.batches, 0),
            "lazy, 0 workers": loader_rate(lazy, b, args.batches, 0),
            f"lazy, {args.workers} workers": loader_rate(lazy, b, args.batches, args.workers),
        }
        train = train_rate(eager, cfg, b, args.train_steps)

    print(f"data: {len(paths)} episodes, {len(eager)} frames, cameras {cfg.cameras} -> {cfg.image_size}; "
          f"preset {args.preset}, batch {b}, {args.threads} torch threads")
    print(f"decoding all frames into memory once: {decode_s:.1f} s ({len(eager) / decode_s:.0f} frames/s; "
          f"in this process alone {serial_s:.1f} s)")
    print(f"{'training step (fwd+bwd+AdamW)':32s} {train:9.1f} samples/s")
    for name, rate in rates.items():
        print(f"{'loader, ' + name:32s} {rate:9.1f} samples/s  = {rate / train:6.1f} x the training step")


if __name__ == "__main__":
    main()
