"""The lock check's numeric core (:mod:`flyanchor.wire_drive.lock_check`) against analytic geometry:
a bar along world y at (1, *, 2) m, a drone caught on it and one hanging 0.16 m below it."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.wire_drive.lock_check import hang_to_axis_m, hanging_fix_to_axis_m

P_AXIS = np.array([1.0, 0.0, 2.0])
U_AXIS = np.array([0.0, 2.0, 0.0])  # not unit: the direction is what counts
P_TIE = np.array([1.0, 0.3, 2.0])


def test_the_fix_nearest_the_tie_point_gives_the_distance_to_the_axis() -> None:
    hanging = P_TIE + [0.0, 0.02, -0.16]  # 0.16 m below the bar, 2 cm along it from its tie point
    other = np.array([1.0, -1.2, 1.95])  # the neighbouring drone, on the same bar's far end
    d = hanging_fix_to_axis_m([other, hanging], P_TIE, P_AXIS, U_AXIS, gate_m=0.5)
    assert d == pytest.approx(0.16, abs=1e-12)
    caught = P_TIE + [0.03, 0.0, 0.0]
    assert hanging_fix_to_axis_m(np.array([caught, other]), P_TIE, P_AXIS, U_AXIS, 0.5) == pytest.approx(0.03, abs=1e-12)


def test_no_fix_within_the_gate_is_none() -> None:
    assert hanging_fix_to_axis_m(np.zeros((0, 3)), P_TIE, P_AXIS, U_AXIS, 0.5) is None
    assert hanging_fix_to_axis_m([P_TIE + [0.0, 0.6, 0.0]], P_TIE, P_AXIS, U_AXIS, 0.5) is None


def test_the_median_over_the_window_ignores_the_swing_before_it() -> None:
    fixes = [(10.0, 0.40), (10.5, 0.35), (11.2, 0.05), (11.5, 0.04), (11.9, 0.30)]
    assert hang_to_axis_m(fixes, 12.0, 1.0) == pytest.approx(0.05)
    assert hang_to_axis_m(fixes, 14.0, 1.0) is None


def test_bad_input_names_the_argument() -> None:
    with pytest.raises(ValueError, match="gate_m"):
        hanging_fix_to_axis_m([P_TIE], P_TIE, P_AXIS, U_AXIS, 0.0)
    with pytest.raises(ValueError, match="u_world_axis"):
        hanging_fix_to_axis_m([P_TIE], P_TIE, P_AXIS, np.zeros(3), 0.5)
    with pytest.raises(ValueError, match="candidates_world"):
        hanging_fix_to_axis_m(np.zeros((2, 2)), P_TIE, P_AXIS, U_AXIS, 0.5)
    with pytest.raises(ValueError, match="window_s"):
        hang_to_axis_m([], 1.0, -1.0)
