"""Simulated D455: MuJoCo depth is z-depth, intrinsics match the render, the noise follows
σ_z = z²·σ_sub/(fx·B), the range gate holds, and T_world_camera_optical projects correctly."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: its GL backend is fixed at import

import mujoco  # noqa: E402
import numpy as np
import pytest
from scipy import ndimage

from flyanchor.frames import invert_transform, transform_points
from flyanchor.recognition.camera_model import CameraIntrinsics
from flyanchor.sim.camera import D455Camera, measure_render_ms
from flyanchor.sim.mjcf import T_world_camera_optical, build_model, make_data
from flyanchor.sim.scenario import DepthNoiseSpec, Scenario, resolve_scenario
from flyanchor.synthetic.raycast import d455_depth_sigma

SPHERE_CENTER = (2.5, 0.35, 0.9)


def _test_scene() -> Scenario:
    """CubiX at the origin looking along +x (pan = tilt = 0), a big wall ahead (moved per test), a
    small floating sphere, and the one required target bar behind the robot."""
    return resolve_scenario(Scenario.model_validate({
        "name": "camera_test",
        "robot": {"camera_mount": {"tilt_init_deg": 0.0, "pan_init_deg": 0.0}},
        "environment": {
            "bars": [{"name": "bar", "p0_m": [-3.0, -0.5, 1.5], "p1_m": [-3.0, 0.5, 1.5]}],
            "boxes": [{"name": "wall", "kind": "wall", "center_m": [4.0, 0.0, 2.0], "size_m": [0.1, 14.0, 10.0], "texture": "flat"}],
            "clutter": [{"name": "ball", "shape": "sphere", "center_m": list(SPHERE_CENTER), "size_m": [0.08, 0.08, 0.08]}],
        },
    }), None)


@pytest.fixture(scope="module")
def scene():
    model, index = build_model(_test_scene())
    data = make_data(model, index)
    # No EGL on the machine is an error of the set-up (the Makefile installs it), not a reason to skip.
    cam_exact = D455Camera(model, index.camera_name, noise=DepthNoiseSpec(enabled=False), seed=0)
    cam_noisy = D455Camera(model, index.camera_name, noise=DepthNoiseSpec(edge_dropout_prob=0.0), seed=1)
    yield model, index, data, cam_exact, cam_noisy
    cam_exact.close()
    cam_noisy.close()


def _place_wall(model, index, data, distance_m: float) -> None:
    """Put the wall's front face ``distance_m`` ahead of the camera along the optical axis."""
    gid = index.object_geoms["box_wall"][0]
    cam_x = T_world_camera_optical(model, data)[0, 3]
    model.geom_pos[gid][0] = cam_x + distance_m + model.geom_size[gid][0]
    mujoco.mj_forward(model, data)


def _wall_pixels(model, index, data, cam: D455Camera) -> np.ndarray:
    seg = cam.render_segmentation(data)
    mask = seg == index.object_geoms["box_wall"][0]
    return ndimage.binary_erosion(mask, iterations=3)


def test_intrinsics_are_the_d455_fov(scene) -> None:
    _, _, _, cam, _ = scene
    expect = CameraIntrinsics.from_fov(848, 480, 87.0, 58.0)
    K = cam.intrinsics
    assert (K.width, K.height) == (848, 480)
    for a in ("fx", "fy", "cx", "cy"):
        assert getattr(K, a) == pytest.approx(getattr(expect, a), rel=1e-6)


def test_depth_is_z_depth_of_a_plane(scene) -> None:
    model, index, data, cam, _ = scene
    for d in (1.0, 2.5, 4.0):
        _place_wall(model, index, data, d)
        mask = _wall_pixels(model, index, data, cam)
        assert mask.mean() > 0.3
        z = cam.render_depth_true(data)[mask]
        assert np.max(np.abs(z - d)) < 1e-3, f"wall at {d} m: depth error {np.max(np.abs(z - d)):.2e} m"
        frame = cam.render(data)  # noise disabled: identical, only range-gated
        np.testing.assert_allclose(frame.depth_m[mask], d, atol=1e-3)
        # The wall spans the image corners, where ray length would be ~40 % longer than z-depth.
        corner_rows, corner_cols = np.nonzero(mask)
        far = np.argmax(np.hypot(corner_rows - 240, corner_cols - 424))
        assert abs(frame.depth_m[corner_rows[far], corner_cols[far]] - d) < 1e-3


@pytest.mark.parametrize("distance_m", [1.0, 2.0, 4.0])
def test_depth_noise_matches_formula(scene, distance_m: float) -> None:
    model, index, data, _, cam = scene
    _place_wall(model, index, data, distance_m)
    mask = _wall_pixels(model, index, data, scene[3])
    depth = cam.render(data).depth_m[mask]
    assert np.all(depth > 0)
    sigma = float(d455_depth_sigma(distance_m, cam.intrinsics.fx))
    assert np.std(depth) == pytest.approx(sigma, rel=0.10)
    assert abs(np.mean(depth) - distance_m) < 0.1 * sigma


def test_invalid_outside_range(scene) -> None:
    model, index, data, _, cam = scene
    for d in (0.3, 7.0):
        _place_wall(model, index, data, d)
        mask = _wall_pixels(model, index, data, scene[3])
        assert np.all(cam.render(data).depth_m[mask] == 0.0)
    _place_wall(model, index, data, 3.0)
    depth = cam.render(data).depth_m
    valid = depth[depth > 0]
    assert valid.size > 0 and valid.min() >= 0.4 and valid.max() <= 6.0


def test_edge_dropout(scene) -> None:
    model, index, data, _, _ = scene
    _place_wall(model, index, data, 4.0)
    with D455Camera(model, index.camera_name, noise=DepthNoiseSpec(edge_dropout_prob=1.0), seed=2) as cam:
        seg = cam.render_segmentation(data)
        ball = seg == index.object_geoms["clutter_ball"][0]
        border = ball & ~ndimage.binary_erosion(ball)
        assert border.sum() > 10
        assert np.all(cam.render(data).depth_m[border] == 0.0)


@pytest.mark.parametrize(("pan_deg", "tilt_deg"), [(0.0, 0.0), (8.0, 12.0), (-10.0, 20.0)])
def test_optical_pose_projects_to_segmentation(scene, pan_deg: float, tilt_deg: float) -> None:
    model, index, data, cam, _ = scene
    _place_wall(model, index, data, 5.0)
    data.qpos[model.jnt_qposadr[index.pan_joint_id]] = math.radians(pan_deg)
    data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = math.radians(tilt_deg)
    mujoco.mj_forward(model, data)
    try:
        frame = cam.render(data)
        p_cam = transform_points(invert_transform(frame.T_world_camera), [SPHERE_CENTER])
        uv = frame.intrinsics.project(p_cam)[0]
        seg = cam.render_segmentation(data)
        rows, cols = np.nonzero(seg == index.object_geoms["clutter_ball"][0])
        assert rows.size > 20
        assert abs(cols.mean() - uv[0]) < 2.0 and abs(rows.mean() - uv[1]) < 2.0, (uv, cols.mean(), rows.mean())
        # The sphere's depth at its centre pixel ≈ centre z-depth minus its radius.
        z = cam.render_depth_true(data)[int(round(uv[1])), int(round(uv[0]))]
        assert z == pytest.approx(p_cam[0, 2] - 0.04, abs=0.01)
    finally:
        data.qpos[model.jnt_qposadr[index.pan_joint_id]] = 0.0
        data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = 0.0
        mujoco.mj_forward(model, data)


def test_frame_contents_rate_and_segmentation_levels(scene) -> None:
    model, index, data, _, _ = scene
    with D455Camera(model, index.camera_name, rate_hz=30.0) as cam:
        data.time = 0.0
        f = cam.maybe_render(data)
        assert f is not None and f.rgb.shape == (480, 848, 3) and f.rgb.dtype == np.uint8
        assert f.depth_m.shape == (480, 848) and f.depth_m.dtype == np.float32
        assert f.rgb.std() > 5.0 and f.timestamp_s == 0.0
        data.time = 0.01
        assert cam.maybe_render(data) is None
        data.time = 1.0 / 30.0
        assert cam.maybe_render(data) is not None
        data.time = 0.0
        body = cam.render_segmentation(data, level="body")
        assert set(np.unique(body)) <= set(range(-1, model.nbody))
        with pytest.raises(ValueError, match="level"):
            cam.render_segmentation(data, level="pixel")


def test_scene_renders_and_benchmark_helper() -> None:
    ms = measure_render_ms("four_frames", seed=0, frames=2)
    assert set(ms) == {"rgb_ms", "depth_ms", "rgbd_ms", "segmentation_ms"} and all(v > 0 for v in ms.values())
