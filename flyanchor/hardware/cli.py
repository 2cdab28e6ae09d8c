"""``flyanchor check-hardware CONFIG``: validate a hardware registry, find the camera, reach each drone.

Moves nothing: the drones only receive ``command`` (SDK mode) and ``battery?``; no take-off, rc or
winch command is sent. Exit code 0 only if every check passed (2 for an invalid config, via the main
CLI's :class:`~flyanchor.config_loader.ConfigError` handling).
"""

from __future__ import annotations

import argparse
from typing import Any

from rich.console import Console
from rich.table import Table

from flyanchor.hardware.config import HardwareConfig, load_hardware_config

__all__ = ["check_hardware", "cmd_check_hardware", "register"]

OK, FAIL, SKIP = "OK", "FAIL", "SKIP"


def _check_camera(cfg: HardwareConfig) -> tuple[str, str, str]:
    if cfg.camera is None:
        return ("camera", SKIP, "no camera configured")
    want = cfg.camera.serial
    label = f"camera D455 {want or '(any)'}"
    try:
        from flyanchor.hardware.realsense import list_realsense_devices

        devices = list_realsense_devices()
    except ImportError as exc:
        return (label, FAIL, str(exc))
    except RuntimeError as exc:
        return (label, FAIL, f"RealSense query failed: {exc}")
    found = ", ".join(f"{d['name']} {d['serial']}" for d in devices) or "none"
    match = [d for d in devices if want is None or d["serial"] == want]
    if not match:
        what = f"serial {want}" if want else "a RealSense camera"
        return (label, FAIL, f"not found: {what} is not connected (RealSense devices found: {found})")
    d = match[0]
    note = "" if "D455" in d["name"] else f" (warning: {d['name']} is not a D455)"
    return (label, OK, f"found {d['name']} {d['serial']}, firmware {d['firmware']}, USB {d['usb']}{note}")


def _check_drone(cfg: HardwareConfig, i: int, timeout_s: float) -> tuple[str, str, str]:
    from flyanchor.hardware.protocols import DroneLinkError
    from flyanchor.hardware.tello import TelloLink

    d = cfg.drones[i]
    label = f"drone {d.name} {d.address}"
    net = cfg.network
    try:
        link = TelloLink(d.address, name=d.name, state_port=net.state_port, allowed_addresses=cfg.addresses(),
                         rc_rate_hz=net.rc_rate_hz, min_battery_pct=cfg.limits.battery_min_pct,
                         command_timeout_s=timeout_s, retries=0, connect_timeout_s=timeout_s)
    except ValueError as exc:
        return (label, FAIL, str(exc))
    try:
        link.connect()
        bat = link.battery_pct()
    except (DroneLinkError, OSError, ImportError) as exc:
        return (label, FAIL, f"not reachable: {exc}")
    finally:
        link.close()
    if bat < cfg.limits.battery_min_pct:
        return (label, FAIL, f"battery {bat:.0f} % is below limits.battery_min_pct {cfg.limits.battery_min_pct:g} %")
    return (label, OK, f"battery {bat:.0f} %, state stream valid ({link.malformed_dropped} malformed packets dropped)")


def _check_winches(cfg: HardwareConfig) -> tuple[str, str, str]:
    from flyanchor.hardware.winch import winch_backends

    backend = cfg.winches.backend
    label = f"winches ({backend})"
    if backend == "none":
        return (label, SKIP, "no winches configured")
    if backend == "sim":
        return (label, FAIL, "backend 'sim' is the simulator's, not hardware")
    if backend not in winch_backends():
        return (label, FAIL, f"no winch back-end {backend!r} installed (CubiX's protocol is not public; see "
                             "flyanchor/hardware/README.md)")
    return (label, OK, f"back-end installed; {len(cfg.winches.exits)} exits configured (not contacted)")


def check_hardware(cfg: HardwareConfig, *, timeout_s: float = 2.0, skip_camera: bool = False) -> list[tuple[str, str, str]]:
    """Rows ``(item, OK | FAIL | SKIP, detail)`` for the camera, every drone and the winches."""
    rows: list[tuple[str, str, str]] = [(
        "config", OK, f"{len(cfg.drones)} drones, {len(cfg.helipads)} helipads, {len(cfg.winches.exits)} winch exits, "
        f"geofence {list(cfg.limits.geofence_world.min_xyz)}..{list(cfg.limits.geofence_world.max_xyz)} m")]
    rows.append(("camera", SKIP, "skipped (--skip-camera)") if skip_camera else _check_camera(cfg))
    rows += [_check_drone(cfg, i, timeout_s) for i in range(len(cfg.drones))]
    rows.append(_check_winches(cfg))
    return rows


def cmd_check_hardware(args: argparse.Namespace, console: Console) -> int:
    """Run :func:`check_hardware` and print a table; 0 only if nothing failed."""
    cfg = load_hardware_config(args.config)
    rows = check_hardware(cfg, timeout_s=args.timeout, skip_camera=args.skip_camera)
    table = Table(title=f"flyanchor check-hardware {args.config}")
    for col in ("item", "status", "detail"):
        table.add_column(col)
    style = {OK: "green", FAIL: "red", SKIP: "yellow"}
    for item, status, detail in rows:
        table.add_row(item, f"[{style[status]}]{status}[/{style[status]}]", detail)
    console.print(table)
    failed = [r for r in rows if r[1] == FAIL]
    console.print(f"[red]{len(failed)} problem(s)[/red]" if failed else "[green]all checks passed[/green]")
    return 1 if failed else 0


def register(subparsers: Any) -> None:
    """Add ``check-hardware CONFIG`` to the ``flyanchor`` command line."""
    p = subparsers.add_parser("check-hardware", help="validate a hardware config, find the camera, reach each drone (moves nothing)")
    p.add_argument("config", help="hardware registry YAML (see config/hardware.example.yaml)")
    p.add_argument("--timeout", type=float, default=2.0, help="per-drone reply / state time-out [s]")
    p.add_argument("--skip-camera", action="store_true", help="do not look for the RealSense camera")
    p.set_defaults(func=cmd_check_hardware)
