"""The drive phase notices a tie that slips (flyanchor.mission.runner.MissionRunner.drive).

A minimal rig (no simulator): winches whose tension follows a scripted profile while winding. The
stack only sees winch readings, so a wire that goes slack while it is being wound means its anchor
has come off the target: the drive must fail with that anchor and reason, and leave every winch
holding.
"""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.config import load_stack_config
from flyanchor.hardware.protocols import WinchState
from flyanchor.mission.runner import MissionConfig, MissionRunner, PhaseFailure


class ScriptedWinch:
    def __init__(self, tension_of_wound_m) -> None:
        self.paid_out_m, self.target_m, self.speed_mps, self.held = 3.0, 3.0, 0.0, False
        self.start_m = 3.0
        self.tension_of_wound_m = tension_of_wound_m

    def command_length(self, target_m: float, speed_mps: float) -> None:
        self.target_m, self.speed_mps, self.held = target_m, speed_mps, False

    def hold(self) -> None:
        self.target_m, self.held = self.paid_out_m, True

    def step(self, dt: float) -> None:
        d = self.target_m - self.paid_out_m
        self.paid_out_m += float(np.clip(d, -self.speed_mps * dt, self.speed_mps * dt))

    def read(self) -> WinchState:
        return WinchState(self.paid_out_m, float(self.tension_of_wound_m(self.start_m - self.paid_out_m)))


class FakeRig:
    def __init__(self, winches: list[ScriptedWinch]) -> None:
        self.winches, self.drones, self.t = winches, [object()] * len(winches), 0.0

    @property
    def time_s(self) -> float:
        return self.t

    def wait(self, dt: float) -> None:
        self.t += dt
        for w in self.winches:
            w.step(dt)

    def T_world_cubix(self) -> np.ndarray:
        return np.eye(4)

    def T_cubix_init(self, i: int) -> np.ndarray:
        T = np.eye(4)
        T[0, 3] = 0.3 * i
        return T


def _runner(profiles) -> tuple[MissionRunner, FakeRig]:
    rig = FakeRig([ScriptedWinch(p) for p in profiles])
    r = MissionRunner(rig, detector=None, stack=load_stack_config(None), config=MissionConfig(drive_wind_m=0.5))
    for a in r.anchors:
        a.state = "locked"
    return r, rig


def test_drive_winds_every_locked_wire_and_holds() -> None:
    r, rig = _runner([lambda wound: 20.0 + 40.0 * wound] * 2)  # CubiX hangs on both: tension grows
    r.drive()
    for w in rig.winches:
        assert w.held and abs((w.start_m - w.paid_out_m) - 0.5) < 1e-6


def test_a_wire_that_goes_slack_while_winding_fails_the_drive_naming_it() -> None:
    slipping = lambda wound: 40.0 if wound < 0.2 else 0.3  # the tie lets go after 0.2 m
    r, rig = _runner([lambda wound: 30.0, slipping])
    with pytest.raises(PhaseFailure) as exc:
        r.drive()
    assert exc.value.phase == "drive" and exc.value.anchor == 1 and "slipped" in exc.value.reason
    assert all(w.held for w in rig.winches)
    assert rig.winches[1].start_m - rig.winches[1].paid_out_m < 0.35  # stopped soon after the slip
