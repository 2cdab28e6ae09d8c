"""MissionProfiler books wall time to the mission's phases and the world's parts (``run --profile``)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from flyanchor.mission.profiling import PROFILE_PARTS, MissionProfiler, phase_group
from flyanchor.mission.simrun import run_simulated_mission


class _FakeRig:
    """A rig whose world's clock and part timings the test sets by hand."""

    def __init__(self) -> None:
        self.world = SimpleNamespace(t=0.0, step_timing=None)
        self.on_wait: list = []

    def wait(self, sim_s: float, parts_s: dict[str, float], wall_s: float) -> None:
        time.sleep(wall_s)
        self.world.t += sim_s
        for k, v in parts_s.items():
            self.world.step_timing[k] = self.world.step_timing.get(k, 0.0) + v
        for cb in self.on_wait:
            cb()


def test_phase_group_is_the_first_word() -> None:
    assert phase_group("tie 0,2") == "tie"
    assert phase_group("drive up return") == "drive"
    assert phase_group("scan") == "scan"
    assert phase_group("") == "init"


def test_wall_time_is_booked_to_the_phase_and_part_it_was_spent_in() -> None:
    rig, runner = _FakeRig(), SimpleNamespace(phase="scan")
    prof = MissionProfiler()
    prof.attach(rig, runner)
    assert rig.world.step_timing is not None  # the world now times its parts into the profiler
    rig.wait(0.5, {"wires": 0.01, "render": 0.002, "frames": 3.0}, 0.02)
    rig.wait(0.5, {"wires": 0.01}, 0.02)
    runner.phase = "tie 0,2"
    rig.wait(2.0, {"wires": 0.04, "mujoco": 0.004, "render": 0.006, "frames": 10.0}, 0.06)
    s = prof.summary()
    assert set(s["phases"]) == {"scan", "tie"}
    scan, tie, total = s["phases"]["scan"], s["phases"]["tie"], s["total"]
    assert scan["sim_s"] == pytest.approx(1.0) and tie["sim_s"] == pytest.approx(2.0) and total["sim_s"] == pytest.approx(3.0)
    assert scan["ms_per_sim_s_wires"] == pytest.approx(20.0) and tie["ms_per_sim_s_wires"] == pytest.approx(20.0)
    assert tie["ms_per_sim_s_mujoco"] == pytest.approx(2.0) and scan["ms_per_sim_s_mujoco"] == 0.0
    assert scan["frames_per_sim_s"] == pytest.approx(3.0) and tie["frames_per_sim_s"] == pytest.approx(5.0)
    assert scan["wall_s"] >= 0.04 and tie["wall_s"] >= 0.06  # slept
    for f in (scan, tie, total):
        parts = sum(f[f"ms_per_sim_s_{k}"] for k in PROFILE_PARTS)
        assert f["ms_per_sim_s_stack"] == pytest.approx(1e3 * f["wall_per_sim_s"] - parts)  # the rest of the wall time
        assert f["ms_per_sim_s_stack"] > 0.0
    assert total["wall_s"] == pytest.approx(scan["wall_s"] + tie["wall_s"])


def test_a_rig_without_a_simulated_world_cannot_be_profiled() -> None:
    with pytest.raises(ValueError, match="simulated rig"):
        MissionProfiler().attach(SimpleNamespace(on_wait=[]), SimpleNamespace(phase="scan"))


def test_profile_is_refused_outside_the_lockstep_sim_loop() -> None:
    with pytest.raises(ValueError, match="lockstep"):
        run_simulated_mission("cliff", 0, detector="oracle", sim_loop="pipelined", figures=False, profile=True)


def test_run_profile_outside_the_lockstep_sim_loop_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    from flyanchor.cli import main

    code = main(["run", "cliff", "--profile", "--sim-loop", "pipelined", "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out.strip()
    assert code == 2
    assert out.count("\n") == 0 and "--profile" in out and "pipelined" in out
    assert not (tmp_path / "run" / "report.json").exists()
