"""Conversion speed and peak memory of ``alohakit convert``, both ways, and the round trip's
pixel error.

Writes --episodes synthetic ACT episodes (--steps steps, one --height x --width camera of
smooth gradients and moving discs, so the video codec sees structure rather than noise),
then times ``alohakit convert SRC OUT --to lerobot`` and ``--to act`` back, each in its own
process whose peak RSS (getrusage ru_maxrss) is reported, and compares every number and
every pixel of the round trip.

    python benchmarks/bench_convert.py [--episodes 10] [--steps 400] [--height 480 --width 640]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from alohakit.data.episode import Episode
from alohakit.data.hdf5 import EpisodeFile, write_episode

_RUN = ("import resource, sys; from alohakit.cli import main; status = main(sys.argv[1:]); "
        "print('peak_rss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(status)")


def synthetic_episode(seed: int, steps: int, height: int, width: int) -> Episode:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    frames = np.empty((steps, height, width, 3), np.uint8)
    for t in range(steps):
        frames[t, ..., 0] = (xx * 255 // width + t) % 256
        frames[t, ..., 1] = yy * 255 // height
        frames[t, ..., 2] = (128 + 60 * np.sin((xx + yy + 3 * t) / 40)).astype(np.uint8)
        for k in range(3):
            cx, cy = (80 + 150 * k + 2 * t) % width, height // 2 + 80 * np.sin(t / 30 + k)
            frames[t][(xx - cx) ** 2 + (yy - cy) ** 2 < 30 ** 2] = (220, 40 + 80 * k, 30)
    walk = np.cumsum(rng.normal(0, 0.01, (steps, 14)), axis=0).astype(np.float32)
    return Episode(qpos=walk, qvel=np.gradient(walk, axis=0).astype(np.float32), action=walk + np.float32(0.01),
                   images={"top": frames}, env_state=rng.uniform(-0.1, 0.1, (steps, 7)).astype(np.float32),
                   sim=True, attrs={"task": "transfer_cube", "seed": seed, "max_reward": 4, "success": True})


def convert(src: Path, out: Path, to: str) -> tuple[float, int]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _RUN, "convert", str(src), str(out), "--to", to, "--no-progress"],
                          capture_output=True, text=True, check=True)
    elapsed = time.perf_counter() - start
    rss_kb = int(proc.stdout.split("peak_rss_kb")[1].split()[0])
    return elapsed, rss_kb


def compare(src: Path, back: Path, n: int) -> tuple[bool, float, int]:
    exact, total, count, worst = True, 0.0, 0, 0
    for i in range(n):
        with EpisodeFile(src / f"episode_{i}.hdf5") as a, EpisodeFile(back / f"episode_{i}.hdf5") as b:
            exact &= all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("qpos", "qvel", "action", "env_state"))
            for cam in a.cameras:
                err = np.abs(a.images(cam).astype(np.int16) - b.images(cam))
                total, count, worst = total + float(err.sum()), count + err.size, max(worst, int(err.max()))
    return exact, total / count, worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--out-dir", type=Path, default=None)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_convert_", dir=args.out_dir))
    src = work / "act"
    src.mkdir()
    for i in range(args.episodes):
        write_episode(src / f"episode_{i}.hdf5", synthetic_episode(i, args.steps, args.height, args.width))
    t_lr, rss_lr = convert(src, work / "lerobot", "lerobot")
    t_act, rss_act = convert(work / "lerobot", work / "back", "act")
    exact, mean_err, max_err = compare(src, work / "back", args.episodes)
    size = lambda p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) / 1e6  # noqa: E731
    n = args.episodes
    print(f"{n} episodes x {args.steps} steps, one {args.height}x{args.width} camera ({work})")
    print(f"  act -> lerobot: {t_lr:.1f} s, {n / t_lr:.2f} episodes/s, peak RSS {rss_lr / 1024:.0f} MiB")
    print(f"  lerobot -> act: {t_act:.1f} s, {n / t_act:.2f} episodes/s, peak RSS {rss_act / 1024:.0f} MiB")
    print(f"  sizes: ACT gzip {size(src):.0f} MB, LeRobot {size(work / 'lerobot'):.0f} MB")
    print(f"  round trip: numbers bit-exact {exact}; pixels mean |error| {mean_err:.2f}, max {max_err}")


if __name__ == "__main__":
    main()
