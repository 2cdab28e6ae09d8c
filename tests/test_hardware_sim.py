"""Simulated device adapters over SimWorld, the protocol conformance checks, software winch limits,
the winch back-end factory and the SafetyGuard on the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.hardware import (
    ConformanceError,
    DroneLink,
    LimitedWinch,
    RgbdSource,
    SafetyGuard,
    TakeoffRefused,
    WinchDrive,
    WinchFault,
    WinchLimits,
    WinchState,
    check_conformance,
    check_drone_link,
    check_rgbd_source,
    check_winch_drive,
)
from flyanchor.hardware.config import HardwareConfig
from flyanchor.hardware.winch import make_winch_drive, make_winch_drives, register_winch_backend
from flyanchor.sim.devices import SimDroneLink, SimRgbdSource, SimWinchDrive, make_sim_winch_drives
from flyanchor.sim.world import SimWorld, SimWorldConfig


@pytest.fixture(scope="module")
def world() -> SimWorld:
    w = SimWorld("cliff", seed=5, config=SimWorldConfig(wire_every=2), width=212, height=120)
    yield w
    w.close()


class FakeWinch:
    """A winch whose reading is scripted (for the limit logic only)."""

    def __init__(self, paid_out_m: float = 1.0, tension_n: float = 10.0) -> None:
        self.paid_out_m, self.tension_n = paid_out_m, tension_n
        self.commands: list[tuple[float, float]] = []
        self.holds = 0

    def command_length(self, target_m: float, speed_mps: float) -> None:
        self.commands.append((target_m, speed_mps))

    def hold(self) -> None:
        self.holds += 1

    def read(self) -> WinchState:
        return WinchState(self.paid_out_m, self.tension_n)


def test_sim_adapters_conform(world: SimWorld) -> None:
    cam, link, winch = SimRgbdSource(world), SimDroneLink(world, 0, name="a0"), LimitedWinch(SimWinchDrive(world, 0))
    assert isinstance(cam, RgbdSource) and isinstance(link, DroneLink) and isinstance(winch, WinchDrive)
    frames = check_rgbd_source(cam, frames=2, step=world.step, max_reads=500, timeout_s=120.0)  # a bound, not a speed check
    assert frames[1].timestamp_s > frames[0].timestamp_s and frames[0].depth_m.shape == (120, 212)
    check_conformance(link)
    check_conformance(winch)
    assert cam.depth_scale_m is None and cam.intrinsics.width == 212


def test_conformance_checks_can_fail() -> None:
    class NoRead:
        def command_length(self, t, v): ...
        def hold(self): ...

    with pytest.raises(ConformanceError, match="missing members"):
        check_winch_drive(NoRead())

    class NegativeTension(FakeWinch):
        def read(self) -> WinchState:
            return WinchState(1.0, -5.0)

    with pytest.raises(ConformanceError, match="tension_n"):
        check_winch_drive(NegativeTension())

    class SloppyRc:
        name = "sloppy"
        is_flying = False

        def connect(self): ...
        def battery_pct(self): return 150.0
        def takeoff(self): ...
        def land(self): ...
        def emergency(self): ...
        def send_rc(self, a, b, c, d): ...  # accepts anything
        def odometry(self): return (np.zeros(3), np.zeros(3), 0.0)
        def close(self): ...

    with pytest.raises(ConformanceError) as err:
        check_drone_link(SloppyRc())
    assert "battery_pct" in str(err.value) and "send_rc(101, 0, 0, 0) must raise" in str(err.value)
    with pytest.raises(ConformanceError, match="implements none"):
        check_conformance(object())


def test_sim_drone_link_flies_and_refuses_low_battery(world: SimWorld) -> None:
    link = SimDroneLink(world, 0, min_battery_pct=20.0)
    world.set_helipads(True)
    world.winch_command(0, 2.0, 0.242)
    world.advance(0.5)
    world.drones[0]._battery_pct = 15.0  # noqa: SLF001 - scripted low battery
    with pytest.raises(TakeoffRefused, match="15 % is below the configured minimum 20"):
        link.takeoff()
    assert world.drones[0].mode == "landed"
    world.drones[0]._battery_pct = 90.0  # noqa: SLF001
    link.takeoff()
    assert link.is_flying
    link.send_rc(0, 0, 30, 0)
    world.advance(2.5)
    p, v, yaw, _ = link.odometry()
    assert p[2] > 0.2 and np.isfinite(yaw)
    with pytest.raises(ValueError, match="c \\(up\\)"):
        link.send_rc(0, 0, 120, 0)
    link.close()  # lands
    assert world.drones[0].mode in ("landing", "landed")


def test_limited_winch_enforces_limits_and_holds_on_overload() -> None:
    inner = FakeWinch(paid_out_m=2.0, tension_n=50.0)
    w = LimitedWinch(inner, WinchLimits(), "exit_top_0")
    w.command_length(3.0, 0.2)
    for target, speed, what in [(5.31, 0.1, "target_m = 5.31"), (-0.1, 0.1, "target_m = -0.1"),
                                (1.0, 0.25, "speed_mps = 0.25"), (1.0, 0.0, "speed_mps = 0.0"),
                                (float("nan"), 0.1, "target_m = nan")]:
        with pytest.raises(ValueError, match=what):
            w.command_length(target, speed)
    assert inner.commands == [(3.0, 0.2)]  # nothing beyond the limits reached the motor
    with pytest.raises(ValueError, match="less than or equal to 180"):
        WinchLimits(max_tension_n=200.0)  # software limits cannot exceed CubiX's hardware limits
    inner.tension_n = 181.0
    assert w.read().tension_n == 181.0
    assert inner.holds == 1 and w.fault is not None and "181.0 N exceeds the limit 180 N" in w.fault
    with pytest.raises(WinchFault, match="refusing to wind"):
        w.command_length(1.5, 0.1)
    w.command_length(2.5, 0.1)  # paying out relieves the tension: allowed
    inner.tension_n = 20.0
    w.clear_fault()
    w.command_length(1.5, 0.1)
    assert inner.commands[-1] == (1.5, 0.1) and len(w.faults) == 1


def test_limited_winch_on_the_simulator(world: SimWorld) -> None:
    w = LimitedWinch(SimWinchDrive(world, 0), WinchLimits(max_speed_mps=0.1))
    L0 = w.read().paid_out_m
    w.command_length(L0 + 0.5, 0.1)
    world.advance(1.0)
    L1 = w.read().paid_out_m
    assert 0.08 <= L1 - L0 <= 0.11  # at the commanded 0.1 m/s
    w.hold()
    world.advance(0.2)
    assert abs(w.read().paid_out_m - L1) < 1e-9


def _hw_config(backend: str, exits: int = 1) -> HardwareConfig:
    return HardwareConfig.model_validate({
        "drones": [{"name": "a0", "address": "192.168.50.11", "helipad": 0}],
        "helipads": [{"xyz": [0, 0.3, 0.1], "rpy_deg": [0, 0, 0]}],
        "winches": {"backend": backend, "exits": [{"name": f"e{i}", "xyz": [0, 0, 0.15]} for i in range(exits)]},
        "limits": {"geofence_world": {"min_xyz": [-3, -3, 0], "max_xyz": [3, 3, 2]}},
    })


def test_winch_factory(world: SimWorld) -> None:
    with pytest.raises(ValueError, match="'cubix' is configured but no such winch back-end is installed.*README"):
        make_winch_drives(_hw_config("cubix"))
    with pytest.raises(ValueError, match="needs a SimWorld.*make_sim_winch_drives"):
        make_winch_drives(_hw_config("sim"))
    with pytest.raises(ValueError, match="must be 'sim'"):
        make_sim_winch_drives(_hw_config("none"), world)
    drives = make_sim_winch_drives(_hw_config("sim"), world)
    assert len(drives) == 1 and isinstance(drives[0], LimitedWinch)
    assert make_winch_drives(_hw_config("none")) == []
    register_winch_backend("testbench", lambda settings, i: FakeWinch())
    w = make_winch_drive(_hw_config("testbench", 2), 1)
    assert isinstance(w.inner, FakeWinch) and w.name == "e1"
    with pytest.raises(ValueError, match="other than 'sim'"):
        register_winch_backend("sim", lambda s, i: FakeWinch())


def test_safety_guard_lands_and_holds_on_exception() -> None:
    world = SimWorld("cliff", seed=6, config=SimWorldConfig(wire_every=2), width=64, height=48)
    link = SimDroneLink(world, 0)
    winch = SimWinchDrive(world, 0)
    world.set_helipads(True)
    world.winch_command(0, 2.0, 0.242)
    world.advance(0.3)
    link.takeoff()
    world.advance(0.5)
    assert link.is_flying
    L = winch.read().paid_out_m
    with pytest.raises(RuntimeError, match="planner crashed"):
        with SafetyGuard([link], [winch]) as guard:
            world.winch_command(0, min(L + 1.0, 5.0), 0.242)
            world.advance(0.2)
            raise RuntimeError("planner crashed")
    assert world.drones[0].mode in ("landing", "landed")
    assert guard.actions == ["winch 0: hold", "sim0: landed"] and guard.errors == []
    assert "planner crashed" in guard.exit_reason
    held = winch.read().paid_out_m
    world.advance(0.5)
    assert abs(winch.read().paid_out_m - held) < 1e-9  # the winch holds
    world.close()
