"""``flyanchor eval``: the simulated mission over several seeds → success rate, error statistics, failures.

:func:`summarise_runs` turns per-seed reports (``flyanchor run``'s ``report.json`` dicts) into the
summary; :func:`evaluate` runs the seeds and summarises them. Error statistics are over every target
/ anchor / run of all seeds (``median``, ``p90``, ``max``, ``n``; ``None`` values — e.g. an anchor that
never tied has no RMSE — are left out and counted in ``n_missing``). Failures are counted by phase and
by ``"phase: reason"``. ``goals`` compares the figures with the issue's goals (success ≥ 95 %, target
position error ≤ 2 cm and axis error ≤ 3° median, anchor RMSE ≤ 5 cm while tying, tension ≤ 180 N,
wire ≤ 5.3 m).

:func:`summarise_evaluation` is the eval JSON of one or several scenes (see its docstring);
:func:`error_report` is the report of a run that raised or whose worker died (phase ``error``).
"""

from __future__ import annotations

import math
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from flyanchor.limits import CUBIX_MAX_TENSION_N, CUBIX_MAX_WIRE_LENGTH_M

__all__ = ["GOALS", "error_report", "evaluate", "stats", "summarise_evaluation", "summarise_runs"]

#: Goals of the issue: (figure, statistic, comparison, bound).
GOALS: dict[str, tuple[str, str, str, float]] = {
    "success_rate": ("success_rate", "value", ">=", 0.95),
    "target_position_error_m": ("target_position_error_m", "median", "<=", 0.02),
    "target_axis_error_deg": ("target_axis_error_deg", "median", "<=", 3.0),
    "anchor_position_rmse_m": ("anchor_position_rmse_m", "max", "<=", 0.05),
    "max_tension_n": ("max_tension_n", "max", "<=", CUBIX_MAX_TENSION_N),
    "max_paid_out_m": ("max_paid_out_m", "max", "<=", CUBIX_MAX_WIRE_LENGTH_M),
}


def stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """``median``, ``p90``, ``max``, ``mean`` and ``n`` of the finite values; ``n_missing`` counts None / non-finite."""
    vals = list(values)
    v = np.array([x for x in vals if x is not None and isinstance(x, (int, float)) and math.isfinite(x)], dtype=float)
    missing = len(vals) - int(v.size)
    if not v.size:
        return {"median": None, "p90": None, "max": None, "mean": None, "n": 0, "n_missing": missing}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max()),
            "mean": float(v.mean()), "n": int(v.size), "n_missing": missing}


def _check_report(i: int, r: Any) -> dict[str, Any]:
    if not isinstance(r, dict):
        raise ValueError(f"runs[{i}] must be a report dict, got {type(r).__name__}")
    for key in ("seed", "success", "wires", "targets", "anchors", "drive", "failure"):
        if key not in r:
            raise ValueError(f"runs[{i}] (seed {r.get('seed')!r}) lacks the report field {key!r}")
    return r


def _fault_detection_s(report: dict[str, Any]) -> float | None:
    """Simulated seconds from the first timed fault (``faults.events``) to the failure naming its drone
    (None: no timed fault, or no such failure)."""
    events = (report.get("faults") or {}).get("events") or []
    f = report.get("failure") or {}
    if not events or f.get("sim_time_s") is None or f.get("anchor") != events[0].get("anchor"):
        return None
    return float(f["sim_time_s"]) - float(events[0]["t_s"])


def summarise_runs(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summary of per-seed reports; see the module docstring. ``runs`` may be empty (rates are then None)."""
    runs = [_check_report(i, r) for i, r in enumerate(runs)]
    n = len(runs)
    wires = [w for r in runs for w in r["wires"]]
    failures = [r["failure"] for r in runs if r["failure"]]
    by_phase = Counter(str(f.get("phase")) for f in failures)
    by_reason = Counter(f"{f.get('phase')}: {f.get('reason')}" for f in failures)
    summary: dict[str, Any] = {
        "scenario": runs[0].get("scenario") if n else None,
        "detector": runs[0].get("detector") if n else None,
        "link": runs[0].get("link") if n else None,
        "seeds": [r["seed"] for r in runs],
        "n_runs": n,
        "successes": int(sum(bool(r["success"]) for r in runs)),
        "success_rate": float(np.mean([bool(r["success"]) for r in runs])) if n else None,
        "wires_tied": int(sum(bool(w["tied"]) for w in wires)),
        "wires_total": len(wires),
        "wire_tie_rate": (sum(bool(w["tied"]) for w in wires) / len(wires)) if wires else None,
        # wires flown to a target that is none of the scene's (reports without the field count as real)
        "wires_on_non_targets": int(sum(w.get("target_real") is False for w in wires)),
        "drive_completed": int(sum(bool(r["drive"].get("completed")) for r in runs)),
        "target_position_error_m": stats(t.get("position_error_m") for r in runs for t in r["targets"]),
        "target_axis_error_deg": stats(t.get("axis_error_deg") for r in runs for t in r["targets"]),
        "target_radius_error_m": stats(t.get("radius_error_m") for r in runs for t in r["targets"]),
        "anchor_position_rmse_m": stats(a.get("position_rmse_m") for r in runs for a in r["anchors"]),
        "anchor_max_error_m": stats(a.get("max_error_m") for r in runs for a in r["anchors"]),
        "wrap_turns": stats(w.get("wrap_turns") for w in wires),
        "time_to_tie_s": stats(w.get("time_to_tie_s") for w in wires),
        "max_tension_n": stats(r["drive"].get("max_tension_n") for r in runs),
        "max_paid_out_m": stats(r["drive"].get("max_paid_out_m") for r in runs),
        "displacement_m": stats(r["drive"].get("displacement_m") for r in runs),
        "sim_time_s": stats(r.get("sim_time_s") for r in runs),
        "wall_time_s": stats(r.get("wall_time_s") for r in runs),
        "failures": [{"seed": r["seed"], **r["failure"]} for r in runs if r["failure"]],
        # with --faults: how long after the first timed fault its drone was found lost [s], and the
        # failed runs that ended with every drone down
        "fault_detection_s": stats(_fault_detection_s(r) for r in runs),
        "failed_all_down": int(sum(bool(r["failure"]) and bool((r.get("safe_state") or {}).get("all_down"))
                                   for r in runs)),
        "failure_phases": dict(by_phase.most_common()),
        "failure_reasons": dict(by_reason.most_common()),
    }
    goals = {}
    for name, (key, stat, op, bound) in GOALS.items():
        value = summary[key] if stat == "value" else (summary[key] or {}).get(stat)
        met = None if value is None else (value >= bound if op == ">=" else value <= bound)
        goals[name] = {"statistic": stat, "value": value, "goal": f"{op} {bound:g}", "met": met}
    summary["goals"] = goals
    summary["runs"] = list(runs)
    return summary


def error_report(seed: int, reason: str, wall_time_s: float, *, scenario: str | None = None,
                 traceback_text: str | None = None) -> dict[str, Any]:
    """The report of a run that produced none (it raised, or its worker process died): not successful,
    failure phase ``"error"`` with ``reason``; ``wall_time_s`` [s] until that was known."""
    report: dict[str, Any] = {"seed": int(seed), "success": False, "wires": [], "targets": [], "anchors": [],
                              "drive": {"completed": False}, "wall_time_s": float(wall_time_s),
                              "failure": {"phase": "error", "anchor": None, "reason": reason}}
    if scenario is not None:
        report = {"scenario": scenario, **report}
    if traceback_text is not None:
        report["traceback"] = traceback_text
    return report


def summarise_evaluation(runs_by_scene: dict[str, Sequence[dict[str, Any]]],
                         versions: dict[str, Any] | None = None) -> dict[str, Any]:
    """The eval JSON of ``runs_by_scene`` (scene name → its per-seed reports, each list in seed order).

    One scene: :func:`summarise_runs` of its runs (the layout ``flyanchor eval SCENE`` always wrote) plus
    ``versions``. Several scenes: ``{"scenes": [names in the given order], "n_runs", "successes",
    "success_rate"`` (over every run of every scene), ``"summaries": {scene: summarise_runs(...)}``,
    ``"versions"}``; each scene's summary holds its own statistics, failures, goals and runs.
    """
    if not runs_by_scene:
        raise ValueError(f"runs_by_scene must name at least one scene, got {runs_by_scene!r}")
    if len(runs_by_scene) == 1:
        (runs,) = runs_by_scene.values()
        return {**summarise_runs(runs), "versions": versions}
    summaries = {scene: summarise_runs(runs) for scene, runs in runs_by_scene.items()}
    n = sum(s["n_runs"] for s in summaries.values())
    successes = sum(s["successes"] for s in summaries.values())
    return {"scenes": list(summaries), "n_runs": n, "successes": successes,
            "success_rate": successes / n if n else None, "summaries": summaries, "versions": versions}


def evaluate(run_one: Callable[[int], dict[str, Any]], seeds: Sequence[int],
             on_run: Callable[[int, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Call ``run_one(seed)`` for each seed (a report dict) and summarise. An exception in one seed is
    recorded as that seed's failure (phase ``"error"``) and the evaluation goes on; KeyboardInterrupt stops it."""
    if not seeds:
        raise ValueError(f"seeds must not be empty, got {list(seeds)!r}")
    runs = []
    for seed in seeds:
        t0 = time.perf_counter()
        try:
            report = run_one(int(seed))
        except Exception as exc:  # noqa: BLE001 - one broken seed must not hide the others
            report = error_report(int(seed), f"{type(exc).__name__}: {exc}", time.perf_counter() - t0,
                                  traceback_text=traceback.format_exc(limit=8))
        runs.append(report)
        if on_run is not None:
            on_run(int(seed), report)
    return summarise_runs(runs)


def write_summary(summary: dict[str, Any], path: str | Path) -> Path:
    """Write ``summary`` as strict JSON (non-finite numbers → null) to ``path`` (atomic replace)."""
    from flyanchor.mission.report import write_json

    return write_json(summary, path)
