"""Known targets masked out of anchor boxes (flyanchor.recognition.known_targets)."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.frames import make_transform
from flyanchor.recognition.known_targets import KnownCapsule, mask_known_targets
from flyanchor.recognition.pipeline import RecognitionConfig, recognise_anchor_candidates, recognise_anchors
from flyanchor.sensors import CameraIntrinsics

K = CameraIntrinsics(width=160, height=120, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
BAR = KnownCapsule(np.array([-5.0, 0.0, 2.0]), np.array([5.0, 0.0, 2.0]), 0.02)  # along camera x, 2 m ahead


def _scene() -> np.ndarray:
    """A drone-sized patch 0.3 m behind a 4 cm bar that crosses it (camera frame = world)."""
    depth = np.zeros((K.height, K.width), dtype=np.float32)
    depth[40:80, 60:100] = 2.3  # the drone, 0.3 m behind the bar
    v = np.arange(K.height)
    y_at_bar = (v - K.cy) * 2.0 / K.fy  # bar rows: |y| < radius at z = 2 m
    rows = np.abs(y_at_bar) < 0.02
    depth[rows, 50:110] = 2.0 - 0.02  # the bar's front surface
    return depth


def test_bar_pixels_in_the_box_are_dropped_and_the_rest_kept() -> None:
    depth = _scene()
    box = np.array([[55.0, 35.0, 105.0, 85.0]])
    out = mask_known_targets(depth, K, np.eye(4), box, [BAR], margin_m=0.05)
    bar_rows = np.abs((np.arange(K.height) - K.cy) * 2.0 / K.fy) < 0.02
    assert np.all(out[bar_rows, 55:105] == 0.0)  # the bar inside the box
    assert np.all(out[bar_rows, 50:55] == depth[bar_rows, 50:55])  # outside the box: untouched
    drone = (depth == np.float32(2.3))
    assert np.all(out[drone] == depth[drone])  # 0.3 m behind the bar: kept
    assert out is not depth and np.any(depth[bar_rows, 60] > 0)  # the input is not modified


def test_masking_moves_the_anchor_fix_from_the_bar_to_the_drone() -> None:
    """Unmasked, the nearest cluster in the drone's box is the bar (the fix lands 0.3 m short)."""
    depth = _scene()
    box = np.array([[55.0, 35.0, 105.0, 85.0]])
    kw = dict(labels=["anchor"])
    raw = recognise_anchors(depth, box, K, np.eye(4), **kw)[0]
    masked = recognise_anchors(mask_known_targets(depth, K, np.eye(4), box, [BAR]), box, K, np.eye(4), **kw)[0]
    assert abs(raw.surface_centroid_world[2] - 1.98) < 0.01  # without the mask: the bar
    assert abs(masked.surface_centroid_world[2] - 2.3) < 0.02  # with it: the drone


def test_candidates_keep_the_drone_behind_an_unmasked_obstacle() -> None:
    """What the mask cannot remove (e.g. wire wrapped on the bar) stays the nearest cluster; the next
    candidates still hold the drone, nearest first, and the nearest is what recognise_anchors returns."""
    depth = _scene()
    box = np.array([[55.0, 35.0, 105.0, 85.0]])
    per_box = recognise_anchor_candidates(depth, box, K, np.eye(4), labels=["anchor"])
    assert len(per_box) == 1 and len(per_box[0]) >= 2
    z = [o.surface_centroid_world[2] for o in per_box[0]]
    assert abs(z[0] - 1.98) < 0.01 and any(abs(v - 2.3) < 0.02 for v in z[1:])  # bar first, then the drone
    assert z == sorted(z)
    nearest = recognise_anchors(depth, box, K, np.eye(4), labels=["anchor"])[0]
    np.testing.assert_array_equal(nearest.p_world, per_box[0][0].p_world)
    only = recognise_anchor_candidates(depth, box, K, np.eye(4), RecognitionConfig(anchor_candidate_clusters=1), labels=["anchor"])
    assert len(only[0]) == 1
    assert recognise_anchor_candidates(np.zeros_like(depth), box, K, np.eye(4), labels=["anchor"]) == [[]]


def test_from_frame_and_validation() -> None:
    c = KnownCapsule.from_frame(make_transform(np.eye(3), [1.0, 2.0, 3.0]), 0.04, 1.0)
    assert np.allclose(c.p0_world, [1.0, 1.5, 3.0]) and np.allclose(c.p1_world, [1.0, 2.5, 3.0]) and c.radius_m == 0.02
    with pytest.raises(ValueError, match="depth_m must have shape"):
        mask_known_targets(np.zeros((10, 10)), K, np.eye(4), [[0, 0, 5, 5]], [BAR])
    with pytest.raises(ValueError, match="radius_m"):
        KnownCapsule(np.zeros(3), np.ones(3), -1.0)
