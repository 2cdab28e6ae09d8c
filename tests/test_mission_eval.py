"""``flyanchor eval``: statistics, failure counts and goals over per-seed reports; the command line of
``run`` / ``eval`` (defaults, seeds, the udp link refused, unknown detectors refused), without simulating."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import pytest

from flyanchor.cli import build_parser, main
from flyanchor.mission.evaluate import evaluate, stats, summarise_runs
from flyanchor.mission.report import check_report, to_json_safe, write_json


def _report(seed: int, *, success: bool, pos: list[float], rmse: list[float | None], tension: float,
            paid: float = 4.0, failure: dict | None = None) -> dict[str, Any]:
    return {
        "scenario": "cliff", "seed": seed, "link": "sim", "detector": "oracle", "success": success,
        "sim_time_s": 70.0 + seed, "wall_time_s": 100.0, "failure": failure,
        "wires": [{"anchor": i, "target": i, "tied": success, "wrap_turns": 1.2 if success else 0.1, "time_to_tie_s": 20.0}
                  for i in range(len(rmse))],
        "targets": [{"id": i, "label": "bar", "position_error_m": p, "axis_error_deg": 10 * p, "radius_error_m": 0.001}
                    for i, p in enumerate(pos)],
        "anchors": [{"id": i, "position_rmse_m": r, "max_error_m": None if r is None else 2 * r} for i, r in enumerate(rmse)],
        "drive": {"completed": failure is None, "displacement_m": 0.5, "max_tension_n": tension, "max_paid_out_m": paid},
    }


def test_summary_counts_successes_failures_and_errors_against_the_goals() -> None:
    runs = [
        _report(0, success=True, pos=[0.004, 0.010], rmse=[0.02, 0.03], tension=120.0),
        _report(1, success=False, pos=[0.030], rmse=[None], tension=50.0,
                failure={"phase": "recognise", "anchor": 0, "reason": "anchor 0 never recognised"}),
        _report(2, success=False, pos=[0.006, 0.008], rmse=[0.04, float("nan")], tension=190.0, paid=5.5,
                failure={"phase": "recognise", "anchor": 0, "reason": "anchor 0 never recognised"}),
        _report(3, success=False, pos=[], rmse=[], tension=0.0,
                failure={"phase": "plan", "anchor": 1, "reason": "target 2 out of wire reach"}),
    ]
    s = summarise_runs(runs)
    assert s["n_runs"] == 4 and s["successes"] == 1 and s["success_rate"] == 0.25 and s["seeds"] == [0, 1, 2, 3]
    assert s["wires_tied"] == 2 and s["wires_total"] == 5
    assert s["wires_on_non_targets"] == 0  # reports without target_real count as real
    runs[0]["wires"][1]["target_real"] = False  # flown to a target that is none of the scene's
    assert summarise_runs(runs)["wires_on_non_targets"] == 1
    runs[0]["wires"][1]["target_real"] = True
    assert s["fault_detection_s"]["n"] == 0 and s["failed_all_down"] == 0
    lost = _report(4, success=False, pos=[0.004], rmse=[0.02], tension=1.0,
                   failure={"phase": "tie 0", "anchor": 0, "reason": "drone 0 lost", "sim_time_s": 41.0})
    lost.update(faults={"events": [{"kind": "vo_freeze", "anchor": 0, "t_s": 40.0}]}, safe_state={"all_down": True})
    s2 = summarise_runs([*runs, lost])
    assert s2["fault_detection_s"]["max"] == pytest.approx(1.0) and s2["fault_detection_s"]["n"] == 1
    assert s2["failed_all_down"] == 1
    assert s["target_position_error_m"]["median"] == pytest.approx(0.008) and s["target_position_error_m"]["max"] == 0.03
    assert s["target_position_error_m"]["n"] == 5
    rm = s["anchor_position_rmse_m"]
    assert rm["n"] == 3 and rm["n_missing"] == 2 and rm["max"] == 0.04 and rm["median"] == 0.03
    assert s["max_tension_n"]["max"] == 190.0 and s["max_paid_out_m"]["max"] == 5.5
    assert s["failure_phases"] == {"recognise": 2, "plan": 1}
    assert s["failure_reasons"] == {"recognise: anchor 0 never recognised": 2, "plan: target 2 out of wire reach": 1}
    assert [f["seed"] for f in s["failures"]] == [1, 2, 3]
    g = s["goals"]
    assert g["success_rate"]["met"] is False and g["target_position_error_m"]["met"] is True
    assert g["max_tension_n"]["met"] is False and g["max_paid_out_m"]["met"] is False and g["anchor_position_rmse_m"]["met"] is True
    assert len(s["runs"]) == 4
    json.dumps(to_json_safe(s), allow_nan=False)  # strict JSON possible


def test_stats_and_report_checker_reject_and_skip_what_they_must() -> None:
    assert stats([]) == {"median": None, "p90": None, "max": None, "mean": None, "n": 0, "n_missing": 0}
    assert stats([1.0, None, math.inf, 3.0])["median"] == 2.0
    good = _report(0, success=True, pos=[0.01], rmse=[0.02], tension=10.0)
    assert check_report(good) is good
    for field, bad in (("success", "yes"), ("failure", {"phase": "scan"}), ("wires", [{"anchor": 0}])):
        r = dict(good)
        r[field] = bad
        with pytest.raises(ValueError, match=field):
            check_report(r)
    r = dict(good)
    del r["seed"]
    with pytest.raises(ValueError, match="'seed'"):
        check_report(r)
    with pytest.raises(ValueError, match=r"runs\[0\]"):
        summarise_runs([{"seed": 0}])


def test_evaluate_records_a_crashing_seed_and_goes_on() -> None:
    def run_one(seed: int) -> dict[str, Any]:
        if seed == 6:
            raise RuntimeError("renderer lost")
        return _report(seed, success=True, pos=[0.01], rmse=[0.02], tension=10.0)

    seen: list[int] = []
    s = evaluate(run_one, [5, 6, 7], on_run=lambda seed, r: seen.append(seed))
    assert seen == [5, 6, 7] and s["successes"] == 2
    assert s["failures"] == [{"seed": 6, "phase": "error", "anchor": None, "reason": "RuntimeError: renderer lost"}]
    with pytest.raises(ValueError, match="seeds"):
        evaluate(run_one, [])


def test_write_json_is_strict(tmp_path: Path) -> None:
    p = write_json({"a": float("nan"), "b": (1, 2), "c": Path("x/y")}, tmp_path / "sub" / "r.json")
    assert json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(f"non-standard constant {c}")) == \
        {"a": None, "b": [1, 2], "c": "x/y"}


def test_command_line_defaults_match_the_issue(tmp_path: Path, monkeypatch) -> None:
    import flyanchor.mission.cli as mcli
    from flyanchor.mission.recorder import RecordingConfig

    calls: list[dict[str, Any]] = []

    def fake(scene: str, seed: int, **kw: Any) -> dict[str, Any]:
        calls.append({"scene": scene, "seed": seed, **kw})
        return _report(seed, success=True, pos=[0.01], rmse=[0.02], tension=10.0)

    monkeypatch.setattr(mcli, "run_simulated_mission", fake)
    assert main(["run", "--out", str(tmp_path / "a")]) == 0
    c = calls[-1]
    assert (c["scene"], c["seed"], c["detector"], c["link"], c["out_dir"]) == ("four_frames", 0, "yolo", "sim", tmp_path / "a")
    assert c["record"] == RecordingConfig() and c["figures"] is True and c["realtime"] is False
    assert main(["run", "tree", "--seed", "3", "--detector", "oracle", "--no-record", "--no-figures", "--realtime",
                 "--out", str(tmp_path / "b")]) == 0
    c = calls[-1]
    assert (c["scene"], c["seed"], c["detector"], c["record"], c["figures"], c["realtime"]) == ("tree", 3, "oracle", None, False, True)
    e = build_parser().parse_args(["eval", "tree", "--seeds", "4", "--seed-start", "3", "--out", "x.json"])
    assert (e.scenes, e.seeds, e.seed_start, e.out, e.detector, e.link) == (["tree"], 4, 3, "x.json", "yolo", "sim")
    assert (e.jobs, e.cluster, e.runs_dir, e.threads) == (None, None, None, 1)  # None: as many workers as cores
    assert build_parser().parse_args(["eval"]).scenes == []  # no scene: four_frames


def test_default_detector_is_the_shipped_yolo_model() -> None:
    from flyanchor.mission.simrun import resolve_detector_spec

    name, path = resolve_detector_spec("yolo")
    assert name == "yolo" and path is not None and path.name == "flyanchor_yolo11n_320x192.onnx" and path.is_file()
    assert resolve_detector_spec("oracle") == ("oracle", None)
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        resolve_detector_spec("missing.onnx")


def test_unknown_link_and_detector_are_refused_before_anything_runs(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    with pytest.raises(SystemExit):  # argparse: --link is sim or udp
        main(["run", "cliff", "--link", "serial", "--out", str(out)])
    assert "serial" in capsys.readouterr().err
    assert main(["run", "cliff", "--detector", str(tmp_path / "nope.onnx"), "--out", str(out)]) == 2
    assert "nope.onnx" in capsys.readouterr().out
    assert main(["eval", "cliff", "--detector", str(tmp_path / "nope.onnx"), "--seeds", "1", "--out", str(tmp_path / "e.json")]) == 2
    assert not out.exists() and not (tmp_path / "e.json").exists()


def test_eval_command_runs_the_seeds_and_writes_the_summary(tmp_path: Path, monkeypatch) -> None:
    import flyanchor.mission.eval_parallel as mcli
    from flyanchor.mission.eval_parallel import THREAD_ENV_VARS

    for v in THREAD_ENV_VARS:  # --jobs 1 runs in this process and pins its thread pools; restored afterwards
        monkeypatch.setenv(v, os.environ.get(v, "1"))

    calls: list[dict[str, Any]] = []

    def fake(scene: str, seed: int, **kw: Any) -> dict[str, Any]:
        calls.append({"scene": scene, "seed": seed, **kw})
        ok = seed % 2 == 0
        return _report(seed, success=ok, pos=[0.01 * (seed + 1)], rmse=[0.02], tension=100.0,
                       failure=None if ok else {"phase": "tension", "anchor": 0, "reason": "timeout after 60 s"})

    monkeypatch.setattr(mcli, "run_simulated_mission", fake)
    out = tmp_path / "eval.json"
    rc = main(["eval", "cliff", "--seeds", "3", "--seed-start", "4", "--detector", "oracle", "--jobs", "1", "--out", str(out)])
    assert rc == 1  # not every seed succeeded
    assert [c["seed"] for c in calls] == [4, 5, 6] and all(c["scene"] == "cliff" and c["detector"] == "oracle" for c in calls)
    assert all(c["out_dir"] is None and c["record"] is None for c in calls)  # no per-seed outputs without --runs-dir
    s = json.loads(out.read_text())
    assert s["seeds"] == [4, 5, 6] and s["success_rate"] == pytest.approx(2 / 3) and len(s["runs"]) == 3
    assert s["failure_reasons"] == {"tension: timeout after 60 s": 1}
    assert s["target_position_error_m"]["max"] == pytest.approx(0.07)


def test_progress_display_shows_the_phase_and_each_anchor() -> None:
    import io
    from types import SimpleNamespace

    from rich.console import Console

    from flyanchor.mission.progress import MissionProgress

    class Winch:
        def __init__(self, paid: float) -> None:
            self.paid = paid

        def read(self) -> SimpleNamespace:
            return SimpleNamespace(paid_out_m=self.paid, tension_n=3.25)

    seq = SimpleNamespace(done=False, index=2, n_waypoints=6)
    anchors = [SimpleNamespace(index=0, state="tying", target_id=1, sequencer=seq, ekf=SimpleNamespace(n_camera_accepted=42)),
               SimpleNamespace(index=1, state="parked", target_id=None, sequencer=None, ekf=SimpleNamespace(n_camera_accepted=0))]
    rig = SimpleNamespace(time_s=12.5, on_wait=[], winches=[Winch(2.5), Winch(0.8)])
    runner = SimpleNamespace(phase="tie 0,1", anchors=anchors)
    buf = io.StringIO()
    with MissionProgress(Console(file=buf, width=120, force_terminal=False), "test run") as display:
        display.attach(rig, runner)
        assert rig.on_wait == [display.update]
        display.message("12.5 s  tie 0,1")
        rig.on_wait[0]()
    text = buf.getvalue()
    assert "12.5 s  tie 0,1" in text and "phase tie 0,1" in text and "sim 12.5 s" in text
    row0 = next(line for line in text.splitlines() if "tying" in line)
    assert "2/6" in row0 and "42" in row0 and "2.50" in row0 and "3.2" in row0
    assert any("parked" in line and "0.80" in line for line in text.splitlines())
    with pytest.raises(ValueError, match="refresh_s"):
        MissionProgress(Console(file=io.StringIO()), "x", refresh_s=0.0)
