"""The mission's first phases on the MuJoCo cliff scene: rendered RGB-D + oracle boxes → targets and a plan,
scored against the simulator's truth; a target out of wire reach is refused before take-off."""

import numpy as np
import pytest

from flyanchor.config import StackConfig
from flyanchor.detector.oracle import OracleDetector
from flyanchor.mission.errors import PhaseFailure
from flyanchor.mission.runner import MissionConfig, MissionRunner
from flyanchor.mission.sim_rig import SimRig
from flyanchor.frames import distance_to_line
from flyanchor.sim.world import SimWorld

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


@pytest.fixture(scope="module")
def cliff() -> SimWorld:
    w = SimWorld("cliff", seed=1, camera_rate_hz=10)
    yield w
    w.close()


def _found_bar(world: SimWorld, runner: MissionRunner):
    """The one converged target and the scene's target bar; asserts it is within 2 cm / 3° of the truth."""
    (truth,) = [t for t in world.index.targets if t.is_target]
    (est,) = [t for t in runner.targets.targets if t.converged]
    assert distance_to_line(est.p_world, truth.p0_world, truth.p1_world) <= 0.02
    axis = (truth.p1_world - truth.p0_world) / np.linalg.norm(truth.p1_world - truth.p0_world)
    assert np.degrees(np.arccos(min(1.0, abs(float(est.T_world_target[:3, 1] @ axis))))) <= 3.0
    return est, truth


def test_scan_finds_the_cliff_bar_within_2cm_3deg_and_plans_a_tie(cliff: SimWorld) -> None:
    rig = SimRig(cliff)
    det = OracleDetector.from_scene(cliff.camera, cliff.data, cliff.index)
    runner = MissionRunner(rig, det, StackConfig(), MissionConfig(scan_aims_cubix=[(2.0, 0.0, 1.4)]))
    runner.scan()
    runner.assign_and_plan()
    est, truth = _found_bar(cliff, runner)
    assert abs(est.diameter_m / 2 - truth.radius_m) <= 0.01
    a = runner.anchors[0]
    assert a.target_id == est.id and a.path_world is not None
    assert a.path_world.shape == (6 + 4 * StackConfig().planner.extra_turns, 3)
    assert all(d.mode == "landed" for d in cliff.drones)  # nothing took off during scan and plan


def test_target_out_of_wire_reach_is_refused_before_take_off(cliff: SimWorld) -> None:
    rig = SimRig(cliff)
    det = OracleDetector.from_scene(cliff.camera, cliff.data, cliff.index)
    short = StackConfig().model_copy(update={"wire_drive": StackConfig().wire_drive.model_copy(update={"max_length_m": 1.5})})
    runner = MissionRunner(rig, det, short, MissionConfig(scan_aims_cubix=[(2.0, 0.0, 1.4)]))
    log = runner.run()
    assert log["failure"]["phase"] == "plan" and "out of wire reach" in log["failure"]["reason"]
    assert all(d.mode == "landed" for d in cliff.drones)



class _BlindCentre:
    """Oracle boxes, less any box whose centre lies within 6 % of the image width of its vertical
    midline: the failure the shipped YOLO showed on the cliff (a bar looked at straight on scored
    0.08-0.34 in some seeds, 0.7-0.85 from 14° to the side). At this seed the bar's box centre is at
    0.52 of the width in the straight view, 0.42-0.63 in the side views."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def detect(self, rgb):
        w = rgb.shape[1]
        out = []
        for d in self.inner.detect(rgb):
            x0, y0, x1, y1 = d.box_xyxy
            if abs(0.5 * (x0 + x1) / w - 0.5) >= 0.06:
                out.append(d)
        return out


def test_the_scan_sweep_finds_a_bar_the_detector_misses_at_the_image_centre(cliff: SimWorld) -> None:
    det = _BlindCentre(OracleDetector.from_scene(cliff.camera, cliff.data, cliff.index))
    centre_only = MissionRunner(SimRig(cliff), det, StackConfig(), MissionConfig(scan_views_deg=[(0.0, 0.0)]))
    with pytest.raises(PhaseFailure, match="found 0 usable"):
        centre_only.scan()
    swept = MissionRunner(SimRig(cliff), det, StackConfig(), MissionConfig())  # the default sweep
    swept.scan()
    _found_bar(cliff, swept)
