"""`flyanchor run --hardware`: the mission on a HardwareRig built from a hardware registry, with the
simulator's Tello SDK emulator as the drones (unmodified DJITelloPy through the real TelloLink, on
loopback) and test doubles only where CubiX's own modules would be (winches, pan-tilt head) and for the
camera (an analytic ray-caster of bars in front of CubiX, with boxes from its instance image).

Covered: Ctrl-C or a crash mid-phase → the flying drone lands, every winch holds, report.json and the
telemetry recording are written; a drone estimate outside the geofence → the phase aborts and it lands;
a planned waypoint outside the geofence → abort before any take-off; a declined prompt → nothing moves;
config problems name the field; the CLI's --hardware / scene exclusion.

Each emulator test has its own loopback addresses (127.0.0.6x) and state port (2886x); the physics runs
at a few times real time and the rig and the links run on the emulator's clock.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import yaml

import djitellopy  # noqa: F401  (a main dependency: a missing install must fail, not skip)

from flyanchor.cli import main
from flyanchor.config import StackConfig
from flyanchor.config_loader import ConfigError
from flyanchor.demo.oracle import oracle_detections
from flyanchor.demo.world import DemoWorld, DemoWorldConfig
from flyanchor.hardware.backends import ManualHelipads, StaticPose, register_device_backend, unregister_device_backend
from flyanchor.hardware.config import HardwareConfig, load_hardware_config
from flyanchor.hardware.protocols import check_winch_drive
from flyanchor.mission.hardware_rig import GuardedDroneLink, HardwareRig, T_cubix_camera_at, _sigint_deferred
from flyanchor.mission.hardware_run import HardwareSetupError, run_hardware_mission
from flyanchor.mission.rig import head_angles_to
from flyanchor.mission.runner import MissionConfig
from flyanchor.recognition.detection import Detection
from flyanchor.sensors import OdomReading, RgbdFrame, WinchState
from flyanchor.sim.emulation import EmulatedTellos
from flyanchor.sim.tello_sdk import prepare_djitellopy_loopback
from flyanchor.synthetic.pointmass_drone import PointMassDroneParams
from flyanchor.synthetic.raycast import Cylinder, Plane, Raycaster

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

EXAMPLE = Path(__file__).resolve().parents[1] / "config" / "hardware.example.yaml"

prepare_djitellopy_loopback()  # before any Tello() of this process

#: Scan straight ahead at the low bars; short phases (rig time on the emulator's clock).
MISSION = MissionConfig(scan_aims_cubix=[(2.0, 0.0, 0.4)], scan_frames_per_aim=8, head_settle_s=0.2, phase_timeout_s=20.0)


# ---------------------------------------------------------------------------------- test doubles
class InstantWinch:
    """WinchDrive double (CubiX's winch protocol is not public): reaches a commanded length at once,
    no tension; records every command and hold."""

    def __init__(self) -> None:
        self.paid_out_m = 0.0
        self.commands: list[tuple[float, float]] = []
        self.holds = 0

    def command_length(self, target_m: float, speed_mps: float) -> None:
        self.commands.append((float(target_m), float(speed_mps)))
        self.paid_out_m = float(target_m)

    def hold(self) -> None:
        self.holds += 1

    def read(self) -> WinchState:
        return WinchState(self.paid_out_m, 0.0)


class RecordingHead:
    """PanTiltHead double: reports the commanded angles [rad]."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, float]] = []

    def point(self, pan_rad: float, tilt_rad: float) -> None:
        self.commands.append((pan_rad, tilt_rad))

    def angles(self) -> tuple[float, float]:
        return self.commands[-1] if self.commands else (0.0, 0.0)


class BarsCamera:
    """RgbdSource double: ray-cast depth of the demo world's bars (on posts, ground, CubiX's box) seen from
    the rig's camera pose, a frame every 0.1 s of rig time. ``fault()``, if given, runs on every read
    (to inject a Ctrl-C or a crash mid-phase)."""

    def __init__(self, clock: Callable[[], float], seed: int = 3, fault: Callable[[], None] | None = None) -> None:
        world = DemoWorld(DemoWorldConfig(bar_height_m=(0.45, 0.5)), seed, PointMassDroneParams())
        self.prims: list = [Plane(), world.robot]
        self.labels: dict[int, tuple[str, int]] = {}
        for i, bar in enumerate(world.bars):
            self.prims.append(Cylinder(tuple(bar.p0_world), tuple(bar.p1_world), bar.radius_m))
            self.labels[len(self.prims)] = ("bar", i)
        self.prims += world.posts
        self.K = StackConfig().camera.intrinsics()
        self.raycaster = Raycaster(self.K)
        self.clock, self.fault = clock, fault
        self.rng = np.random.default_rng(seed)
        self.pose: Callable[[float], np.ndarray] | None = None
        self.last_ids: np.ndarray | None = None
        self.running = False
        self._next = -math.inf

    def bind(self, pose_provider: Callable[[float], np.ndarray]) -> "BarsCamera":
        self.pose = pose_provider
        return self

    def start(self) -> None:
        self.running = True

    def stop(self) -> None:
        self.running = False

    @property
    def intrinsics(self):  # noqa: ANN201
        return self.K

    @property
    def depth_scale_m(self) -> float | None:
        return None

    def read(self) -> RgbdFrame | None:
        if self.fault is not None:
            self.fault()
        t = self.clock()
        if not self.running or t < self._next:
            return None
        self._next = t + 0.1
        T = self.pose(t)
        r = self.raycaster.render(T, self.prims, rng=self.rng)
        self.last_ids = r.instance_id
        return RgbdFrame(rgb=np.zeros((self.K.height, self.K.width, 3), np.uint8), depth_m=r.depth_m.astype(np.float32),
                         timestamp_s=float(t), T_world_camera=T, intrinsics=self.K)


class BoxesOfBars:
    """Detector double: the bars' boxes from the camera's last instance image (seeded jitter)."""

    def __init__(self, camera: BarsCamera) -> None:
        self.camera = camera
        self.rng = np.random.default_rng(7)

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        if self.camera.last_ids is None:
            return []
        return [d for d, _ in oracle_detections(self.camera.last_ids, self.camera.labels, self.rng, jitter_px=0.5, min_size_px=4)]


# ---------------------------------------------------------------------------------- helpers
def _example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def _config(tmp_path: Path, hosts: list[str], port: int, *, fence_max_z: float = 2.5, edit=None) -> Path:
    data = _example()
    data["drones"] = [{"name": f"a{i}", "address": h, "helipad": i, "winch_exit": f"exit_top_{i}"} for i, h in enumerate(hosts)]
    data["network"].update(state_port=port, command_timeout_s=1.0, connect_timeout_s=2.0, retries=1)
    data["limits"]["geofence_world"] = {"min_xyz": [-3.0, -3.0, 0.0], "max_xyz": [3.0, 3.0, fence_max_z]}
    if edit is not None:
        edit(data)
    path = tmp_path / "hw.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _rig_options(emu: EmulatedTellos, camera: BarsCamera, winches: list[InstantWinch], head: RecordingHead) -> dict:
    return dict(camera_factory=camera.bind, winch_drives=winches, head=head, clock=emu.sim_clock,
                link_options=dict(clock=emu.sim_clock, bind_host="127.0.0.1", takeoff_timeout_s=10.0, land_timeout_s=10.0))


def _commands(emu: EmulatedTellos, i: int) -> list[str]:
    return [c for c, _ in emu.servers[i].log]


def _report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt for the test, whatever this process inherited (a shell starts
    background jobs with SIGINT ignored, and Python then keeps ignoring it)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


# ---------------------------------------------------------------------------------- emulator tests
@pytest.mark.parametrize("fault", ["sigint", "crash"])
def test_ctrl_c_or_crash_mid_phase_lands_holds_and_writes_the_report(tmp_path: Path, fault: str, sigint_raises) -> None:
    hosts = ["127.0.0.61", "127.0.0.62"] if fault == "sigint" else ["127.0.0.63", "127.0.0.64"]
    port = 28861 if fault == "sigint" else 28863
    expected, reason = {"sigint": (KeyboardInterrupt, "KeyboardInterrupt: "),
                        "crash": (RuntimeError, "RuntimeError: injected mid-phase")}[fault]
    out = tmp_path / "out"
    winches, head = [InstantWinch() for _ in range(4)], RecordingHead()
    with EmulatedTellos(hosts, port, rtf=4.0, max_wall_s=60.0) as emu:
        flying_reads = []

        def inject() -> None:  # a real Ctrl-C (SIGINT) or a crash on the 10th control tick after anchor 0 is up
            if emu.drones[0].mode == "flying":
                flying_reads.append(1)
                if len(flying_reads) == 10:
                    if fault == "sigint":
                        os.kill(os.getpid(), signal.SIGINT)
                        for _ in range(5000):  # the interpreter raises KeyboardInterrupt in here (≤ 5 s even under load)
                            time.sleep(0.001)
                        raise AssertionError("SIGINT was not delivered")
                    raise RuntimeError("injected mid-phase")

        cam = BarsCamera(emu.sim_clock, fault=inject)
        with pytest.raises(expected):
            run_hardware_mission(_config(tmp_path, hosts, port), out_dir=out, detector=BoxesOfBars(cam), yes=True,
                                 mission=MISSION, rig_options=_rig_options(emu, cam, winches, head))
        # anchor 0 took off, streamed rc, and was landed; anchor 1 never took off
        log0 = emu.servers[0].log
        assert ("takeoff", "ok") in log0 and ("land", "ok") in log0
        assert any(c.startswith("rc ") for c, _ in log0)
        assert emu.drones[0].mode == "landed"
        assert "takeoff" not in _commands(emu, 1) and emu.drones[1].mode == "landed"
    # wire paid out for anchor 0 before take-off; every winch held
    assert winches[0].commands and all(w.holds >= 1 for w in winches)
    assert head.commands  # the scan pointed the head
    report = _report(out)
    assert report["confirmed"] is True
    assert report["failure"]["phase"] == "launch anchor 0"
    assert report["failure"]["reason"] == reason
    assert "a0: landed" in report["safety"]["rig"]
    assert [p for p, _ in report["phases"]][:3] == ["scan", "plan", "launch anchor 0"]
    assert sum(t["converged"] for t in report["targets"]) >= 2
    lines = (out / "telemetry.jsonl").read_text().splitlines()
    assert len(lines) == report["recording_lines"] > 10
    last = json.loads(lines[-1])
    assert last["phase"] == "launch anchor 0" and last["drones"][0]["flying"] is True


def test_drone_estimate_outside_the_geofence_aborts_and_lands(tmp_path: Path) -> None:
    hosts, port = ["127.0.0.65"], 28865
    out = tmp_path / "out"
    winches, head = [InstantWinch() for _ in range(4)], RecordingHead()
    prompts: list[str] = []
    with EmulatedTellos(hosts, port, rtf=4.0, max_wall_s=60.0) as emu:
        cam = BarsCamera(emu.sim_clock)
        # helipad at z 0.3 m [world]; the Tello takes off to ~0.9 m above it, the fence ends at 0.95 m (the
        # planned waypoints around the bar at ~0.5 m reach ~0.87 m)
        report = run_hardware_mission(_config(tmp_path, hosts, port, fence_max_z=0.95), out_dir=out, detector=BoxesOfBars(cam),
                                      confirm=lambda p: prompts.append(p) or "yes", show=lambda _s: None,
                                      mission=MISSION, rig_options=_rig_options(emu, cam, winches, head))
        assert ("takeoff", "ok") in emu.servers[0].log and ("land", "ok") in emu.servers[0].log
        assert emu.drones[0].mode == "landed"
    assert len(prompts) == 1
    f = report["failure"]
    assert f["phase"] == "geofence" and f["anchor"] == 0, f
    assert "is outside the geofence" in f["reason"] and "a0" in f["reason"]
    assert _report(out)["failure"] == f
    assert all(w.holds >= 1 for w in winches)


def test_planned_waypoint_outside_the_geofence_aborts_before_take_off(tmp_path: Path) -> None:
    hosts, port = ["127.0.0.66"], 28866
    out = tmp_path / "out"
    winches, head = [InstantWinch() for _ in range(4)], RecordingHead()
    helipads = ManualHelipads()
    with EmulatedTellos(hosts, port, rtf=4.0, max_wall_s=60.0) as emu:
        cam = BarsCamera(emu.sim_clock)
        opts = _rig_options(emu, cam, winches, head) | {"helipads": helipads}
        report = run_hardware_mission(_config(tmp_path, hosts, port, fence_max_z=0.6), out_dir=out, detector=BoxesOfBars(cam),
                                      yes=True, mission=MISSION, rig_options=opts)
        assert all(c in ("command", "battery?") for c in _commands(emu, 0))  # no take-off, no rc
    f = report["failure"]
    assert f["phase"] == "geofence" and "planned waypoint" in f["reason"], f
    assert helipads.requests == []  # checked before the helipads move
    assert all(not w.commands for w in winches)


def test_declined_prompt_moves_nothing(tmp_path: Path) -> None:
    hosts, port = ["127.0.0.67", "127.0.0.68"], 28867
    out = tmp_path / "out"
    winches, head = [InstantWinch() for _ in range(4)], RecordingHead()
    shown: list[str] = []
    with EmulatedTellos(hosts, port, rtf=4.0, max_wall_s=30.0) as emu:
        cam = BarsCamera(emu.sim_clock)
        report = run_hardware_mission(_config(tmp_path, hosts, port), out_dir=out, detector=BoxesOfBars(cam),
                                      confirm=lambda _p: "no", show=shown.append, mission=MISSION,
                                      rig_options=_rig_options(emu, cam, winches, head))
        for i in range(2):
            assert set(_commands(emu, i)) <= {"command", "battery?"}  # reached, never moved
            assert emu.drones[i].mode == "landed"
    assert report["failure"]["phase"] == "confirm" and report["confirmed"] is False
    assert head.commands == [] and all(not w.commands for w in winches)
    assert "geofence" in shown[0] and "a1 127.0.0.68: battery" in shown[0] and "unfold the helipads by hand" in shown[0]
    assert [d["battery_pct"] for d in report["preflight"]["drones"]] == [pytest.approx(100, abs=2)] * 2
    assert _report(out)["failure"]["phase"] == "confirm"


# ---------------------------------------------------------------------------------- config errors
def _setup_error(tmp_path: Path, edit, **kw) -> str:
    path = _config(tmp_path, ["127.0.0.69"], 28869, edit=edit)
    with pytest.raises(HardwareSetupError) as err:
        run_hardware_mission(path, out_dir=tmp_path / "out", detector=BoxesOfBars(None), yes=True, **kw)  # type: ignore[arg-type]
    assert _report(tmp_path / "out")["failure"]["phase"] == "setup"
    return str(err.value)


def test_setup_errors_name_the_field(tmp_path: Path) -> None:
    msg = _setup_error(tmp_path, lambda d: d["winches"].update(backend="cubix"), rig_options={"head": RecordingHead()})
    assert msg.startswith("no winch driver configured: winches.backend = 'cubix'") and "register_winch_backend" in msg
    msg = _setup_error(tmp_path, lambda d: d["winches"].update(backend="none"), rig_options={"head": RecordingHead()})
    assert "no winch driver configured: winches.backend = 'none'" in msg
    four = {"winch_drives": [InstantWinch() for _ in range(4)]}
    msg = _setup_error(tmp_path, None, rig_options=four)
    assert msg.startswith("no pan-tilt head driver configured: head.backend = 'cubix'")
    msg = _setup_error(tmp_path, lambda d: d.pop("head"), rig_options=four)
    assert msg.startswith("head: run --hardware needs a 'head' section")
    msg = _setup_error(tmp_path, lambda d: d.pop("pose_source"), rig_options=four | {"head": RecordingHead()})
    assert msg.startswith("pose_source: run --hardware needs")
    msg = _setup_error(tmp_path, lambda d: d["drones"][0].pop("winch_exit"), rig_options=four | {"head": RecordingHead()})
    assert msg.startswith("drones[0].winch_exit")
    path = _config(tmp_path, ["127.0.0.69"], 28869)
    with pytest.raises(HardwareSetupError, match="--detector oracle exists only in the simulator"):
        run_hardware_mission(path, out_dir=tmp_path / "out2", detector="oracle")


@pytest.mark.parametrize("edit, field, value", [
    (lambda d: d["pose_source"].pop("T_world_cubix"), "pose_source", "T_world_cubix"),
    (lambda d: d["head"].update(tilt_limits_deg=[60, 10]), "head.tilt_limits_deg", "[60.0, 10.0]"),
    (lambda d: d["head"].update(pivot=[0, 0, 0]), "head.pivot", "0"),
    (lambda d: d["helipad_drive"].update(backend=""), "helipad_drive.backend", "''"),
])
def test_mission_sections_are_validated(tmp_path: Path, edit, field: str, value: str) -> None:
    path = _config(tmp_path, ["127.0.0.69"], 28869, edit=edit)
    with pytest.raises(ConfigError) as err:
        load_hardware_config(path)
    msg = str(err.value)
    assert str(path) in msg and field in msg and value in msg, msg


def test_helipad_outside_the_geofence_is_refused_before_contacting_anything(tmp_path: Path) -> None:
    def edit(d: dict) -> None:
        d["pose_source"]["T_world_cubix"] = {"xyz": [3.2, 0.0, 0.2], "rpy_deg": [0.0, 0.0, 0.0]}

    cfg = load_hardware_config(_config(tmp_path, ["127.0.0.69"], 28869, edit=edit))
    rig = HardwareRig(cfg, camera_factory=BarsCamera(lambda: 0.0).bind, winch_drives=[InstantWinch() for _ in range(4)],
                      head=RecordingHead())
    with pytest.raises(ValueError, match=r"helipads\[0\] \(drone 'a0'\) at \[3.25, 0.3, 0.3\] m \[world\] is outside limits.geofence_world"):
        rig.open()
    rig.close()


def test_cli_hardware_excludes_a_scene_and_reports_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = _config(tmp_path, ["127.0.0.69"], 28869)
    assert main(["run", "cliff", "--hardware", str(path), "--yes"]) == 2
    assert "give either a scene ('cliff') or --hardware CONFIG, not both" in capsys.readouterr().out
    data = _example()
    data["head"]["backend"] = 7
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert main(["run", "--hardware", str(bad)]) == 2
    assert "head.backend" in capsys.readouterr().out
    # the example names the 'cubix' winch back-end, which does not ship
    assert main(["run", "--hardware", str(EXAMPLE), "--out", str(tmp_path / "o")]) == 2
    text = capsys.readouterr().out
    assert "no winch driver configured" in text
    assert _report(tmp_path / "o")["failure"]["phase"] == "setup"


# ---------------------------------------------------------------------------------- pieces
def test_head_kinematics_point_the_camera_where_the_runner_aims() -> None:
    cfg = HardwareConfig.model_validate(_example())
    T0 = cfg.camera.T_cubix_camera.transform()
    pivot = np.asarray(cfg.head.pivot_xyz)
    T_wc = StaticPose(cfg.pose_source.T_world_cubix.transform()).T_world_cubix()
    for aim in ([2.0, 1.0, 1.5], [-1.5, -2.0, 0.3], [0.5, 0.2, 3.0]):
        pan, tilt = head_angles_to(T_wc, pivot, np.asarray(aim))
        T_world_camera = T_wc @ T_cubix_camera_at(T0, pivot, pan, tilt)
        d = np.asarray(aim) - T_world_camera[:3, 3]
        np.testing.assert_allclose(T_world_camera[:3, 2], d / np.linalg.norm(d), atol=1e-9)  # optical axis on the aim
        assert T_world_camera[2, 0] == pytest.approx(0.0, abs=1e-9)  # image rows stay level (x right is horizontal)


class _RcSink:
    name = "sink"
    is_flying = True

    def __init__(self) -> None:
        self.rc: list[tuple[int, int, int, int]] = []

    def send_rc(self, a: int, b: int, c: int, d: int) -> None:
        self.rc.append((a, b, c, d))

    def odometry(self) -> OdomReading:
        return OdomReading(np.array([0.0, 0.0, 0.5]), np.zeros(3), 0.0)


def test_guarded_link_limits_rc_and_estimates_from_its_helipad() -> None:
    sink = _RcSink()
    link = GuardedDroneLink(sink, 0, T_world_init=lambda: np.eye(4), before_move=lambda: None, rc_limits=(80, 40, 78))  # type: ignore[arg-type]
    link.send_rc(60, 60, -90, 100)
    a, b, c, d = sink.rc[-1]
    assert math.hypot(a, b) <= 80 and a == b and c == -40 and d == 78 and link.rc_limited == 1
    link.send_rc(10, -20, 30, -40)
    assert sink.rc[-1] == (10, -20, 30, -40) and link.rc_limited == 1
    with pytest.raises(ValueError, match="c \\(up\\)"):
        link.send_rc(0, 0, 101, 0)
    assert link.p_world_estimate() is None  # no take-off yet
    link.T_world_init = np.eye(4)
    link.T_world_init[:3, 3] = [1.0, 2.0, 0.3]
    np.testing.assert_allclose(link.p_world_estimate(), [1.0, 2.0, 0.8])


def test_registered_backends_are_used_and_the_limited_winch_conforms(tmp_path: Path) -> None:
    made: list[object] = []

    def factory(settings, config):  # noqa: ANN001, ANN202
        made.append(settings)
        return RecordingHead()

    register_device_backend("head", "cubix", factory)
    try:
        cfg = load_hardware_config(_config(tmp_path, ["127.0.0.69"], 28869))
        rig = HardwareRig(cfg, camera_factory=BarsCamera(lambda: 0.0).bind, winch_drives=[InstantWinch() for _ in range(4)])
        assert isinstance(rig.head, RecordingHead) and made == [cfg.head]
        assert isinstance(rig.pose_source, StaticPose) and isinstance(rig.helipad_drive, ManualHelipads)
        check_winch_drive(rig.winches[0])
        rig.point_head(math.radians(200.0), 0.1)  # beyond the pan limit: clamped
        assert rig.head.commands[-1] == (pytest.approx(math.radians(170.0)), 0.1) and rig.head_clamped == 1
        rig.close()
    finally:
        unregister_device_backend("head", "cubix")
    with pytest.raises(ValueError, match="other than"):
        register_device_backend("pose_source", "static", factory)


def test_ctrl_c_is_deferred_while_the_robot_is_made_safe(sigint_raises) -> None:
    notes: list[str] = []
    with _sigint_deferred(notes.append):
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 5.0  # let the interpreter run the handler (signals arrive asynchronously)
        while not notes and time.monotonic() < deadline:
            time.sleep(0.001)
    assert notes == ["Ctrl-C ignored while the robot is being made safe"]
    with pytest.raises(KeyboardInterrupt):  # the previous handler is back
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(5000):
            time.sleep(0.001)
