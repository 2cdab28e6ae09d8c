"""``flyanchor eval`` at scale: the runs of one or several scenes × seeds, fanned out over worker processes
with Dask distributed, resumable from a runs folder, summarised by :mod:`flyanchor.mission.evaluate`.

* :class:`RunSpec` is one run (scene, seed, detector, options, where its outputs go); it is what a
  worker receives. :func:`run_mission_spec` runs it (the simulated mission) after :func:`pin_threads`.
* :func:`plan_evaluation` checks the scenes and seeds, builds the specs and takes the runs already in
  ``--runs-dir`` (see :mod:`flyanchor.mission.eval_store`); :func:`run_evaluation` runs the rest with
  any picklable ``run_fn: RunSpec → report`` and returns the eval JSON
  (:func:`~flyanchor.mission.evaluate.summarise_evaluation`).
* Execution: ``jobs=1`` without a cluster runs in this process, one run after the other (the path
  for debugging; a run that kills its process ends the evaluation there). Otherwise every run is a
  Dask future: ``cluster=None`` starts ``distributed.LocalCluster(n_workers=jobs, threads_per_worker=1,
  processes=True)`` on this machine; ``cluster=ADDRESS`` connects ``Client(ADDRESS)`` to a running
  scheduler. The local scheduler is made with ``distributed.scheduler.allowed-failures`` = 0, so a run
  whose worker process dies is not retried on another worker: it becomes that seed's error run
  (phase ``error``, reason ``KilledWorker: …``) and the others go on (a remote scheduler needs the
  same setting, ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0``, else Dask retries it up to its
  default 3 times first).
* Threads: each local worker starts with ``OMP_NUM_THREADS``, ``NUMBA_NUM_THREADS``,
  ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` and ``LP_NUM_THREADS`` (Mesa's software rasterizer)
  = ``threads`` (1), and each run sets them again
  (:func:`pin_threads`, for workers started by hand) and gives its ONNX Runtime session as many
  intra-op threads, so J workers use about J cores.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from flyanchor.mission.eval_store import (
    EvalInputError,
    check_layout,
    existing_report,
    run_dir,
    write_run,
)
from flyanchor.mission.evaluate import error_report, summarise_evaluation
from flyanchor.mission.recorder import RecordingConfig
from flyanchor.mission.simrun import resolve_detector_spec, run_simulated_mission

__all__ = ["THREAD_ENV_VARS", "EvalPlan", "RunSpec", "dask_client", "default_jobs", "pin_threads", "plan_evaluation",
           "run_evaluation", "run_mission_spec", "thread_environment"]

#: Environment variables that size the thread pools of OpenMP, numba, the BLAS libraries and Mesa's
#: llvmpipe rasterizer (MuJoCo's EGL rendering on the CPU; its images do not depend on the count).
THREAD_ENV_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                    "LP_NUM_THREADS")

RunFn = Callable[["RunSpec"], dict[str, Any]]


@dataclass(frozen=True)
class RunSpec:
    """One run of an evaluation, as a worker receives it.

    ``scene``: the scene as given (a name or a YAML path, which must exist on the worker);
    ``scene_name``: the scenario's name (the report's ``scenario``, the runs-folder name); ``seed`` ≥ 0;
    ``detector`` / ``link`` / ``sim_loop`` / ``camera_rate_hz`` [Hz] / ``stack_config`` /
    ``mission_config``: as :func:`~flyanchor.mission.simrun.run_simulated_mission`; ``out_dir``: the
    run's output folder (None: nothing written); ``record``: MCAP settings (None: none);
    ``figures``: write the PNGs; ``threads``: the run's numba / BLAS / ONNX Runtime threads (≥ 1);
    ``faults``: the fault spec's text (:mod:`flyanchor.sim.faults`; None: no faults).
    """

    scene: str
    scene_name: str
    seed: int
    detector: str = "yolo"
    link: str = "sim"
    sim_loop: str = "pipelined"
    camera_rate_hz: float | None = None
    stack_config: str | None = None
    mission_config: str | None = None
    out_dir: str | None = None
    record: RecordingConfig | None = None
    figures: bool = False
    threads: int = 1
    faults: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")


def default_jobs() -> int:
    """Worker processes by default: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def thread_environment(threads: int) -> dict[str, str]:
    """:data:`THREAD_ENV_VARS` set to ``threads`` (≥ 1), for a worker's environment before it starts."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    return {name: str(threads) for name in THREAD_ENV_VARS}


def pin_threads(threads: int) -> dict[str, str]:
    """Limit the thread pools of the libraries this process loads from now on to ``threads``: sets the
    :data:`THREAD_ENV_VARS`, except ``NUMBA_NUM_THREADS`` once numba is imported (numba fixes its pool
    at import and refuses a changed value later; flyanchor's kernels are serial, so its pool stays idle).
    Returns the variables set."""
    env = thread_environment(threads)
    if "numba" in sys.modules:
        env.pop("NUMBA_NUM_THREADS")
    os.environ.update(env)
    return env


def run_mission_spec(spec: RunSpec) -> dict[str, Any]:
    """Run ``spec``'s simulated mission with its threads pinned; its report (``report.json`` in ``out_dir``)."""
    pin_threads(spec.threads)
    return run_simulated_mission(spec.scene, spec.seed, detector=spec.detector, link=spec.link,
                                 camera_rate_hz=spec.camera_rate_hz, stack_config=spec.stack_config,
                                 mission_config=spec.mission_config, out_dir=spec.out_dir, record=spec.record,
                                 figures=spec.figures and spec.out_dir is not None, sim_loop=spec.sim_loop,
                                 detector_threads=spec.threads, faults=spec.faults or None)


@dataclass
class EvalPlan:
    """The runs of an evaluation: ``scenes`` (scenario names, in the order given), ``specs`` still to run
    (scene by scene, seed order), ``done`` (scene, seed) → report taken from ``runs_dir``, ``seeds``."""

    scenes: list[str]
    seeds: list[int]
    specs: list[RunSpec]
    done: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict)
    runs_dir: Path | None = None

    @property
    def total(self) -> int:
        """Runs in the evaluation (done or not) [-]."""
        return len(self.scenes) * len(self.seeds)


def scene_name(scene: str) -> str:
    """The scenario name of ``scene`` (a name or YAML path), loading and validating its file;
    :class:`EvalInputError` naming it when it is unknown or invalid."""
    from flyanchor.config_loader import ConfigError
    from flyanchor.sim.scenario import load_scenario

    try:
        return load_scenario(scene, None).name
    except ConfigError as exc:
        text = " ".join(str(exc).split())
        raise EvalInputError(f"SCENE {scene!r}: {text}") from None


def plan_evaluation(scenes: Sequence[str], n_seeds: int, seed_start: int, template: RunSpec | None = None,
                    runs_dir: str | Path | None = None, versions: dict[str, Any] | None = None) -> EvalPlan:
    """Check the arguments and plan seeds ``seed_start`` … ``seed_start + n_seeds − 1`` of every scene.

    ``template``: the options every run shares (its scene, seed and outputs are replaced; default:
    :class:`RunSpec`'s defaults, the shipped YOLO detector on the sim link). With ``runs_dir`` each run writes
    to ``runs_dir/<scene>/seed_N`` and finished reports there are taken, not run again; they must match
    the template's detector, link and loop and ``versions`` (this install's; None: not compared).
    :class:`EvalInputError` names the bad argument or file."""
    if isinstance(n_seeds, bool) or not isinstance(n_seeds, int) or n_seeds < 1:
        raise EvalInputError(f"--seeds: must be an integer >= 1, got {n_seeds!r}")
    if isinstance(seed_start, bool) or not isinstance(seed_start, int) or seed_start < 0:
        raise EvalInputError(f"--seed-start: must be an integer >= 0, got {seed_start!r}")
    if not scenes:
        raise EvalInputError("SCENE: give at least one scene")
    template = template or RunSpec(scene="", scene_name="", seed=0)
    names: list[str] = []
    given: dict[str, str] = {}
    for scene in scenes:
        name = scene_name(scene)
        if name in given:
            raise EvalInputError(f"SCENE {scene!r}: scenario name {name!r} is also that of {given[name]!r}; "
                                 f"each scene is evaluated once")
        given[name] = scene
        names.append(name)
    root = Path(runs_dir) if runs_dir is not None else None
    if root is not None:
        check_layout(root)
    seeds = list(range(seed_start, seed_start + n_seeds))
    expected = {"detector": resolve_detector_spec(template.detector)[0], "link": template.link,
                "sim_loop": template.sim_loop if template.link == "sim" else "lockstep", "fault_spec": template.faults or None}
    plan = EvalPlan(scenes=names, seeds=seeds, specs=[], runs_dir=root)
    for name in names:
        for seed in seeds:
            if root is not None:
                report = existing_report(root, name, seed, expected, versions)
                if report is not None:
                    plan.done[(name, seed)] = report
                    continue
            out = str(run_dir(root, name, seed)) if root is not None else None
            plan.specs.append(replace(template, scene=given[name], scene_name=name, seed=seed, out_dir=out,
                                      record=template.record if out is not None else None,
                                      figures=template.figures and out is not None))
    return plan


def _short(exc: BaseException, limit: int = 400) -> str:
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _in_process(specs: Sequence[RunSpec], run_fn: RunFn) -> Iterator[tuple[RunSpec, dict[str, Any], bool]]:
    for spec in specs:
        t0 = time.perf_counter()
        try:
            yield spec, run_fn(spec), False
        except Exception as exc:  # noqa: BLE001 - one broken run must not hide the others
            yield spec, error_report(spec.seed, _short(exc), time.perf_counter() - t0, scenario=spec.scene_name,
                                     traceback_text=traceback.format_exc(limit=8)), True


@contextlib.contextmanager
def dask_client(jobs: int, cluster: str | None, timeout_s: float, threads: int = 1) -> Iterator[Any]:
    """A ``distributed.Client``: on ``cluster`` (a scheduler address; :class:`EvalInputError` when none
    answers within ``timeout_s`` [s]) or on a new ``LocalCluster`` of ``jobs`` single-threaded worker
    processes with :func:`thread_environment` and allowed-failures 0. Closed (cluster too) on exit."""
    import dask
    from distributed import Client, LocalCluster

    # allowed-failures 0: a run whose worker died is failed at once, not retried on another worker;
    # no work stealing: a run stays on the worker it was given
    with dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.work-stealing": False}):
        if cluster is not None:
            try:
                client = Client(cluster, timeout=f"{timeout_s}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise EvalInputError(f"--cluster {cluster!r}: no Dask scheduler answered within {timeout_s:g} s "
                                     f"({_short(exc, 200)})") from None
            try:
                yield client
            finally:
                client.close()
            return
        local = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None,
                             env=thread_environment(threads), silence_logs=logging.ERROR)
        try:
            client = Client(local)
            try:
                yield client
            finally:
                client.close()
        finally:
            local.close()


def _slots(client: Any) -> int:
    """Worker threads of the cluster now (≥ 1)."""
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - the scheduler is busy restarting a worker: keep going with one
        return 1


def _on_dask(client: Any, specs: Sequence[RunSpec], run_fn: RunFn,
             on_slots: Callable[[int], None] | None) -> Iterator[tuple[RunSpec, dict[str, Any], bool]]:
    """Run ``specs`` as Dask futures, at most one per worker thread at a time (so that a worker that dies
    holds only the run it was executing), and yield (spec, report, is_error) as they finish."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    queue = list(specs)
    submitted: dict[Any, tuple[RunSpec, float]] = {}
    pending = as_completed()

    def submit_up_to(slots: int) -> None:
        while queue and len(submitted) < slots:
            spec = queue.pop(0)
            fut = client.submit(run_fn, spec, key=f"flyanchor-run-{token}-{spec.scene_name}-seed{spec.seed}",
                                pure=False, retries=0)
            submitted[fut] = (spec, time.perf_counter())
            pending.add(fut)

    submit_up_to(_slots(client))
    try:
        for fut in pending:
            spec, t0 = submitted.pop(fut)
            slots = _slots(client)
            if on_slots is not None:
                on_slots(slots)
            try:
                result = fut.result(), False
            except (Exception, CancelledError) as exc:  # noqa: BLE001 - a failed task or a dead worker: that run only
                tb = fut.traceback() if fut.status == "error" else None
                text = "".join(traceback.format_tb(tb)) if tb is not None else None
                reason = _short(exc)
                if type(exc).__name__ == "KilledWorker":
                    reason = f"KilledWorker: the worker process died while running this seed ({_short(exc, 240)})"
                result = error_report(spec.seed, reason, time.perf_counter() - t0, scenario=spec.scene_name,
                                      traceback_text=text), True
            fut.release()
            submit_up_to(slots)
            yield spec, *result
    finally:
        for fut in submitted:  # Ctrl-C or an error in the caller: nothing is left running
            fut.cancel()


def run_evaluation(plan: EvalPlan, run_fn: RunFn = run_mission_spec, *, jobs: int = 1, cluster: str | None = None,
                   cluster_timeout_s: float = 10.0, threads: int = 1, client: Any = None,
                   versions: dict[str, Any] | None = None,
                   on_run: Callable[[RunSpec, dict[str, Any]], None] | None = None,
                   on_slots: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``plan``'s specs with ``run_fn`` and return the eval JSON of every run (done before or now).

    Where: on ``client`` (a ``distributed.Client`` the caller holds, e.g. from :func:`dask_client`);
    else ``jobs`` worker processes on a new LocalCluster, or the scheduler at ``cluster`` (see the
    module docstring; ``jobs=1`` without a cluster runs here, in this process). ``run_fn`` must be
    picklable by reference (a module-level function) to reach the workers. A run that raises, or
    whose worker dies, is an :func:`~flyanchor.mission.evaluate.error_report`. With the plan's
    ``runs_dir`` every report is written to its run folder as it arrives (``error.json`` for error
    runs). ``versions`` goes into the eval JSON; ``on_run(spec, report)`` is called after each run,
    ``on_slots(n)`` with the workers' thread count.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise EvalInputError(f"--jobs: must be an integer >= 1, got {jobs!r}")
    if not cluster_timeout_s > 0:
        raise EvalInputError(f"--cluster-timeout: must be > 0 [s], got {cluster_timeout_s!r}")
    reports: dict[tuple[str, int], dict[str, Any]] = dict(plan.done)

    def take(results: Iterator[tuple[RunSpec, dict[str, Any], bool]]) -> None:
        for spec, report, error in results:
            if plan.runs_dir is not None:
                write_run(plan.runs_dir, spec.scene_name, spec.seed, report, error)
            reports[(spec.scene_name, spec.seed)] = report
            if on_run is not None:
                on_run(spec, report)

    def on_client(c: Any) -> None:
        if on_slots is not None:
            on_slots(_slots(c))
        take(_on_dask(c, plan.specs, run_fn, on_slots))

    if not plan.specs:
        pass
    elif client is not None:
        on_client(client)
    elif jobs == 1 and cluster is None:
        if on_slots is not None:
            on_slots(1)
        take(_in_process(plan.specs, run_fn))
    else:
        with dask_client(jobs, cluster, cluster_timeout_s, threads) as c:
            on_client(c)
    runs_by_scene = {name: [reports[(name, seed)] for seed in plan.seeds] for name in plan.scenes}
    return summarise_evaluation(runs_by_scene, versions)
