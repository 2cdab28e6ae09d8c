"""``flyanchor run`` and ``flyanchor eval``: the mission in the MuJoCo simulator, scored against its truth.

* ``flyanchor run [SCENE|PATH] --seed N --out DIR [--detector yolo|oracle|PATH] [--link sim|udp]``
  writes ``DIR/report.json``, the trajectory figures, ``DIR/recording.mcap`` (unless ``--no-record``)
  and ``DIR/trace.npz``, with a live progress table (phase, each anchor's state).
* ``flyanchor eval [SCENE|PATH …] --seeds N --out FILE [--seed-start S] [--jobs J | --cluster ADDRESS]
  [--runs-dir DIR]`` runs seeds S..S+N-1 of each scene over J worker processes and writes the success
  rate, error statistics, failure reasons and every per-seed report; ``flyanchor eval-merge DIR…``
  joins runs folders (:mod:`flyanchor.mission.eval_cli`).

The work is done by :func:`flyanchor.mission.simrun.run_simulated_mission`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from rich.console import Console

from flyanchor.mission.eval_cli import cmd_eval, register_eval
from flyanchor.mission.simrun import (SIM_LOOP_CHOICES, LinkNotAvailable, check_link, check_profile, resolve_detector_spec, resolve_sim_loop,
                                     run_simulated_mission)

__all__ = ["LinkNotAvailable", "cmd_eval", "cmd_run", "recording_config_from_args", "register", "run_simulated_mission"]


def _fmt(v: Any, nd: int = 3, scale: float = 1.0) -> str:
    return "-" if v is None else (f"{v * scale:.{nd}f}" if isinstance(v, float) else str(v))


def recording_config_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~flyanchor.mission.recorder.RecordingConfig` of ``--record-*`` options, or None for ``--no-record``."""
    from flyanchor.mission.recorder import RecordingConfig

    if getattr(args, "no_record", False):
        return None
    return RecordingConfig(camera_rate_hz=args.record_camera_hz, state_rate_hz=args.record_state_hz)


def check_run_numbers(args: argparse.Namespace) -> None:
    """``ValueError`` naming the option and its value when ``--seed`` (if any) is not an integer ≥ 0 or
    a rate (``--camera-rate-hz``, ``--record-camera-hz``, ``--record-state-hz``) is not a finite
    number > 0 [Hz]."""
    seed = getattr(args, "seed", None)
    if seed is not None and seed < 0:
        raise ValueError(f"--seed: must be an integer >= 0, got {seed}")
    for flag in ("camera_rate_hz", "record_camera_hz", "record_state_hz"):
        v = getattr(args, flag, None)
        if v is not None and not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"--{flag.replace('_', '-')}: must be a finite number > 0 [Hz], got {v}")


def _checked_options(args: argparse.Namespace, console: Console) -> Any:
    """Check the numbers, ``--link``, ``--detector``, the output folder and the recording options before
    anything is built: the recording config (None with ``--no-record``), or False after printing why
    they cannot run."""
    try:
        check_run_numbers(args)
        out = getattr(args, "out", None)
        if out is not None and Path(out).exists() and not Path(out).is_dir():
            raise ValueError(f"--out {out}: exists and is not a folder")
        check_link(args.link)
        if hasattr(args, "sim_loop"):
            args.sim_loop = resolve_sim_loop(args.sim_loop, getattr(args, "profile", False))
        check_profile(getattr(args, "profile", False), args.link, getattr(args, "sim_loop", "lockstep"))
        resolve_detector_spec(args.detector)
        if getattr(args, "config", None) is not None:  # validated before anything is shown or built
            from flyanchor.config import load_stack_config

            load_stack_config(args.config)
        if getattr(args, "mission", None) is not None:
            from flyanchor.mission.runner import load_mission_config

            load_mission_config(args.mission)
        if getattr(args, "faults", None) is not None:
            from flyanchor.sim.faults import parse_faults
            from flyanchor.sim.scenario import load_scenario

            args.faults = parse_faults(args.faults)
            args.faults.check_link(args.link)
            scene = getattr(args, "scene", None)
            if scene is not None:
                args.faults.check_anchors(len(load_scenario(scene, args.seed).drones.pads))
        return recording_config_from_args(args)
    except (ValueError, FileNotFoundError) as exc:
        console.print(f"[red]{exc}[/red]", highlight=False, soft_wrap=True)
        return False


def _print_report(report: dict[str, Any], out: Path, console: Console) -> None:
    from rich.table import Table

    tt = Table(title="targets (error against truth)", title_justify="left")
    for col in ("id", "label", "position [cm]", "axis [deg]", "radius [mm]"):
        tt.add_column(col)
    for t in report["targets"]:
        tt.add_row(str(t["id"]), t["label"], _fmt(t["position_error_m"], 2, 100), _fmt(t["axis_error_deg"], 2),
                   _fmt(t["radius_error_m"], 1, 1000))
    console.print(tt)
    at = Table(title="anchors", title_justify="left")
    for col in ("anchor", "target", "tied", "wrap turns", "time to tie [s]", "RMSE tying [cm]", "max [cm]", "drone"):
        at.add_column(col)
    wires = {w["anchor"]: w for w in report["wires"]}
    for a in report["anchors"]:
        w = wires.get(a["id"], {})
        at.add_row(str(a["id"]), _fmt(w.get("target")), _fmt(w.get("tied")), _fmt(w.get("wrap_turns"), 2),
                   _fmt(w.get("time_to_tie_s"), 1), _fmt(a["position_rmse_m"], 2, 100), _fmt(a["max_error_m"], 2, 100),
                   str(a.get("drone_mode", "-")))
    console.print(at)
    d = report["drive"]
    console.print(f"drive: completed={d['completed']} displacement {_fmt(d['displacement_m'])} m, max tension "
                  f"{_fmt(d['max_tension_n'], 1)} N, max paid out {_fmt(d.get('max_paid_out_m'), 2)} m")
    verdict = "[green]SUCCESS[/green]" if report["success"] else f"[red]NOT SUCCESSFUL[/red] failure={report['failure']}"
    console.print(f"{verdict}  sim {report['sim_time_s']:.1f} s, wall {report['wall_time_s']:.1f} s → {out / 'report.json'}")


def _print_profile(profile: dict[str, Any], console: Console) -> None:
    from rich.table import Table

    from flyanchor.mission.profiling import PROFILE_PARTS

    parts = (*PROFILE_PARTS, "stack")
    t = Table(title="where the wall time went (ms of wall per simulated second)", title_justify="left")
    for col in ("phase", "sim [s]", "wall / sim", "frames / sim s", *parts):
        t.add_column(col)
    rows = [*profile["phases"].items(), ("total", profile["total"])]
    for name, f in rows:
        t.add_row(name, _fmt(f["sim_s"], 1), _fmt(f.get("wall_per_sim_s"), 2), _fmt(f.get("frames_per_sim_s"), 1),
                  *(_fmt(f.get(f"ms_per_sim_s_{k}"), 0) for k in parts))
    console.print(t)


def cmd_run(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.mission.progress import MissionProgress

    if getattr(args, "hardware", None) is not None:  # the mission on real devices: flyanchor.mission.hardware_run
        if getattr(args, "faults", None) is not None:
            console.print("[red]--faults: simulated runs only (the simulator injects them), not with --hardware[/red]",
                          highlight=False, soft_wrap=True)
            return 2
        from flyanchor.mission.hardware_run import cmd_run_hardware

        return cmd_run_hardware(args, console)
    if args.scene is None:
        args.scene = getattr(args, "scene_default", None) or "four_frames"
    out = Path(args.out)
    record = _checked_options(args, console)
    if record is False:
        return 2
    with MissionProgress(console, f"flyanchor run {args.scene} seed {args.seed} ({args.detector})") as display:
        report = run_simulated_mission(args.scene, args.seed, detector=args.detector, link=args.link,
                                       camera_rate_hz=args.camera_rate_hz, stack_config=args.config,
                                       mission_config=args.mission, out_dir=out,
                                       record=record, figures=not args.no_figures, progress=display.message,
                                       display=display, realtime=args.realtime, sim_loop=args.sim_loop,
                                       profile=args.profile, faults=args.faults)
    _print_report(report, out, console)
    if report.get("profile"):
        _print_profile(report["profile"], console)
    files = report.get("outputs", {})
    console.print(f"outputs in {out}: report.json, {', '.join(files.get('figures', []))}"
                  f"{', ' + files['recording'] if files.get('recording') else ''}")
    return 0 if report["success"] else 1


def _add_common(p: argparse.ArgumentParser, scenes: bool = False) -> None:
    """The run options of ``run`` and ``eval``; ``scenes``: the positional is ``scenes`` (zero or more) instead of ``scene``."""
    from flyanchor.mission.recorder import RecordingConfig

    if scenes:
        p.add_argument("scenes", nargs="*", metavar="SCENE",
                       help="scenario names (cliff, tree, four_frames) or YAML paths (default: four_frames)")
    else:
        p.add_argument("scene", nargs="?", default="four_frames", help="scenario name (cliff, tree, four_frames) or YAML path")
    p.add_argument("--detector", default="yolo", help="'yolo' (the shipped model), 'oracle' (simulation only) or a YOLO ONNX model path")
    p.add_argument("--link", choices=("sim", "udp"), default="sim",
                   help="drone link: 'sim' in-process lock-step (deterministic); 'udp' every drone through DJITelloPy and "
                        "the Tello SDK emulator on loopback (127.0.0.2, 127.0.0.3, ...; simulated time, not bit-deterministic)")
    p.add_argument("--sim-loop", choices=SIM_LOOP_CHOICES, default=None,
                   help="with --link sim: 'pipelined' (default; 'lockstep' with --profile) the stack's commands act one "
                        "control period after the readings they follow, as on the robot, and the physics of that period runs "
                        "on a second core beside the stack; 'pipelined-serial' the same run on one thread (identical results); "
                        "'lockstep' commands act at once and the physics waits for the stack")
    p.add_argument("--camera-rate-hz", type=float, default=None, help="override the scene's camera rate [Hz]")
    p.add_argument("--config", default=None, help="stack config YAML")
    p.add_argument("--mission", default=None, help="mission config YAML (phase timeouts, tensions, scan aims; "
                                                  "see `flyanchor config-dump --mission`)")
    p.add_argument("--record-camera-hz", type=float, default=RecordingConfig().camera_rate_hz,
                   help="RGB / depth / detections / clusters rate in the MCAP recording [Hz]")
    p.add_argument("--record-state-hz", type=float, default=RecordingConfig().state_rate_hz,
                   help="transforms, estimates vs truth and trace rate [Hz]")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="inject faults (simulated links): e.g. 'frame_drop=0.3,vo_freeze=0@40' or a YAML file with a "
                        "'faults:' mapping; keys frame_drop, detector_miss, false_boxes, vo_freeze, vo_stop, drone_lost, "
                        "autoland (ANCHOR@T), tension_noise_n, tension_dropout (see flyanchor.sim.faults)")


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    p = sub.add_parser("run", help="the mission in the MuJoCo simulator, scored against truth → report, figures, MCAP")
    _add_common(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/run", help="output folder (report.json, *.png, recording.mcap, trace.npz)")
    p.add_argument("--no-record", action="store_true", help="do not write recording.mcap")
    p.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    p.add_argument("--realtime", action="store_true",
                   help="pace the simulation to the wall clock (1 simulated second per second; slower where the CPU "
                        "cannot keep up, see report.json 'realtime'); the results are the same as without")
    p.add_argument("--profile", action="store_true",
                   help="report.json 'profile': where the wall time went, phase by phase (physics parts, renders, the "
                        "stack); lock-step sim only")
    p.add_argument("--hardware", metavar="CONFIG", default=None,
                   help="run on real devices with this hardware registry YAML instead of a scene (see config/hardware.example.yaml)")
    p.add_argument("--yes", action="store_true", help="with --hardware: skip the confirmation prompt")
    p.set_defaults(scene=None, scene_default=p.get_default("scene"))  # None: no scene given (excludes --hardware)
    p.set_defaults(func=cmd_run)
    register_eval(sub, _add_common)
