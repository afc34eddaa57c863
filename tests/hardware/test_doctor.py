"""alohakit doctor on the emulated rig: the configured kit passes every check; new
motors (the factory preset) are told what to fix; the system checks read a fake tree."""

from dataclasses import replace


from alohakit.hardware import doctor
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig


def _run(preset, tmp_path, **options):
    lines = []
    with emulated_rig(load_rig(), operator=False, preset=preset, sysfs_root=tmp_path / "sys",
                      latency_timer_ms=1, **options) as (rig, _):
        rig = replace(rig, source=tmp_path / "emulated_rig.toml")  # as `alohakit emulate` writes it
        checks = doctor.run_checks(rig, say=lines.append, sysfs_root=tmp_path / "sys",
                                   proc_root=tmp_path / "proc", bus_options={"timeout_ms": 50, "retries": 1},
                                   blink_s=0.0, camera_fps=30.0)
    return checks, lines


def test_doctor_on_a_configured_kit(tmp_path):
    checks, lines = _run("aloha", tmp_path)
    assert all(c.ok for c in checks), "\n".join(lines)
    names = [c.name for c in checks]
    assert names[:4] == ["ports", "latency timer", "port access", "ModemManager"]
    for arm in ("leader_left", "follower_right"):
        for what in ("scan", "models", "stored registers", "hardware errors", "supply", "LED"):
            assert f"{arm} {what}" in names
    assert sum(n.startswith("camera ") for n in names) == 4
    assert "latency timer: leader_left 1 ms" in "\n".join(lines)


def test_doctor_on_factory_motors_says_what_to_fix(tmp_path):
    (tmp_path / "proc" / "812").mkdir(parents=True)
    (tmp_path / "proc" / "812" / "comm").write_text("ModemManager\n")
    checks, lines = _run("factory", tmp_path)
    bad = {c.name: c.detail for c in checks if not c.ok}
    assert "systemctl disable --now ModemManager" in bad["ModemManager"]
    assert f"alohakit teleop --rig {tmp_path / 'emulated_rig.toml'} --fix" in bad["follower_left stored registers"]
    assert "Return_Delay_Time x9" in bad["follower_left stored registers"]
    assert "leader_left scan" not in bad


def test_latency_timer_above_one_ms_is_a_fix(tmp_path):
    rig = load_rig()
    for arm in rig.arms.values():
        folder = tmp_path / arm.port.rsplit("/", 1)[-1]
        folder.mkdir()
        (folder / "latency_timer").write_text("16\n")
    check = doctor.check_latency(rig, tmp_path)
    assert not check.ok and "echo 1 | sudo tee" in check.detail and "16 ms" in check.detail
