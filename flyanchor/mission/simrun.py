"""One simulated mission end to end: build the scene, run the stack on it, score it against truth, and
write the outputs (``report.json``, trajectory figures, MCAP recording, trace).

:func:`run_simulated_mission` is what ``flyanchor run`` and ``flyanchor eval`` call. The link is
``sim`` (:class:`~flyanchor.mission.sim_rig.SimRig`: in-process, lock-step simulated time,
deterministic per seed) or ``udp`` (:class:`~flyanchor.mission.udp_rig.UdpSimRig`: every drone
flown through DJITelloPy and the real :class:`~flyanchor.hardware.tello.TelloLink` over loopback
UDP to the project's Tello SDK 2.0 emulator at ``127.0.0.2``, ``127.0.0.3``, … with the state on a
free loopback UDP port; still simulated time, synchronised with the emulators, but not bit-deterministic).

Outputs in ``out_dir`` (when given): ``report.json`` (see :mod:`flyanchor.mission.report`),
``trajectory_top.png``, ``trajectory_side.png``, ``anchor_error.png``, ``winches.png``
(:mod:`flyanchor.mission.figures`), ``recording.mcap`` (:mod:`flyanchor.mission.recorder`) and
``trace.npz``. The recording is closed — footer written, readable — whatever ends the run (success,
failure, exception, Ctrl-C); on an exception or Ctrl-C a partial report (failure phase = the phase
the runner was in, reason ``interrupted`` / the error) is written before the exception propagates.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any, Callable, Union

from flyanchor.interrupts import DeferredInterrupts, Interrupted
from flyanchor.mission.recorder import RecordingConfig

__all__ = ["DETECTOR_CHOICES", "LINK_CHOICES", "LinkNotAvailable", "check_link", "check_profile", "resolve_detector_spec",
           "run_simulated_mission"]

#: Named detectors; anything else is taken as a path to a YOLO ONNX model.
DETECTOR_CHOICES: tuple[str, ...] = ("yolo", "oracle")

#: A detector spec: ``"yolo"`` (the shipped model), ``"oracle"`` (simulation only), a model path, or a
#: factory ``world → Detector`` (tests, ablations).
DetectorSpec = Union[str, Path, Callable[[Any], Any]]


#: Drone links a simulated mission can run over.
LINK_CHOICES: tuple[str, ...] = ("sim", "udp")

#: How the ``sim`` link's loop runs (:func:`run_simulated_mission`'s ``sim_loop``): ``pipelined``
#: (default): the stack's commands act one control period after the readings they follow and the
#: physics of that period runs on a second thread beside the stack
#: (:class:`~flyanchor.mission.pipelined_rig.PipelinedSimRig`); ``pipelined-serial``: the same run with
#: everything on one thread, one part after another (same results bit for bit); ``lockstep``: commands
#: act at once, the physics waits for the stack (:class:`~flyanchor.mission.sim_rig.SimRig`; the loop
#: that ``--profile`` times).
SIM_LOOP_CHOICES: tuple[str, ...] = ("lockstep", "pipelined", "pipelined-serial")
#: The loop of a ``sim`` run that names none and asks for no profile.
DEFAULT_SIM_LOOP = "pipelined"


class LinkNotAvailable(ValueError):
    """The requested drone link cannot run the mission (kept for callers; every link of :data:`LINK_CHOICES` runs)."""


def check_link(link: str) -> str:
    """``link`` if the mission can run over it (one of :data:`LINK_CHOICES`), else ValueError naming it."""
    if link in LINK_CHOICES:
        return link
    raise ValueError(f"link must be one of {list(LINK_CHOICES)}, got {link!r}")


def check_sim_loop(sim_loop: str) -> str:
    """``sim_loop`` if it is one of :data:`SIM_LOOP_CHOICES`, else ValueError naming it."""
    if sim_loop in SIM_LOOP_CHOICES:
        return sim_loop
    raise ValueError(f"sim_loop must be one of {list(SIM_LOOP_CHOICES)}, got {sim_loop!r}")


def resolve_sim_loop(sim_loop: str | None, profile: bool = False) -> str:
    """``sim_loop`` checked (:func:`check_sim_loop`), or when None the default: ``lockstep`` with a
    ``profile`` (the loop it times), else :data:`DEFAULT_SIM_LOOP`."""
    if sim_loop is None:
        return "lockstep" if profile else DEFAULT_SIM_LOOP
    return check_sim_loop(sim_loop)


def check_profile(profile: bool, link: str, sim_loop: str) -> None:
    """ValueError naming ``link`` and ``sim_loop`` when a profile (``--profile``) is asked for outside the
    lock-step ``sim`` link, the only loop whose parts :class:`~flyanchor.mission.profiling.MissionProfiler` times."""
    if profile and (link != "sim" or sim_loop != "lockstep"):
        raise ValueError(f"--profile: needs --link sim --sim-loop lockstep, got --link {link} --sim-loop {sim_loop}")


def _build_rig(world: Any, link: str, sim_loop: str, period_s: float) -> Any:
    """The rig of ``link`` over ``world`` (the caller closes it; a ``udp`` rig is connected on return);
    ``sim`` runs as ``sim_loop`` with commands ``period_s`` [s] behind the readings when pipelined."""
    if link == "udp":
        from flyanchor.mission.udp_rig import UdpSimRig

        return UdpSimRig(world)
    if sim_loop == "lockstep":
        from flyanchor.mission.sim_rig import SimRig

        return SimRig(world)
    from flyanchor.mission.pipelined_rig import PipelinedSimRig

    return PipelinedSimRig(world, period_s, parallel=sim_loop == "pipelined")


def _sync(rig: Any) -> None:
    """Join a pipelined rig's physics thread, so that the world can be read (no-op for other rigs)."""
    sync = getattr(rig, "sync", None)
    if sync is not None:
        sync()


def resolve_detector_spec(spec: DetectorSpec) -> tuple[str, Path | None]:
    """(name for the report, model path or None) of a string/path spec; ValueError / FileNotFoundError naming it."""
    if callable(spec):
        return getattr(spec, "name", getattr(spec, "__name__", type(spec).__name__)), None
    if isinstance(spec, (str, Path)) and str(spec) == "oracle":
        return "oracle", None
    if isinstance(spec, (str, Path)) and str(spec) == "yolo":
        from flyanchor.detector.onnx_detector import check_shipped_model, default_model_path

        path = default_model_path()
        if not path.is_file():
            raise FileNotFoundError(f"detector 'yolo': the shipped model {path} is missing (run from a checkout with models/, "
                                    f"or pass --detector PATH)")
        return "yolo", check_shipped_model(path)
    if isinstance(spec, (str, Path)) and str(spec):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"detector {str(spec)!r} is neither one of {list(DETECTOR_CHOICES)} nor an existing ONNX model file")
        return str(path), path
    raise ValueError(f"detector must be one of {list(DETECTOR_CHOICES)}, a model path or a factory, got {spec!r}")


def _build_detector(spec: DetectorSpec, model_path: Path | None, world: Any, rig: Any, sim_loop: str = "lockstep",
                    threads: int | None = None) -> Any:
    if callable(spec):
        return spec(world)
    if model_path is None:
        from flyanchor.detector.oracle import OracleDetector

        # the oracle segments the state the stack's frame was rendered from (a pipelined rig's snapshot)
        return OracleDetector.from_scene(world.camera, getattr(rig, "mirror_data", world.data), world.index)
    from flyanchor.detector.onnx_detector import YoloOnnxConfig, YoloOnnxDetector

    # beside the physics thread, ONNX Runtime's workers sleep between operators instead of spinning on
    # the core the physics and the renderer need (measured: 0.40-0.47 → 0.51-0.65 × real time)
    # ``threads``: ONNX Runtime's intra-op threads (None: its default, one per core)
    return YoloOnnxDetector(model_path, config=YoloOnnxConfig(spin_wait=sim_loop != "pipelined", num_threads=threads))


def _settle(rig: Any, world: Any, timeout_s: float) -> dict[str, Any]:
    """After the runner's safe stop: keep time running until no drone flies (≤ ``timeout_s`` [s]); the final state."""
    _sync(rig)
    t0 = world.t
    while any(d.mode in ("taking_off", "flying", "landing") for d in world.drones) and world.t - t0 < timeout_s:
        rig.wait(0.1)
        _sync(rig)
    modes = [d.mode for d in world.drones]
    return {"drone_modes": modes, "all_down": all(m in ("landed", "emergency") for m in modes),
            "settle_time_s": world.t - t0}


def run_simulated_mission(scene: str | Path, seed: int, *, detector: DetectorSpec = "yolo", link: str = "sim",
                          camera_rate_hz: float | None = None, stack_config: Any = None,
                          out_dir: str | Path | None = None, record: RecordingConfig | None = None,
                          figures: bool = True, mission_config: Any = None, world_config: Any = None,
                          progress: Callable[[str], None] | None = None,
                          display: Any = None, settle_timeout_s: float = 10.0, realtime: bool = False,
                          sim_loop: str | None = None, detector_threads: int | None = None,
                          profile: bool = False, faults: Any = None) -> dict[str, Any]:
    """Run the mission on ``scene`` (a scenario name or YAML path) with ``seed``; returns the report dict.

    ``detector``: ``"yolo"`` (shipped model), ``"oracle"``, a model path or a factory ``world → Detector``.
    ``link``: ``"sim"`` (in-process) or ``"udp"`` (DJITelloPy + the Tello SDK emulator on loopback, see
    :mod:`flyanchor.mission.udp_rig`); the report's ``link`` says which. ``camera_rate_hz`` [Hz]
    overrides the scene's camera rate. ``stack_config``: a YAML path, a
    :class:`~flyanchor.config.StackConfig` or None (the shipped default). ``out_dir``: where the outputs go (None = nothing written).
    ``record``: recording settings (None = no MCAP); ``figures``: write the PNGs (needs ``out_dir``).
    ``mission_config`` (:class:`~flyanchor.mission.runner.MissionConfig` or a YAML path; default: the
    defaults, which scan both sides when the scene has more than two drones, else the front) and ``world_config``
    (:class:`~flyanchor.sim.world.SimWorldConfig`) override defaults. ``progress`` receives the runner's
    phase messages; ``display`` (e.g. :class:`~flyanchor.mission.progress.MissionProgress`) gets
    ``attach(rig, runner)``. After the runner stops, time runs on up to ``settle_timeout_s`` [s] so that
    the drones it told to land are down; the report's ``safe_state`` says whether they are.
    ``realtime``: pace the simulated clock to the wall clock (:class:`~flyanchor.mission.pacing.RealTimePacer`;
    the report's ``realtime`` gives the pacing summary, None when off); its results do not change.
    ``sim_loop``: how the ``sim`` link runs (:data:`SIM_LOOP_CHOICES`; None: :func:`resolve_sim_loop`; the
    report's ``sim_loop``; ``udp`` is always lock-step). ``detector_threads``: ONNX Runtime intra-op
    threads of a YOLO detector (None: its default, one per core; ``flyanchor eval`` workers pin it to 1).
    The report's ``versions`` (:func:`~flyanchor.mission.versions.collect_versions`) says what it ran with.
    ``profile``: the report's ``profile`` says where the wall time went, phase by phase
    (:class:`~flyanchor.mission.profiling.MissionProfiler`; lock-step ``sim`` link only).
    ``faults``: a :class:`~flyanchor.sim.faults.FaultSpec`, its command-line text or None (none): faults
    the simulator and the rig's devices inject (:mod:`flyanchor.sim.faults`); the report's ``fault_spec``
    is its text and ``faults`` says what was injected when (both None without faults).
    """
    check_link(link)
    sim_loop = resolve_sim_loop(sim_loop, profile)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if detector_threads is not None and (isinstance(detector_threads, bool) or not isinstance(detector_threads, int)
                                         or detector_threads < 1):
        raise ValueError(f"detector_threads must be None or an integer >= 1, got {detector_threads!r}")
    check_profile(profile, link, sim_loop)
    if record is not None and out_dir is None:
        raise ValueError("record needs out_dir (where recording.mcap goes)")
    det_name, model_path = resolve_detector_spec(detector)
    from flyanchor.sim.faults import FaultInjector, FaultSpec, parse_faults

    fault_spec = parse_faults(faults) if isinstance(faults, str) else faults
    if fault_spec is not None and not isinstance(fault_spec, FaultSpec):
        raise ValueError(f"faults must be a FaultSpec, its text or None, got {faults!r}")
    if fault_spec is not None:
        fault_spec.check_link(link)  # the UDP link faults need the emulators' links (udp_rig)

    from flyanchor.config import load_stack_config
    from flyanchor.mission.figures import write_figures
    from flyanchor.mission.mcap_writer import FoxgloveMcapWriter
    from flyanchor.mission.recorder import MissionRecorder
    from flyanchor.mission.report import check_report, write_json
    from flyanchor.mission.runner import MissionConfig, MissionRunner, load_mission_config
    from flyanchor.mission.score import TruthRecorder, score
    from flyanchor.mission.versions import collect_versions
    from flyanchor.sim.world import SimulationDiverged, SimWorld

    from flyanchor.config import StackConfig

    stack = stack_config if isinstance(stack_config, StackConfig) else load_stack_config(stack_config)
    if isinstance(mission_config, (str, Path)):  # validated, like the stack config, before anything is built
        mission_config = load_mission_config(mission_config)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    outputs: dict[str, Any] = {}
    with contextlib.ExitStack() as stack_cm:
        # SIGINT / SIGTERM wait for the next control period (interrupts.check), so the partial report and the
        # files are written; one arriving after the last period is raised when everything is closed
        interrupts = stack_cm.enter_context(DeferredInterrupts())
        world = SimWorld(scene, seed, world_config, camera_rate_hz=camera_rate_hz)
        stack_cm.callback(world.close)
        writer = None
        if record is not None:
            writer = stack_cm.enter_context(FoxgloveMcapWriter(out / "recording.mcap", compression=record.compression))
            outputs["recording"] = "recording.mcap"
        if mission_config is None:
            mission_config = MissionConfig()
        rig = _build_rig(world, link, sim_loop, 1.0 / mission_config.control_rate_hz)
        if hasattr(rig, "close"):
            stack_cm.callback(rig.close)  # before world.close: udp links land and release their sockets first
        rig.on_wait.append(interrupts.check)  # before the recorders: an interrupt stops the mission before they record
        truth = TruthRecorder(world)
        rig.on_wait.append(truth)
        pacer = None
        if realtime:
            from flyanchor.mission.pacing import RealTimePacer

            pacer = RealTimePacer(lambda: world.t)
            rig.on_wait.append(pacer)
        injector = None
        if fault_spec is not None and fault_spec.any:
            injector = FaultInjector(fault_spec, seed)
            injector.install(rig, world)
        det = _build_detector(detector, model_path, world, rig, sim_loop if link == "sim" else "lockstep", detector_threads)
        if injector is not None:
            det = injector.wrap_detector(det, (world.camera.intrinsics.width, world.camera.intrinsics.height))
        runner = MissionRunner(rig, det, stack, mission_config, progress=progress)
        truth.runner = runner
        recorder = MissionRecorder(world, record, writer)
        recorder.attach(rig, runner)
        if display is not None:
            display.attach(rig, runner)
        profiler = None
        if profile:
            from flyanchor.mission.profiling import MissionProfiler

            profiler = MissionProfiler()
            profiler.attach(rig, runner)
        interrupted: BaseException | None = None
        diverged = False
        try:
            log = runner.run()
        except SimulationDiverged as exc:  # the simulator, not the stack, failed: a reported failure, no crash
            diverged = True
            log = {"failure": {"phase": runner.phase, "anchor": None, "reason": f"simulator: {exc}", "time_s": world.t},
                   "phases": runner.phase_log}
        except BaseException as exc:  # Ctrl-C or a bug: the runner has already stopped safely (its finally)
            interrupted = exc
            if isinstance(exc, Interrupted):
                reason = str(exc)
            elif isinstance(exc, KeyboardInterrupt):
                reason = "interrupted (Ctrl-C)"
            else:
                reason = f"{type(exc).__name__}: {exc}"
            log = {"failure": {"phase": runner.phase, "anchor": None, "reason": reason, "time_s": world.t},
                   "phases": runner.phase_log}
        safe_state: dict[str, Any] = {}
        try:
            _sync(rig)
        except SimulationDiverged:
            diverged = True
        if interrupted is None and not diverged:
            safe_state = _settle(rig, world, settle_timeout_s)
        trace = recorder.finish()
        failure = log["failure"]
        if failure is not None:  # the rig's clock is the simulated one
            failure = {**{k: v for k, v in failure.items() if k != "time_s"}, "sim_time_s": failure.get("time_s")}
        report: dict[str, Any] = {"scenario": world.scenario.name, "seed": seed, "link": link,
                                  "sim_loop": sim_loop if link == "sim" else "lockstep", "detector": det_name,
                                  "sim_time_s": world.t, "wall_time_s": 0.0, "failure": failure,
                                  "phases": log["phases"], "versions": collect_versions()}
        if model_path is not None:
            report["detector_model"] = str(model_path)
        try:
            report.update(score(world, runner, log, truth))
        except Exception as exc:  # noqa: BLE001 - scoring a half-run must not mask the interrupt
            if interrupted is None and not diverged:
                raise
            report.update({"success": False, "wires": [], "targets": [], "anchors": [],
                           "drive": {"completed": False, "displacement_m": None, "max_tension_n": truth.max_tension_n},
                           "score_error": f"{type(exc).__name__}: {exc}"})
        if interrupted is not None:
            report["success"] = False
            report["drive"]["completed"] = False
            report["interrupted"] = True
        report["safe_state"] = safe_state
        report["fault_spec"] = fault_spec.text() if injector is not None else None
        report["faults"] = injector.summary() if injector is not None else None
        report["realtime"] = pacer.summary() if pacer is not None else None
        if profiler is not None:
            report["profile"] = profiler.summary()
        report["recording"] = {"frames": recorder.frames_recorded, "messages": dict(writer.message_count)} if writer else None
        if out is not None:
            trace.save_npz(out / "trace.npz")
            outputs["trace"] = "trace.npz"
            if figures:
                try:
                    outputs["figures"] = [p.name for p in write_figures(trace, out)]
                except Exception:
                    if interrupted is None:
                        raise
        report["outputs"] = outputs
        report["wall_time_s"] = time.perf_counter() - wall0
        check_report(report)
        if out is not None:
            write_json(report, out / "report.json")
        if interrupted is not None:
            raise interrupted
    return report
