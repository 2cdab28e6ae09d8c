"""Tests of the winch model (flyanchor.sim.winch) alone and winding a simulated wire."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.sim.winch import Winch, WinchParams
from flyanchor.sim.wire import Wire, WireParams

DT = 0.002


def test_winding_speed_is_rate_limited() -> None:
    w = Winch(WinchParams(), paid_out_m=3.0)
    w.command_length(1.0)
    lengths = [w.update(DT, 0.0) for _ in range(1000)]
    rates = np.abs(np.diff(np.concatenate([[3.0], lengths]))) / DT
    assert rates.max() <= 0.242 + 1e-9
    assert lengths[-1] == pytest.approx(3.0 - 0.242 * 2.0, abs=1e-6)
    w.command_length(2.0, speed_mps=0.1)
    for _ in range(100):
        w.update(DT, 0.0)
    assert abs(w.rate_mps) == pytest.approx(0.1)


def test_length_stays_within_drum() -> None:
    w = Winch(WinchParams(), paid_out_m=5.2)
    w.pay_out()
    for _ in range(2000):
        w.update(DT, 0.0)
    assert w.paid_out_m == pytest.approx(5.3)
    with pytest.raises(ValueError, match="target_m"):
        w.command_length(6.0)
    with pytest.raises(ValueError, match="speed_mps"):
        w.command_length(1.0, speed_mps=0.5)
    with pytest.raises(ValueError, match="paid_out_m"):
        Winch(WinchParams(), paid_out_m=-1.0)
    with pytest.raises(Exception, match="extra"):
        WinchParams(torque=3)  # type: ignore[call-arg]


def test_stalls_at_tension_limit_and_does_not_pay_out_back() -> None:
    w = Winch(WinchParams(), paid_out_m=2.0)
    w.wind()
    L0 = w.update(DT, 10.0)
    assert not w.stalled
    for _ in range(100):
        L = w.update(DT, 200.0)
    assert w.stalled and L == pytest.approx(L0)
    s = Winch(WinchParams(slip=True), paid_out_m=2.0)
    s.wind()
    for _ in range(100):
        s.update(DT, 250.0)
    assert s.paid_out_m > 2.0  # slipping drum pays out


def test_winding_a_tied_wire_never_exceeds_the_limit() -> None:
    """Wind a wire whose anchor is fixed (a perfect tie): tension rises to, never above, 180 N."""
    winch = Winch(WinchParams(), paid_out_m=1.02)
    wire = Wire(26, WireParams(), [0, 0, 0.0], [1.0, 0, 0.0], paid_out_m=1.02)
    winch.wind()
    T_max, stalled_at = 0.0, None
    for k in range(1500):
        L = winch.update(DT, wire.tension_at_exit_n)
        wire.step(DT, [0, 0, 0.0], [1.0, 0, 0.0], paid_out_m=L)
        T_max = max(T_max, wire.tension_at_exit_n)
        if winch.stalled and stalled_at is None:
            stalled_at = k
    assert T_max <= 180.0 * 1.01  # at most one step of stiffness × speed × dt above the limit
    assert T_max > 170.0
    assert stalled_at is not None
    assert wire.max_segment_stretch() <= 0.0101  # elastic tolerance: 1 % at 180 N
