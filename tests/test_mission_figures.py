"""Trajectory figures from a synthetic trace: the PNGs are written, sized, and show the paths where they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flyanchor.mission.figures import FIGURE_NAMES, write_figures
from flyanchor.mission.recorder import MissionTrace


def _trace() -> MissionTrace:
    tr = MissionTrace("synthetic", 2)
    tr.targets_truth = [{"name": "bar", "label": "bar", "p0_world": np.array([2.0, -1.0, 1.5]), "p1_world": np.array([2.0, 1.0, 1.5]),
                         "radius_m": 0.02, "is_target": True}]
    T = np.eye(4)
    T[:3, :3] = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    T[:3, 3] = (2.01, 0.0, 1.5)
    tr.targets_est = [{"id": 0, "label": "bar", "converged": True, "p_world": T[:3, 3], "T_world_target": T, "diameter_m": 0.04}]
    tr.tying_paths = {0: np.array([[1.8, 0.2, 1.5], [2.0, 0.2, 1.7], [2.2, 0.2, 1.5], [2.2, -0.2, 1.3], [2.0, -0.2, 1.3], [1.8, -0.2, 1.5]])}
    for k, t in enumerate(np.linspace(0.0, 10.0, 41)):
        s = t / 10.0
        truth = np.array([[0.3 + 1.5 * s, 0.2, 0.5 + s], [-0.3, -0.2, 0.5]])
        est = truth + 0.01
        if k < 5:
            est[0] = np.nan  # not yet recognised
        est[1] = np.nan  # never recognised
        tr.append(t, "tie 0" if t > 3 else "scan", np.zeros(3), truth, est, ["tying", "parked"],
                  np.array([2.0 + s, 1.0]), np.array([10.0 * s, 0.0]))
    tr.phase_log = [("scan", 0.0), ("tie 0", 3.0)]
    return tr


def test_figures_are_written_and_not_blank(tmp_path: Path) -> None:
    paths = write_figures(_trace(), tmp_path / "figs")
    assert [p.name for p in paths] == list(FIGURE_NAMES)
    for p in paths:
        img = np.asarray(Image.open(p).convert("RGB"), dtype=float)
        assert img.shape[0] >= 300 and img.shape[1] >= 500
        assert img.std() > 5.0  # something is drawn
    # Anchor 0's colour (tab:blue) appears in the top view: its path was drawn.
    top = np.asarray(Image.open(paths[0]).convert("RGB")).astype(int)
    blue = np.abs(top - np.array([31, 119, 180])).sum(axis=2) < 30
    assert blue.sum() > 200


def test_trace_rejects_misshaped_samples_and_saves_npz(tmp_path: Path) -> None:
    tr = _trace()
    with pytest.raises(ValueError, match="p_truth"):
        tr.append(11.0, "x", np.zeros(3), np.zeros((3, 3)), np.zeros((2, 3)), ["a", "b"], np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="states"):
        tr.append(11.0, "x", np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)), ["a"], np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="MissionTrace"):
        write_figures({"t_s": []}, tmp_path)  # type: ignore[arg-type]
    z = np.load(tr.save_npz(tmp_path / "t.npz"))
    assert z["p_world_anchor_truth"].shape == (41, 2, 3) and z["anchor_state"].shape == (41, 2)
    assert np.isnan(z["p_world_anchor_est"][:5, 0]).all() and np.isfinite(z["p_world_anchor_est"][5:, 0]).all()


def test_empty_trace_still_draws(tmp_path: Path) -> None:
    paths = write_figures(MissionTrace("empty", 1), tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)
