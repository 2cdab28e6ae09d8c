"""RealSense D455 source without a camera: simulated frames recorded through pyrealsense2's software
device and recorder, played back through RealSenseD455Source, give the same depth (within the uint16
depth-scale quantisation) and the same targets as the frames themselves."""

from __future__ import annotations

import numpy as np
import pytest

import pyrealsense2 as rs  # noqa: F401  (a main dependency: a missing install must fail, not skip)

from flyanchor.frames import look_at_camera  # noqa: E402
from flyanchor.hardware.protocols import RgbdSource, check_rgbd_source  # noqa: E402
from flyanchor.hardware.realsense import RealSenseD455Source, list_realsense_devices, write_recording  # noqa: E402
from flyanchor.recognition import CameraIntrinsics, Detection, TargetObservation, recognise_targets  # noqa: E402
from flyanchor.sensors import RgbdFrame  # noqa: E402
from flyanchor.synthetic.raycast import Cylinder, Plane, instance_bbox, render_depth  # noqa: E402

K = CameraIntrinsics.from_fov()  # 848 x 480, D455 field of view
SCALE = 0.001


def _frames(n: int = 3) -> tuple[list[RgbdFrame], tuple[int, int, int, int]]:
    p_camera = np.array([0.0, 0.0, 1.0])
    T = look_at_camera(p_camera, p_camera + np.array([1.0, 0.0, 0.0]))
    prims = [Cylinder((2.0, -0.8, 1.1), (2.0, -0.1, 1.12), 0.02), Plane((5.0, 0.0, 0.0), (-1.0, 0.0, 0.0))]
    out = []
    box = None
    for k in range(n):
        r = render_depth(K, T, prims, rng=10 + k)
        box = instance_bbox(r.instance_id, 1)
        rgb = np.zeros((K.height, K.width, 3), np.uint8)
        rgb[..., 0] = (r.instance_id * 80).astype(np.uint8)
        rgb[..., 1] = k * 40
        rgb[..., 2] = np.arange(K.width, dtype=np.uint32)[None, :] % 256
        out.append(RgbdFrame(rgb=rgb, depth_m=r.depth_m.astype(np.float32), timestamp_s=10.0 + k / 30.0,
                             T_world_camera=T, intrinsics=K))
    assert box is not None
    return out, box


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    frames, box = _frames()
    path = tmp_path_factory.mktemp("rs") / "sim.db3"
    assert write_recording(path, frames, depth_scale_m=SCALE) == len(frames)
    return path, frames, box


def test_bag_extension_cannot_be_recorded_by_this_pyrealsense2(tmp_path) -> None:
    frames, _ = _frames(1)
    # pyrealsense2 2.59 records ROS2 .db3 only; the exact error is kept in the message.
    with pytest.raises(ValueError, match=r"\.db3"):
        write_recording(tmp_path / "sim.bag", frames)


def test_playback_gives_the_recorded_frames(recording) -> None:
    path, frames, _ = recording
    src = RealSenseD455Source(bag_path=path, pose_provider=lambda t: frames[0].T_world_camera)
    assert not isinstance(src, RgbdSource)  # intrinsics come from the device: not before start()
    got = check_rgbd_source(src, frames=len(frames), timeout_s=10.0, max_reads=50)
    assert not src.aligned_by_reprojection  # recorded frames already share one grid
    assert src.depth_scale_m == pytest.approx(SCALE, rel=1e-6)
    assert src.intrinsics.width == K.width and src.intrinsics.height == K.height
    assert src.intrinsics.fx == pytest.approx(K.fx, rel=1e-6) and src.intrinsics.cy == pytest.approx(K.cy, rel=1e-6)
    for f, g in zip(frames, got):
        assert g.timestamp_s == pytest.approx(f.timestamp_s, abs=1e-6)
        np.testing.assert_array_equal(g.rgb, f.rgb)  # pairing: each depth with its own colour frame
        valid = f.depth_m > 0
        np.testing.assert_array_equal(g.depth_m > 0, valid)
        assert np.max(np.abs(g.depth_m[valid] - f.depth_m[valid])) <= 0.5 * SCALE + 1e-6


def test_playback_gives_the_same_targets(recording) -> None:
    path, frames, box = recording
    with RealSenseD455Source(bag_path=path, pose_provider=lambda t: frames[0].T_world_camera) as src:
        got = [f for f in (src.read() for _ in range(10)) if f is not None]
        assert src.finished and src.read() is None  # end of the recording: no wait
    # pyrealsense2's playback can drop one frame around the start (seen in clean-clone CI under load)
    assert len(frames) - 1 <= len(got) <= len(frames)
    for g in got[:2]:
        f = frames[int(round(float(np.median(g.rgb[..., 1])) / 40.0))]  # _frames marks frame k with green = 40·k
        direct = recognise_targets(f.depth_m, [Detection(box, "bar")], f.intrinsics, f.T_world_camera)[0]
        played = recognise_targets(g.depth_m, [Detection(box, "bar")], g.intrinsics, g.T_world_camera)[0]
        assert isinstance(direct, TargetObservation) and isinstance(played, TargetObservation)
        assert np.linalg.norm(direct.p_world - played.p_world) < 0.005
        assert abs(direct.diameter_m - played.diameter_m) < 0.005
        axis_d, axis_p = direct.T_world_target[:3, 1], played.T_world_target[:3, 1]
        assert abs(float(axis_d @ axis_p)) > np.cos(np.radians(1.0))
        assert np.linalg.norm(played.p_world[[0, 2]] - [2.0, 1.11]) < 0.03  # and both find the bar


def test_missing_recording_and_camera_are_reported(tmp_path) -> None:
    with pytest.raises(ValueError, match="not a file"):
        RealSenseD455Source(bag_path=tmp_path / "nope.db3")
    assert isinstance(list_realsense_devices(), list)  # no device here; must not raise
    src = RealSenseD455Source(serial="000111222333")
    if not list_realsense_devices():
        with pytest.raises(RuntimeError, match="cannot start D455 000111222333"):
            src.start()
    with pytest.raises(RuntimeError, match="start"):
        _ = src.intrinsics


def test_playback_reprojects_depth_when_the_streams_differ(tmp_path) -> None:
    # three frames (pyrealsense2's playback can drop one around the start: seen in clean-clone CI with a
    # one-frame recording); the first that arrives is compared with the one it was recorded from
    frames, box = _frames(3)
    path = tmp_path / "offset.db3"
    write_recording(path, frames, depth_to_color_m=(0.03, 0.0, 0.0))  # colour 3 cm to the side
    with RealSenseD455Source(bag_path=path) as src:
        assert src.aligned_by_reprojection
        g = next(f for f in (src.read() for _ in range(15)) if f is not None)
    f = frames[int(round(float(np.median(g.rgb[..., 1])) / 40.0))]  # _frames marks frame k with green = 40·k
    assert g.depth_m.shape == f.depth_m.shape and g.intrinsics.width == K.width
    both = (g.depth_m > 0) & (f.depth_m > 0)
    assert both.mean() > 0.7
    # the wall at 5 m keeps its depth; the bar near 2 m shifts by ≈ fx·B/z ≈ 6.7 px
    wall = both.copy()
    wall[:, : box[2] + 20] = False
    assert abs(float(np.median(g.depth_m[wall])) - float(np.median(f.depth_m[wall]))) < 0.01
    cols_f = np.nonzero((np.abs(f.depth_m - 2.0) < 0.1).any(axis=0))[0]
    cols_g = np.nonzero((np.abs(g.depth_m - 2.0) < 0.1).any(axis=0))[0]
    shift = float(np.median(cols_g)) - float(np.median(cols_f))
    assert 3.0 < abs(shift) < 10.0, shift
