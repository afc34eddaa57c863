"""The serial port under a Dynamixel bus: the USB adapter's latency timer, reply timeouts
that allow for it, stale input discarded before every request, and every status packet's
length checked against its request.

* Latency timer. The U2D2 is an FTDI chip: a reply shorter than its USB packet waits in the
  adapter until the latency timer expires, 16 ms by default (the Linux ftdi_sio driver's
  ``/sys/bus/usb-serial/devices/ttyUSBn/latency_timer``). dynamixel-sdk assumes those
  16 ms (port_handler.py: ``LATENCY_TIMER = 16``, ``setPacketTimeout`` waits wire time +
  2 x 16 + 2 ms), so every transaction may cost 16 ms: four arms cannot run at 50 Hz.
  :func:`ensure_low_latency` resolves the port (a udev symlink) to its ttyUSB, reads the
  timer, lowers it to 1 ms where it can (writing the file, which needs root, or pyserial's
  ``set_low_latency_mode``, https://pyserial.readthedocs.io/en/latest/pyserial_api.html),
  and otherwise refuses naming ``alohakit setup --rig FILE --write`` (which writes the udev
  rules) and the udev line that sets it at every plug-in.
* Timeouts: a reply is waited for its wire time + the latency timer + the bus's
  ``timeout_ms``, never less than the adapter can deliver.
* Stale input: dynamixel-sdk's ``clearPort()`` only flushed the output before 4.0.5
  (ROBOTIS-GIT/DynamixelSDK pull 682), so a reply to an abandoned request could be taken
  for the next one's answer; here it always discards pending input.
* Lengths: the SDK takes the first bytes of whatever well-formed status packet arrives
  with the right ID; a reply with more or fewer parameters than asked (an answer to another
  request) is reported as corrupt here, so the bus retries it.
"""

from __future__ import annotations

import logging
import os
import select
from pathlib import Path

from dynamixel_sdk import PortHandler, Protocol2PacketHandler, robotis_def

log = logging.getLogger(__name__)

#: Where Linux lists USB serial adapters (ftdi_sio's latency_timer lives in each).
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")
#: Environment variable naming another sysfs root (an emulator's fake tree, tests).
SYSFS_ENV = "ALOHAKIT_USB_SERIAL_SYSFS"
WANTED_LATENCY_MS = 1
#: The udev rule (the original aloha README's) that sets 1 ms at every plug-in.
UDEV_LATENCY_RULE = ('SUBSYSTEM=="tty", ATTRS{idVendor}=="0403", ATTRS{idProduct}=="6014", '
                     'ATTR{device/latency_timer}="1"')

_ID, _LEN, _INSTRUCTION = 4, 5, 7  # byte offsets in every packet (protocol.py's layout)
_TX_PARAMS, _ERROR, _PARAMS = 8, 8, 9  # an instruction's parameters; a status's error, parameters


#: The least reply timeout on a pseudo-terminal: there the motors are an emulator sharing
#: the host's CPUs, which a loaded machine deschedules for tens of ms (a real bus's motors
#: answer on their own clock). 10 ms there made runs end in "no reply before the timeout".
PTY_MIN_TIMEOUT_MS = 50.0


def is_pseudo_terminal(port: str) -> bool:
    """Whether ``port`` (symlinks resolved) is a pseudo-terminal, i.e. an emulated bus."""
    return os.path.realpath(port).startswith("/dev/pts/")


class UsbLatencyError(ConnectionError):
    """The adapter's latency timer is above 1 ms and could not be lowered."""


def latency_timer_path(port: str, sysfs_root: str | Path | None = None) -> Path:
    """The latency_timer file of ``port`` (symlinks resolved: /dev/ttyDXL_x -> ttyUSB0)."""
    root = Path(sysfs_root or os.environ.get(SYSFS_ENV) or SYSFS_USB_SERIAL)
    return root / os.path.basename(os.path.realpath(port)) / "latency_timer"


def _read_ms(path: Path) -> int:
    return int(path.read_text().strip())


def write_latency_timer(path: Path, ms: int) -> None:
    """Write the sysfs file (root only on a real system)."""
    path.write_text(f"{ms}\n")


def ensure_low_latency(port: str, sysfs_root=None, ser=None, allow_slow: bool = False) -> float:
    """The latency timer (ms) replies of ``port`` will wait, lowered to 1 ms where possible.

    A port without a latency_timer file (not an FTDI adapter, a pseudo-terminal) gives 0.

    Raises:
        UsbLatencyError: above 1 ms and it cannot be lowered (unless ``allow_slow``, which
            logs a warning and returns the timer, so the timeouts allow for it).
    """
    path = latency_timer_path(port, sysfs_root)
    try:
        ms = _read_ms(path)
    except (OSError, ValueError):
        return 0.0
    if ms <= WANTED_LATENCY_MS:
        return float(ms)
    try:
        write_latency_timer(path, WANTED_LATENCY_MS)
    except OSError as exc:
        log.debug("cannot write %s: %s", path, exc)
    if _read_ms(path) > WANTED_LATENCY_MS and ser is not None:
        try:
            ser.set_low_latency_mode(True)
        except (OSError, ValueError, AttributeError) as exc:
            log.debug("low-latency mode on %s refused: %s", port, exc)
    ms = _read_ms(path)
    if ms <= WANTED_LATENCY_MS:
        log.info("%s: USB latency timer lowered to %d ms", port, ms)
        return float(ms)
    message = (f"{port}: the USB adapter's latency timer is {ms} ms ({path}); every motor reply waits "
               f"that long, too slow for 50 Hz. Fix it for good with `sudo alohakit setup --rig FILE --write` "
               f"(writes every port's rule, 1 ms included, and reloads udev; without --write it prints them "
               f"and how to read the serials), or by hand with the udev rule\n  {UDEV_LATENCY_RULE}\n"
               "in /etc/udev/rules.d/99-alohakit.rules (then `sudo udevadm control --reload-rules && "
               f"sudo udevadm trigger`), or now with `echo 1 | sudo tee {path}`")
    if not allow_slow:
        raise UsbLatencyError(message)
    log.warning("%s; going on with timeouts that allow for it", message)
    return float(ms)


class PortHandler2(PortHandler):
    """dynamixel-sdk's PortHandler with alohakit's timeout (wire time + latency timer +
    ``timeout_ms``), a blocking (select) wait and a clearPort that discards input."""

    def __init__(self, port_name: str, timeout_ms: float, latency_ms: float = 0.0):
        super().__init__(port_name)
        self.timeout_ms = timeout_ms
        self.latency_ms = latency_ms

    @property
    def wait_ms(self) -> float:
        """How long a reply may take beyond its wire time."""
        return self.latency_ms + self.timeout_ms

    def clearPort(self):  # noqa: N802 (SDK override)
        self.ser.reset_input_buffer()  # stale replies go; the SDK before 4.0.5 only flushed output

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK override)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.wait_ms

    def readPort(self, length):  # noqa: N802 (SDK override)
        if self.ser.in_waiting == 0:
            remaining_ms = self.packet_timeout - self.getTimeSinceStart()
            if remaining_ms > 0:
                select.select([self.ser.fileno()], [], [], remaining_ms / 1000)
        return self.ser.read(length)


def _length_ok(rxpacket, n_params: int) -> bool:
    """A status packet carries ``n_params`` parameters, or none with an error number. The
    SDK unstuffs in place and rewrites LEN, so LEN (not the list's length) counts them."""
    got = (rxpacket[_LEN] | (rxpacket[_LEN + 1] << 8)) - 4  # instruction, error, CRC 2
    return got == n_params or (got == 0 and rxpacket[_ERROR] != 0)


class CheckedPacketHandler(Protocol2PacketHandler):
    """Protocol 2.0 packet handler that checks each reply's length against its request."""

    def txRxPacket(self, port, txpacket):  # noqa: N802 (SDK override)
        rxpacket, result, error = super().txRxPacket(port, txpacket)
        if result == robotis_def.COMM_SUCCESS and rxpacket is not None:  # None: no reply expected
            instruction = txpacket[_INSTRUCTION]
            n_params = {robotis_def.INST_PING: 3}.get(instruction, 0)
            if instruction == robotis_def.INST_READ:
                n_params = txpacket[_TX_PARAMS + 2] | (txpacket[_TX_PARAMS + 3] << 8)  # address, length
            if not _length_ok(rxpacket, n_params):
                log.debug("reply to instruction %#x: wrong length (wanted %d parameters)", instruction, n_params)
                return rxpacket, robotis_def.COMM_RX_CORRUPT, 0
        return rxpacket, result, error

    def readRx(self, port, dxl_id, length):  # noqa: N802 (SDK override)
        while True:
            rxpacket, result = self.rxPacket(port, False)
            if result != robotis_def.COMM_SUCCESS or rxpacket[_ID] == dxl_id:
                break
        if result != robotis_def.COMM_SUCCESS:
            return [], result, 0
        if not _length_ok(rxpacket, length):
            return [], robotis_def.COMM_RX_CORRUPT, 0
        return list(rxpacket[_PARAMS : _PARAMS + length]), result, rxpacket[_ERROR]
