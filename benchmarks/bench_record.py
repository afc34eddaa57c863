"""Wall time of record-sim: N scripted transfer-cube episodes, top camera, serial and with
worker processes, in one process run so both face the same machine.

Also checks that the two folders hold byte-identical files (the recorder's promise that
the result does not depend on --workers), on the real pipeline rather than a stand-in.

    python benchmarks/bench_record.py [--episodes 50] [--workers 2] [--height 480 --width 640]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from alohakit.data.hdf5 import DEFAULT_COMPRESSION
from alohakit.data.recorder import RecordConfig, record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2, help="workers of the parallel run")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--render", default="fast", choices=("fast", "stock"))
    parser.add_argument("--compression", default=DEFAULT_COMPRESSION)
    parser.add_argument("--out-dir", default=None, help="where the folders go (default: a temp dir; removed)")
    args = parser.parse_args()

    config = RecordConfig(task="transfer_cube", episodes=args.episodes, height=args.height, width=args.width,
                          render=args.render, compression=args.compression)
    if args.out_dir:
        Path(args.out_dir).mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(dir=args.out_dir))
    try:
        times, manifests = {}, {}
        for workers in (1, args.workers):
            t0 = time.perf_counter()
            manifests[workers] = record(root / f"workers_{workers}", config, workers=workers, progress=False)
            times[workers] = time.perf_counter() - t0
        m = manifests[1]
        size_gb = sum(p.stat().st_size for p in (root / "workers_1").glob("*.hdf5")) / 1e9
        print(f"{args.episodes} transfer_cube episodes, top {args.height}x{args.width}, render {args.render}, "
              f"compression {args.compression}: {m['successes']} successes in {m['attempts']} attempts, {size_gb:.2f} GB")
        for workers, seconds in times.items():
            print(f"  workers {workers}: {seconds:7.1f} s  ({seconds / args.episodes:5.2f} s per kept episode)")
        print(f"  speed-up with {args.workers} workers: {times[1] / times[args.workers]:.2f}x")
        identical = all(
            p.read_bytes() == (root / f"workers_{args.workers}" / p.name).read_bytes()
            for p in sorted((root / "workers_1").iterdir())
        )
        print(f"  serial and parallel folders byte-identical: {identical}")
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
