"""The mission report (``DIR/report.json``): its required fields, a checker, and strict JSON output.

Required (issue 5), all errors against the simulator's truth:

* ``scenario``, ``seed``, ``link`` (``sim``), ``detector`` (``yolo`` / ``oracle`` / a model path),
  ``success`` (every wire tied and the drive phase completed), ``sim_time_s``, ``wall_time_s``;
* ``wires`` [{``anchor``, ``target``, ``tied``, ``wrap_turns``, ``time_to_tie_s``}];
* ``targets`` [{``id``, ``label``, ``position_error_m``, ``axis_error_deg``, ``radius_error_m``}];
* ``anchors`` [{``id``, ``position_rmse_m``, ``max_error_m``}] (RMSE / max while tying; null when the
  anchor never tied);
* ``drive`` {``completed``, ``displacement_m``, ``max_tension_n``};
* ``failure``: null or {``phase``, ``anchor``, ``reason``} (a simulated run adds ``sim_time_s``: when it failed).

Extra fields (``phases``, ``safe_state``, ``outputs``, ``versions`` — what the run ran with, see
:mod:`flyanchor.mission.versions` — per-entry extras) are allowed. JSON is written
strictly: NaN / ±inf become null (plain :func:`json.dumps` would write the non-standard ``NaN``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["REQUIRED", "check_report", "to_json_safe", "write_json"]

#: Required top-level fields, and the required keys of list entries / sub-objects.
REQUIRED: dict[str, tuple[str, ...]] = {
    "": ("scenario", "seed", "link", "detector", "success", "sim_time_s", "wall_time_s", "wires", "targets",
         "anchors", "drive", "failure"),
    "wires": ("anchor", "target", "tied", "wrap_turns", "time_to_tie_s"),
    "targets": ("id", "label", "position_error_m", "axis_error_deg", "radius_error_m"),
    "anchors": ("id", "position_rmse_m", "max_error_m"),
    "drive": ("completed", "displacement_m", "max_tension_n"),
    "failure": ("phase", "anchor", "reason"),
}


def check_report(report: Any) -> dict[str, Any]:
    """Raise :class:`ValueError` naming the first missing / mistyped field of ``report``; return it."""
    if not isinstance(report, dict):
        raise ValueError(f"report must be a dict, got {type(report).__name__}")
    for key in REQUIRED[""]:
        if key not in report:
            raise ValueError(f"report lacks the field {key!r}")
    if not isinstance(report["success"], bool):
        raise ValueError(f"report['success'] must be a bool, got {report['success']!r}")
    for key in ("wires", "targets", "anchors"):
        if not isinstance(report[key], list):
            raise ValueError(f"report[{key!r}] must be a list, got {type(report[key]).__name__}")
        for i, entry in enumerate(report[key]):
            missing = [k for k in REQUIRED[key] if not isinstance(entry, dict) or k not in entry]
            if missing:
                raise ValueError(f"report[{key!r}][{i}] lacks {missing}")
    if not isinstance(report["drive"], dict) or any(k not in report["drive"] for k in REQUIRED["drive"]):
        raise ValueError(f"report['drive'] must hold {list(REQUIRED['drive'])}, got {report['drive']!r}")
    f = report["failure"]
    if f is not None and (not isinstance(f, dict) or any(k not in f for k in REQUIRED["failure"])):
        raise ValueError(f"report['failure'] must be null or hold {list(REQUIRED['failure'])}, got {f!r}")
    return report


def to_json_safe(x: Any) -> Any:
    """Copy of ``x`` with numpy types → Python, tuples → lists, Paths → str, non-finite floats → None."""
    if isinstance(x, dict):
        return {str(k): to_json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_json_safe(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(data: Any, path: str | Path) -> Path:
    """Write ``data`` as strict, indented JSON to ``path`` (parents created; atomic replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_json_safe(data), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path
