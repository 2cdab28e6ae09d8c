"""Target frame from ray-cast bars (analytic ground truth) and the rejection paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flyanchor.frames import look_at_camera
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import RecognitionConfig, recognise_targets
from flyanchor.recognition.target_frame import Rejected, TargetObservation, estimate_target_frame
from flyanchor.sensors import CameraIntrinsics
from flyanchor.synthetic.raycast import Cylinder, Plane, instance_bbox, render_depth

K = CameraIntrinsics.from_fov()
P_CAMERA = np.array([0.0, 0.0, 1.0])


def _scene(distance: float, seed: int, *, wall: bool) -> tuple[TargetObservation | Rejected, dict]:
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.010, 0.040)
    yaw = rng.uniform(-0.6, 0.6)
    tilt = rng.uniform(-0.09, 0.09)  # up to ~5 deg
    axis = np.array([-math.sin(yaw) * math.cos(tilt), math.cos(yaw) * math.cos(tilt), math.sin(tilt)])
    centre = P_CAMERA + np.array([distance, rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
    T_world_camera = look_at_camera(P_CAMERA, P_CAMERA + np.array([1.0, 0.0, 0.0]))
    prims = [Cylinder(tuple(centre - 0.5 * axis), tuple(centre + 0.5 * axis), radius)]
    prims.append(Plane((centre[0] + 0.8, 0.0, 0.0), (-1.0, 0.0, 0.0)) if wall else Plane())
    render = render_depth(K, T_world_camera, prims, rng=seed)
    box = instance_bbox(render.instance_id, 1)
    assert box is not None
    obs = recognise_targets(render.depth_m, [Detection(box, "bar")], K, T_world_camera)[0]
    return obs, dict(radius=radius, axis=axis, centre=centre)


@pytest.mark.parametrize("distance", [1.5, 2.5, 3.5])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_bar_frame_recovered(distance: float, seed: int) -> None:
    obs, gt = _scene(distance, seed + int(10 * distance), wall=bool(seed % 2))
    assert isinstance(obs, TargetObservation), obs
    axis, centre, radius = gt["axis"], gt["centre"], gt["radius"]
    rel = obs.p_world - centre
    along = float(rel @ axis)
    perp = float(np.linalg.norm(rel - along * axis))
    assert perp <= 0.02, f"origin {perp * 1000:.1f} mm off the axis"
    assert abs(along) <= 0.15  # visible centre depends on the (shrunk) box, the bar is 1 m long
    R = obs.T_world_target[:3, :3]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    angle = math.degrees(math.acos(min(1.0, abs(float(y @ axis)))))
    assert angle <= 3.0
    assert z[2] > 0.95 and abs(float(z @ y)) < 1e-9
    assert abs(float(np.cross(y, z) @ [0.0, 0.0, 1.0])) < 1e-9  # z lies in the vertical plane containing y
    assert float(x @ (P_CAMERA - obs.p_world)) > 0.0
    np.testing.assert_allclose(x, np.cross(y, z), atol=1e-12)
    np.testing.assert_allclose(obs.T_world_target[:3, 3], obs.p_world)
    # Quaternion and matrix agree.
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_quat(obs.q_world_xyzw).as_matrix(), R, atol=1e-9)
    # Diameter: 30 % or 1.5 pixel footprints, whichever is larger.
    footprint = K.pixel_footprint_m(distance)
    assert abs(obs.diameter_m - 2 * radius) <= max(0.3 * 2 * radius, 1.5 * footprint)
    assert 0.3 <= obs.visible_length_m <= 1.0
    # The raw surface centroid is biased toward the camera; the returned origin corrects it.
    surf = obs.surface_centroid_world - centre
    surf_perp = float(np.linalg.norm(surf - (surf @ axis) * axis))
    assert surf_perp > 0.5 * radius


def _bar_points(axis: np.ndarray, n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-0.4, 0.4, n)
    return np.array([2.0, 0.0, 1.0]) + t[:, None] * axis + rng.normal(0.0, 0.005, (n, 3))


def test_vertical_pole_rejected() -> None:
    axis = np.array([0.05, 0.0, 1.0]) / np.linalg.norm([0.05, 0.0, 1.0])
    out = estimate_target_frame(_bar_points(axis), [0.0, 0.0, 1.0])
    assert isinstance(out, Rejected) and "vertical" in out.reason


def test_vertical_pole_rejected_through_pipeline() -> None:
    T = look_at_camera(P_CAMERA, P_CAMERA + np.array([1.0, 0.0, 0.0]))
    render = render_depth(K, T, [Cylinder((2.0, 0.0, 0.5), (2.0, 0.05, 1.5), 0.03)], rng=0)
    out = recognise_targets(render.depth_m, [Detection(instance_bbox(render.instance_id, 1), "pole")], K, T)[0]
    assert isinstance(out, Rejected) and "vertical" in out.reason and out.label == "pole"


def test_tilt_threshold_configurable() -> None:
    axis = np.array([math.cos(math.radians(60.0)), 0.0, math.sin(math.radians(60.0))])
    assert isinstance(estimate_target_frame(_bar_points(axis), [0.0, 0.0, 1.0]), TargetObservation)
    out = estimate_target_frame(_bar_points(axis), [0.0, 0.0, 1.0], max_axis_tilt_deg=45.0)
    assert isinstance(out, Rejected) and "vertical" in out.reason


def test_too_few_points_rejected() -> None:
    pts = _bar_points(np.array([0.0, 1.0, 0.0]), n=20)
    out = estimate_target_frame(pts, [0.0, 0.0, 1.0], min_points=30)
    assert isinstance(out, Rejected) and "too few" in out.reason and out.n_points == 20


def test_degenerate_spread_rejected() -> None:
    rng = np.random.default_rng(2)
    blob = np.array([2.0, 0.0, 1.0]) + rng.normal(0.0, 0.05, (500, 3))
    out = estimate_target_frame(blob, [0.0, 0.0, 1.0])
    assert isinstance(out, Rejected) and "degenerate" in out.reason


def test_x_points_toward_camera_from_either_side() -> None:
    pts = _bar_points(np.array([0.0, 1.0, 0.0]))
    for cam in ([0.0, 0.0, 1.0], [4.0, 0.0, 1.0]):
        out = estimate_target_frame(pts, cam)
        assert isinstance(out, TargetObservation)
        assert float(out.T_world_target[:3, 0] @ (np.array(cam) - out.p_world)) > 0.0


def test_too_few_points_through_pipeline() -> None:
    T = look_at_camera(P_CAMERA, P_CAMERA + np.array([1.0, 0.0, 0.0]))
    render = render_depth(K, T, [Cylinder((3.0, -0.05, 1.0), (3.0, 0.05, 1.0), 0.01)], rng=0)
    cfg = RecognitionConfig(min_target_points=500, min_cluster_points=1)
    out = recognise_targets(render.depth_m, [Detection(instance_bbox(render.instance_id, 1))], K, T, cfg)[0]
    assert isinstance(out, Rejected) and "too few" in out.reason


def test_target_frame_argument_errors() -> None:
    pts = _bar_points(np.array([0.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="max_axis_tilt_deg.*120"):
        estimate_target_frame(pts, [0.0, 0.0, 1.0], max_axis_tilt_deg=120.0)
    with pytest.raises(ValueError, match="p_world_camera"):
        estimate_target_frame(pts, [0.0, 0.0])
    with pytest.raises(ValueError, match="min_eigen_ratio.*0.5"):
        estimate_target_frame(pts, [0.0, 0.0, 1.0], min_eigen_ratio=0.5)
