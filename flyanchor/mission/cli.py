"""``flyanchor run``: the mission in the MuJoCo simulator, scored against its truth."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from rich.console import Console


def run_simulated_mission(scene: str, seed: int, *, detector: str = "oracle", camera_rate_hz: float | None = None,
                          stack_config: str | None = None, progress=None) -> dict[str, Any]:  # noqa: ANN001
    """Build the scene, run the mission on it, score it; returns the report dict."""
    from flyanchor.config import load_stack_config
    from flyanchor.mission.rig import SimRig
    from flyanchor.mission.runner import MissionConfig, MissionRunner
    from flyanchor.mission.score import TruthRecorder, score
    from flyanchor.sim.world import SimWorld

    stack = load_stack_config(stack_config)
    world = SimWorld(scene, seed, camera_rate_hz=camera_rate_hz)
    try:
        rig = SimRig(world)
        rec = TruthRecorder(world)
        rig.on_wait.append(rec)
        if detector == "oracle":
            from flyanchor.detector.oracle import OracleDetector

            det = OracleDetector.from_scene(world.camera, world.data, world.index)
        else:
            from flyanchor.detector.onnx_detector import YoloOnnxDetector

            det = YoloOnnxDetector(detector)
        aims = [(2.0, 0.0, 1.4), (-2.0, 0.0, 1.4)] if len(world.drones) > 2 else [(2.0, 0.0, 1.4)]
        runner = MissionRunner(rig, det, stack, MissionConfig(scan_aims_cubix=aims), progress=progress)
        wall0 = time.perf_counter()
        log = runner.run()
        report = {"scenario": world.scenario.name, "seed": seed, "link": "sim", "detector": detector,
                  "sim_time_s": world.t, "wall_time_s": time.perf_counter() - wall0, "failure": log["failure"],
                  "phases": log["phases"]}
        report.update(score(world, runner, log, rec))
        return report
    finally:
        world.close()


def cmd_run(args: argparse.Namespace, console: Console) -> int:
    out = Path(args.out)
    report = run_simulated_mission(args.scene, args.seed, detector=args.detector, camera_rate_hz=args.camera_rate_hz,
                                   stack_config=args.config, progress=lambda m: console.print(f"  {m}"))
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n", encoding="utf-8")
    for w in report["wires"]:
        console.print(f"anchor {w['anchor']} → {w['truth']}: tied={w['tied']} wrap={w['wrap_turns']:.2f} "
                      f"crossing={w['crossing']} at_target={w['anchor_at_target']}")
    console.print(f"drive: rise {report['drive']['rise_m']:.3f} m, max tension {report['drive']['max_tension_n']:.1f} N")
    verdict = "[green]SUCCESS[/green]" if report["success"] else f"[red]NOT TIED[/red] failure={report['failure']}"
    console.print(f"{verdict}  sim {report['sim_time_s']:.1f} s, wall {report['wall_time_s']:.1f} s → {out / 'report.json'}")
    return 0 if report["success"] else 1


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    p = sub.add_parser("run", help="the mission in the MuJoCo simulator (work in progress), scored against truth")
    p.add_argument("scene", nargs="?", default="four_frames", help="scenario name or YAML path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/run")
    p.add_argument("--detector", default="oracle", help="'oracle' (simulation only) or a YOLO ONNX model path")
    p.add_argument("--camera-rate-hz", type=float, default=None, help="override the scene's camera rate [Hz]")
    p.add_argument("--config", default=None, help="stack config YAML")
    p.set_defaults(func=cmd_run)
