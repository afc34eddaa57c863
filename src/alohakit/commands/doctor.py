"""``alohakit doctor``: check a rig before the first session, one line per check.

    alohakit doctor --rig FILE [--no-blink]

Checks the ports, the USB latency timer, port access (dialout), ModemManager, a scan at
1 Mbps and 57600 bps, the motor models, the stored-register table, hardware errors, the
supply voltage, an LED blink per arm (watch which arm blinks), and each camera's frame
rate (hardware/doctor.py). Every line is OK or says what to do; any FIX makes the exit
status 1.
"""

from __future__ import annotations

import argparse

from alohakit.hardware.doctor import run_checks
from alohakit.hardware.rig import load_rig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file to check (default: the shipped original build)")
    parser.add_argument("--no-blink", action="store_true", help="skip the LED blink of each arm")
    parser.add_argument("--timeout-ms", type=float, default=10.0,
                        help="motor reply timeout beyond the wire time, per attempt (default 10)")


def run(args: argparse.Namespace) -> int:
    if args.timeout_ms <= 0:
        raise ValueError(f"--timeout-ms must be > 0, got {args.timeout_ms:g}")
    rig = load_rig(args.rig)
    print(f"alohakit doctor: rig {rig.source or rig.name}")
    checks = run_checks(rig, bus_options={"timeout_ms": args.timeout_ms, "retries": 1},
                        blink_s=0.0 if args.no_blink else 0.5)
    fixes = [c for c in checks if not c.ok]
    if fixes:
        raise RuntimeError(f"{len(fixes)} of {len(checks)} checks need a fix (the FIX lines above)")
    print(f"all {len(checks)} checks OK")
    return 0
