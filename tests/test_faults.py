"""Faults injected by the simulator (``flyanchor.sim.faults``) and the stack's watch over its drones
(``flyanchor.anchor_control.watch``): a frozen, dead or self-landed drone is found from the data the
stack sees, within 2 s, and the mission fails safe naming it.

Truth: the injected events (what the simulator did, when) and the simulated drones' final modes.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from flyanchor.anchor_control.watch import DroneFaultKind, DroneWatch, DroneWatchConfig
from flyanchor.config_loader import ConfigError
from flyanchor.sensors import OdomReading
from flyanchor.sim.faults import FaultSpec, parse_faults

DT = 1.0 / 30.0


def _reading(rng: np.random.Generator, vz: float = 0.0) -> OdomReading:
    return OdomReading(rng.normal(0.0, 0.01, 3), np.array([0.0, 0.0, vz]) + rng.normal(0.0, 0.02, 3), float(rng.normal()))


def test_a_live_drone_is_never_flagged() -> None:
    rng = np.random.default_rng(0)
    watch = DroneWatch()
    for k in range(3000):  # 100 s of a noisy hover, with 10-Hz readings seen three times each
        if k % 3 == 0:
            r = _reading(rng, vz=-0.5 if k % 300 < 60 else 0.0)  # and commanded descents at 0.5 m/s
        assert watch.update(k * DT, r, True) is None


def test_frozen_odometry_is_found_after_the_configured_time() -> None:
    rng = np.random.default_rng(1)
    watch = DroneWatch(DroneWatchConfig(frozen_after_s=1.0))
    for k in range(30):
        assert watch.update(k * DT, _reading(rng), True) is None
    frozen = _reading(rng)
    t_freeze = 30 * DT
    found = None
    k = 30
    while found is None:
        found = watch.update(k * DT, frozen, True)
        k += 1
    assert found.kind is DroneFaultKind.ODOMETRY_FROZEN
    assert 1.0 <= found.t_s - t_freeze <= 1.0 + 2 * DT


def test_a_falling_drone_and_a_link_that_stopped_flying_are_found() -> None:
    rng = np.random.default_rng(2)
    watch = DroneWatch(DroneWatchConfig(fall_speed_mps=1.5, fall_time_s=0.2))
    assert watch.update(0.0, _reading(rng), True) is None
    found = [watch.update(k * DT, _reading(rng, vz=-9.81 * k * DT), True) for k in range(1, 30)]
    first = next(f for f in found if f is not None)
    assert first.kind is DroneFaultKind.FALLING and first.t_s < 0.5
    assert DroneWatch().update(0.0, _reading(rng), False).kind is DroneFaultKind.NOT_FLYING


def test_fault_specs_parse_and_bad_ones_name_the_item() -> None:
    spec = parse_faults("frame_drop=0.3, vo_freeze=0@40,vo_freeze=1@60.5,false_boxes=2")
    assert spec.frame_drop == 0.3 and spec.false_boxes == 2.0
    assert [(e.anchor, e.t_s) for e in spec.vo_freeze] == [(0, 40.0), (1, 60.5)]
    assert parse_faults(spec.text()) == spec
    assert not FaultSpec().any and parse_faults("").text() == ""
    for bad, needle in (("frame_drop=2", "frame_drop = 2.0"), ("vo_freeze=x@1", "ANCHOR@T"), ("vo_stop=1", "ANCHOR@T"),
                        ("bogus=1", "unknown fault"), ("frame_drop", "KEY=VALUE"), ("autoland=0@nan", "autoland")):
        with pytest.raises(ConfigError, match=needle):
            parse_faults(bad)


@pytest.mark.parametrize("args", [["--faults", "frame_drop=1.5"], ["--faults", "vo_freeze=5@10"],
                                  ["--faults", "frame_drop=0.1", "--hardware", "config/hardware.example.yaml"],
                                  ["--faults", "udp_loss=0.2"]])
def test_bad_faults_on_the_command_line_give_one_line_and_exit_2(args: list[str], tmp_path) -> None:
    cmd = [sys.executable, "-c", "import sys; from flyanchor.cli import main; sys.exit(main())", "run", "cliff",
           "--detector", "oracle", "--no-record", "--no-figures", "--out", str(tmp_path), *args]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300, env={**os.environ, "MUJOCO_GL": "egl"})
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "--faults" in lines[0] and "Traceback" not in r.stderr, lines


@pytest.mark.slow
@pytest.mark.parametrize("fault, kind", [("vo_freeze=0@40", "odometry_frozen"), ("drone_lost=0@40", "odometry_frozen"),
                                         ("autoland=0@40", "not_flying")])
def test_a_lost_drone_fails_the_mission_safely_within_2_s(fault: str, kind: str) -> None:
    """At 40 s the cliff's drone flies its tying path (seed 0: 26.9–63.7 s)."""
    from flyanchor.mission.simrun import run_simulated_mission

    report = run_simulated_mission("cliff", 0, detector="oracle", camera_rate_hz=10.0, faults=fault)
    events = report["faults"]["events"]
    assert report["fault_spec"] == fault and len(events) == 1 and events[0]["anchor"] == 0
    f = report["failure"]
    assert report["success"] is False and f["anchor"] == 0 and f"({kind})" in f["reason"], f
    assert 0.0 <= f["sim_time_s"] - events[0]["t_s"] <= 2.0
    assert report["safe_state"]["all_down"] is True  # landed, or fallen with its motors off
    assert report["drive"]["max_tension_n"] <= 180.0


def test_a_hovering_drone_whose_quantised_state_repeats_is_not_frozen() -> None:
    """A Tello's state is quantised (velocity in dm/s, yaw in degrees): hovering still, it repeats its
    values for seconds. Fresh stamps keep it live; only a stamp that stops advancing is frozen."""
    watch = DroneWatch(DroneWatchConfig(frozen_after_s=1.0))
    still = (np.zeros(3), np.zeros(3), 0.0)
    for k in range(300):  # 10 s of identical values, a new packet every 0.1 s
        assert watch.update(k * DT, OdomReading(*still, t_s=0.1 * (k // 3)), True) is None
    t_last = 0.1 * (299 // 3)
    found = None
    k = 300
    while found is None and k < 400:  # the packets stop: the same stamp from now on
        found = watch.update(k * DT, OdomReading(*still, t_s=t_last), True)
        k += 1
    assert found is not None and found.kind is DroneFaultKind.ODOMETRY_FROZEN
    k_last_packet = 3 * (299 // 3)
    assert 1.0 <= (k - 1 - k_last_packet) * DT <= 1.0 + 3 * DT  # a second after the last packet


@pytest.mark.slow
def test_camera_loss_past_its_bound_fails_the_phase_naming_the_drone() -> None:
    """With ``frame_drop=0.5`` and a 0.3 s camera-loss bound, some gap between accepted fixes exceeds
    the bound once the drone is up: the phase fails naming it, and every drone lands."""
    from flyanchor.mission.runner import MissionConfig
    from flyanchor.mission.simrun import run_simulated_mission

    report = run_simulated_mission("cliff", 0, detector="oracle", camera_rate_hz=10.0, faults="frame_drop=0.5",
                                   mission_config=MissionConfig(camera_loss_timeout_s=0.3))
    f = report["failure"]
    assert f is not None and f["anchor"] == 0 and "camera_loss_timeout_s" in f["reason"], f
    assert report["anchors"][0]["max_camera_gap_s"] > 0.3
    assert report["safe_state"]["all_down"] is True
