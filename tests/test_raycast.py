"""Analytic ray caster: geometry, z-depth convention, D455 noise model, ground-truth boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flyanchor.frames import look_at_camera, make_transform
from flyanchor.sensors import CameraIntrinsics
from scipy.spatial.transform import Rotation

from flyanchor.synthetic.raycast import (
    Box,
    Cylinder,
    Plane,
    Raycaster,
    RayGrid,
    Sphere,
    _render_depth_reference,
    d455_depth_sigma,
    instance_bbox,
    render_depth,
)

K = CameraIntrinsics.from_fov()
# Camera at the origin looking along world +x (optical z = world x).
T_LOOK_X = look_at_camera([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])


def test_fronto_parallel_plane_has_constant_z_depth() -> None:
    r = render_depth(K, T_LOOK_X, [Plane((2.5, 0.0, 0.0), (-1.0, 0.0, 0.0))], noise=False)
    np.testing.assert_allclose(r.depth_m, 2.5, atol=1e-12)  # z-depth, not ray length
    assert np.all(r.instance_id == 1)


def test_ground_plane_depth_matches_analytic() -> None:
    T = look_at_camera([0.0, 0.0, 1.2], [3.0, 0.0, 0.0])
    r = render_depth(K, T, [Plane()], noise=False, max_range_m=100.0)
    v, u = 400, 300
    d_cam = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
    d_world = T[:3, :3] @ d_cam
    t = -1.2 / d_world[2]
    assert r.depth_m[v, u] == pytest.approx(t, rel=1e-12)
    # Pixels looking above the horizon hit nothing.
    assert r.depth_m[0, 0] == 0.0 and r.instance_id[0, 0] == 0


@pytest.mark.parametrize("z", [1.0, 2.0, 4.0])
def test_noise_std_matches_d455_formula(z: float) -> None:
    r = render_depth(K, T_LOOK_X, [Plane((z, 0.0, 0.0), (-1.0, 0.0, 0.0))], rng=np.random.default_rng(int(z)))
    sigma = z * z * 0.08 / (K.fx * 0.095)
    assert d455_depth_sigma(z, K.fx) == pytest.approx(sigma)
    valid = r.depth_m > 0
    assert valid.mean() > 0.99
    assert np.std(r.depth_m[valid] - z) == pytest.approx(sigma, rel=0.10)
    assert abs(np.mean(r.depth_m[valid]) - z) < 0.05 * sigma + 1e-4


def test_range_limits_invalidate() -> None:
    near = render_depth(K, T_LOOK_X, [Plane((0.3, 0.0, 0.0), (-1.0, 0.0, 0.0))], noise=False)
    far = render_depth(K, T_LOOK_X, [Plane((7.0, 0.0, 0.0), (-1.0, 0.0, 0.0))], noise=False)
    assert np.all(near.depth_m == 0) and np.all(far.depth_m == 0)
    assert np.all(far.instance_id == 1)  # geometry hit, depth invalid
    np.testing.assert_allclose(far.depth_true_m, 7.0)


def test_sphere_cylinder_box_centre_pixel_depths() -> None:
    # Each primitive straight ahead on the optical axis (pixel ~ (cx, cy)).
    u, v = int(round(K.cx)), int(round(K.cy))
    d_cam = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
    T = make_transform(np.eye(3), [0.0, 0.0, 0.0])  # camera = world, looking along world +z
    cases = [
        (Sphere((0.0, 0.0, 2.0), 0.3), 1.7),
        (Cylinder((-0.5, 0.0, 3.0), (0.5, 0.0, 3.0), 0.05), 2.95),
        (Box((0.0, 0.0, 2.5), (0.1, 0.1, 0.04)), 2.48),
        (Box((0.0, 0.0, 2.0), (0.2, 0.2, 0.2), (0.0, 0.0, math.sin(math.pi / 8), math.cos(math.pi / 8))), 1.9),
        (Cylinder((0.0, 0.0, 2.0), (0.0, 0.0, 2.5), 0.1), 2.0),  # flat cap facing the camera
    ]
    for prim, z_expected in cases:
        r = render_depth(K, T, [prim], noise=False)
        # The pixel ray is a hair off the optical axis; the depths are smooth there.
        assert r.depth_m[v, u] == pytest.approx(z_expected, abs=2e-4), prim
        assert np.linalg.norm(d_cam[:2]) < 1e-2
    open_tube = render_depth(K, T, [Cylinder((0.0, 0.0, 2.0), (0.0, 0.0, 2.5), 0.1, capped=False)], noise=False)
    assert open_tube.depth_m[v, u] == 0.0  # looking down an open tube: nothing there


def test_occlusion_and_instance_boxes() -> None:
    prims = [
        Plane((5.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
        Sphere((3.0, 0.0, 0.0), 0.2),
        Box((2.0, 0.0, 0.0), (0.1, 0.1, 0.1)),  # in front of the sphere
    ]
    r = render_depth(K, T_LOOK_X, prims, noise=False)
    u, v = int(round(K.cx)), int(round(K.cy))
    assert r.instance_id[v, u] == 3 and r.depth_m[v, u] == pytest.approx(1.95, abs=1e-3)
    box = instance_bbox(r.instance_id, 3)
    # 0.1 m box front face at 1.95 m: width ≈ fx * 0.1 / 1.95 px
    assert box is not None and abs((box[2] - box[0]) - K.fx * 0.1 / 1.95) <= 2
    mask = r.instance_id == 3
    rows, cols = np.nonzero(mask)
    assert box == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    assert instance_bbox(r.instance_id, 99) is None
    sphere_box = instance_bbox(r.instance_id, 2)
    assert sphere_box[0] < box[0] and sphere_box[2] > box[2]


def test_edge_dropout_only_at_edges() -> None:
    prims = [Plane((4.0, 0.0, 0.0), (-1.0, 0.0, 0.0)), Box((2.0, 0.0, 0.0), (0.3, 0.3, 0.3))]
    clean = render_depth(K, T_LOOK_X, prims, noise=False)
    holes = render_depth(K, T_LOOK_X, prims, noise=False, edge_dropout_prob=1.0, rng=1)
    dropped = (clean.depth_m > 0) & (holes.depth_m == 0)
    assert dropped.any()
    ids = clean.instance_id
    boundary = np.zeros_like(dropped)
    boundary[:, 1:] |= ids[:, 1:] != ids[:, :-1]
    boundary[:, :-1] |= ids[:, 1:] != ids[:, :-1]
    boundary[1:] |= ids[1:] != ids[:-1]
    boundary[:-1] |= ids[1:] != ids[:-1]
    assert np.all(boundary[dropped])


def test_seeded_noise_reproducible() -> None:
    prims = [Plane((2.0, 0.0, 0.0), (-1.0, 0.0, 0.0))]
    a = render_depth(K, T_LOOK_X, prims, rng=5).depth_m
    b = render_depth(K, T_LOOK_X, prims, rng=np.random.default_rng(5)).depth_m
    c = render_depth(K, T_LOOK_X, prims, rng=6).depth_m
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_raycast_argument_errors() -> None:
    with pytest.raises(ValueError, match="radius.*-0.1"):
        Sphere((0.0, 0.0, 1.0), -0.1)
    with pytest.raises(ValueError, match="p1 must differ"):
        Cylinder((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.1)
    with pytest.raises(ValueError, match="size.*-0.1"):
        Box((0.0, 0.0, 1.0), (0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="edge_dropout_prob.*1.5"):
        render_depth(K, T_LOOK_X, [], edge_dropout_prob=1.5)
    with pytest.raises(ValueError, match="primitives\\[0\\]"):
        render_depth(K, T_LOOK_X, ["sphere"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="T_world_camera"):
        render_depth(K, np.zeros((4, 4)), [])


# --- fast renderer == straightforward reference --------------------------------------------------------------

K_SMALL = CameraIntrinsics.from_fov(width=160, height=90)


def _assert_same_render(K_: CameraIntrinsics, T: np.ndarray, prims: list, **kw: object) -> None:
    ref = _render_depth_reference(K_, T, prims, **kw)
    fast = render_depth(K_, T, prims, **kw)
    np.testing.assert_array_equal(fast.instance_id, ref.instance_id)
    # Same geometry up to float rounding (plane hits near the horizon are ill-conditioned: relative).
    np.testing.assert_allclose(fast.depth_true_m, ref.depth_true_m, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(fast.depth_m, ref.depth_m, rtol=1e-9, atol=1e-10)  # same noise stream


def _random_scene(rng: np.random.Generator) -> list:
    prims: list = []
    if rng.random() < 0.7:
        prims.append(Plane(tuple(rng.normal(0.0, 0.3, 3)), tuple(rng.normal(0.0, 1.0, 3) + [0.0, 0.0, 2.0])))
    for _ in range(int(rng.integers(1, 7))):
        c = rng.normal(0.0, 1.5, 3)
        kind = int(rng.integers(3))
        if kind == 0:
            d = rng.normal(0.0, 1.0, 3)
            d *= rng.uniform(0.05, 3.0) / (2.0 * np.linalg.norm(d))
            prims.append(Cylinder(tuple(c - d), tuple(c + d), float(rng.uniform(0.005, 0.5)), capped=bool(rng.random() < 0.8)))
        elif kind == 1:
            q = Rotation.from_rotvec(rng.normal(0.0, 1.5, 3)).as_quat()
            prims.append(Box(tuple(c), tuple(rng.uniform(0.02, 2.0, 3)), tuple(q)))
        else:
            prims.append(Sphere(tuple(c), float(rng.uniform(0.02, 1.5))))
    return prims


@pytest.mark.parametrize("seed", range(40))
def test_fast_renderer_matches_reference_random_scenes(seed: int) -> None:
    # Cameras among the primitives: parts behind the camera, the camera inside primitives, border crossings.
    rng = np.random.default_rng(1000 + seed)
    prims = _random_scene(rng)
    eye = rng.normal(0.0, 1.0, 3)
    T = look_at_camera(eye, eye + rng.normal(0.0, 1.0, 3))
    _assert_same_render(K_SMALL, T, prims, rng=seed, max_range_m=50.0, min_range_m=0.0 if seed % 2 else 0.4,
                        edge_dropout_prob=0.3 if seed % 3 == 0 else 0.0)


def test_fast_renderer_matches_reference_behind_camera_and_image_border() -> None:
    T = T_LOOK_X  # camera at the origin looking along world +x; image x = world -y, image y = world -z
    prims = [
        Plane((0.0, 0.0, -1.0)),
        # Runs from behind the camera to 3 m in front, beside and below it.
        Cylinder((-1.0, 0.3, -0.25), (3.0, 0.3, -0.25), 0.05),
        # A box straddling the left image border (world +y), and one reaching from behind the camera.
        Box((2.0, 2.0, 0.0), (0.6, 0.6, 0.6), tuple(Rotation.from_euler("z", 0.3).as_quat())),
        Box((-0.1, -0.4, -0.45), (1.8, 0.2, 0.2)),
        Sphere((0.5, -0.7, 0.6), 0.4),  # straddles the top-right corner
        Cylinder((1.0, -0.3, 0.0), (1.0, -0.3, 0.4), 0.5, capped=False),  # open tube, seen inside
    ]
    ref = _render_depth_reference(K, T, prims, noise=False, max_range_m=50.0)
    ids = ref.instance_id
    behind_cyl = ids == 2
    assert behind_cyl.any() and ref.depth_true_m[behind_cyl].min() < 0.5  # seen right next to the camera
    assert np.any(ids[:, 0] == 3) and np.any(ids[:, 1:] == 3)  # crosses the left border
    assert np.any(ids == 4) and np.any(ids == 6)
    assert np.any(ids[0, :] == 5) and np.any(ids[:, -1] == 5)
    _assert_same_render(K, T, prims, noise=False, max_range_m=50.0)
    _assert_same_render(K, T, prims, rng=3, edge_dropout_prob=0.2)
    # Camera inside a box and inside a sphere: every ray exits through the far side.
    inside = [Box((0.5, 0.0, 0.0), (2.0, 1.0, 1.0)), Sphere((0.3, 0.1, 0.0), 1.5), Plane()]
    _assert_same_render(K_SMALL, T, inside, noise=False, max_range_m=50.0)
    _assert_same_render(K_SMALL, T, inside[1:], noise=False, max_range_m=50.0)


def test_raycaster_reuses_ray_grid() -> None:
    prims = [Plane(), Box((2.0, 0.0, 0.3), (0.3, 0.3, 0.3)), Cylinder((2.5, -0.5, 1.0), (2.5, 0.5, 1.0), 0.02)]
    T = look_at_camera([0.0, 0.0, 1.0], [3.0, 0.0, 0.5])
    caster = Raycaster(K)
    a = caster.render(T, prims, rng=4, edge_dropout_prob=0.1)
    b = render_depth(K, T, prims, rng=4, edge_dropout_prob=0.1, ray_grid=caster.grid)
    c = render_depth(K, T, prims, rng=4, edge_dropout_prob=0.1)
    for x in (b, c):
        np.testing.assert_array_equal(a.depth_m, x.depth_m)
        np.testing.assert_array_equal(a.instance_id, x.instance_id)
    with pytest.raises(ValueError, match="ray_grid was built for"):
        render_depth(K_SMALL, T, prims, ray_grid=RayGrid.from_intrinsics(K))
