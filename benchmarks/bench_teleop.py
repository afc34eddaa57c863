"""Teleop loop rate with four emulated arms on four pseudo-terminals and four synthetic
640x480 camera streams.

Each cycle does what recording does: read both followers (one sync read each), read both
leaders, send both followers their clamped goals (one sync write each) and take the
newest frame of every camera. The loop runs twice in the same process for the same time:
on alohakit's deadline timer, and the original's way (sleep DT after the work), so the
comparison is on the same machine at the same moment.

By default the emulated motors run in a child process, as real motors do not share the
host's CPU; ``--same-process`` runs them in this one. ``--latency-timer-ms`` makes every
reply wait for the USB adapter's latency timer (FTDI's default 16, ALOHA's udev rule 1),
published in a fake sysfs tree the bus reads at open; ``--read-only-sysfs`` stands for a
user who may not lower it, where the bus refuses unless ``--allow-slow-usb``.

    python benchmarks/bench_teleop.py --seconds 60 --latency-timer-ms 1
    python benchmarks/bench_teleop.py --seconds 60 --latency-timer-ms 16 --read-only-sysfs --allow-slow-usb
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time

import numpy as np

from alohakit.hardware.arm import open_arms
from alohakit.hardware.dynamixel import port as usb_port
from alohakit.hardware.cameras import CameraGroup, SyntheticCamera
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.loop import DeadlineLoop, LoopStats, LoopSummary
from alohakit.hardware.rig import load_rig, parse_rig, rig_to_dict
from alohakit.hardware.safety import GuardedArm
from alohakit.hardware.session import ceremony
from alohakit.hardware.session.teleop import Teleop
from alohakit.robot import DT, REAL_CAMERAS

TARGET_RATE_HZ, TARGET_P99_MS = 49.5, 25.0


def _serve(conn, time_constant_s: float, latency_ms: float, sysfs: str) -> None:
    with emulated_rig(load_rig(), time_constant_s=time_constant_s, preset="aloha",
                      latency_timer_ms=latency_ms, sysfs_root=sysfs) as (rig, _):
        conn.send(rig_to_dict(rig))
        conn.recv()  # until the parent is done


def _measure_deadline(teleop: Teleop, cameras: CameraGroup, seconds: float) -> tuple[LoopSummary, np.ndarray, float]:
    loop = DeadlineLoop(cycles=round(seconds / DT))
    work = []
    cpu = time.process_time()
    for _ in loop:
        start = time.perf_counter()
        teleop.step()
        cameras.read()
        work.append(time.perf_counter() - start)
    cpu_per_cycle = (time.process_time() - cpu) / len(work)
    return loop.stats.summary(), np.array(work), cpu_per_cycle


def _measure_sleep_after_work(teleop: Teleop, cameras: CameraGroup, seconds: float) -> LoopSummary:
    stats = LoopStats()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        stats.starts.append(time.perf_counter())
        teleop.step()
        cameras.read()
        time.sleep(DT)
    return stats.summary()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each measured run (default 60)")
    parser.add_argument("--same-process", action="store_true", help="run the emulated motors in this process")
    parser.add_argument("--time-constant", type=float, default=0.05, help="emulated motors' lag (s)")
    parser.add_argument("--latency-timer-ms", type=float, default=1.0, help="the adapters' latency timer (default 1)")
    parser.add_argument("--read-only-sysfs", action="store_true", help="the bus may not lower the latency timer")
    parser.add_argument("--allow-slow-usb", action="store_true", help="open the buses even with a slow latency timer")
    args = parser.parse_args()
    sysfs = tempfile.mkdtemp(prefix="bench-sysfs-")
    if args.read_only_sysfs:
        def refuse(path, ms):
            raise PermissionError(13, "Permission denied (not root, no udev rule)", str(path))

        usb_port.write_latency_timer = refuse

    if args.same_process:
        ctx = emulated_rig(load_rig(), time_constant_s=args.time_constant, preset="aloha",
                           latency_timer_ms=args.latency_timer_ms, sysfs_root=sysfs)
        rig, _ = ctx.__enter__()
        child = None
    else:
        parent, child_end = mp.Pipe()
        child = mp.get_context("fork").Process(target=_serve, daemon=True,
                                               args=(child_end, args.time_constant, args.latency_timer_ms, sysfs))
        child.start()
        rig = parse_rig(parent.recv(), "<emulated>")
    cameras = CameraGroup([SyntheticCamera(name, 640, 480, fps=30, seed=i) for i, name in enumerate(REAL_CAMERAS)])
    specs = [*rig.pair("leader"), *rig.pair("follower")]
    bus = {"sysfs_root": sysfs, "allow_slow_usb": args.allow_slow_usb}
    try:
        with open_arms(specs, **bus) as arms, cameras:
            deadline, work, cpu, original = _run(args, rig, arms, cameras)
    except usb_port.UsbLatencyError as e:
        print(f"latency timer {args.latency_timer_ms:g} ms: refused at open:\n{e}")
        sys.exit(3)
    if child is not None:
        parent.send("stop")
        child.join(timeout=5)
    else:
        ctx.__exit__(None, None, None)
    _report(args, deadline, work, cpu, original)


def _run(args, rig, arms, cameras):
    """The opening, then both measured runs."""
    guards = [GuardedArm(a, rig.safety) for a in arms]
    leaders, followers = guards[:2], guards[2:]
    ceremony.opening(leaders, followers, rig.safety.gripper_current_limit, timeout_s=10)
    for g in followers:
        g.set_watchdog(True)
    teleop = Teleop(leaders, followers)
    where = "this process" if args.same_process else "a child process"
    print(f"4 emulated arms (motors in {where}), 4 synthetic 640x480 cameras at 30 fps, "
          f"{args.seconds:g} s per run; USB latency timer {arms[0].bus.latency_ms:g} ms "
          f"(emulated adapter at {args.latency_timer_ms:g} ms); load average {os.getloadavg()[0]:.2f}")
    deadline, work, cpu = _measure_deadline(teleop, cameras, args.seconds)
    original = _measure_sleep_after_work(teleop, cameras, args.seconds)
    return deadline, work, cpu, original


def _report(args, deadline, work, cpu, original) -> None:
    print(f"work per cycle: median {np.median(work) * 1e3:.1f} ms, p99 {np.percentile(work, 99) * 1e3:.1f} ms "
          f"(4 sync reads, 2 sync writes, 4 camera frames); CPU of this process {cpu * 1e3:.1f} ms "
          f"per cycle (camera threads included{'' if args.same_process else ', emulators excluded'})")
    print(f"deadline timer (alohakit): {deadline.line()}")
    print(f"sleep(DT) after the work:  {original.line()}")
    ok = deadline.rate_hz >= TARGET_RATE_HZ and deadline.p99_period_ms <= TARGET_P99_MS
    print(f"target: mean >= {TARGET_RATE_HZ} Hz and p99 period <= {TARGET_P99_MS} ms: "
          f"{'met' if ok else 'NOT met'} (mean {deadline.rate_hz:.2f} Hz, p99 {deadline.p99_period_ms:.1f} ms)")


if __name__ == "__main__":
    main()
