"""End to end: ``flyanchor run`` flies the whole stack in the MuJoCo cliff and tree scenes, and the
report is checked against the simulator's truth and the mission issue's goals.

* cliff, the shipped YOLO detector in the loop (the suite's one YOLO mission);
* tree, oracle boxes (the target branch among its neighbours; what is tested is the rest of the
  stack, not the detector).

Each run must complete every phase (``failure`` null, drones down), find its target within 2 cm and
3°, keep the fused anchor estimate within 5 cm RMSE while tying, wrap the wire at least one turn with
the crossing and lock it, never exceed 180 N or 5.3 m of wire, and move CubiX as the scene asks
(cliff: climb the wall; tree: rise under the branch). The errors come from the simulator's truth,
which the stack never sees.

Each also asserts ``success``: the wire is tied (≥ 1 turn, the crossing, the anchor within 0.15 m of
the target's axis: its hook caught at the crossing, the paper's lock) and the drive completed.

Four_frames (≈ 8 min wall here) is left to ``flyanchor eval``.
"""

from __future__ import annotations

from typing import Any

import pytest

from flyanchor.mission.simrun import run_simulated_mission

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

CAMERA_HZ = 10.0
GOALS = {"position_error_m": 0.02, "axis_error_deg": 3.0, "anchor_rmse_m": 0.05, "tension_n": 180.0, "wire_m": 5.3}


@pytest.fixture(scope="module")
def cliff_yolo() -> dict[str, Any]:
    return run_simulated_mission("cliff", 0, detector="yolo", camera_rate_hz=CAMERA_HZ, figures=False)


@pytest.fixture(scope="module")
def tree_oracle() -> dict[str, Any]:
    return run_simulated_mission("tree", 0, detector="oracle", camera_rate_hz=CAMERA_HZ, figures=False)


def _check_common(report: dict[str, Any], target_truth: str) -> None:
    assert report["failure"] is None, report["failure"]
    assert report["safe_state"]["all_down"], report["safe_state"]
    phases = [p[0] for p in report["phases"]]
    for name in ("scan", "plan", "tie", "tension", "drive", "done"):
        assert any(p.startswith(name) for p in phases), (name, phases)
    # the target the wire is tied to is the scene's true target, found within the goals
    (wire,) = report["wires"]
    assert wire["truth"] == target_truth
    tgt = next(t for t in report["targets"] if t["id"] == wire["target"])
    assert tgt["truth"] == target_truth
    assert tgt["position_error_m"] <= GOALS["position_error_m"], tgt
    assert tgt["axis_error_deg"] <= GOALS["axis_error_deg"], tgt
    # the anchor was recognised and its fused estimate tracked the true drone while tying
    (anchor,) = report["anchors"]
    assert anchor["recognised"] and anchor["state"] == "locked", anchor
    assert anchor["position_rmse_m"] is not None and anchor["position_rmse_m"] <= GOALS["anchor_rmse_m"], anchor
    # the simulated wire (its own geometry, not the plan) wraps the target with the crossing
    assert abs(wire["wrap_turns"]) >= 1.0 and wire["crossing"], wire
    assert wire["time_to_tie_s"] is not None and wire["time_to_tie_s"] > 0.0
    drive = report["drive"]
    assert drive["completed"]
    assert drive["max_tension_n"] <= GOALS["tension_n"], drive["max_tension_n"]
    assert drive["max_paid_out_m"] <= GOALS["wire_m"] + 1e-9, drive["max_paid_out_m"]
    # the paper's lock: the winch drew the hanging drone in until its hook caught at the crossing
    assert wire["anchor_caught"] and wire["anchor_to_axis_m"] < 0.15, wire
    assert wire["tied"] and report["success"], wire


def test_cliff_with_yolo_finds_the_bar_ties_and_climbs(cliff_yolo: dict[str, Any]) -> None:
    r = cliff_yolo
    assert (r["scenario"], r["detector"], r["link"]) == ("cliff", "yolo", "sim")
    _check_common(r, "cliff_bar")
    # no spurious target: the scene has one bar, and the stack converged on one target
    assert len(r["targets"]) == 1, r["targets"]
    # the climb: CubiX (0.4 m cube in front of a 1.5–2 m wall) is dragged to the wall and climbs its face
    assert r["drive"]["rise_m"] >= 1.0, r["drive"]


def test_tree_with_oracle_boxes_ties_the_target_branch_and_rises(tree_oracle: dict[str, Any]) -> None:
    r = tree_oracle
    assert (r["scenario"], r["detector"]) == ("tree", "oracle")
    _check_common(r, "target_limb")
    # the rise into the air under the branch: CubiX leaves the ground by most of a metre
    assert r["drive"]["rise_m"] >= 0.7, r["drive"]
