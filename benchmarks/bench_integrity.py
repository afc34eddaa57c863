"""Damaged copies of one recorded episode, given to the real CLI as a new user would.

Records one sim episode (``alohakit record-sim``, transfer cube, top camera) unless
--episode is given, makes damaged copies of it (truncations at evenly spread offsets and
random byte flips, fixed seed) and runs ``alohakit check`` on each and, with --replay,
``alohakit replay`` too. Each run is counted as:

    clear     a non-zero exit whose last stderr line names the copy, no traceback
    traceback a Python traceback on stderr
    silent    a zero exit although numbers the command reads (read with plain h5py, no
              checks) differ from the original's: every dataset for check; the
              attributes, qpos, action and env_state for replay, which reads no image
    harmless  a zero exit and the numbers the command reads are those of the original

    python benchmarks/bench_integrity.py [--episode EP.hdf5] [--copies 30] [--replay]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import h5py
import numpy as np


def damaged_copies(data: bytes, n: int, seed: int):
    """n // 3 truncations, the rest 1 to 4 random bit flips each."""
    n_trunc = n // 3
    for i in range(n_trunc):
        yield f"trunc{i}", data[: int(len(data) * (i + 0.5) / n_trunc)]
    rng = np.random.default_rng(seed)
    for i in range(n - n_trunc):
        damaged = bytearray(data)
        for offset in rng.integers(0, len(data), size=1 + i % 4):
            damaged[offset] ^= 1 << int(rng.integers(0, 8))
        yield f"flip{i}", bytes(damaged)


def raw_numbers(path: Path, keys=None) -> dict | None:
    """The attributes and the datasets named in ``keys`` (None: all) read with plain h5py (no
    checks); None if unreadable. Reading only what the command reads keeps a damaged image
    chunk, which replay never reads, from counting against replay."""
    out: dict = {}

    def take(name, obj):
        if isinstance(obj, h5py.Dataset) and (keys is None or name in keys):
            out[name] = obj[()]

    try:
        with h5py.File(path, "r") as f:
            out.update({f"@{k}": v for k, v in f.attrs.items()})
            f.visititems(take)
    except Exception:  # noqa: BLE001 - any failure means "not silently readable"
        return None
    return out


def same(a: dict | None, b: dict, keys=None) -> bool:
    wanted = [k for k in b if keys is None or k.startswith("@") or k in keys]
    if a is None or sorted(a) != sorted(wanted):
        return False
    return all(np.array_equal(a[k], b[k]) for k in wanted)


REPLAY_READS = ("observations/qpos", "action", "observations/env_state")


def classify(cmd: list[str], path: Path, original: dict, keys=None) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if "Traceback" in proc.stderr:
        return "traceback"
    if proc.returncode not in (0, 1) or (proc.returncode == 1 and "error" in proc.stderr + proc.stdout):
        text = (proc.stderr + proc.stdout).strip()
        return "clear" if str(path) in text and "\n" not in proc.stderr.strip() else "unclear"
    return "harmless" if same(raw_numbers(path, keys), original, keys) else "silent"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episode", type=Path, default=None, help="a recorded episode (default: record one)")
    parser.add_argument("--copies", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument("--replay", action="store_true", help="also run `alohakit replay` on each copy")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_integrity_"))
    episode = args.episode
    if episode is None:
        subprocess.run(["alohakit", "record-sim", "--task", "transfer_cube", "--episodes", "1", "--cameras", "top",
                        "--out", str(work / "rec"), "--no-progress"], check=True)
        episode = work / "rec/episode_0.hdf5"
    original = raw_numbers(episode)
    counts: dict[str, Counter] = {"check": Counter(), "replay": Counter()}
    for name, data in damaged_copies(episode.read_bytes(), args.copies, args.seed):
        folder = work / name
        folder.mkdir()
        path = folder / "episode_0.hdf5"
        path.write_bytes(data)
        counts["check"][classify(["alohakit", "check", str(folder), "--no-progress"], path, original)] += 1
        if args.replay:
            counts["replay"][classify(["alohakit", "replay", str(path)], path, original, REPLAY_READS)] += 1
    print(f"{args.copies} damaged copies of {episode} ({episode.stat().st_size / 1e6:.1f} MB):")
    for verb, c in counts.items():
        if c:
            print(f"  alohakit {verb}: " + ", ".join(f"{k} {c[k]}" for k in
                                                      ("clear", "unclear", "traceback", "silent", "harmless")))


if __name__ == "__main__":
    sys.exit(main())
