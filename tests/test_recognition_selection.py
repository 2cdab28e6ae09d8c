"""Which cluster of a target box is the target, and the plausibility checks on the recognised cylinder.

Ray-cast scenes with analytic truth reproduce what ``scripts/scan_bench.py`` measured in the MuJoCo
scenes: a cliff face intruding into the bar's box (nearer than the bar), a small clump at the box
edge, a limb crossing in front, and a detector box on a bare wall.
"""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest
from scipy.spatial.transform import Rotation

from flyanchor.frames import distance_to_line, look_at_camera
from flyanchor.recognition import CameraIntrinsics, Detection, RecognitionConfig, Rejected, TargetObservation, recognise_targets
from flyanchor.recognition.pipeline import box_coverage, connected_outside_fraction
from flyanchor.recognition.target_frame import estimate_target_frame
from flyanchor.synthetic.raycast import Box, Cylinder, Plane, Sphere, instance_bbox, render_depth

K = CameraIntrinsics.from_fov()
#: The paper's rule: nearest cluster, none of the plausibility checks.
NEAREST = RecognitionConfig(cluster_selection="nearest", min_diameter_m=1e-6, max_diameter_m=1e6,
                            max_cylinder_line_rms_ratio=None, max_connected_outside_fraction=None)
COVERAGE = RecognitionConfig()  # the default


def _rolled(T: np.ndarray, roll_deg: float) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, math.radians(roll_deg)]).as_matrix()
    return out


def _recognise(depth: np.ndarray, box: tuple, T: np.ndarray, cfg: RecognitionConfig) -> TargetObservation | Rejected:
    return recognise_targets(depth, [Detection(tuple(float(v) for v in box), "bar")], K, T, cfg)[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cliff_face_in_the_bar_box_loses_to_the_bar(seed: int) -> None:
    """The cliff scene seen slightly rolled (scan_bench cliff seed 5): the face's top edge runs through the
    lower part of the bar's box and is nearer than the bar. Nearest cluster = a strip of the face 0.5 m
    off the bar; the coverage rule picks the bar."""
    p0, p1, r = np.array([2.2, -0.6, 2.15]), np.array([2.2, 0.6, 2.15]), 0.02
    T = _rolled(look_at_camera([0.8, 0.0, 0.5], [2.2, 0.0, 2.0]), 5.0)
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), r), Box((2.6, 0.0, 0.85), (1.2, 4.0, 1.7))], rng=seed)
    x1, y1, x2, y2 = instance_bbox(render.instance_id, 1)
    box = (x1, y1, x2, y2 + 20)  # a detector box a little too tall: the face's edge enters it
    near = _recognise(render.depth_m, box, T, NEAREST)
    assert isinstance(near, TargetObservation) and distance_to_line(near.p_world, p0, p1) > 0.3
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert distance_to_line(ob.p_world, p0, p1) < 0.01
    assert abs(ob.diameter_m - 2 * r) < 0.01
    assert math.degrees(math.acos(abs(float(ob.T_world_target[:3, 1] @ [0.0, 1.0, 0.0])))) < 2.0


def test_small_clump_at_the_box_edge_no_longer_rejects_the_bar() -> None:
    """A pebble nearer than the bar inside its box: nearest = the pebble, rejected (no observation at all; in
    the tree scene 'too few points' / 'degenerate spread' on a clump of the limb in front)."""
    p0, p1, r = np.array([2.0, -0.5, 1.0]), np.array([2.0, 0.5, 1.0]), 0.025
    T = look_at_camera([0.0, 0.0, 1.0], [2.0, 0.0, 1.0])
    pebble = Sphere((1.2, 0.12, 1.0), 0.012)  # in front of the bar's box, beside the bar in the image
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), r), pebble, Plane()], rng=4)
    x1, y1, x2, y2 = instance_bbox(render.instance_id, 1)
    box = (x1, y1 - 12, x2, y2 + 12)
    near = _recognise(render.depth_m, box, T, NEAREST)
    assert isinstance(near, Rejected) and near.n_points < 100
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert distance_to_line(ob.p_world, p0, p1) < 0.01


def test_crossing_limb_in_front_loses_to_the_boxed_limb() -> None:
    """A steep limb crossing in front of the boxed, horizontal one (the tree's lower limb in front of the
    target limb): nearest = the crossing limb; coverage = the boxed limb."""
    p0, p1, r = np.array([2.5, -0.6, 1.6]), np.array([2.5, 0.6, 1.65]), 0.04
    T = look_at_camera([0.0, 0.0, 1.0], [2.5, 0.0, 1.6])
    crossing = Cylinder((2.0, 0.05, 1.25), (2.1, 0.15, 1.95), 0.03)  # 70° steep, 0.5 m nearer
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), r), crossing, Plane()], rng=2)
    box = instance_bbox(render.instance_id, 1)
    near = _recognise(render.depth_m, box, T, NEAREST)
    assert isinstance(near, TargetObservation) and distance_to_line(near.p_world, p0, p1) > 0.2
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert distance_to_line(ob.p_world, p0, p1) < 0.015
    assert math.degrees(math.acos(abs(float(ob.T_world_target[:3, 1] @ (p1 - p0) / np.linalg.norm(p1 - p0))))) < 3.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_false_box_on_a_bare_wall_is_not_a_cylinder(seed: int) -> None:
    """A detector box on a wall (YOLO on the cliff face): its strip has a straight depth profile and is
    rejected; without the checks it would be a plausible 'bar' (the failure they prevent). The isolation
    check alone also rejects it."""
    T = look_at_camera([0.0, 0.0, 0.6], [1.5, 0.3, 0.4])
    render = render_depth(K, T, [Plane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0)), Plane()], rng=seed)
    box = (250.0, 300.0, 600.0, 330.0)
    assert (render.instance_id[300:330, 250:600] == 1).mean() > 0.9  # the box sees the wall only
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, Rejected) and "not a cylinder" in ob.reason, ob
    unchecked = _recognise(render.depth_m, box, T, RecognitionConfig(max_cylinder_line_rms_ratio=None,
                                                                      max_connected_outside_fraction=None))
    assert isinstance(unchecked, TargetObservation)
    other_check = _recognise(render.depth_m, box, T, RecognitionConfig(max_cylinder_line_rms_ratio=None))
    assert isinstance(other_check, Rejected) and "continues past the box" in other_check.reason


@pytest.mark.parametrize(("distance", "radius"), [(1.0, 0.01), (2.0, 0.02), (3.5, 0.045), (5.0, 0.03)])
def test_real_cylinders_pass_the_plane_check(distance: float, radius: float) -> None:
    """Bars from 1 to 5 m (noise-dominated far away): the cylinder fits at least about as well as a line."""
    p0, p1 = np.array([distance, -0.5, 1.1]), np.array([distance, 0.5, 1.05])
    T = look_at_camera([0.0, 0.0, 1.0], [distance, 0.0, 1.0])
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), radius), Plane()], rng=int(10 * distance))
    ob = _recognise(render.depth_m, instance_bbox(render.instance_id, 1), T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert ob.cylinder_rms_m <= 1.3 * ob.line_rms_m
    assert distance_to_line(ob.p_world, p0, p1) < 0.02


def test_cylinder_and_line_residuals_of_ideal_point_sets() -> None:
    """Noise-free visible half of a cylinder: residual ≈ 0 about the cylinder, > 0.2 r about a line; a flat
    strip: the reverse."""
    rng = np.random.default_rng(0)
    r, n = 0.05, 2000
    lateral = rng.uniform(-r, r, n)  # pixel-uniform across the half facing the camera at -x
    y = rng.uniform(-0.5, 0.5, n)
    cyl = np.column_stack([2.0 - np.sqrt(r * r - lateral**2), y, 1.0 + lateral])
    ob = estimate_target_frame(cyl, [0.0, 0.0, 1.0])
    assert isinstance(ob, TargetObservation)
    assert ob.cylinder_rms_m < 0.1 * ob.line_rms_m and ob.line_rms_m > 0.2 * r
    strip = np.column_stack([np.full(n, 2.0), y, 1.0 + rng.uniform(-r, r, n)])
    ob = estimate_target_frame(strip, [0.0, 0.0, 1.0])
    assert isinstance(ob, TargetObservation)
    assert ob.line_rms_m < 1e-9 and ob.cylinder_rms_m > 0.2 * r


def test_diameter_range_rejects_a_trunk_sized_cylinder() -> None:
    p0, p1 = np.array([2.0, -0.6, 1.0]), np.array([2.0, 0.6, 1.02])
    T = look_at_camera([0.0, 0.0, 1.0], [2.0, 0.0, 1.0])
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), 0.2), Plane()], rng=1)
    box = instance_bbox(render.instance_id, 1)
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, Rejected) and "diameter" in ob.reason and "max_diameter_m=0.25" in ob.reason
    ob = _recognise(render.depth_m, box, T, RecognitionConfig(max_diameter_m=0.6))
    assert isinstance(ob, TargetObservation) and abs(ob.diameter_m - 0.4) < 0.04


def test_box_coverage_of_projected_points() -> None:
    T = look_at_camera([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])  # optical z = world x, optical x = world -y
    window = (100, 200, 300, 220)  # 200 px wide, 20 px tall
    pts = np.column_stack([np.full(50, 2.0), np.linspace(-0.1, 0.1, 50), np.zeros(50)])
    span_px = K.fx * 0.2 / 2.0  # 0.2 m across at 2 m
    assert box_coverage(pts, window, True, K, T) == pytest.approx((span_px + 1.0) / 200.0)
    assert box_coverage(pts, window, False, K, T) == pytest.approx(1.0 / 20.0)  # no extent along v
    assert box_coverage(np.column_stack([np.full(2, 2.0), [-2.0, 2.0], [0.0, 0.0]]), window, True, K, T) == 1.0
    assert box_coverage(np.empty((0, 3)), window, True, K, T) == 0.0


def test_no_plausible_cluster_spanning_the_box_is_rejected() -> None:
    """A short stub filling a tenth of a long box: below min_box_coverage."""
    T = look_at_camera([0.0, 0.0, 1.0], [2.0, 0.0, 1.0])
    render = render_depth(K, T, [Cylinder((2.0, -0.05, 1.0), (2.0, 0.05, 1.0), 0.02)], rng=0)
    x1, y1, x2, y2 = instance_bbox(render.instance_id, 1)
    cx = 0.5 * (x1 + x2)
    box = (cx - 300, y1, cx + 300, y2)  # the box claims a bar 6x longer than the stub
    ob = _recognise(render.depth_m, box, T, RecognitionConfig(min_target_points=10, min_eigen_ratio=1.5))
    assert isinstance(ob, Rejected) and "min_box_coverage" in ob.reason, ob


def test_selection_config_validation() -> None:
    with pytest.raises(ValueError, match="max_diameter_m.*0.05"):
        RecognitionConfig(min_diameter_m=0.1, max_diameter_m=0.05)
    with pytest.raises(pydantic.ValidationError):
        RecognitionConfig(cluster_selection="biggest")  # type: ignore[arg-type]
    with pytest.raises(pydantic.ValidationError):
        RecognitionConfig(min_box_coverage=1.5)
    with pytest.raises(pydantic.ValidationError):
        RecognitionConfig(max_cylinder_line_rms_ratio=0.5)


def test_segment_candidates_are_the_nearest_clusters_first() -> None:
    from flyanchor.recognition.segment import segment_box

    T = look_at_camera([0.0, 0.0, 1.0], [2.0, 0.0, 1.0])
    prims = [Cylinder((1.5, -0.3, 1.0), (1.5, -0.1, 1.0), 0.03), Cylinder((2.0, -0.1, 1.0), (2.0, 0.3, 1.0), 0.03),
             Cylinder((2.5, 0.1, 1.0), (2.5, 0.5, 1.0), 0.03)]
    render = render_depth(K, T, prims, rng=0)
    kw = dict(voxel_size_m=0.01, cluster_tolerance_m=0.03, min_cluster_points=5, max_cluster_points=10**6,
              min_range_m=0.4, max_range_m=6.0)
    box = np.array([0.0, 180.0, float(K.width), 300.0])
    one = segment_box(render.depth_m, K, box, T, shrink_ratio=1.0, **kw)
    many = segment_box(render.depth_m, K, box, T, shrink_ratio=1.0, n_candidates=5, **kw)
    assert len(one.candidates) == 1 and len(many.candidates) == 3 == many.n_clusters
    np.testing.assert_array_equal(one.points_world, many.points_world)
    np.testing.assert_array_equal(many.candidates[0], many.points_world)
    assert list(many.candidate_distances_m) == sorted(many.candidate_distances_m)
    for pts, x_truth in zip(many.candidates, (1.5, 2.0, 2.5)):
        assert abs(float(np.median(pts[:, 0])) - x_truth) < 0.05


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_thin_false_box_on_a_wall_is_a_strip_of_a_larger_surface(seed: int) -> None:
    """A thin false box on a wall (8 px tall at 1.5 m: too thin for the depth profile to tell a plane from a
    bar): the wall goes on just outside the box, so it is rejected; a real bar 0.2 m in front of the same
    wall, boxed the same way, is kept (the wall outside its box is 0.2 m behind it)."""
    T = look_at_camera([0.0, 0.0, 0.6], [1.5, 0.0, 0.6])
    wall = Plane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0))
    render = render_depth(K, T, [wall, Plane()], rng=seed)
    box = (300.0, 236.0, 550.0, 244.0)
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, Rejected) and "continues past the box" in ob.reason, ob
    unchecked = _recognise(render.depth_m, box, T, RecognitionConfig(max_connected_outside_fraction=None))
    assert isinstance(unchecked, TargetObservation)  # the failure the check prevents
    p0, p1 = np.array([1.3, -0.5, 0.6]), np.array([1.3, 0.5, 0.6])
    render = render_depth(K, T, [Cylinder(tuple(p0), tuple(p1), 0.015), wall, Plane()], rng=seed)
    ob = _recognise(render.depth_m, instance_bbox(render.instance_id, 1), T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert distance_to_line(ob.p_world, p0, p1) < 0.01


def test_false_box_across_a_trunk_is_rejected_and_a_branch_off_it_is_not() -> None:
    """A wide false box across a vertical trunk (the trunk goes on above and below it) vs the box of a
    branch leaving the trunk (only its root touches the trunk, at the box's end)."""
    T = look_at_camera([0.0, 0.0, 1.0], [2.5, 0.0, 1.2])
    trunk = Cylinder((2.6, 0.0, 0.0), (2.6, 0.0, 4.0), 0.13)
    branch = Cylinder((2.55, -0.1, 1.5), (2.3, -1.0, 1.55), 0.04)
    render = render_depth(K, T, [trunk, branch, Plane()], rng=0)
    u_trunk = K.fx * 0.0 / 2.6 + K.cx
    box = (u_trunk - 60.0, 300.0, u_trunk + 60.0, 325.0)
    assert (render.instance_id[300:325, int(u_trunk) - 20:int(u_trunk) + 20] == 1).all()
    ob = _recognise(render.depth_m, box, T, COVERAGE)
    assert isinstance(ob, Rejected), ob
    ob = _recognise(render.depth_m, instance_bbox(render.instance_id, 2), T, COVERAGE)
    assert isinstance(ob, TargetObservation), ob
    assert distance_to_line(ob.p_world, np.array([2.55, -0.1, 1.5]), np.array([2.3, -1.0, 1.55])) < 0.02


def test_connected_outside_fraction() -> None:
    cluster = np.column_stack([np.zeros(11), np.linspace(0.0, 1.0, 11), np.zeros(11)])
    near = np.array([[0.0, 0.5, 0.02], [0.0, 0.5, 0.5], [0.0, 2.0, 0.0], [0.01, 1.01, 0.0]])
    assert connected_outside_fraction(cluster, near, 0.03) == pytest.approx(0.5)
    assert connected_outside_fraction(cluster, np.empty((0, 3)), 0.03) == 0.0
    assert connected_outside_fraction(np.empty((0, 3)), near, 0.03) == 0.0
