"""Determinism: one short simulated mission run twice from the same install, each in a fresh process
(``flyanchor run``), gives the same report field by field — every estimate, error, phase time and
failure — except the wall-clock times, and the same recorded trace.

The mission: cliff seed 1, oracle boxes, camera at 5 Hz, one scan view, a winch holding 1.5 m of wire.
The scan builds the bar's target from the rendered depth and the plan refuses it as out of wire reach
(a few simulated seconds). What differs between two runs of it would differ in every evaluation.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flyanchor.mission.eval_store import read_json

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Fields where ``a`` and ``b`` differ (dotted paths), wall-clock times (keys naming ``wall``) excepted."""
    if isinstance(a, dict) and isinstance(b, dict):
        def sub(k: Any) -> str:
            return f"{path}.{k}" if path else str(k)

        out = [f"{sub(k)}: only in one" for k in sorted(set(a) ^ set(b), key=str)]
        for k in sorted(set(a) & set(b), key=str):
            if "wall" not in str(k):
                out += differences(a[k], b[k], sub(k))
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} entries"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    return [] if a == b and type(a) is type(b) else [f"{path}: {a!r} vs {b!r}"]


def test_differences_names_the_field_and_skips_wall_times() -> None:
    a = {"seed": 1, "wall_time_s": 2.0, "targets": [{"position_error_m": 0.004}], "phases": [["scan", 0.5]]}
    assert differences(a, {**a, "wall_time_s": 9.0}) == []
    assert differences(a, {**a, "targets": [{"position_error_m": 0.005}]}) == ["targets[0].position_error_m: 0.004 vs 0.005"]
    assert differences(a, {**a, "seed": 1.0}) == ["seed: 1 vs 1.0"]
    assert differences(a, {**a, "phases": [["scan", 0.5], ["plan", 1.0]]}) == ["phases: 1 vs 2 entries"]


def test_one_short_mission_twice_gives_the_same_report(tmp_path: Path) -> None:
    stack, mission = tmp_path / "stack.yaml", tmp_path / "mission.yaml"
    stack.write_text("wire_drive:\n  max_length_m: 1.5\n", encoding="utf-8")
    mission.write_text("scan_aims_cubix: [[2.0, 0.0, 1.4]]\nscan_views_deg: [[0.0, 0.0]]\nrecognise_timeout_s: 2.0\n"
                       "wire_margin_m: 0.0\n", encoding="utf-8")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    procs = [subprocess.Popen([sys.executable, "-m", "flyanchor.cli", "run", "cliff", "--seed", "1", "--detector", "oracle",
                               "--camera-rate-hz", "5", "--config", str(stack), "--mission", str(mission), "--no-record",
                               "--no-figures", "--out", str(tmp_path / name)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
             for name in ("a", "b")]
    for p in procs:
        out, _ = p.communicate(timeout=600)
        assert p.returncode == 1, out  # the plan refuses the target: not a success, but a complete report
    a, b = read_json(tmp_path / "a" / "report.json"), read_json(tmp_path / "b" / "report.json")
    assert a["failure"]["phase"] == "plan" and "out of wire reach" in a["failure"]["reason"], a["failure"]
    assert a["targets"] and a["phases"] and a["versions"]["numpy"] == np.__version__
    assert differences(a, b) == []
    ta, tb = np.load(tmp_path / "a" / "trace.npz"), np.load(tmp_path / "b" / "trace.npz")
    assert sorted(ta.files) == sorted(tb.files) and ta.files
    for name in ta.files:
        if "wall" not in name:
            np.testing.assert_array_equal(ta[name], tb[name], err_msg=name)
