"""Hardware registry validation, `flyanchor check-hardware` against emulated drones, and the
SafetyGuard landing emulated drones (TelloLink through DJITelloPy) on an exception, Ctrl-C or SIGTERM."""

from __future__ import annotations

import io
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rich.console import Console

from flyanchor.cli import build_parser, main
from flyanchor.config_loader import ConfigError
from flyanchor.hardware.cli import cmd_check_hardware
from flyanchor.hardware.config import Geofence, GeofenceViolation, load_hardware_config
from flyanchor.hardware.safety import SafetyGuard, SafetyStop, check_geofence
from flyanchor.hardware.tello import ManoeuvreGate, TelloLink
from flyanchor.sim.emulation import EmulatedTellos
from flyanchor.sim.tello import TelloParams
from flyanchor.sim.tello_sdk import prepare_djitellopy_loopback

EXAMPLE = Path(__file__).resolve().parents[1] / "config" / "hardware.example.yaml"

prepare_djitellopy_loopback()  # before any Tello() of this process


def _example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def _write(tmp_path: Path, data: dict, name: str = "hw.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_example_config_is_valid() -> None:
    cfg = load_hardware_config(EXAMPLE)
    assert [d.name for d in cfg.drones] == ["anchor0", "anchor1"] and len(cfg.helipads) == 4
    T = cfg.camera.T_cubix_camera.transform()
    np.testing.assert_allclose(T[:3, 2], [1.0, 0.0, 0.0], atol=1e-9)  # optical z along CubiX +x
    np.testing.assert_allclose(T[:3, 1], [0.0, 0.0, -1.0], atol=1e-9)  # image rows downwards
    assert cfg.limits.winch.max_tension_n == 180 and cfg.network.rc_rate_hz >= 10


@pytest.mark.parametrize("edit, field, value", [
    (lambda d: d["drones"][0].update(address="192.168.50.300"), "drones[0].address", "192.168.50.300"),
    (lambda d: d["drones"][0].update(address="255.255.255.255"), "drones[0].address", "255.255.255.255"),
    (lambda d: d["drones"][1].update(address="0.0.0.0"), "drones[1].address", "0.0.0.0"),
    (lambda d: d["drones"][0].update(address="224.0.0.1"), "drones[0].address", "224.0.0.1"),
    (lambda d: d["drones"][1].update(helipad=7), "drones[1].helipad", "7"),
    (lambda d: d["drones"][1].update(name="anchor0"), "drones[1].name", "anchor0"),
    (lambda d: d["drones"][0].update(winch_exit="exit_side_9"), "drones[0].winch_exit", "exit_side_9"),
    (lambda d: d["camera"].update(fsp=30), "camera.fsp", "30"),
    (lambda d: d["camera"]["T_cubix_camera"].update(quat_xyzw=[0, 0, 0, 2]), "camera.T_cubix_camera.quat_xyzw", "norm 2"),
    (lambda d: d["limits"]["winch"].update(max_speed_mps=0.3), "limits.winch.max_speed_mps", "0.3"),
    (lambda d: d["limits"].update(battery_min_pct=120), "limits.battery_min_pct", "120"),
    (lambda d: d["limits"]["geofence_world"].update(max_xyz=[3, -4, 2]), "limits.geofence_world", "-4"),
    (lambda d: d["network"].update(rc_rate_hz=5), "network.rc_rate_hz", "5"),
])
def test_config_errors_name_file_field_and_value(tmp_path: Path, edit, field: str, value: str) -> None:
    data = _example()
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_hardware_config(path)
    msg = str(err.value)
    assert str(path) in msg and field in msg and value in msg, msg


def test_geofence() -> None:
    fence = Geofence(min_xyz=(-1, -1, 0), max_xyz=(1, 1, 2))
    assert fence.contains((0.0, 0.0, 1.0)) and not fence.contains((0.0, 0.0, 1.9), margin_m=0.2)
    assert not fence.contains((np.nan, 0.0, 1.0))
    with pytest.raises(GeofenceViolation, match=r"anchor0 at \[1.5, 0.0, 1.0\] m \[world\] is outside"):
        check_geofence(fence, "anchor0", [1.5, 0.0, 1.0])


def _cli_config(tmp_path: Path, hosts: list[str], port: int, *, camera: bool) -> Path:
    data = _example()
    data["drones"] = [{"name": f"a{i}", "address": h, "helipad": i} for i, h in enumerate(hosts)]
    if not camera:
        data["camera"] = None
    data["winches"] = {"backend": "none", "exits": []}
    data["network"]["state_port"] = port
    return _write(tmp_path, data)


def _run_cli(path: Path) -> tuple[int, str]:
    out = io.StringIO()
    args = build_parser().parse_args(["check-hardware", str(path), "--timeout", "1.0"])
    code = cmd_check_hardware(args, Console(file=out, width=250, color_system=None))
    return code, out.getvalue()


def test_check_hardware_reaches_emulated_drones_and_reports_problems(tmp_path: Path) -> None:
    hosts, port = ["127.0.0.31", "127.0.0.32"], 28931
    with EmulatedTellos(hosts, port, [TelloParams(), TelloParams(battery_initial_pct=12.0)]) as emu:
        code, text = _run_cli(_cli_config(tmp_path, hosts[:1], port, camera=False))
        assert code == 0, text
        assert "all checks passed" in text and re.search(r"battery (99|100) %", text), text
        code, text = _run_cli(_cli_config(tmp_path, hosts + ["127.0.0.39"], port, camera=True))
        assert code == 1
        assert "not found: serial 213522250000 is not connected" in text  # no camera here
        assert re.search(r"battery 1[12] % is below limits.battery_min_pct 30 %", text), text
        assert "a2 127.0.0.39" in text and "not reachable" in text
        for d in emu.drones:  # moved nothing
            assert d.mode == "landed" and not any(c in ("takeoff", "land") or c.startswith("rc")
                                                   for c, _ in emu.servers[emu.drones.index(d)].log)


def test_check_hardware_exit_code_2_on_invalid_config(tmp_path: Path) -> None:
    data = _example()
    data["drones"][0]["adress"] = "x"
    assert main(["check-hardware", str(_write(tmp_path, data))]) == 2


def _wait(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not pred():
        time.sleep(0.02)
    return bool(pred())


@pytest.mark.parametrize("how", ["exception", "keyboard", "sigterm"])
def test_safety_guard_lands_emulated_drones(how: str) -> None:
    hosts = {"exception": ["127.0.0.41", "127.0.0.42"], "keyboard": ["127.0.0.43", "127.0.0.44"],
             "sigterm": ["127.0.0.45", "127.0.0.46"]}[how]
    port = 28940 + int(hosts[0].rsplit(".", 1)[1])
    with EmulatedTellos(hosts, port, rtf=4.0) as emu:
        gate = ManoeuvreGate()  # as a rig's links: one drone's take-off pauses the other's deadman
        links = [TelloLink(h, name=f"a{i}", state_port=port, bind_host="127.0.0.1", clock=emu.sim_clock,
                           command_timeout_s=1.0, connect_timeout_s=2.0, gate=gate) for i, h in enumerate(hosts)]
        expected = {"exception": RuntimeError, "keyboard": KeyboardInterrupt, "sigterm": SafetyStop}[how]
        try:
            with pytest.raises(expected):
                with SafetyGuard(links, []) as guard:
                    for link in links:
                        link.connect()
                        link.takeoff()
                    assert all(d.mode == "flying" for d in emu.drones)
                    links[0].send_rc(0, 30, 0, 0)
                    if how == "exception":
                        raise RuntimeError("estimator diverged")
                    if how == "keyboard":
                        raise KeyboardInterrupt
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(1.0)  # the handler raises here
            assert all(d.mode == "landed" for d in emu.drones), [d.mode for d in emu.drones]
            assert guard.actions == ["a0: landed", "a1: landed"] and guard.errors == []
            assert signal.getsignal(signal.SIGTERM) is not guard._on_sigterm  # noqa: SLF001 - handler restored
        finally:
            for link in links:
                link.close()
