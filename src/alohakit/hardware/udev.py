"""The udev rules of a rig (``alohakit setup``): every motor port and camera path of the rig
file as a stable name for its USB device, picked by serial number.

A motor bus's rule is the original aloha README's (github.com/tonyzhaozh/aloha, "Hardware
installation"): ``SUBSYSTEM=="tty", ATTRS{serial}==..., ENV{ID_MM_DEVICE_IGNORE}="1",
ATTR{device/latency_timer}="1", SYMLINK+=...``, i.e. the FTDI adapter's latency timer at 1 ms
(ftdi_sio's sysfs attribute) and ModemManager told to leave the port alone. A camera's rule
names the V4L2 capture node (``SUBSYSTEM=="video4linux"``, ``ATTR{index}=="0"``: a UVC camera
has a second, metadata node). udev's SYMLINK is relative to /dev, so a rig path outside /dev
(a /dev/v4l/by-id link, already stable) or a synthetic camera gets no rule. The header is
the shipped template, rigs/99-alohakit.rules.template.
"""

from __future__ import annotations

import subprocess
from importlib import resources
from pathlib import Path

from alohakit.hardware.rig import RigConfig

RULES_FILE = Path("/etc/udev/rules.d/99-alohakit.rules")
RELOAD = (("udevadm", "control", "--reload"), ("udevadm", "trigger"))
PLACEHOLDER = "SERIAL_OF_{}"
_STABLE = ("/dev/v4l/", "/dev/serial/")  # udev's own persistent links: nothing to add


def _link(path: str) -> str | None:
    """The SYMLINK name (relative to /dev) of a rig path, or None when it needs no rule."""
    if not path.startswith("/dev/") or path.startswith(_STABLE):
        return None
    return path[len("/dev/"):]


def port_rule(link: str, serial: str) -> str:
    return (f'SUBSYSTEM=="tty", ATTRS{{serial}}=="{serial}", ENV{{ID_MM_DEVICE_IGNORE}}="1", '
            f'ATTR{{device/latency_timer}}="1", SYMLINK+="{link}"')


def camera_rule(link: str, serial: str) -> str:
    return f'SUBSYSTEM=="video4linux", ATTRS{{serial}}=="{serial}", ATTR{{index}}=="0", SYMLINK+="{link}"'


def rule_lines(rig: RigConfig) -> list[str]:
    """One comment and one rule per arm port and per camera path (comments only where no
    rule is needed)."""
    lines = []
    for name, arm in rig.arms.items():
        link = _link(arm.port)
        lines.append(f"# {name} ({arm.side} {arm.role}): {arm.port}" + ("" if link else ", no rule needed"))
        if link:
            lines.append(port_rule(link, arm.serial or PLACEHOLDER.format(name)))
    for name, device in rig.cameras.items():
        link = _link(device)
        lines.append(f"# camera {name}: {device}" + ("" if link else ", no rule needed"))
        if link:
            lines.append(camera_rule(link, rig.camera_serials.get(name) or PLACEHOLDER.format(name)))
    return lines


def udev_rules(rig: RigConfig) -> str:
    """The whole rules file of a rig: the shipped template's header, then the rules."""
    template = (resources.files("alohakit") / "rigs" / "99-alohakit.rules.template").read_text()
    source = rig.source if rig.source is not None else "FILE"
    return template.format(rig=rig.name, source=source, rules="\n".join(rule_lines(rig)))


def placeholders(rig: RigConfig) -> list[str]:
    """The arms and cameras whose rule still has a placeholder serial."""
    names = [n for n, a in rig.arms.items() if _link(a.port) and not a.serial]
    return names + [n for n, d in rig.cameras.items() if _link(d) and n not in rig.camera_serials]


def write_rules(rig: RigConfig, path: Path = RULES_FILE, reload: bool = True, run=subprocess.run) -> Path:
    """Write the rules file (atomically) and make udev apply it.

    Raises:
        ValueError: a serial is still a placeholder (the rule would match nothing).
        PermissionError: ``path`` needs root (the message says how to run it).
    """
    missing = placeholders(rig)
    if missing:
        raise ValueError(f"no USB serial in {rig.source or rig.name} for {', '.join(missing)}; the rules would "
                         f"match nothing. Add serial = \"...\" under [arms.<name>] and [camera_serials] "
                         f"(`alohakit setup` without --write prints how to read them)")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(udev_rules(rig))
    except PermissionError:
        raise PermissionError(f"cannot write {path}: run `sudo alohakit setup --rig {rig.source or 'FILE'} "
                              f"--write`, or `alohakit setup --rig {rig.source or 'FILE'} | sudo tee {path}` "
                              f"and then `sudo udevadm control --reload && sudo udevadm trigger`") from None
    tmp.replace(path)
    if reload:
        for command in RELOAD:
            run(list(command), check=True)
    return path
