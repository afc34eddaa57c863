"""Bus time of one arm's per-cycle sync read, as the emulator reports it, and the round
trip the host measures over the pty; plus the stock dynamixel-sdk path in the same process.

One ALOHA arm is 9 motors (Interbotix vx300s.yaml / wx250s.yaml: seven joints, two shadows). Each control cycle reads present current,
velocity and position of all of them in ONE sync read of addresses 126..135 and writes the
goals of the 7 masters in one sync write. The emulator counts the bytes of each
transaction at 10 bits per byte plus each reply's Return_Delay_Time (factory 250 = 500 us,
ALOHA sets 0), which is what the real bus at 1 Mbps would carry. The host round trip over
a pty measures software overhead only (no wire), and is noisy on a loaded machine.

    python benchmarks/bench_bus.py [--iterations 300]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from dynamixel_sdk import GroupSyncRead, PacketHandler, PortHandler, robotis_def

from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.emulation.chain import MotorChainEmulator
from alohakit.hardware.dynamixel.protocol import Instruction
from alohakit.robot import DT

FOLLOWER = {i: "XM540-W270" for i in range(1, 7)} | {i: "XM430-W350" for i in (7, 8, 9)}
SHADOWS = {3: 2, 5: 4}
IDS = list(FOLLOWER)
MASTERS = [i for i in IDS if i not in SHADOWS]
SPAN = (126, 10)  # Present_Current 126 .. Present_Position 132 + 4


def _timed(fn, iterations: int) -> tuple[float, float, float]:
    """Median and 99th percentile wall time (ms), and process CPU time per call (ms)."""
    walls = []
    cpu0 = time.process_time()
    for _ in range(iterations):
        t0 = time.perf_counter()
        fn()
        walls.append((time.perf_counter() - t0) * 1e3)
    cpu = (time.process_time() - cpu0) * 1e3 / iterations
    return statistics.median(walls), float(np.percentile(walls, 99)), cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iterations", type=int, default=300, help="timed calls per measurement")
    args = parser.parse_args()

    with MotorChainEmulator(FOLLOWER, secondary=SHADOWS) as emu, DynamixelBus(emu.port) as bus:
        print(f"emulated follower arm: {len(IDS)} motors at {emu.baudrate} bps on {emu.port}")
        print("\nbus time of one transaction as the emulator reports it (wire + return delays):")
        for delay in (250, 0):
            for motor_id in IDS:
                bus.write(motor_id, "Return_Delay_Time", delay)
            bus.sync_read_span(IDS, "Present_Current", "Present_Position")
            read = emu.transactions[-1]
            assert read.instruction == Instruction.SYNC_READ and read.replies == len(IDS)
            print(
                f"  sync read span 126..135, 9 motors, Return_Delay_Time {delay:3d}: "
                f"{read.wire_s * 1e3:.3f} ms ({read.bytes_in} bytes out, {read.bytes_out} bytes back)"
            )
        bus.sync_write(MASTERS, "Goal_Position", np.full(len(MASTERS), 2048))
        emu.drain()  # a sync write has no reply: wait until the emulator has logged it
        write = emu.transactions[-1]
        assert write.instruction == Instruction.SYNC_WRITE
        print(f"  sync write Goal_Position, 7 masters: {write.wire_s * 1e3:.3f} ms ({write.bytes_in} bytes)")
        cycle = read.wire_s + write.wire_s
        print(f"  per arm per 50 Hz cycle: {cycle * 1e3:.2f} ms of the {DT * 1e3:.0f} ms period ({cycle / DT:.0%})")

        print(f"\nhost round trip over the pty, {args.iterations} calls (median / p99 wall, CPU per call):")
        rows = {
            "DynamixelBus.sync_read_span (select wait)": lambda: bus.sync_read_span(
                IDS, "Present_Current", "Present_Position"
            ),
            "DynamixelBus.sync_read Present_Position": lambda: bus.sync_read(IDS, "Present_Position"),
            "DynamixelBus.read Present_Position": lambda: bus.read(1, "Present_Position"),
            "DynamixelBus.sync_write Goal_Position": lambda: bus.sync_write(
                MASTERS, "Goal_Position", np.full(len(MASTERS), 2048)
            ),
        }
        for name, fn in rows.items():
            median, p99, cpu = _timed(fn, args.iterations)
            print(f"  {name:45s} {median:6.2f} / {p99:6.2f} ms   CPU {cpu:5.2f} ms")
        bus.close()

        # The stock SDK path in the same process: PortHandler busy-polls a non-blocking port.
        port = PortHandler(emu.port)
        port.openPort()
        group = GroupSyncRead(port, PacketHandler(2.0), *SPAN)
        for motor_id in IDS:
            group.addParam(motor_id)

        failures = []

        def stock():
            if group.txRxPacket() != robotis_def.COMM_SUCCESS:
                failures.append(1)

        median, p99, cpu = _timed(stock, args.iterations)
        print(
            f"  {'stock dynamixel-sdk GroupSyncRead (busy poll)':45s} {median:6.2f} / {p99:6.2f} ms   "
            f"CPU {cpu:5.2f} ms   {len(failures)} of {args.iterations} failed"
        )
        # Its busy loop holds the GIL, so the in-process emulator thread waits up to the
        # 5 ms switch interval after every reply it writes: slow, and sometimes past the
        # SDK's 34 ms timeout. DynamixelBus waits in select, which releases it.
        port.closePort()
    print("\n(CPU includes the emulator thread, the same in every row. Loaded machines give noisy pty timings.)")


if __name__ == "__main__":
    main()
