"""End-to-end: the core library closed-loop in the analytic world, scored against truth."""

import pytest

from flyanchor.config import CameraConfig, StackConfig
from flyanchor.demo.mission import DemoConfig, DemoMission

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

SMALL = StackConfig(camera=CameraConfig(width_px=424, height_px=240))


def test_demo_ties_all_four_wires_within_error_bounds() -> None:
    report = DemoMission(SMALL, DemoConfig(), seed=3).run()
    assert report["failure"] is None, report["failure"]
    assert report["success"]
    assert len(report["targets"]) == 4
    assert {t["truth"] for t in report["targets"]} == {"front_left", "front_right", "back_left", "back_right"}
    for t in report["targets"]:
        assert t["position_error_m"] <= 0.02
        assert t["axis_error_deg"] <= 3.0
        assert t["radius_error_m"] <= 0.005
    for w in report["wires"]:
        assert w["tied"] and abs(w["wrap_turns"]) >= 1.0 - 1e-6 and not w["collided"]
    for a in report["anchors"]:
        assert a["position_rmse_m"] <= 0.05
    assert report["drive"]["completed"] and report["drive"]["max_tension_n"] <= 180.0


def test_target_out_of_wire_reach_is_refused_before_take_off() -> None:
    short_winches = SMALL.model_copy(update={"wire_drive": SMALL.wire_drive.model_copy(update={"max_length_m": 2.0})})
    mission = DemoMission(short_winches, DemoConfig(), seed=0)
    report = mission.run()
    assert not report["success"]
    assert report["failure"]["phase"] == "plan" and "out of wire reach" in report["failure"]["reason"]
    # Refused before any take-off: every drone still sits on its helipad.
    for drone, pad in zip(mission.world.drones, mission.world.helipads):
        assert drone.p_world[2] < pad.T_world_init[2, 3] + 0.05


def test_drone_never_seen_by_the_camera_fails_safely(monkeypatch: pytest.MonkeyPatch) -> None:
    mission = DemoMission(SMALL, DemoConfig(phase_timeout_s=4.0), seed=1)
    original = mission.world.primitives

    def without_drones():  # the drones become invisible to the camera (e.g. a detector that misses them)
        prims, labels = original()
        keep = {i for i, (label, _) in labels.items() if label != "anchor"}
        return prims, {i: v for i, v in labels.items() if i in keep}

    monkeypatch.setattr(mission.world, "primitives", without_drones)
    report = mission.run()
    assert report["failure"] == {"phase": "recognise", "anchor": 0, "reason": "timeout after 4 s"}
    assert all(s.state == "landed" for s in mission.slots)
