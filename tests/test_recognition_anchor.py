"""Flying-anchor position from a ray-cast drone body."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.frames import look_at_camera
from flyanchor.recognition.anchor_observation import AnchorObservation, estimate_anchor_position
from flyanchor.recognition.detection import Detection
from flyanchor.recognition.pipeline import RecognitionConfig, recognise_anchors
from flyanchor.recognition.target_frame import Rejected
from flyanchor.sensors import CameraIntrinsics
from flyanchor.synthetic.raycast import Box, Plane, instance_bbox, render_depth

K = CameraIntrinsics.from_fov()
DRONE_SIZE = (0.10, 0.10, 0.04)


def _render(p_drone: np.ndarray, p_camera: np.ndarray, seed: int, wall_x: float | None):
    T = look_at_camera(p_camera, p_drone)
    prims = [Box(tuple(p_drone), DRONE_SIZE)]
    if wall_x is not None:
        prims.append(Plane((wall_x, 0.0, 0.0), (-1.0, 0.0, 0.0)))
    render = render_depth(K, T, prims, rng=seed)
    return T, render


@pytest.mark.parametrize("distance", [1.0, 2.0, 3.0])
def test_anchor_centroid_near_box_centre_with_wall_behind(distance: float) -> None:
    p_camera = np.array([0.0, 0.0, 1.0])
    p_drone = np.array([distance, 0.2, 1.6])
    T, render = _render(p_drone, p_camera, seed=int(distance * 7), wall_x=distance + 0.6)
    box = instance_bbox(render.instance_id, 1)
    # Detector boxes are loose: pad by 30 % so the wall is inside the box even after shrinking.
    w, h = box[2] - box[0], box[3] - box[1]
    loose = (box[0] - 0.3 * w, box[1] - 0.3 * h, box[2] + 0.3 * w, box[3] + 0.3 * h)
    depth = render.depth_m
    cfg = RecognitionConfig(anchor_surface_offset_m=0.0)  # the paper: raw centroid
    obs = recognise_anchors(depth, [Detection(loose, "anchor", 0.9)], K, T, cfg)[0]
    assert isinstance(obs, AnchorObservation), obs
    # The wall is in the box (and is the larger cluster) but is not chosen.
    u0, v0, u1, v1 = (int(round(c)) for c in loose)
    assert np.count_nonzero(render.instance_id[v0:v1, u0:u1] == 2) > 0
    err = obs.p_world - p_drone
    ray = (p_drone - p_camera) / np.linalg.norm(p_drone - p_camera)
    # Paper behaviour: centroid of the visible surface, biased toward the camera by up to half the
    # body depth (0.05 m) along the ray; laterally it is within ~1 cm.
    along = float(err @ ray)
    assert -0.06 <= along <= 0.0
    assert np.linalg.norm(err - along * ray) <= 0.012
    # With the surface-offset correction the estimate is within 3 cm of the box centre.
    cfg_fix = RecognitionConfig(anchor_surface_offset_m=0.035)
    obs_fix = recognise_anchors(depth, [Detection(loose, "anchor")], K, T, cfg_fix)[0]
    assert isinstance(obs_fix, AnchorObservation)
    assert np.linalg.norm(obs_fix.p_world - p_drone) <= 0.03
    np.testing.assert_allclose(obs_fix.surface_centroid_world, obs.p_world)


def test_wall_alone_in_box_is_the_only_cluster() -> None:
    # Sanity check that the wall really forms a valid cluster (so the previous test can fail).
    p_camera = np.array([0.0, 0.0, 1.0])
    T, render = _render(np.array([2.0, 0.0, 1.0]), p_camera, seed=1, wall_x=2.6)
    obs = recognise_anchors(render.depth_m, np.array([[500.0, 100.0, 540.0, 140.0]]), K, T)[0]
    assert isinstance(obs, AnchorObservation)
    assert obs.p_world[0] == pytest.approx(2.6, abs=0.05)


def test_anchor_empty_box_rejected() -> None:
    depth = np.zeros((K.height, K.width))
    out = recognise_anchors(depth, np.array([[10.0, 10.0, 50.0, 50.0]]), K, np.eye(4), labels=["tello"])[0]
    assert isinstance(out, Rejected) and "no valid depth" in out.reason and out.label == "tello"


def test_estimate_anchor_position_direct() -> None:
    pts = np.array([[2.0, 0.0, 1.0], [2.0, 0.1, 1.0], [2.0, 0.0, 1.1]])
    out = estimate_anchor_position(pts, [0.0, 0.0, 1.0], min_points=3)
    assert isinstance(out, AnchorObservation)
    np.testing.assert_allclose(out.p_world, pts.mean(axis=0))
    out = estimate_anchor_position(pts, [0.0, 0.0, 1.0], min_points=4)
    assert isinstance(out, Rejected) and "too few" in out.reason
    with pytest.raises(ValueError, match="surface_offset_m.*-0.1"):
        estimate_anchor_position(pts, [0.0, 0.0, 1.0], surface_offset_m=-0.1)
