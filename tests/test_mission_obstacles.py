"""The tree scene's scan and plan with the shipped YOLO: a neighbouring branch the detector misses is
kept clear through the depth obstacle map (checked against the simulator's capsules, which the stack
never sees)."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.config import load_stack_config
from flyanchor.detector.onnx_detector import YoloOnnxDetector, default_model_path
from flyanchor.mission.sim_rig import SimRig
from flyanchor.mission.runner import MissionConfig, MissionRunner
from flyanchor.planner.tying import path_clearance_m
from flyanchor.sim.scenario import load_scenario, target_capsules
from flyanchor.sim.world import SimWorld

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

SEED = 10  # the lower limb's tip lies on the unshifted path's climb (truth gap -0.02 m: through it)


def _scan_and_plan(obstacles: bool) -> tuple[MissionRunner, SimWorld]:
    stack = load_stack_config(None)
    stack = stack.model_copy(update={"obstacles": stack.obstacles.model_copy(update={"enabled": obstacles})})
    world = SimWorld("tree", SEED, camera_rate_hz=10)
    runner = MissionRunner(SimRig(world), YoloOnnxDetector(default_model_path()), stack, MissionConfig())
    runner.scan()
    runner.assign_and_plan()
    return runner, world


def _truth_gaps(runner: MissionRunner) -> dict[str, float]:
    """Truth clearance [m] of the planned path to each true branch other than the tied one."""
    caps = target_capsules(load_scenario("tree", SEED))
    (a,) = runner.anchors
    t = next(x for x in runner.targets.targets if x.id == a.target_id)
    own = min(caps, key=lambda c: np.linalg.norm(0.5 * (np.asarray(c.p0_world) + c.p1_world) - t.p_world))
    assert own.name == "target_limb"
    return {c.name: path_clearance_m(a.path_world, [c.p0_world], [c.p1_world], [c.radius_m]) for c in caps if c is not own}


@pytest.mark.parametrize("obstacles", [False, True])
def test_the_missed_lower_limb_is_kept_clear_only_with_the_obstacle_map(obstacles: bool) -> None:
    runner, world = _scan_and_plan(obstacles)
    try:
        lower = next(c for c in target_capsules(load_scenario("tree", SEED)) if c.name == "lower_limb")
        # the detector never boxes the lower limb: no target within 0.1 m of its axis
        gaps_to_lower = [path_clearance_m(t.p_world[None, :], [lower.p0_world], [lower.p1_world], [0.0])
                         for t in runner.targets.targets]
        assert min(gaps_to_lower) > 0.1, gaps_to_lower
        gaps = _truth_gaps(runner)
        (a,) = runner.anchors
        need = runner.stack.planner.drone_radius_m + runner.stack.planner.obstacle_gap_m
        if obstacles:
            assert len(runner.obstacles) > 500
            assert a.path_shift_m != 0.0
            assert min(gaps.values()) >= need - 0.01, gaps  # the drone's half-size + the gap, in truth
            assert a.path_clearance_m == pytest.approx(gaps["lower_limb"], abs=0.03)
        else:
            assert len(runner.obstacles) == 0
            assert gaps["lower_limb"] < runner.stack.planner.drone_radius_m, gaps  # the drone would hit it
    finally:
        world.close()
