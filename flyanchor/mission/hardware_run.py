"""``flyanchor run --hardware CONFIG``: the mission (:class:`~flyanchor.mission.runner.MissionRunner`)
on real devices through a hardware registry.

Sequence (:func:`run_hardware_mission`):

1. validate the registry (:func:`~flyanchor.hardware.config.load_hardware_config`), the stack config and
   the detector (a YOLO ONNX model: the oracle exists only in the simulator);
2. build the :class:`~flyanchor.mission.hardware_rig.HardwareRig` — config problems (a missing section, no
   winch / head driver configured, a helipad outside the geofence) stop here, naming the field;
3. inside a :class:`~flyanchor.hardware.safety.SafetyGuard` (SIGTERM → SafetyStop): reach the devices
   (connect the drones, start the camera, read the winches — nothing moves), preflight (battery, winch
   faults), then a **confirmation prompt** (skipped with ``yes=True`` / ``--yes``) — declined, nothing
   has moved and the run ends;
4. run the mission with extra safety checks on the rig: every airborne drone's dead-reckoned position,
   every anchor's fused estimate and every planned waypoint must lie inside ``limits.geofence_world``
   (else :class:`~flyanchor.mission.hardware_rig.SafetyAbort`: the mission stops, every drone lands, the report's
   failure is ``{"phase": "geofence", "anchor": i, "reason": ..., "during": <mission phase>}``);
5. whatever happens — a failed phase, a geofence abort, Ctrl-C, any exception — every drone lands and
   every winch holds (runner, rig and guard each make sure), the telemetry recording is flushed and
   ``OUT/report.json`` is written with the failure; the exception is then re-raised.

Outputs in ``out_dir``: ``report.json`` (config, preflight, phases, failure, safety actions, per-drone
link statistics, targets and anchors as the stack estimated them — there is no truth on hardware) and
``telemetry.jsonl`` (one line per control tick: rig time [s], phase, each drone's odometry
[m, m/s, rad; odom frame] and fused estimate [m; world], each winch's length [m] and tension [N], the
head angles [rad]).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from flyanchor.hardware.config import Geofence, HardwareConfig, load_hardware_config

__all__ = ["HardwareSetupError", "TelemetryRecorder", "cmd_run_hardware", "mission_geofence_guard", "run_hardware_mission"]


class HardwareSetupError(ValueError):
    """The hardware mission could not start (config, driver, device); nothing moved. The report is written."""


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n", encoding="utf-8")
    tmp.replace(path)


def _json_default(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)


def _round(v: Any, nd: int = 4) -> Any:
    return np.round(np.asarray(v, dtype=np.float64), nd).tolist()


# ---------------------------------------------------------------------------------- recording
class TelemetryRecorder:
    """JSON lines at ``path``, one per :meth:`record`, line-buffered (each line reaches the OS at once);
    :meth:`close` flushes and closes. A failing record is counted in :attr:`errors`, never raised (the
    recording must not stop a flight)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = self.path.open("w", encoding="utf-8", buffering=1)
        self.lines = 0
        self.errors = 0
        self.last_error: str | None = None

    def record(self, rig: Any, runner: Any) -> None:
        """One line: rig time, phase, drones (odometry, fused estimate), winches, head angles."""
        if self._f is None:
            return
        try:
            drones = []
            for i, d in enumerate(rig.drones):
                entry: dict[str, Any] = {"name": d.name, "flying": bool(d.is_flying)}
                try:
                    p, v, yaw, _ = d.odometry()
                    entry.update(p_odom=_round(p), v_odom=_round(v), yaw_odom=round(float(yaw), 4))
                except Exception:
                    pass
                if runner is not None and i < len(runner.anchors):
                    a = runner.anchors[i]
                    entry["state"] = a.state
                    if a.ekf.initialized:
                        entry["p_world"] = _round(a.ekf.p_world)
                drones.append(entry)
            winches = []
            for w in rig.winches:
                paid, tension = w.read()
                winches.append({"exit": w.name, "paid_out_m": round(float(paid), 4), "tension_n": round(float(tension), 2)})
            pan, tilt = rig.head.angles()
            line = {"t_s": round(rig.time_s, 4), "phase": getattr(runner, "phase", None), "drones": drones,
                    "winches": winches, "head_rad": [round(float(pan), 4), round(float(tilt), 4)]}
            self._f.write(json.dumps(line) + "\n")
            self.lines += 1
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._f is not None:
            try:
                self._f.flush()
            finally:
                self._f.close()
                self._f = None


# ---------------------------------------------------------------------------------- mission guards
def mission_geofence_guard(runner: Any, geofence: Geofence) -> Callable[[], None]:
    """A rig guard: raises :class:`~flyanchor.mission.hardware_rig.SafetyAbort` ("geofence", anchor, reason) when a
    planned waypoint [m; world] or a flying anchor's fused EKF estimate [m; world] lies outside ``geofence``."""
    from flyanchor.mission.hardware_rig import SafetyAbort

    checked: set[int] = set()

    def guard() -> None:
        for a in runner.anchors:
            if a.path_world is not None and a.index not in checked:
                for j, p in enumerate(np.asarray(a.path_world, dtype=np.float64)):
                    if not geofence.contains(p):
                        raise SafetyAbort("geofence", a.index, f"planned waypoint {j} of anchor {a.index} at "
                                           f"{np.round(p, 3).tolist()} m [world] is outside the geofence "
                                           f"{list(geofence.min_xyz)}..{list(geofence.max_xyz)} m")
                checked.add(a.index)
            if a.ekf.initialized and a.state not in ("parked", "landed", "locked", "hanging"):
                p = a.ekf.p_world
                if not geofence.contains(p):
                    raise SafetyAbort("geofence", a.index, f"anchor {a.index} fused estimate {np.round(p, 3).tolist()} m "
                                       f"[world] is outside the geofence {list(geofence.min_xyz)}..{list(geofence.max_xyz)} m")

    return guard


# ---------------------------------------------------------------------------------- prompt
def _summary(cfg: HardwareConfig, rig: Any, pre: Mapping[str, Any]) -> str:
    g = cfg.limits.geofence_world
    lines = ["flyanchor run --hardware: about to run the mission on these devices", ""]
    for d, p in zip(cfg.drones, pre["drones"]):
        lines.append(f"  drone {d.name} {d.address}: battery {p['battery_pct']:.0f} %, helipad {d.helipad}, wire {d.winch_exit}")
    for w in pre["winches"]:
        lines.append(f"  winch {w['exit']}: {w['paid_out_m']:.3f} m paid out, {w['tension_n']:.1f} N")
    lines.append(f"  geofence [world]: {list(g.min_xyz)} .. {list(g.max_xyz)} m; any drone outside lands everything")
    T = rig.T_world_cubix()
    lines.append(f"  CubiX at {np.round(T[:3, 3], 3).tolist()} m [world] ({type(rig.pose_source).__name__})")
    if cfg.pose_source is not None and cfg.pose_source.backend == "static":
        lines.append("  pose_source static: CubiX's pose is not tracked; it must not move before the drive phase")
    action = getattr(rig.helipad_drive, "operator_action", None)
    if action:
        lines.append(f"  BEFORE CONFIRMING: {action}")
    lines += ["", "The head, the helipads, the winches and the drones will move. Ctrl-C lands every drone and holds every winch."]
    return "\n".join(lines)


def _confirmed(answer: str) -> bool:
    return answer.strip().lower() in ("y", "yes")


def _make_detector(detector: Any) -> Any:
    if not isinstance(detector, str):
        if not callable(getattr(detector, "detect", None)):
            raise HardwareSetupError(f"detector must be a Detector (detect(rgb) -> list[Detection]) or an ONNX path, got {detector!r}")
        return detector
    if detector == "oracle":
        raise HardwareSetupError("--detector oracle exists only in the simulator (it reads the scene's segmentation); "
                                 "give 'yolo' (the shipped model) or a YOLO ONNX model path")
    from flyanchor.detector.onnx_detector import YoloOnnxDetector, check_shipped_model, default_model_path

    try:
        path = check_shipped_model(default_model_path()) if detector == "yolo" else Path(detector)
        return YoloOnnxDetector(path)
    except (FileNotFoundError, ValueError) as exc:
        raise HardwareSetupError(f"--detector {detector!r}: {exc}") from exc


# ---------------------------------------------------------------------------------- the run
def run_hardware_mission(config_path: str | Path, *, out_dir: str | Path = "out/hardware", detector: Any = "yolo",
                         stack_config: str | Path | None = None, yes: bool = False,
                         confirm: Callable[[str], str] = input, show: Callable[[str], None] = print,
                         progress: Callable[[str], None] | None = None, mission: Any = None,
                         rig_options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run the mission on the devices of ``config_path`` and return the report (also written to
    ``out_dir/report.json``; see the module docstring).

    ``detector``: ``"yolo"`` (the shipped model), a YOLO ONNX path or a Detector object; ``stack_config``: stack YAML (None = default);
    ``yes``: skip the prompt; ``confirm(prompt) -> answer`` asks the operator ("y"/"yes" starts; EOF
    declines), ``show`` prints the summary; ``mission``: a :class:`~flyanchor.mission.runner.MissionConfig`
    (None = defaults); ``rig_options``: keyword arguments for :class:`~flyanchor.mission.hardware_rig.HardwareRig`
    (device injection, clock).

    Raises :class:`~flyanchor.config_loader.ConfigError` for an invalid registry / stack file,
    :class:`HardwareSetupError` when the mission cannot start (after writing the report); re-raises
    whatever interrupted a started mission (KeyboardInterrupt, SafetyStop, any exception) after every
    drone landed, every winch held and the report was written. A declined prompt or a failed phase is
    not an exception: see ``report["failure"]``.
    """
    from flyanchor.config import load_stack_config
    from flyanchor.hardware.protocols import DroneLinkError
    from flyanchor.mission.hardware_rig import HardwareRig, SafetyAbort
    from flyanchor.hardware.safety import SafetyGuard
    from flyanchor.mission.runner import MissionConfig, MissionRunner

    cfg = load_hardware_config(config_path)
    stack = load_stack_config(stack_config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _m: None)
    report: dict[str, Any] = {
        "link": "hardware", "config": str(config_path), "detector": detector if isinstance(detector, str) else type(detector).__name__,
        "started_unix_s": time.time(), "failure": None, "phases": [], "confirmed": False,
        "recording": "telemetry.jsonl"}
    recorder = TelemetryRecorder(out / "telemetry.jsonl")
    rig: HardwareRig | None = None
    runner: MissionRunner | None = None
    guard: SafetyGuard | None = None
    stage = "setup"
    wall0 = time.perf_counter()
    try:
        try:
            det = _make_detector(detector)
            from flyanchor.recognition.kernels import warm_up

            warm_up()  # compiled (or loaded) now, before any device is opened: the first frame does not stall
            rig = HardwareRig(cfg, pid=stack.pid, **dict(rig_options or {}))
        except HardwareSetupError:
            raise
        except ValueError as exc:
            raise HardwareSetupError(str(exc)) from exc
        with SafetyGuard(rig.drones, rig.all_winches, geofence=cfg.limits.geofence_world) as guard:
            try:
                rig.open()
            except (ValueError, DroneLinkError, RuntimeError, OSError) as exc:
                raise HardwareSetupError(f"cannot reach the devices: {exc}") from exc
            stage = "preflight"
            try:
                pre = rig.preflight()
            except (DroneLinkError, RuntimeError, OSError) as exc:
                raise HardwareSetupError(f"preflight: {exc}") from exc
            report["preflight"] = pre
            if pre["problems"]:
                report["failure"] = {"phase": "preflight", "anchor": None, "reason": "; ".join(pre["problems"])}
                say(f"preflight failed: {report['failure']['reason']}")
                return report
            stage = "confirm"
            if not yes:
                show(_summary(cfg, rig, pre))
                try:
                    answer = confirm("Type 'yes' to start the mission: ")
                except EOFError:
                    answer = ""
                if not _confirmed(answer):
                    report["failure"] = {"phase": "confirm", "anchor": None, "reason": "not confirmed by the operator; nothing moved"}
                    say("not confirmed: nothing moved")
                    return report
            report["confirmed"] = True
            runner = MissionRunner(rig, det, stack, mission or MissionConfig(), progress=progress)
            stage = "mission"
            rig.guards.append(mission_geofence_guard(runner, cfg.limits.geofence_world))
            rig.on_wait.append(lambda: recorder.record(rig, runner))
            log = runner.run()
            report["failure"] = log["failure"]
    except SafetyAbort as exc:  # geofence / link: everything landed (runner, guard, rig); a failed run, not a crash
        report["failure"] = {"phase": exc.phase, "anchor": exc.anchor, "reason": exc.reason,
                             "during": runner.phase if runner is not None else stage}
        say(f"ABORTED {exc}")
    except BaseException as exc:
        if report["failure"] is None:
            phase = runner.phase if runner is not None and stage == "mission" else stage
            report["failure"] = {"phase": phase, "anchor": None, "reason": f"{type(exc).__name__}: {exc}"}
        raise
    finally:
        if rig is not None:
            rig.close()
        recorder.close()
        report["wall_time_s"] = time.perf_counter() - wall0
        _finish_report(report, rig, runner, guard, recorder)
        _write_json(out / "report.json", report)
    return report


def _finish_report(report: dict[str, Any], rig: Any, runner: Any, guard: Any, recorder: TelemetryRecorder) -> None:
    """Fill in what the stack knows (no truth on hardware) and what the safety layers did."""
    try:
        report["recording_lines"] = recorder.lines
        report["recording_errors"] = recorder.errors
        report["safety"] = {"rig": list(rig.events) if rig is not None else [],
                            "guard_actions": list(guard.actions) if guard is not None else [],
                            "guard_errors": list(guard.errors) if guard is not None else [],
                            "guard_exit": guard.exit_reason if guard is not None else None}
        if rig is not None:
            report["drones"] = []
            for d in rig.drones:
                inner = d.inner
                report["drones"].append({
                    "name": d.name, "rc_limited": d.rc_limited,
                    **{k: getattr(inner, k) for k in ("address", "rc_sent", "states_received", "malformed_dropped") if hasattr(inner, k)},
                    "commands": [c for c in getattr(inner, "log", []) if not str(c[0]).startswith("rc ")][-20:]})
            report["winches"] = [{"exit": w.name, "faults": list(w.faults)} for w in rig.all_winches]
            report["head_clamped"] = rig.head_clamped
        if runner is not None:
            report["phases"] = [[p, round(float(t), 3)] for p, t in runner.phase_log]
            report["targets"] = [{"id": t.id, "p_world": _round(t.p_world), "diameter_m": t.diameter_m,
                                  "converged": bool(t.converged), "n_obs": int(t.n_obs)} for t in runner.targets.targets]
            report["anchors"] = [{"index": a.index, "state": a.state, "target": a.target_id,
                                  "camera_fixes": int(a.ekf.n_camera_accepted), "estimates": len(a.estimates)}
                                 for a in runner.anchors]
    except Exception as exc:  # the report must be written whatever state the run ended in
        report["report_error"] = f"{type(exc).__name__}: {exc}"


# ---------------------------------------------------------------------------------- CLI
def cmd_run_hardware(args: argparse.Namespace, console: Any) -> int:
    """``flyanchor run --hardware CONFIG [--yes] [--out DIR] [--detector MODEL] [--config STACK]``.

    Exit codes: 0 mission done, 1 a phase failed / not confirmed / preflight failed, 2 cannot start
    (config, driver, device), 130 Ctrl-C (from the main CLI; everything landed first)."""
    if getattr(args, "scene", None) is not None:
        console.print(f"[red]give either a scene ({args.scene!r}) or --hardware CONFIG, not both[/red]")
        return 2
    out = Path(args.out)
    try:
        mission = None
        if getattr(args, "mission", None) is not None:
            from flyanchor.mission.runner import load_mission_config

            mission = load_mission_config(args.mission)
        report = run_hardware_mission(args.hardware, out_dir=out, detector=args.detector, stack_config=args.config, mission=mission,
                                      yes=bool(getattr(args, "yes", False)), show=lambda s: console.print(s, highlight=False),
                                      progress=lambda m: console.print(f"  {m}"))
    except HardwareSetupError as exc:
        console.print(f"[red]cannot start[/red] {exc}", highlight=False)
        return 2
    if report["failure"] is None:
        console.print(f"[green]mission done[/green] in {report['wall_time_s']:.1f} s → {out / 'report.json'}")
        return 0
    console.print(f"[red]FAILED[/red] {report['failure']} → {out / 'report.json'}", highlight=False)
    return 1
