"""Anchor fixes of the simulated Tello: MuJoCo's rendered RGB-D, an oracle box and the recognition
chain, against the drone's true body origin, over seeded random views (1.5-3 m, looking up 17-40°,
any yaw). The raw centroid (the paper) lies on the visible surface, 2.0 cm in front of the body along
the viewing ray; the default ``anchor_surface_offset_m`` (0.03 m) moves it back past the body origin,
by 0.9 cm on average (0.02 m would centre it; see docs/mission.md, "Anchor fix bias")."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from flyanchor.detector.oracle import OracleDetector
from flyanchor.recognition.pipeline import RecognitionConfig, recognise_anchor_candidates
from flyanchor.sim.world import SimWorld


@pytest.fixture(scope="module")
def fixes() -> dict[float, np.ndarray]:
    """Per surface offset [m]: (n, 2) rows of (error along the viewing ray, error norm) [m]."""
    w = SimWorld("four_frames", 0, camera_rate_hz=10)
    try:
        m, d = w.model, w.data
        d.eq_active[:] = 0  # undocked: the drone is placed by hand, nothing steps
        det = OracleDetector.from_scene(w.camera, d, w.index)
        rng = np.random.default_rng(7)
        qa = m.jnt_qposadr[m.body_jntadr[w.index.drone_body_ids[0]]]
        out: dict[float, list] = {0.0: [], RecognitionConfig().anchor_surface_offset_m: []}
        for _ in range(24):
            w.set_pan_tilt(rng.uniform(-0.4, 0.4), rng.uniform(0.3, 0.7))
            mujoco.mj_forward(m, d)
            Tc = w.truth.T_world_camera()
            yaw = rng.uniform(-np.pi, np.pi)
            d.qpos[qa:qa + 3] = Tc[:3, 3] + rng.uniform(1.5, 3.0) * Tc[:3, 2]
            d.qpos[qa + 3:qa + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            frame = w.camera.render(d)
            boxes = [b for b in det.detect(frame.rgb) if b.label == "anchor"]
            p_true = w.truth.p_world_drone(0)
            Tc = w.truth.T_world_camera()
            ray = (p_true - Tc[:3, 3]) / np.linalg.norm(p_true - Tc[:3, 3])
            for off, rows in out.items():
                (cands,) = recognise_anchor_candidates(frame.depth_m, boxes, frame.intrinsics, Tc,
                                                       RecognitionConfig(anchor_surface_offset_m=off))
                e = min((c.p_world - p_true for c in cands), key=np.linalg.norm)
                rows.append((float(e @ ray), float(np.linalg.norm(e))))
        return {k: np.array(v) for k, v in out.items()}
    finally:
        w.close()


def test_the_raw_centroid_lies_in_front_of_the_body(fixes) -> None:
    along = fixes[0.0][:, 0]
    assert -0.03 < along.mean() < -0.012  # toward the camera by about half the body's depth


def test_the_default_surface_offset_brings_the_fix_closer_to_the_body(fixes) -> None:
    off = RecognitionConfig().anchor_surface_offset_m
    along, norm = fixes[off][:, 0], fixes[off][:, 1]
    assert abs(along.mean()) < 0.012 < abs(fixes[0.0][:, 0].mean())
    assert np.sqrt(np.mean(norm**2)) < 0.015
