"""Tests of the Targets Manager (flyanchor.targets)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from flyanchor.targets import (
    TargetObservation,
    TargetsConfig,
    TargetsManager,
    orientation_residual,
    resolve_twin,
)

HALF_TURN_Z = Rotation.from_rotvec([0.0, 0.0, math.pi])


def _noisy_obs(rng: np.random.Generator, p_world: np.ndarray, R_world: Rotation, sigma_p: float = 0.02,
               sigma_r: float = 0.05, label: str | None = "bar", twin: bool = False) -> TargetObservation:
    R = Rotation.from_rotvec(rng.normal(0.0, sigma_r, 3)) * R_world
    if twin:
        R = R * HALF_TURN_Z
    return TargetObservation(p_world + rng.normal(0.0, sigma_p, 3), R.as_quat(), label=label,
                             diameter_m=0.03 + rng.normal(0.0, 0.002), visible_length_m=float(rng.uniform(0.5, 1.0)))


def _angle_deg(q_a: np.ndarray, R_b: Rotation) -> float:
    return math.degrees((Rotation.from_quat(q_a) * R_b.inv()).magnitude())


TRUTH_P = np.array([1.2, -0.4, 1.5])
TRUTH_R = Rotation.from_euler("xyz", [80.0, 5.0, 30.0], degrees=True)


def test_repeated_noisy_observations_converge() -> None:
    rng = np.random.default_rng(1)
    mgr = TargetsManager()
    traces = []
    for _ in range(200):
        mgr.predict(0.1)
        tid = mgr.observe(_noisy_obs(rng, TRUTH_P, TRUTH_R))
        assert tid == 0
        traces.append(float(np.trace(mgr.get(0).P)))
    (t,) = mgr.targets
    assert np.linalg.norm(t.p_world - TRUTH_P) <= 0.01
    assert _angle_deg(t.q_world_xyzw, TRUTH_R) <= 1.0
    assert traces[-1] < 0.1 * traces[0]
    assert t.n_obs == 200 and t.converged
    assert t.diameter_m == pytest.approx(0.03, abs=1e-3)
    assert 0.9 < t.visible_length_m <= 1.0
    np.testing.assert_allclose(t.T_world_target[:3, 3], t.p_world)
    np.testing.assert_allclose(t.T_world_target[:3, :3], Rotation.from_quat(t.q_world_xyzw).as_matrix())


def test_not_converged_after_few_observations() -> None:
    mgr = TargetsManager(TargetsConfig(converged_min_observations=5))
    for _ in range(3):
        mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat())
    assert not mgr.targets[0].converged


def test_predict_grows_covariance_only() -> None:
    mgr = TargetsManager()
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat())
    before = mgr.targets[0]
    mgr.predict(10.0)
    after = mgr.targets[0]
    np.testing.assert_array_equal(after.p_world, before.p_world)
    np.testing.assert_array_equal(after.q_world_xyzw, before.q_world_xyzw)
    assert np.all(np.diag(after.P) > np.diag(before.P))
    cfg = mgr.config
    np.testing.assert_allclose(np.diag(after.P - before.P)[:3], cfg.process_sigma_position_m_per_sqrt_s**2 * 10.0)


def test_two_far_targets_register_two_entries() -> None:
    mgr = TargetsManager(TargetsConfig(c_target_m=0.3))
    a = mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="bar")
    b = mgr.observe_frame(TRUTH_P + [0.5, 0.0, 0.0], TRUTH_R.as_quat(), label="bar")
    assert a != b and len(mgr.targets) == 2


def test_observation_within_c_target_updates_nearest() -> None:
    mgr = TargetsManager(TargetsConfig(c_target_m=0.3))
    a = mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="bar")
    b = mgr.observe_frame(TRUTH_P + [0.5, 0.0, 0.0], TRUTH_R.as_quat(), label="bar")
    got = mgr.observe_frame(TRUTH_P + [0.1, 0.05, 0.0], TRUTH_R.as_quat(), label="bar")
    assert got == a and len(mgr) == 2
    assert mgr.get(a).n_obs == 2 and mgr.get(b).n_obs == 1
    # The state moved towards the observation, but not beyond it.
    dx = mgr.get(a).p_world[0] - TRUTH_P[0]
    assert 0.0 < dx < 0.1


def test_label_mismatch_registers_new_target() -> None:
    mgr = TargetsManager(TargetsConfig(label_association="strict"))
    a = mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="bar")
    b = mgr.observe_frame(TRUTH_P + 0.01, TRUTH_R.as_quat(), label="branch")
    assert a != b
    # An unlabelled observation may update either; a labelled one only its own label.
    assert mgr.observe_frame(TRUTH_P + 0.012, TRUTH_R.as_quat(), label="branch") == b
    assert mgr.get(b).label == "branch" and mgr.get(a).label == "bar"


def test_twin_observation_updates_same_target_without_rotating_it() -> None:
    rng = np.random.default_rng(7)
    mgr = TargetsManager()
    for k in range(100):
        tid = mgr.observe(_noisy_obs(rng, TRUTH_P, TRUTH_R, twin=(k % 2 == 1)))
        assert tid == 0
        assert _angle_deg(mgr.targets[0].q_world_xyzw, TRUTH_R) < 10.0
    assert len(mgr) == 1
    assert _angle_deg(mgr.targets[0].q_world_xyzw, TRUTH_R) <= 1.0


def test_twin_disabled_would_corrupt_orientation() -> None:
    """Sanity check that the twin test can fail: without twin handling the estimate is dragged away."""
    rng = np.random.default_rng(7)
    mgr = TargetsManager(TargetsConfig(twin_axis=None))
    for k in range(100):
        mgr.observe(_noisy_obs(rng, TRUTH_P, TRUTH_R, twin=(k % 2 == 1)))
    assert _angle_deg(mgr.targets[0].q_world_xyzw, TRUTH_R) > 10.0


def test_resolve_twin_picks_the_closer_frame() -> None:
    R_est = TRUTH_R
    R_obs = Rotation.from_rotvec([0.01, -0.02, 0.03]) * TRUTH_R
    assert (resolve_twin(R_obs * HALF_TURN_Z, R_est) * R_obs.inv()).magnitude() < 1e-9
    assert (resolve_twin(R_obs, R_est) * R_obs.inv()).magnitude() < 1e-9


@pytest.mark.parametrize("seed", range(5))
def test_orientation_residual_matches_rotvec_for_small_angles(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R_x = Rotation.from_quat(rng.normal(size=4))
    R_z = Rotation.from_rotvec(rng.normal(0.0, 0.01, 3)) * R_x
    n_e = orientation_residual(R_z, R_x)
    expected = (R_z * R_x.inv()).as_rotvec()
    np.testing.assert_allclose(n_e, expected, atol=1e-6)
    # Sign-flipped quaternions describe the same rotation; the residual takes the short way round.
    n_e_flip = orientation_residual(Rotation.from_quat(-R_z.as_quat()), Rotation.from_quat(-R_x.as_quat()))
    np.testing.assert_allclose(n_e_flip, expected, atol=1e-6)


def test_orientation_residual_is_two_im_for_large_angles() -> None:
    R_x = Rotation.identity()
    R_z = Rotation.from_rotvec([0.0, 0.0, 2.0])
    np.testing.assert_allclose(orientation_residual(R_z, R_x), [0.0, 0.0, 2.0 * math.sin(1.0)], atol=1e-12)


def test_snapshots_are_read_only() -> None:
    mgr = TargetsManager()
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat())
    t = mgr.targets[0]
    with pytest.raises(ValueError):
        t.p_world[0] = 5.0
    with pytest.raises(AttributeError):
        t.n_obs = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"p_world": [0.0, 1.0], "q_world_xyzw": [0, 0, 0, 1]}, "p_world"),
        ({"p_world": [0.0, np.nan, 1.0], "q_world_xyzw": [0, 0, 0, 1]}, "nan"),
        ({"p_world": [0.0, 0.0, 1.0], "q_world_xyzw": [0, 0, 0, 2.0]}, "q_world_xyzw"),
        ({"p_world": [0.0, 0.0, 1.0], "q_world_xyzw": [0, 0, 0, 1], "diameter_m": -0.1}, "-0.1"),
    ],
)
def test_invalid_observation_raises(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        TargetObservation(**kwargs)


def test_invalid_predict_dt_and_unknown_id_raise() -> None:
    mgr = TargetsManager()
    with pytest.raises(ValueError, match="-1.0"):
        mgr.predict(-1.0)
    with pytest.raises(ValueError, match="nan"):
        mgr.predict(float("nan"))
    with pytest.raises(ValueError, match="42"):
        mgr.get(42)


def test_config_is_strict_and_frozen() -> None:
    with pytest.raises(ValidationError):
        TargetsConfig(c_target=0.3)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        TargetsConfig(c_target_m=-1.0)
    cfg = TargetsConfig()
    with pytest.raises(ValidationError):
        cfg.c_target_m = 1.0  # type: ignore[misc]


def test_axis_association_merges_a_fragment_of_a_long_bar_and_point_mode_does_not() -> None:
    from flyanchor.targets.manager import TargetObservation as Obs, TargetsConfig, TargetsManager

    q = Rotation.identity().as_quat()  # target y along world y
    whole = Obs(np.array([2.0, 0.0, 1.5]), q, label="bar", visible_length_m=1.0)
    fragment = Obs(np.array([2.0, 0.38, 1.5]), q, label="bar", visible_length_m=0.2)  # 0.38 m along the bar
    beside = Obs(np.array([2.0, 0.0, 1.85]), q, label="bar", visible_length_m=1.0)  # 0.35 m above: another bar
    axis = TargetsManager(TargetsConfig(association="axis"))
    assert axis.observe(whole) == axis.observe(fragment) and len(axis) == 1
    assert axis.observe(beside) != 0 and len(axis) == 2
    point = TargetsManager(TargetsConfig(association="point"))
    point.observe(whole)
    point.observe(fragment)
    assert len(point) == 2


def _limb_rotation(direction: np.ndarray) -> Rotation:
    """Target frame with y along ``direction`` (3,) [world] and z in the vertical plane containing it."""
    y = direction / np.linalg.norm(direction)
    z = np.array([0.0, 0.0, 1.0]) - y[2] * y
    z /= np.linalg.norm(z)
    return Rotation.from_matrix(np.column_stack([np.cross(y, z), y, z]))


def test_axis_gate_keeps_two_limbs_meeting_at_a_trunk_apart() -> None:
    """The tree scene's target limb and the limb below it (36° apart, visible parts within 0.3 m of each
    other's axis near the trunk), observed alternately as in one scan frame after another."""
    rng = np.random.default_rng(3)
    d_target, d_lower = np.array([-0.829, 0.543, 0.133]), np.array([-0.834, 0.090, 0.544])
    p_target, p_lower = np.array([1.88, 0.77, 1.93]), np.array([2.16, 0.37, 1.73])
    R_target, R_lower = _limb_rotation(d_target), _limb_rotation(d_lower)
    angle = math.degrees(math.acos(float(d_target @ d_lower) / np.linalg.norm(d_target) / np.linalg.norm(d_lower)))
    assert 30.0 < angle < 40.0

    def scan(mgr: TargetsManager) -> None:
        for _ in range(10):
            for p, R in ((p_target, R_target), (p_lower, R_lower)):
                mgr.observe(_noisy_obs(rng, p, R, sigma_p=0.01, sigma_r=0.02, label="branch"))
            mgr.predict(0.1)

    merged = TargetsManager(TargetsConfig(c_axis_deg=None, c_target_m=0.5))
    scan(merged)
    assert len(merged) == 1  # without the gate: one filter between both limbs
    (t,) = merged.targets
    assert min(np.linalg.norm(t.p_world - p_target), np.linalg.norm(t.p_world - p_lower)) > 0.1
    gated = TargetsManager(TargetsConfig(c_target_m=0.5))  # c_axis_deg = 20 by default
    scan(gated)
    assert len(gated) == 2
    for t, p, R in zip(gated.targets, (p_target, p_lower), (R_target, R_lower)):
        assert t.converged and t.n_obs == 10
        assert np.linalg.norm(t.p_world - p) < 0.015
        y_est = Rotation.from_quat(t.q_world_xyzw).apply([0.0, 1.0, 0.0])
        assert math.degrees(math.acos(min(1.0, abs(float(y_est @ R.apply([0.0, 1.0, 0.0])))))) < 2.0


@pytest.mark.parametrize(("tilt_deg", "same"), [(0.0, True), (15.0, True), (25.0, False), (165.0, True)])
def test_axis_gate_threshold_and_twin(tilt_deg: float, same: bool) -> None:
    """Axes are lines: 165° (a twin-like flip plus 15°) is within the 20° gate, 25° is not."""
    mgr = TargetsManager()
    R0 = Rotation.identity()
    mgr.observe(TargetObservation(np.array([2.0, 0.0, 1.5]), R0.as_quat(), label="bar", visible_length_m=1.0))
    R = Rotation.from_rotvec([0.0, 0.0, math.radians(tilt_deg)])  # turns y about the vertical
    tid = mgr.observe(TargetObservation(np.array([2.0, 0.05, 1.5]), R.as_quat(), label="bar", visible_length_m=1.0))
    assert (tid == 0) is same
    assert len(mgr) == (1 if same else 2)


def test_axis_gate_validation() -> None:
    with pytest.raises(ValidationError):
        TargetsConfig(c_axis_deg=0.0)
    with pytest.raises(ValidationError):
        TargetsConfig(c_axis_deg=120.0)
    assert TargetsConfig(c_axis_deg=None).c_axis_deg is None


def test_label_vote_keeps_one_target_per_bar_and_takes_the_majority_label() -> None:
    """A weak detector calling the same bar 'branch' in 3 of 10 frames: one target labelled 'bar' (strict
    labels would register a duplicate converged 'branch' target on the same bar)."""
    rng = np.random.default_rng(5)
    labels = ["bar", "branch", "bar", "bar", "branch", "bar", "bar", "branch", "bar", "bar"]

    def scan(mgr: TargetsManager) -> None:
        for lab in labels * 2:
            mgr.observe(_noisy_obs(rng, TRUTH_P, TRUTH_R, sigma_p=0.01, sigma_r=0.02, label=lab))
            mgr.predict(0.1)

    vote = TargetsManager()
    scan(vote)
    (t,) = vote.targets
    assert t.label == "bar" and t.n_obs == 20 and t.converged
    assert np.linalg.norm(t.p_world - TRUTH_P) < 0.01
    strict = TargetsManager(TargetsConfig(label_association="strict"))
    scan(strict)
    assert sorted(x.label for x in strict.targets) == ["bar", "branch"]
    assert all(x.converged for x in strict.targets)  # the duplicate the vote avoids


def test_label_vote_tie_keeps_the_first_label_and_unlabelled_observations_do_not_vote() -> None:
    mgr = TargetsManager()
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label=None)
    assert mgr.get(0).label is None
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="branch")
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="bar")
    assert mgr.get(0).label == "branch" and len(mgr) == 1
    mgr.observe_frame(TRUTH_P, TRUTH_R.as_quat(), label="bar")
    assert mgr.get(0).label == "bar"
