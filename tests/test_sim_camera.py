"""Simulated D455: MuJoCo depth is z-depth, intrinsics match the render, the noise follows
σ_z = z²·σ_sub/(fx·B), the range gate holds, T_world_camera_optical projects correctly, and the
single-pass RGB-D render equals the two-pass ``mujoco.Renderer`` render it replaced."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: its GL backend is fixed at import

import mujoco  # noqa: E402
import numpy as np
import pytest
from scipy import ndimage

from flyanchor.frames import invert_transform, transform_points
from flyanchor.sensors import CameraIntrinsics
from flyanchor.sim.camera import D455Camera, measure_render_ms
from flyanchor.sim.mjcf import CAMERA_GEOM_GROUPS, T_world_camera_optical, build_model, make_data
from flyanchor.sim.scenario import DepthNoiseSpec, Scenario, load_scenario, resolve_scenario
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


# -- single pass vs the two-pass mujoco.Renderer ------------------------------------------------------

#: (pan, tilt) [deg] poses of the camera mount: sky, ground, horizon, clutter and walls in view.
POSES_DEG = [(0.0, 0.0), (40.0, 30.0), (-90.0, -20.0), (170.0, 60.0), (90.0, -45.0)]
WIRE_RADIUS_M = 0.02
WIRE_AHEAD_M = 1.0


def _set_pose(model, index, data, pan_deg: float, tilt_deg: float) -> None:
    data.qpos[model.jnt_qposadr[index.pan_joint_id]] = math.radians(pan_deg)
    data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = math.radians(tilt_deg)
    mujoco.mj_forward(model, data)


def _wire_hook(model, data, camera_id: int, segid: int | None = None):
    """A scene hook like SimWorld's wires: one capsule across the view, WIRE_AHEAD_M ahead of the camera.
    ``segid``: written into the geom (mjv_initGeom leaves the slot's old, possibly uninitialised value)."""
    def hook(scene: mujoco.MjvScene) -> None:
        T = T_world_camera_optical(model, data, camera_id)
        p0, p1 = transform_points(T, [[-0.3, 0.0, WIRE_AHEAD_M], [0.3, 0.0, WIRE_AHEAD_M]])
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.array([0.85, 0.85, 0.8, 1.0], dtype=np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, WIRE_RADIUS_M, p0, p1)
        if segid is not None:
            g.segid = segid
        scene.ngeom += 1
    return hook


class _TwoPassReference:
    """The former D455Camera render path: a ``mujoco.Renderer`` (shadow, reflection, fog off, the
    camera's geom groups, no sites) drawing an RGB render, then a depth render of the same scene."""

    def __init__(self, model, cam: D455Camera) -> None:
        self.model, self.cam = model, cam
        self.renderer = mujoco.Renderer(model, cam.height, cam.width)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_FOG):
            self.renderer.scene.flags[flag] = 0
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = [1 if g in CAMERA_GEOM_GROUPS else 0 for g in range(len(self.option.geomgroup))]
        self.option.sitegroup[:] = 0

    def render(self, data, hook=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8, z-depth (H, W) float32 [m] (≈ zfar where nothing is seen) and geom ids
        (H, W) int32 (−1 = none; drawn without the hook, as D455Camera.render_segmentation)."""
        r = self.renderer
        r.update_scene(data, camera=self.cam.camera_id, scene_option=self.option)
        if hook is not None:
            n_model = r.scene.ngeom
            hook(r.scene)
            # The Renderer's depth pass (segmentation mode) skips geoms with segid < 0 and mjv_initGeom
            # leaves segid uninitialised: number the hook's geoms so that the reference draws them.
            for i in range(n_model, r.scene.ngeom):
                r.scene.geoms[i].segid = i
        rgb = r.render()
        r.enable_depth_rendering()
        depth = r.render()
        r.disable_depth_rendering()
        r.update_scene(data, camera=self.cam.camera_id, scene_option=self.option)
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
        return rgb, depth, ids

    def close(self) -> None:
        self.renderer.close()


def _ray_length_m(cam: D455Camera, z_m: np.ndarray) -> np.ndarray:
    """Ray length [m] (H, W) from the camera centre to the point at z-depth ``z_m`` (H, W) of each pixel."""
    K = cam.intrinsics
    x = (np.arange(cam.width) - K.cx) / K.fx
    y = (np.arange(cam.height) - K.cy) / K.fy
    return z_m * np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2)


@pytest.mark.parametrize("scenario", ["four_frames", "cliff"])
def test_single_pass_matches_two_pass_renderer(scenario: str) -> None:
    model, index = build_model(load_scenario(scenario, 0))
    data = make_data(model, index)
    exact = DepthNoiseSpec(enabled=False, min_range_m=0.0, max_range_m=50.0)
    with D455Camera(model, index.camera_name, noise=exact) as cam:
        hook = _wire_hook(model, data, cam.camera_id)
        cam.scene_hook = hook
        ref = _TwoPassReference(model, cam)
        zfar_m = model.vis.map.zfar * model.stat.extent
        try:
            for pan, tilt in POSES_DEG:
                _set_pose(model, index, data, pan, tilt)
                rgb_ref, depth_ref, ids_ref = ref.render(data, hook)
                frame = cam.render(data)
                assert frame.rgb.shape == (480, 848, 3) and frame.rgb.dtype == np.uint8
                assert frame.depth_m.shape == (480, 848) and frame.depth_m.dtype == np.float32
                assert np.abs(frame.rgb.astype(np.int16) - rgb_ref).max() <= 1, (pan, tilt)
                hit_ref = depth_ref < 0.999 * zfar_m
                valid_ref = hit_ref & (depth_ref <= exact.max_range_m)
                np.testing.assert_array_equal(frame.depth_m > 0, valid_ref, err_msg=f"pose {(pan, tilt)}")
                np.testing.assert_allclose(frame.depth_m[valid_ref], depth_ref[valid_ref], rtol=1e-4, atol=0)
                # The hook's wire is in the single pass: it covers the image centre, WIRE_AHEAD_M ahead
                # (looking down, CubiX's own body may be nearer).
                if tilt >= 0.0:
                    assert frame.depth_m[240, 424] == pytest.approx(WIRE_AHEAD_M - WIRE_RADIUS_M, abs=5e-3), (pan, tilt)
                # The other renders agree with the Renderer too.
                assert np.abs(cam.render_rgb(data).astype(np.int16) - rgb_ref).max() <= 1
                depth_true = cam.render_depth_true(data)
                np.testing.assert_array_equal(depth_true > 0, hit_ref)
                np.testing.assert_allclose(depth_true[hit_ref], depth_ref[hit_ref], rtol=1e-4, atol=0)
                np.testing.assert_array_equal(cam.render_segmentation(data), ids_ref)
        finally:
            ref.close()
            _set_pose(model, index, data, 0.0, 0.0)


def test_noisy_single_pass_frame_equals_two_pass_frame() -> None:
    """Same seed, same noise stream: the frame is the one the two-pass path produced."""
    model, index = build_model(load_scenario("four_frames", 0))
    data = make_data(model, index)
    with D455Camera(model, index.camera_name, seed=5) as cam, D455Camera(model, index.camera_name, seed=5) as twin:
        ref = _TwoPassReference(model, cam)
        zfar_m = model.vis.map.zfar * model.stat.extent
        try:
            for pan, tilt in POSES_DEG:
                _set_pose(model, index, data, pan, tilt)
                rgb_ref, depth_ref, _ = ref.render(data)
                hit_ref = depth_ref < 0.999 * zfar_m
                expect = twin.add_depth_noise(np.where(hit_ref, depth_ref, np.float32(0.0)), hit_ref)
                frame = cam.render(data)
                np.testing.assert_array_equal(frame.rgb, rgb_ref)
                np.testing.assert_array_equal(frame.depth_m > 0, expect > 0)
                np.testing.assert_allclose(frame.depth_m, expect, rtol=1e-4, atol=0)
        finally:
            ref.close()
            _set_pose(model, index, data, 0.0, 0.0)


def test_skybox_is_nothing_when_zfar_is_near() -> None:
    """zfar = 30 m puts the skybox (which the RGB pass also writes into the depth buffer) inside the
    range gate: sky pixels are 0, geometry in front of the skybox keeps the Renderer's depth, and only
    geometry the skybox hides (ray ≳ 0.69·zfar) is dropped."""
    model, index = build_model(load_scenario("cliff", 0))
    model.vis.map.zfar = 30.0 / model.stat.extent
    data = make_data(model, index)
    exact = DepthNoiseSpec(enabled=False, min_range_m=0.0, max_range_m=50.0)
    with D455Camera(model, index.camera_name, noise=exact) as cam:
        ref = _TwoPassReference(model, cam)
        try:
            n_sky = 0
            for pan, tilt in POSES_DEG:
                _set_pose(model, index, data, pan, tilt)
                rgb_ref, depth_ref, _ = ref.render(data)
                frame = cam.render(data)
                assert np.abs(frame.rgb.astype(np.int16) - rgb_ref).max() <= 1
                hit_ref = depth_ref < 0.999 * 30.0
                hit = frame.depth_m > 0
                n_sky += int((~hit_ref).sum())
                assert not np.any(hit & ~hit_ref), "a pixel that sees nothing got a depth"
                dropped = hit_ref & ~hit
                assert np.all(_ray_length_m(cam, depth_ref)[dropped] >= 0.69 * 30.0)
                np.testing.assert_allclose(frame.depth_m[hit], depth_ref[hit], rtol=1e-4, atol=0)
            assert n_sky > 10_000  # the sky was in view
        finally:
            ref.close()
            _set_pose(model, index, data, 0.0, 0.0)


def test_hook_geoms_are_in_every_depth_render() -> None:
    """A hook geom whose segid is −1 (what an uninitialised scene slot may hold) is still in the depth
    of both the RGB-D frame and the segmentation-mode truth, and never in the segmentation."""
    model, index = build_model(load_scenario("four_frames", 0))
    data = make_data(model, index)
    with D455Camera(model, index.camera_name, noise=DepthNoiseSpec(enabled=False, min_range_m=0.0)) as cam:
        seg_before = cam.render_segmentation(data)
        cam.scene_hook = _wire_hook(model, data, cam.camera_id, segid=-1)
        wire_depth_m = WIRE_AHEAD_M - WIRE_RADIUS_M
        assert cam.render(data).depth_m[240, 424] == pytest.approx(wire_depth_m, abs=5e-3)
        assert cam.render_depth_true(data)[240, 424] == pytest.approx(wire_depth_m, abs=5e-3)
        np.testing.assert_array_equal(cam.render_segmentation(data), seg_before)


def test_frames_are_not_overwritten_by_the_next_render(scene) -> None:
    model, index, data, cam, _ = scene
    _place_wall(model, index, data, 2.0)
    first = cam.render(data)
    rgb0, depth0 = first.rgb.copy(), first.depth_m.copy()
    _place_wall(model, index, data, 3.0)
    second = cam.render(data)
    assert not np.array_equal(second.depth_m, depth0)
    np.testing.assert_array_equal(first.rgb, rgb0)
    np.testing.assert_array_equal(first.depth_m, depth0)
    assert not np.shares_memory(first.rgb, second.rgb) and not np.shares_memory(first.depth_m, second.depth_m)
    rgb = cam.render_rgb(data)
    assert not np.shares_memory(rgb, second.rgb)


def test_close_is_idempotent_and_rendering_after_close_fails() -> None:
    model, index = build_model(_test_scene())
    data = make_data(model, index)
    cam = D455Camera(model, index.camera_name)
    assert cam.render(data).rgb.std() > 0
    cam.close()
    cam.close()
    for job in (cam.render, cam.render_rgb, cam.render_depth_true, cam.render_segmentation):
        with pytest.raises(RuntimeError, match="closed"):
            job(data)


def test_orthographic_camera_is_rejected() -> None:
    model, index = build_model(_test_scene())
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, index.camera_name)
    projection = model.cam_projection if hasattr(model, "cam_projection") else model.cam_orthographic
    projection[cam_id] = 1
    with pytest.raises(ValueError, match="orthographic"):
        D455Camera(model, index.camera_name)
