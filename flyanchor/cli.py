"""``flyanchor`` command line: demo, bench, config-dump, config-check."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from rich.console import Console
from rich.table import Table

from flyanchor.config_loader import ConfigError
from flyanchor.interrupts import Interrupted, raising_interrupts


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n", encoding="utf-8")
    tmp.replace(path)


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def cmd_demo(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.config import load_stack_config
    from flyanchor.config_loader import load_model
    from flyanchor.demo.mission import DemoConfig, DemoMission

    stack = load_stack_config(args.config)
    demo = load_model(args.demo_config, DemoConfig) if args.demo_config else DemoConfig()
    out = Path(args.out)
    console.print(f"[bold]flyanchor demo[/bold] seed {args.seed}: core library closed-loop in the analytic world "
                  f"({stack.camera.width_px}x{stack.camera.height_px} depth at {stack.camera.rate_hz:g} Hz, 4 anchors)")
    mission = DemoMission(stack, demo, args.seed, progress=lambda m: console.print(f"  [cyan]{mission.t:6.1f} s[/cyan] {m}"))
    report = mission.run()
    _write_json(out / "report.json", report)
    if mission.interrupted is not None:
        raise mission.interrupted

    tt = Table(title="targets (error against truth)")
    for col in ("id", "truth", "position_error_m", "axis_error_deg", "radius_error_m", "n_obs"):
        tt.add_column(col)
    for t in report["targets"]:
        tt.add_row(*(_fmt(t[c]) for c in ("id", "truth", "position_error_m", "axis_error_deg", "radius_error_m", "n_obs")))
    console.print(tt)
    wt = Table(title="anchors")
    for col in ("anchor", "target", "tied", "wrap_turns", "min_clearance_m", "time_to_tie_s", "fused_rmse_m", "max_error_m"):
        wt.add_column(col)
    anchors = {a["id"]: a for a in report["anchors"]}
    for w in report["wires"]:
        a = anchors[w["anchor"]]
        wt.add_row(_fmt(w["anchor"]), _fmt(w["target"]), _fmt(w["tied"]), _fmt(w["wrap_turns"], 2), _fmt(w["min_clearance_to_bar_m"]),
                   _fmt(w["time_to_tie_s"], 1), _fmt(a["position_rmse_m"]), _fmt(a["max_error_m"]))
    console.print(wt)
    drive = report["drive"]
    if "moves" in drive:
        dt = Table(title=f"wire drive statics (CubiX lifted; max tension {drive['max_tension_n']:.1f} N)")
        dt.add_column("move")
        dt.add_column("feasible")
        dt.add_column("tensions [N]")
        for name, r in drive["moves"].items():
            dt.add_row(name, _fmt(r["feasible"]), " ".join(f"{v:.1f}" for v in r["tensions_n"]))
        console.print(dt)
    verdict = "[green]SUCCESS[/green]" if report["success"] else f"[red]FAILED[/red] {report['failure']}"
    console.print(f"{verdict}  sim {report['sim_time_s']:.1f} s, wall {report['wall_time_s']:.1f} s, "
                  f"{report['frames_rendered']} frames → {out / 'report.json'}")
    return 0 if report["success"] else 1


def cmd_demo_eval(args: argparse.Namespace, console: Console) -> int:
    import numpy as np

    from flyanchor.config import load_stack_config
    from flyanchor.config_loader import load_model
    from flyanchor.demo.mission import DemoConfig, DemoMission

    stack = load_stack_config(args.config)
    demo = load_model(args.demo_config, DemoConfig) if args.demo_config else DemoConfig()
    runs = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        report = DemoMission(stack, demo, seed).run()
        runs.append(report)
        console.print(f"seed {seed}: {'ok' if report['success'] else 'FAILED ' + str(report['failure'])} "
                      f"({report['wall_time_s']:.1f} s)")

    def stats(values: list[float]) -> dict[str, float]:
        v = np.asarray(values, dtype=float)
        return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max())} if v.size else {}

    summary = {
        "kind": runs[0]["kind"] if runs else None,
        "seeds": args.seeds,
        "success_rate": float(np.mean([r["success"] for r in runs])),
        "wires_tied": int(sum(w["tied"] for r in runs for w in r["wires"])),
        "wires_total": int(sum(len(r["wires"]) for r in runs)),
        "target_position_error_m": stats([t["position_error_m"] for r in runs for t in r["targets"]]),
        "target_axis_error_deg": stats([t["axis_error_deg"] for r in runs for t in r["targets"]]),
        "target_radius_error_m": stats([t["radius_error_m"] for r in runs for t in r["targets"]]),
        "anchor_position_rmse_m": stats([a["position_rmse_m"] for r in runs for a in r["anchors"] if np.isfinite(a["position_rmse_m"])]),
        "max_tension_n": max((r["drive"].get("max_tension_n", 0.0) for r in runs), default=0.0),
        "failures": [{"seed": r["seed"], **r["failure"]} for r in runs if r["failure"]],
        "runs": runs,
    }
    _write_json(Path(args.out), summary)
    console.print(f"success {summary['success_rate']:.0%} over {args.seeds} seeds; wires tied "
                  f"{summary['wires_tied']}/{summary['wires_total']}; target position error median "
                  f"{summary['target_position_error_m'].get('median', float('nan')) * 100:.2f} cm, axis "
                  f"{summary['target_axis_error_deg'].get('median', float('nan')):.2f}°; anchor RMSE median "
                  f"{summary['anchor_position_rmse_m'].get('median', float('nan')) * 100:.2f} cm → {args.out}")
    return 0 if summary["success_rate"] == 1.0 else 1


def cmd_bench(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.bench import run_benchmarks

    results = run_benchmarks(repeats=args.repeats, seed=args.seed, mission=not args.no_mission)
    _write_json(Path(args.out), results)
    table = Table(title="flyanchor bench")
    table.add_column("key")
    table.add_column("value")
    for k, v in results.items():
        table.add_row(k, _fmt(v))
    console.print(table)
    console.print(f"→ {args.out}")
    return 0


def cmd_config_dump(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.config import STACK_YAML_HEADER, StackConfig, dump_documented_yaml

    if args.mission:
        from flyanchor.mission.runner import MISSION_YAML_HEADER, MissionConfig

        text = dump_documented_yaml(MissionConfig(), MISSION_YAML_HEADER)
    else:
        text = dump_documented_yaml(StackConfig(), STACK_YAML_HEADER)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


def cmd_config_check(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.config import load_stack_config

    load_stack_config(args.file)
    console.print(f"{args.file}: valid")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flyanchor", description="Autonomy stack for wire-driven robots with flying anchors.")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="core-library demonstration: the whole chain closed-loop in an analytic world")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo", help="output folder (report.json)")
    d.add_argument("--config", default=None, help="stack config YAML (default: the shipped stack.yaml)")
    d.add_argument("--demo-config", default=None, help="demo world/timing YAML (DemoConfig)")
    d.set_defaults(func=cmd_demo)
    e = sub.add_parser("demo-eval", help="run the demonstration over several seeds → JSON statistics")
    e.add_argument("--seeds", type=int, default=20)
    e.add_argument("--first-seed", type=int, default=0)
    e.add_argument("--out", default="out/demo_eval.json")
    e.add_argument("--config", default=None)
    e.add_argument("--demo-config", default=None)
    e.set_defaults(func=cmd_demo_eval)
    b = sub.add_parser("bench", help="benchmarks → JSON")
    b.add_argument("--out", default="out/bench.json")
    b.add_argument("--repeats", type=int, default=30)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--no-mission", action="store_true", help="skip the whole cliff mission (mission_wall_per_sim_s; minutes)")
    b.set_defaults(func=cmd_bench)
    c = sub.add_parser("config-dump", help="print the default stack config (or with --mission the mission config) as documented YAML")
    c.add_argument("--out", default=None)
    c.add_argument("--mission", action="store_true", help="the mission config (flyanchor run --mission) instead of the stack config")
    c.set_defaults(func=cmd_config_dump)
    k = sub.add_parser("config-check", help="validate a stack config YAML")
    k.add_argument("file")
    k.set_defaults(func=cmd_config_check)
    # Rooms with their own sub-commands register them here: each module has
    # ``register(subparsers)`` adding parsers whose ``func(args, console) -> int``.
    import importlib

    for module_name in ("flyanchor.mission.cli", "flyanchor.detector.cli", "flyanchor.hardware.cli"):
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and module_name.startswith(exc.name):
                continue  # that room is not installed in this checkout
            raise
        module.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    console = Console()
    try:
        with raising_interrupts():  # SIGTERM stops a command as Ctrl-C does (flyanchor.interrupts)
            return int(args.func(args, console))
    except ConfigError as exc:
        console.print(f"[red]{exc}[/red]", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt as exc:
        console.print(f"[yellow]{exc if isinstance(exc, Interrupted) else 'interrupted'}[/yellow]")
        return exc.exit_code if isinstance(exc, Interrupted) else 130


if __name__ == "__main__":
    sys.exit(main())
