"""Image compression for ACT episode files: write time, size and read times per filter.

Records one real scripted episode (transfer cube, seed 0, 400 steps, top camera 480x640 by
default) and writes it with each of --compression none | lzf | gzip, in one process, so the
figures compare under the same load. For each: the write time (median of --repeats, interleaved),
the file size, the time to read one random frame from a freshly opened file (what a
training sampler that reopens files does) and from an open file (decoding alone), and the
time to read every frame in order.

    python benchmarks/bench_compression.py [--height 480 --width 640] [--out-dir /tmp]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from alohakit.data.hdf5 import COMPRESSIONS, EpisodeFile, write_episode
from alohakit.scripted import scripted_episode
from alohakit.sim import SimSpec


def measure(episode, paths: dict, ts, repeats: int) -> tuple[dict, dict, dict, dict, dict]:
    """Write times, open-and-read and read times per frame, full-read times (lists of
    seconds per filter) and file sizes in MB, each measurement interleaving the filters."""
    writes = {c: [] for c in COMPRESSIONS}
    opened = {c: [] for c in COMPRESSIONS}
    decoded = {c: [] for c in COMPRESSIONS}
    sequential = {c: [] for c in COMPRESSIONS}
    # Every measurement interleaves the filters, so that a change in the machine's
    # load (it is shared) hits all of them alike.
    for _ in range(repeats):
        for c in COMPRESSIONS:
            t0 = time.perf_counter()
            write_episode(paths[c], episode, compression=c)
            writes[c].append(time.perf_counter() - t0)
    files = {c: EpisodeFile(paths[c]) for c in COMPRESSIONS}
    for t in ts:
        for c in COMPRESSIONS:
            # A random frame from a freshly opened file, as a sampler that reopens files does.
            t0 = time.perf_counter()
            with EpisodeFile(paths[c]) as ef:
                frame = ef.image("top", int(t))
            opened[c].append(time.perf_counter() - t0)
            assert np.array_equal(frame, episode.images["top"][t])
            # The same frame from a file kept open: decoding alone.
            t0 = time.perf_counter()
            files[c].image("top", int(t))
            decoded[c].append(time.perf_counter() - t0)
    for _ in range(repeats):
        for c in COMPRESSIONS:
            t0 = time.perf_counter()
            for t in range(len(episode)):
                files[c].image("top", t)
            sequential[c].append(time.perf_counter() - t0)
    sizes = {c: paths[c].stat().st_size / 1e6 for c in COMPRESSIONS}
    for ef in files.values():
        ef.close()
    return writes, opened, decoded, sequential, sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--episode-len", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3, help="writes per filter (median reported)")
    parser.add_argument("--frames", type=int, default=100, help="random frames read per filter")
    parser.add_argument("--out-dir", default=None, help="where the test files go (default: a temp dir)")
    args = parser.parse_args()

    t0 = time.perf_counter()
    spec = SimSpec("transfer_cube", cameras=("top",), height=args.height, width=args.width, render="fast",
                   episode_len=args.episode_len)
    episode, info = scripted_episode(spec, 0)
    print(f"recorded 1 episode {args.episode_len}x{args.height}x{args.width} (success {info['success']}) "
          f"in {time.perf_counter() - t0:.1f} s")
    raw_mb = episode.images["top"].nbytes / 1e6
    rng = np.random.default_rng(0)
    ts = rng.integers(0, len(episode), args.frames)
    paths = {c: Path(tempfile.mkdtemp(dir=args.out_dir)) / f"episode_{c}.hdf5" for c in COMPRESSIONS}
    try:
        writes, opened, decoded, sequential, sizes = measure(episode, paths, ts, args.repeats)
    finally:
        for path in paths.values():
            path.unlink(missing_ok=True)
            path.parent.rmdir()

    med = statistics.median
    print(f"raw images {raw_mb:.0f} MB per episode; 50 episodes x {len(COMPRESSIONS)} filters below")
    print(f"{'filter':8} {'write s':>8} {'size MB':>8} {'x50 GB':>7} {'ratio':>6} {'open+frame ms':>14} "
          f"{'frame ms':>9} {'all frames s':>13}")
    for c in COMPRESSIONS:
        print(f"{c:8} {med(writes[c]):8.2f} {sizes[c]:8.1f} {sizes[c] * 50 / 1e3:7.2f} {sizes['none'] / sizes[c]:6.1f} "
              f"{med(opened[c]) * 1e3:14.2f} {med(decoded[c]) * 1e3:9.2f} {med(sequential[c]):13.2f}")


if __name__ == "__main__":
    main()
