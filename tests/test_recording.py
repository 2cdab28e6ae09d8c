"""MCAP recording: Foxglove JSON messages round-trip through an MCAP reader, and the file is complete
(footer, summary) after an exception or Ctrl-C inside the recording."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from flyanchor.mission.mcap_writer import FoxgloveMcapWriter, entity, pose, stamp


def _read(path: Path) -> tuple[dict, list[tuple[str, str, int, dict]]]:
    """(summary statistics channel counts, [(topic, schema name, log_time ns, decoded JSON)])."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section: the file was not finished"
        msgs = []
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            json.loads(schema.data)  # the schema is valid JSON
            msgs.append((channel.topic, schema.name, message.log_time, json.loads(message.data)))
    counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    return counts, msgs


def test_foxglove_messages_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (200, 30, 30)
    rgb[:, 32:] = (20, 40, 220)
    depth = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth[0, 0] = np.nan
    depth[0, 2] = 0.0
    pts = rng.normal(size=(50, 3))
    T = np.eye(4)
    T[:3, 3] = (1.0, -2.0, 0.5)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z
    path = tmp_path / "rec" / "a.mcap"
    with FoxgloveMcapWriter(path) as w:
        w.compressed_image("/camera/rgb", 1.25, rgb, "camera", quality=90)
        w.depth_image("/camera/depth", 1.25, depth, "camera", stride=2)
        w.camera_calibration("/camera/calibration", 1.25, "camera", 64, 48, 50.0, 51.0, 32.0, 24.0)
        w.box_annotations("/camera/detections", 1.25, [((1.0, 2.0, 30.0, 40.0), "bar", 0.9)])
        w.point_cloud("/perception/clusters", 1.25, pts, "world", extra={"box": np.arange(50.0)})
        w.frame_transforms("/tf", 1.5, [("world", "cubix", T)])
        w.scene_update("/scene/wires", 2.0, [entity(2.0, "wires", lines=[{"type": 0, "pose": pose(), "thickness": 0.01,
                                                                           "points": [{"x": 0, "y": 0, "z": 0}, {"x": 1, "y": 0, "z": 1}]}])])
        w.log("/mission/log", 2.0, "phase scan")
        w.write("/mission/state", "flyanchor.Test", 2.5, {"value": float("nan"), "ok": np.bool_(True)},
                schema={"title": "flyanchor.Test", "type": "object"})
    counts, msgs = _read(path)
    assert counts == {"/camera/rgb": 1, "/camera/depth": 1, "/camera/calibration": 1, "/camera/detections": 1,
                      "/perception/clusters": 1, "/tf": 1, "/scene/wires": 1, "/mission/log": 1, "/mission/state": 1}
    by_topic = {m[0]: m for m in msgs}
    topic, schema, t_ns, img = by_topic["/camera/rgb"]
    assert schema == "foxglove.CompressedImage" and t_ns == 1_250_000_000 and img["timestamp"] == {"sec": 1, "nsec": 250_000_000}
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(img["data"]))).convert("RGB"))
    assert img["format"] == "jpeg" and decoded.shape == rgb.shape
    assert np.abs(decoded[10, 8].astype(int) - (200, 30, 30)).max() < 12 and np.abs(decoded[10, 56].astype(int) - (20, 40, 220)).max() < 12
    d = by_topic["/camera/depth"][3]
    assert (d["width"], d["height"], d["encoding"], d["step"]) == (32, 24, "16UC1", 64)
    mm = np.frombuffer(base64.b64decode(d["data"]), "<u2").reshape(24, 32)
    expect = np.rint(depth[::2, ::2].astype(np.float64) * 1000)
    assert mm[0, 0] == 0 and mm[0, 1] == 0  # NaN and 0 → no return
    assert np.array_equal(mm[1:], expect[1:].astype(np.uint16))
    pc = by_topic["/perception/clusters"][3]
    assert pc["point_stride"] == 16 and [f["name"] for f in pc["fields"]] == ["x", "y", "z", "box"]
    back = np.frombuffer(base64.b64decode(pc["data"]), "<f4").reshape(50, 4)
    assert np.allclose(back[:, :3], pts, atol=1e-6) and np.array_equal(back[:, 3], np.arange(50.0))
    tf = by_topic["/tf"][3]["transforms"][0]
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "cubix"
    assert tf["translation"] == {"x": 1.0, "y": -2.0, "z": 0.5}
    q = tf["rotation"]
    assert np.allclose([q["x"], q["y"], q["z"], q["w"]], [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    ann = by_topic["/camera/detections"][3]
    assert ann["texts"][0]["text"].startswith("bar") and len(ann["points"][0]["points"]) == 4
    assert by_topic["/mission/state"][3] == {"value": None, "ok": True}  # strict JSON: NaN → null
    assert by_topic["/scene/wires"][1] == "foxglove.SceneUpdate"


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_recording_is_readable_after_an_interrupt_inside_it(tmp_path: Path, exc: type[BaseException]) -> None:
    path = tmp_path / "interrupted.mcap"
    with pytest.raises(exc):
        with FoxgloveMcapWriter(path) as w:
            for k in range(25):
                w.log("/mission/log", 0.1 * k, f"line {k}")
                if k == 19:
                    raise exc()
    assert w.closed
    counts, msgs = _read(path)
    assert counts == {"/mission/log": 20}
    assert [m[3]["message"] for m in msgs] == [f"line {k}" for k in range(20)]


def test_writer_validators_name_the_bad_value(tmp_path: Path) -> None:
    with FoxgloveMcapWriter(tmp_path / "v.mcap") as w:
        with pytest.raises(ValueError, match="t_s"):
            w.log("/l", -1.0, "x")
        with pytest.raises(ValueError, match="uint8"):
            w.compressed_image("/img", 0.0, np.zeros((4, 4, 3), np.float32), "camera")
        with pytest.raises(ValueError, match="stride"):
            w.depth_image("/d", 0.0, np.ones((4, 4)), "camera", stride=0)
        with pytest.raises(ValueError, match="field 'box'"):
            w.point_cloud("/pc", 0.0, np.zeros((3, 3)), "world", extra={"box": [1.0]})
        w.log("/l", 0.0, "x")
        with pytest.raises(ValueError, match="carries 'foxglove.Log'"):
            w.frame_transforms("/l", 0.0, [])
        with pytest.raises(ValueError, match="not a known Foxglove schema"):
            w.write("/custom", "flyanchor.Nope", 0.0, {})
    with pytest.raises(ValueError, match="closed"):
        w.log("/l", 1.0, "after close")
    with pytest.raises(ValueError, match="compression"):
        FoxgloveMcapWriter(tmp_path / "c.mcap", compression="gzip")
    assert stamp(2.000000001) == {"sec": 2, "nsec": 1}
