"""Wire-drive statics: geometry, structure matrix, tension distribution and its failure reports."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform, yaw_matrix
from flyanchor.wire_drive import (
    DEFAULT_EXITS_BODY,
    G_MPS2,
    WireDriveConfig,
    gravity_wrench,
    solve_tensions,
    structure_matrix,
    tension_distribution,
    winding_time_s,
    wire_geometry,
    wire_lengths_for_pose,
)

TOP = ["top_front_left", "top_front_right", "top_back_left", "top_back_right"]


def _eight_wire_ties(rng: np.random.Generator, T: np.ndarray) -> dict[str, np.ndarray]:
    """A fully constrained layout: top exits to frame points high up, bottom exits to ground
    anchors, each set turned ±50° about z (crossed wires give yaw authority), plus seeded noise."""
    del T  # the frame is fixed in the world; the body pose only perturbs the geometry
    ties = {}
    for name, e in DEFAULT_EXITS_BODY.items():
        top = e[2] > 0
        xy = yaw_matrix(math.radians(50.0 if top else -50.0)) @ np.array([7.5 * e[0], 7.5 * e[1], 0.0])
        ties[name] = xy + np.array([0.0, 0.0, 3.0 if top else 0.3]) + rng.normal(0.0, 0.1, 3)
    return ties


def test_default_exits_are_cube_corners() -> None:
    pts = np.array(list(DEFAULT_EXITS_BODY.values()))
    assert pts.shape == (8, 3)
    np.testing.assert_allclose(np.abs(pts), 0.2)
    assert len({tuple(p) for p in pts}) == 8
    assert DEFAULT_EXITS_BODY["top_front_left"] == (0.2, 0.2, 0.2)


def test_structure_matrix_column_ground_truth() -> None:
    A = structure_matrix(np.eye(4), [[0.2, 0.2, 0.2]], [[0.2, 0.2, 2.2]])
    np.testing.assert_allclose(A[:, 0], [0, 0, 1, 0.2, -0.2, 0], atol=1e-15)
    # Same wire with the COM shifted to the exit's x: the roll arm changes only.
    A2 = structure_matrix(np.eye(4), [[0.2, 0.2, 0.2]], [[0.2, 0.2, 2.2]], p_body_com=[0.2, 0.0, 0.0])
    np.testing.assert_allclose(A2[3:, 0], [0.2, 0.0, 0.0], atol=1e-15)


def test_tensions_balance_wrench_within_bounds() -> None:
    rng = np.random.default_rng(11)
    cfg = WireDriveConfig(mass_kg=12.0)
    for _ in range(5):
        T = make_transform(Rotation.from_rotvec(rng.normal(0.0, 0.1, 3)), rng.normal([0, 0, 1.0], 0.1))
        ties = _eight_wire_ties(rng, T)
        names = list(ties)
        A = structure_matrix(T, cfg.exit_points_body(names), np.array([ties[n] for n in names]))
        w_ext = gravity_wrench(cfg.mass_kg) + np.concatenate([rng.normal(0, 5, 3), rng.normal(0, 0.5, 3)])
        res = solve_tensions(A, -w_ext, cfg.t_min_n, cfg.t_max_n, wire_names=names)
        assert res.feasible, res.reason
        assert res.violated_bound == "none"
        np.testing.assert_allclose(A @ res.tensions_n, -w_ext, atol=1e-6)
        assert np.all(res.tensions_n >= cfg.t_min_n - 1e-9) and np.all(res.tensions_n <= cfg.t_max_n + 1e-9)
        assert np.linalg.norm(res.residual_wrench) < 1e-6


def test_feasibility_agrees_with_linprog() -> None:
    """Ground truth for the feasible/infeasible verdict: an LP feasibility check of A t = b, bounds."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(23)
    n_feasible = 0
    for _ in range(40):
        m = int(rng.integers(3, 9))
        u = rng.normal(size=(m, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        r = rng.uniform(-0.2, 0.2, (m, 3))
        A = np.vstack([u.T, np.cross(r, u).T])
        b = np.concatenate([rng.normal(0, 60, 3), rng.normal(0, 3, 3)])
        lp = linprog(np.zeros(m), A_eq=A, b_eq=b, bounds=[(5.0, 180.0)] * m, method="highs")
        res = solve_tensions(A, b, 5.0, 180.0)
        assert res.feasible == (lp.status == 0)
        if res.feasible:
            n_feasible += 1
            np.testing.assert_allclose(A @ res.tensions_n, b, atol=1e-6)
            assert np.all(res.tensions_n >= 5.0 - 1e-9) and np.all(res.tensions_n <= 180.0 + 1e-9)
            # Least-norm: no worse than the LP's feasible point.
            assert np.sum(res.tensions_n**2) <= np.sum(lp.x**2) + 1e-6
    assert 0 < n_feasible < 40  # both verdicts exercised


def test_commanded_wrench_via_tension_distribution() -> None:
    rng = np.random.default_rng(5)
    cfg = WireDriveConfig()
    T = make_transform(np.eye(3), [0.0, 0.0, 1.0])
    ties = _eight_wire_ties(rng, T)
    f_cmd, tau_cmd = np.array([3.0, -2.0, 5.0]), np.array([0.2, 0.0, -0.3])
    res = tension_distribution(cfg, T, ties, f_world_cmd=f_cmd, tau_world_cmd=tau_cmd)
    assert res.feasible and res.wire_names == tuple(ties)
    A = structure_matrix(T, cfg.exit_points_body(list(ties)), np.array(list(ties.values())))
    net = A @ res.tensions_n + gravity_wrench(cfg.mass_kg)
    np.testing.assert_allclose(net, np.concatenate([f_cmd, tau_cmd]), atol=1e-6)


def test_single_vertical_wire_above_com_holds_weight() -> None:
    cfg = WireDriveConfig(mass_kg=10.0, t_min_n=0.0, exits_body={"top": (0.0, 0.0, 0.2)})
    T = make_transform(np.eye(3), [0.5, -0.3, 1.0])
    res = tension_distribution(cfg, T, {"top": [0.5, -0.3, 3.0]})
    assert res.feasible
    assert res.tensions_n[0] == pytest.approx(10.0 * G_MPS2, abs=1e-6)


def test_single_corner_wire_needs_com_below_tie() -> None:
    cfg = WireDriveConfig(mass_kg=8.0)
    name = "top_front_left"
    # Tie straight above the COM but not in line with the corner exit: the body would swing.
    res = tension_distribution(cfg, np.eye(4), {name: [0.0, 0.0, 3.0]})
    assert not res.feasible and res.violated_bound == "span"
    assert np.linalg.norm(res.residual_wrench) > 0.1
    assert np.all(res.tensions_n >= cfg.t_min_n) and np.all(res.tensions_n <= cfg.t_max_n)
    # force_only still cannot balance: the wire is not vertical, so a horizontal force remains.
    res_f = tension_distribution(cfg, np.eye(4), {name: [0.0, 0.0, 3.0]}, mode="force_only")
    assert not res_f.feasible and abs(res_f.residual_wrench[0]) > 0.1
    # Hang the body from that corner (corner straight above the COM): now it balances exactly.
    R = Rotation.align_vectors([[0.0, 0.0, 1.0]], [np.array([1.0, 1.0, 1.0]) / math.sqrt(3)])[0]
    T = make_transform(R, [0.0, 0.0, 1.0])
    res_h = tension_distribution(cfg, T, {name: [0.0, 0.0, 3.0]})
    assert res_h.feasible, res_h.reason
    assert res_h.tensions_n[0] == pytest.approx(8.0 * G_MPS2, abs=1e-6)


def test_force_only_mode_reports_torque_residual() -> None:
    cfg = WireDriveConfig(mass_kg=5.0, t_min_n=0.0)
    # Vertical wire from a corner, tie straight above the corner: force balances, torque does not.
    ties = {"top_front_left": [0.2, 0.2, 3.0]}
    full = tension_distribution(cfg, np.eye(4), ties)
    assert not full.feasible and full.violated_bound == "span"
    forces = tension_distribution(cfg, np.eye(4), ties, mode="force_only")
    assert forces.feasible and forces.mode == "force_only"
    assert forces.tensions_n[0] == pytest.approx(5.0 * G_MPS2, abs=1e-6)
    np.testing.assert_allclose(forces.residual_wrench[:3], 0.0, atol=1e-6)
    # Unbalanced torque of a weight hanging 0.2 m off-line in x and y: b - A t = -(r × f).
    t = forces.tensions_n[0]
    np.testing.assert_allclose(forces.residual_wrench[3:], [-0.2 * t, 0.2 * t, 0.0], atol=1e-6)


def test_overweight_is_reported_not_clipped() -> None:
    cfg = WireDriveConfig(mass_kg=25.0, exits_body={"top": (0.0, 0.0, 0.2)})
    res = tension_distribution(cfg, np.eye(4), {"top": [0.0, 0.0, 2.0]})
    assert not res.feasible
    assert res.violated_bound == "t_max"
    assert "t_max" in res.reason and "180" in res.reason
    assert res.tensions_n[0] == pytest.approx(180.0)
    assert res.residual_wrench[2] == pytest.approx(25.0 * G_MPS2 - 180.0, abs=1e-6)


def test_push_needed_is_reported_as_t_min() -> None:
    cfg = WireDriveConfig(mass_kg=1.0, exits_body={"top": (0.0, 0.0, 0.2)})
    # Commanded net force straight down, harder than gravity: the wire would have to push.
    res = tension_distribution(cfg, np.eye(4), {"top": [0.0, 0.0, 2.0]}, f_world_cmd=[0.0, 0.0, -30.0])
    assert not res.feasible and res.violated_bound == "t_min"


def test_four_frames_balance_gravity_and_lateral_force() -> None:
    cfg = WireDriveConfig(mass_kg=10.0)
    ties = {n: 7.5 * np.asarray(DEFAULT_EXITS_BODY[n]) for n in TOP}  # (±1.5, ±1.5, 1.5): around and above
    hover = tension_distribution(cfg, np.eye(4), ties)
    assert hover.feasible
    # Symmetric: each wire carries m·g / (4 · u_z) with u_z = 1/√3.
    np.testing.assert_allclose(hover.tensions_n, 10.0 * G_MPS2 * math.sqrt(3) / 4, atol=1e-6)

    f_cmd = np.array([8.0, 0.0, 0.0])
    push = tension_distribution(cfg, np.eye(4), ties, f_world_cmd=f_cmd)
    assert push.feasible, push.reason
    A = structure_matrix(np.eye(4), cfg.exit_points_body(TOP), np.array([ties[n] for n in TOP]))
    np.testing.assert_allclose(A @ push.tensions_n + gravity_wrench(10.0), np.r_[f_cmd, 0, 0, 0], atol=1e-6)
    t = dict(zip(push.wire_names, push.tensions_n))
    assert t["top_front_left"] > t["top_back_left"] and t["top_front_right"] > t["top_back_right"]


def test_lengths_match_analytic_distances() -> None:
    rng = np.random.default_rng(2)
    cfg = WireDriveConfig()
    R = Rotation.from_euler("xyz", [5, -8, 40], degrees=True)
    T = make_transform(R, [0.3, -0.2, 0.8])
    ties = {n: rng.uniform([-2, -2, 1], [2, 2, 3]) for n in DEFAULT_EXITS_BODY}
    wl = wire_lengths_for_pose(cfg, T, ties)
    for n, L in wl.as_dict().items():
        p_exit = R.apply(DEFAULT_EXITS_BODY[n]) + [0.3, -0.2, 0.8]
        assert L == pytest.approx(np.linalg.norm(ties[n] - p_exit), abs=1e-12)
    np.testing.assert_allclose(np.linalg.norm(wl.u_world, axis=1), 1.0)
    assert wl.ok
    far = wire_lengths_for_pose(cfg, T, {"top_front_left": [6.0, 0.0, 1.0]})
    assert not far.ok and not far.within_max[0] and far.lengths_m[0] > 5.3
    lengths, u, exits_w = wire_geometry(T, [[0.0, 0.0, 0.0]], [[0.3, -0.2, 1.8]])
    assert lengths[0] == pytest.approx(1.0) and np.allclose(u[0], [0, 0, 1]) and np.allclose(exits_w[0], [0.3, -0.2, 0.8])
    assert winding_time_s(cfg, [1.0, 2.0], [1.242, 1.5]) == pytest.approx(0.5 / 0.242)


def test_invalid_arguments_raise_with_value() -> None:
    with pytest.raises(ValidationError, match="200"):
        WireDriveConfig(t_min_n=200.0)
    with pytest.raises(ValidationError, match="nan"):
        WireDriveConfig(exits_body={"a": (0.0, float("nan"), 0.0)})
    with pytest.raises(ValidationError):
        WireDriveConfig(mass=3.0)
    cfg = WireDriveConfig()
    with pytest.raises(ValueError, match="no_such_wire"):
        tension_distribution(cfg, np.eye(4), {"no_such_wire": [0, 0, 2]})
    with pytest.raises(ValueError, match="T_world_body"):
        wire_lengths_for_pose(cfg, 2.0 * np.eye(4), {"top_front_left": [0, 0, 2]})
    with pytest.raises(ValueError, match=r"\(5, 2\)"):
        solve_tensions(np.zeros((5, 2)), np.zeros(6), 0.0, 180.0)
    with pytest.raises(ValueError, match="-3"):
        solve_tensions(np.ones((6, 1)), np.zeros(6), -3.0, 180.0)
    with pytest.raises(ValueError, match="coincides"):
        wire_geometry(np.eye(4), [[0.2, 0.2, 0.2]], [[0.2, 0.2, 0.2]])
    with pytest.raises(ValueError, match="-2.0"):
        gravity_wrench(-2.0)
