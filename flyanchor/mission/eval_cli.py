"""``flyanchor eval`` and ``flyanchor eval-merge`` on the command line.

* ``flyanchor eval [SCENE…] --seeds N [--seed-start S] [--jobs J | --cluster ADDRESS] [--runs-dir DIR]
  --out FILE``: seeds S..S+N−1 of every scene (default ``four_frames``), J worker processes (default:
  the cores), one eval JSON (:func:`~flyanchor.mission.evaluate.summarise_evaluation`); exit 0 when
  every run succeeded, 1 otherwise, 2 on bad input (one line naming the argument or file, the field
  and the value; nothing is written).
* ``flyanchor eval-merge DIR… --out FILE``: the eval JSON of every run in the runs folders (shards);
  exit 0 once written, 2 on bad input.

The work is in :mod:`flyanchor.mission.eval_parallel` and :mod:`flyanchor.mission.eval_store`.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape

__all__ = ["cmd_eval", "cmd_eval_merge", "register_eval"]


def _fmt(v: Any, nd: int = 3, scale: float = 1.0) -> str:
    return "-" if v is None else (f"{v * scale:.{nd}f}" if isinstance(v, float) else str(v))


def _refuse(console: Console, message: str) -> int:
    console.print(f"[red]error[/red] {escape(' '.join(str(message).split()))}", highlight=False, soft_wrap=True)
    return 2


def _print_summary(summary: dict[str, Any], scene: str, console: Console) -> None:
    pe, ae, rm = summary["target_position_error_m"], summary["target_axis_error_deg"], summary["anchor_position_rmse_m"]
    rate = summary["success_rate"]
    console.print(f"{escape(scene)}: success {summary['successes']}/{summary['n_runs']} "
                  f"({'-' if rate is None else f'{rate:.0%}'}); wires tied {summary['wires_tied']}/{summary['wires_total']}; "
                  f"target position error median {_fmt(pe['median'], 2, 100)} cm (max {_fmt(pe['max'], 2, 100)}), axis "
                  f"median {_fmt(ae['median'], 2)}° (max {_fmt(ae['max'], 2)}); anchor RMSE median "
                  f"{_fmt(rm['median'], 2, 100)} cm; max tension {_fmt(summary['max_tension_n']['max'], 1)} N", highlight=False, soft_wrap=True)
    for reason, n in summary["failure_reasons"].items():
        console.print(f"  {n} × {escape(reason)}", highlight=False, soft_wrap=True)


def _print_document(doc: dict[str, Any], out: str, console: Console) -> None:
    summaries = doc["summaries"] if "summaries" in doc else {doc.get("scenario") or "scene": doc}
    for scene, summary in summaries.items():
        _print_summary(summary, scene, console)
    console.print(f"→ {escape(str(out))}", highlight=False, soft_wrap=True)


def cmd_eval(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.mission.cli import check_run_numbers, recording_config_from_args
    from flyanchor.mission.eval_parallel import (
        RunSpec,
        dask_client,
        default_jobs,
        plan_evaluation,
        run_evaluation,
    )
    from flyanchor.mission.eval_progress import EvalProgress
    from flyanchor.mission.eval_store import EvalInputError
    from flyanchor.mission.evaluate import write_summary
    from flyanchor.mission.simrun import (
        check_link,
        resolve_detector_spec,
        resolve_sim_loop,
    )
    from flyanchor.mission.versions import collect_versions

    scenes = list(args.scenes) or ["four_frames"]
    try:
        check_run_numbers(args)
        check_link(args.link)
        args.sim_loop = resolve_sim_loop(args.sim_loop)
        resolve_detector_spec(args.detector)
        record = recording_config_from_args(args)
        if args.jobs is not None and args.jobs < 1:
            raise EvalInputError(f"--jobs: must be an integer >= 1, got {args.jobs}")
        if args.threads < 1:
            raise EvalInputError(f"--threads: must be an integer >= 1, got {args.threads}")
        if not args.cluster_timeout > 0:
            raise EvalInputError(f"--cluster-timeout: must be > 0 [s], got {args.cluster_timeout}")
        for flag, path in (("--config", args.config), ("--mission", args.mission)):
            if path is not None and not Path(path).is_file():
                raise EvalInputError(f"{flag} {path!r}: no such file")
        if args.config is not None:  # validated here, once, rather than failing in every run
            from flyanchor.config import load_stack_config

            load_stack_config(args.config)
        if args.mission is not None:
            from flyanchor.mission.runner import load_mission_config

            load_mission_config(args.mission)
        fault_text = None
        if args.faults is not None:
            from flyanchor.sim.faults import parse_faults

            fault_spec = parse_faults(args.faults)
            fault_spec.check_link(args.link)
            fault_text = fault_spec.text() or None
        runs_dir = Path(args.runs_dir) if args.runs_dir else None
        versions = collect_versions()
        template = RunSpec(scene="", scene_name="", seed=0, detector=args.detector, link=args.link,
                           sim_loop=args.sim_loop, camera_rate_hz=args.camera_rate_hz, stack_config=args.config,
                           mission_config=args.mission, record=record, figures=True, threads=args.threads,
                           faults=fault_text)
        plan = plan_evaluation(scenes, args.seeds, args.seed_start, template, runs_dir, versions)
    except (ValueError, FileNotFoundError) as exc:
        return _refuse(console, str(exc))
    jobs = args.jobs if args.jobs is not None else default_jobs()
    if args.link == "udp" and args.cluster is None and jobs > 1 and len(plan.specs) > 1:
        # every udp run's emulators listen on 127.0.0.2.. port 8889: two on one machine would collide
        return _refuse(console, f"--link udp: runs bind the Tello SDK emulators' fixed addresses (127.0.0.2.. port 8889), "
                                f"so only one runs at a time on a machine; use --jobs 1 (got --jobs {jobs})")
    where = args.cluster if args.cluster else (f"{jobs} local workers" if jobs > 1 else "in this process")
    title = f"eval {','.join(plan.scenes)} seeds {plan.seeds[0]}..{plan.seeds[-1]} ({args.detector}; {where})"
    with contextlib.ExitStack() as scope:
        client = None
        if plan.specs and (args.cluster is not None or jobs > 1):
            try:  # connected (or started) before the progress line: a refusal is the only line printed
                client = scope.enter_context(dask_client(min(jobs, len(plan.specs)), args.cluster, args.cluster_timeout,
                                                         args.threads))
            except EvalInputError as exc:
                return _refuse(console, str(exc))
        with EvalProgress(console, title, plan.total, resumed=len(plan.done), slots=jobs) as progress:
            doc = run_evaluation(plan, client=client, versions=versions, on_slots=progress.set_slots,
                                 on_run=lambda spec, report: progress.finished(spec.scene_name, spec.seed, report))
    write_summary(doc, args.out)
    _print_document(doc, args.out, console)
    return 0 if doc["success_rate"] == 1.0 else 1


def cmd_eval_merge(args: argparse.Namespace, console: Console) -> int:
    from flyanchor.mission.eval_store import EvalInputError, collect_shards
    from flyanchor.mission.evaluate import summarise_evaluation, write_summary

    try:
        by_scene, versions = collect_shards(args.dirs)
        doc = summarise_evaluation(by_scene, versions)
    except ValueError as exc:  # EvalInputError, or a report lacking a summary field
        return _refuse(console, str(exc) if isinstance(exc, EvalInputError) else f"eval-merge: {exc}")
    write_summary(doc, args.out)
    _print_document(doc, args.out, console)
    return 0


def register_eval(sub: argparse._SubParsersAction, add_common: Any) -> None:
    """Add ``eval`` (with ``add_common(parser, scenes=True)``'s run options) and ``eval-merge`` to ``sub``."""
    from flyanchor.mission.eval_parallel import default_jobs

    e = sub.add_parser("eval", help="the simulated mission over several scenes × seeds, in parallel → success rate, "
                                    "error statistics, failures")
    add_common(e, scenes=True)
    e.add_argument("--seeds", type=int, default=20, help="number of seeds per scene")
    e.add_argument("--seed-start", type=int, default=0, help="first seed")
    e.add_argument("--out", default="out/eval.json", help="summary JSON file (one summary per scene with several scenes)")
    e.add_argument("--jobs", type=int, default=None,
                   help=f"worker processes on this machine (default: the cores, here {default_jobs()}); 1 without "
                        f"--cluster runs in this process")
    e.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="send the runs to the Dask scheduler at ADDRESS (e.g. tcp://host:8786) instead of local workers")
    e.add_argument("--cluster-timeout", type=float, default=10.0, help="seconds to wait for the --cluster scheduler [s]")
    e.add_argument("--threads", type=int, default=1, metavar="N",
                   help="numba / BLAS / ONNX Runtime threads of each run (default 1)")
    e.add_argument("--runs-dir", default=None,
                   help="write each run's outputs (report, figures, recording) to DIR/<scene>/seed_N; seeds whose "
                        "report is already there are not run again")
    e.add_argument("--no-record", action="store_true", help="with --runs-dir: no recording.mcap per seed")
    e.set_defaults(func=cmd_eval)
    m = sub.add_parser("eval-merge", help="merge the runs folders of several evaluations (shards) into one eval JSON")
    m.add_argument("dirs", nargs="+", metavar="DIR", help="runs folders (flyanchor eval --runs-dir)")
    m.add_argument("--out", default="out/eval.json", help="merged summary JSON file")
    m.set_defaults(func=cmd_eval_merge)
