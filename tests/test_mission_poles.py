"""four_frames' posts as relocalisation landmarks, in the simulator: the scan's obstacle map gives the
eight posts (checked against the scenario's geometry, which the stack never sees), and while the head
watches the front frames the drift estimate follows the simulated T265's true drift along the bars
(world y), which the four bars alone leave at zero."""

from __future__ import annotations

import numpy as np
import pytest

from flyanchor.config import load_stack_config
from flyanchor.detector.oracle import OracleDetector
from flyanchor.mission.sim_rig import SimRig
from flyanchor.mission.runner import MissionConfig, MissionRunner
from flyanchor.sim.scenario import load_scenario
from flyanchor.sim.world import SimWorld

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

SEED = 12  # its T265 drifts 2-3 cm along y in the first 40 s


def _true_posts_xy() -> list[np.ndarray]:
    """The posts' axes (x, y) [m; world]: at both ends of every bar."""
    return [np.asarray(p[:2]) for b in load_scenario("four_frames", SEED).environment.bars if b.posts is not None
            for p in b.endpoints()]


def _watch_front(t_watch_s: float = 25.0) -> tuple[MissionRunner, list[float], list[float]]:
    """Scan, then look at the front frames for ``t_watch_s`` [s], relocalising on every frame (the
    shipped stack config: poles on). Returns the runner and, from 10 s on, the y error of the drift
    estimate and the true y drift [m]."""
    stack = load_stack_config(None)
    world = SimWorld("four_frames", SEED, camera_rate_hz=10)
    try:
        rig = SimRig(world)
        runner = MissionRunner(rig, OracleDetector.from_scene(world.camera, world.data, world.index), stack, MissionConfig())
        runner.scan()
        assert runner.reloc is not None
        runner._aim(np.array([2.0, 0.0, 1.5]))  # between the two front frames
        t0 = rig.time_s
        err_y, truth_y = [], []
        while rig.time_s - t0 < t_watch_s:
            rig.wait(runner.dt)
            runner.reloc.predict(runner.dt)
            frame = rig.camera.read()
            if frame is not None:
                runner._relocalise(frame, runner.detector.detect(frame.rgb))
                if rig.time_s - t0 >= 10.0:
                    d = world.truth.vslam_drift_m()
                    err_y.append(float(runner.reloc.delta_world[1] - d[1]))
                    truth_y.append(float(d[1]))
        return runner, err_y, truth_y
    finally:
        world.close()


@pytest.fixture(scope="module")
def with_poles() -> tuple[MissionRunner, list[float], list[float]]:
    return _watch_front()


def test_the_scan_finds_the_eight_posts(with_poles) -> None:
    runner, _, _ = with_poles
    truth = _true_posts_xy()
    assert len(truth) == 8
    found = [xy for xy in truth if min(float(np.linalg.norm(p.xy_world - xy)) for p in runner.poles) < 0.07]
    # a post is found as the median of its visible side, within 7 cm of its axis; the rear-left bar's
    # far post shows only its top 0.35 m from CubiX (too short to be told from clutter)
    assert len(found) >= 7, (found, [p.xy_world for p in runner.poles])
    lamp = np.array([3.2, 2.4])
    for p in runner.poles:  # and every pole is a post or the lamp post
        assert min(float(np.linalg.norm(p.xy_world - xy)) for xy in truth + [lamp]) < 0.1, p
        if np.linalg.norm(p.xy_world - lamp) > 0.1:
            assert p.z_hi_m < 1.8 - 0.02 - 0.05  # a bar's points (1.8 m high, r 2 cm) are not its posts'
    assert len(runner.reloc.targets) == 4 + len(runner.poles)
    assert np.allclose(runner.reloc.observable, np.eye(3))  # y is estimated


def test_the_posts_give_the_drift_along_the_bars(with_poles) -> None:
    runner, err_y, truth_y = with_poles
    assert runner.pole_updates > 100
    assert np.mean(np.abs(truth_y)) > 0.015  # there is drift along y to find
    assert np.mean(np.abs(err_y)) < 0.01, (np.mean(np.abs(err_y)), np.mean(truth_y))
    assert np.mean(np.abs(err_y)) < 0.5 * np.mean(np.abs(truth_y))  # the bars alone leave δ_y at 0
