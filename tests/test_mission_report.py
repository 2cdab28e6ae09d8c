"""``flyanchor run`` outputs on short real runs in the MuJoCo cliff scene (oracle boxes), checked against
the simulator's truth:

* a drone that never shows in the camera: the mission reports that anchor in the recognise phase,
  lands it (it is back down where it took off) and writes report.json (issue schema, strict JSON),
  the figures and a recording whose clusters lie on the true bar;
* a target out of wire reach: a clear refusal in the plan phase, before anything takes off (no
  take-off, rc or winch command is ever sent, helipads stay folded);
* the recorder does not change the run; Ctrl-C inside a run still leaves a readable recording and a
  partial report.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from flyanchor.config import StackConfig
from flyanchor.detector.oracle import OracleDetector
from flyanchor.frames import distance_to_line
from flyanchor.mission.figures import FIGURE_NAMES
from flyanchor.mission.recorder import RecordingConfig
from flyanchor.mission.report import check_report
from flyanchor.mission.sim_rig import SimRig
from flyanchor.mission.runner import MissionConfig, MissionRunner
from flyanchor.mission.simrun import run_simulated_mission
from flyanchor.sim.world import SimWorld, SimWorldConfig

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

SCENE, SEED, CAMERA_HZ = "cliff", 1, 5.0
FRONT = MissionConfig(scan_aims_cubix=[(2.0, 0.0, 1.4)], recognise_timeout_s=2.0, wire_margin_m=0.0)
#: Coarser wire segments keep the one flight test fast; what is tested here does not depend on the wire.
COARSE_WIRE = SimWorldConfig(wire_segment_m=0.2)


class HiddenDrones:
    """Oracle boxes with every drone removed: the anchors never show in the camera. Keeps the world for the test."""

    name = "oracle-without-anchors"
    last: "HiddenDrones | None" = None

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.p_world_pad0 = [world.truth.p_world_drone(i) for i in range(len(world.drones))]
        self.inner = OracleDetector.from_scene(world.camera, world.data, world.index)
        HiddenDrones.last = self

    def detect(self, rgb: np.ndarray) -> list:
        return [d for d in self.inner.detect(rgb) if d.label != "anchor"]


def _strict_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{path} holds the non-JSON constant {c}"))


def _messages(path: Path) -> dict[str, list[tuple[int, dict]]]:
    out: dict[str, list[tuple[int, dict]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        for schema, channel, msg in reader.iter_messages():
            out.setdefault(channel.topic, []).append((msg.log_time, json.loads(msg.data)))
    return out


@pytest.fixture(scope="module")
def hidden_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, HiddenDrones]:
    out = tmp_path_factory.mktemp("hidden")
    report = run_simulated_mission(SCENE, SEED, detector=HiddenDrones, camera_rate_hz=CAMERA_HZ, out_dir=out,
                                   record=RecordingConfig(camera_rate_hz=2.0), mission_config=FRONT, world_config=COARSE_WIRE)
    assert HiddenDrones.last is not None
    return report, out, HiddenDrones.last


def test_a_drone_never_seen_is_reported_and_landed(hidden_run: tuple[dict[str, Any], Path, HiddenDrones]) -> None:
    report, out, det = hidden_run
    on_disk = check_report(_strict_json(out / "report.json"))
    assert on_disk["seed"] == SEED and on_disk["scenario"] == SCENE and on_disk["link"] == "sim"
    assert on_disk["detector"] == "oracle-without-anchors"
    f = on_disk["failure"]
    assert f["phase"] == "recognise" and f["anchor"] == 0 and "never recognised in the camera" in f["reason"]
    assert on_disk["success"] is False and on_disk["drive"]["completed"] is False
    (a,) = on_disk["anchors"]
    assert a["recognised"] is False and a["camera_fixes"] == 0 and a["position_rmse_m"] is None and a["max_error_m"] is None
    (w,) = on_disk["wires"]
    assert w["anchor"] == 0 and w["tied"] is False and w["time_to_tie_s"] is None
    # Truth: the drone did take off (≥ 0.5 m above its pad) and is down again (landed, no higher than its pad).
    z = np.load(out / "trace.npz")["p_world_anchor_truth"][:, 0, 2]
    assert abs(z[0] - det.p_world_pad0[0][2]) < 1e-6 and z.max() - z[0] >= 0.5
    world = det.world
    assert world.drones[0].mode == "landed" and on_disk["safe_state"]["all_down"] is True
    assert world.truth.p_world_drone(0)[2] <= det.p_world_pad0[0][2] + 0.05
    # The scan still worked: the bar estimate lies on the true bar.
    (t,) = on_disk["targets"]
    assert t["label"] == "bar" and t["position_error_m"] <= 0.02 and t["axis_error_deg"] <= 3.0


def test_report_figures_and_trace_are_written(hidden_run: tuple[dict[str, Any], Path, HiddenDrones]) -> None:
    report, out, _ = hidden_run
    assert set(report["outputs"]["figures"]) == set(FIGURE_NAMES)
    for name in FIGURE_NAMES:
        img = np.asarray(Image.open(out / name).convert("L"), dtype=float)
        assert img.shape[0] >= 300 and img.std() > 5.0
    tr = np.load(out / "trace.npz")
    t = tr["t_s"]
    assert t[0] == 0.0 and abs(t[-1] - report["sim_time_s"]) < 1e-9 and np.all(np.diff(t) > 0)
    assert np.median(np.diff(t)) == pytest.approx(0.1, abs=0.02)  # state_rate_hz 10
    assert np.isnan(tr["p_world_anchor_est"]).all()  # never recognised → never estimated


def test_recording_holds_camera_perception_and_truth(hidden_run: tuple[dict[str, Any], Path, HiddenDrones]) -> None:
    report, out, det = hidden_run
    msgs = _messages(out / "recording.mcap")
    for topic in ("/camera/rgb", "/camera/depth", "/camera/calibration", "/camera/detections", "/perception/clusters",
                  "/perception/cloud", "/tf", "/scene/wires", "/scene/anchors", "/scene/targets", "/mission/state", "/mission/log"):
        assert msgs.get(topic), f"no {topic} in the recording"
    t_rgb = np.array([t for t, _ in msgs["/camera/rgb"]]) / 1e9
    assert len(t_rgb) <= report["sim_time_s"] * 2.0 + 1 and np.all(np.diff(t_rgb) >= 0.5 - 1e-6)  # ≤ 2 Hz
    img = Image.open(__import__("io").BytesIO(base64.b64decode(msgs["/camera/rgb"][0][1]["data"])))
    assert img.size == (848, 480)
    assert [m["message"] for _, m in msgs["/mission/log"]][:2] == ["phase init", "phase scan"]
    # The bar boxes' nearest clusters lie on the true bar's surface (truth: the scene's capsule): all but
    # the odd spurious box of the detector (one that the recognition rejects), so the recorded clusters
    # are those of the recorded boxes.
    (bar,) = [g for g in det.world.index.targets if g.is_target]
    dets = {t: m for t, m in msgs["/camera/detections"]}
    n_checked = n_on_bar = 0
    for t, pc in msgs["/perception/clusters"]:
        pts = np.frombuffer(base64.b64decode(pc["data"]), "<f4").reshape(-1, 4)
        labels = [x["text"].split()[0] for x in dets[t]["texts"]]
        for k, label in enumerate(labels):
            p = pts[pts[:, 3] == k, :3].astype(float)
            if label != "bar" or len(p) < 30:
                continue
            d = np.array([distance_to_line(q, bar.p0_world, bar.p1_world) for q in p])
            n_on_bar += int(np.median(d) <= bar.radius_m + 0.02)
            n_checked += 1
    assert n_checked >= 3 and n_on_bar >= 0.8 * n_checked, (n_on_bar, n_checked)
    # The scan's obstacle map, written once as the scan ends: the true bar's surface is in it.
    (obstacles,) = msgs["/perception/obstacles"]
    pts = np.frombuffer(base64.b64decode(obstacles[1]["data"]), "<f4").reshape(-1, 3).astype(float)
    d_bar = np.array([distance_to_line(q, bar.p0_world, bar.p1_world) for q in pts])
    assert len(pts) > 500 and np.count_nonzero(np.abs(d_bar - bar.radius_m) < 0.03) >= 10
    assert report["obstacle_map"] == {"voxels": len(pts), "frames": 30}  # 5 scan views x 6 frames
    # The anchor's truth is recorded, its estimate is not (never recognised).
    states = [m for _, m in msgs["/mission/state"]]
    assert all(s["anchors"][0]["p_est"] is None for s in states) and states[-1]["anchors"][0]["p_truth"] is not None
    assert {s["phase"] for s in states} >= {"scan", "launch anchor 0"}
    frames = {tf["child_frame_id"] for _, m in msgs["/tf"] for tf in m["transforms"]}
    assert {"camera", "cubix", "anchor_0_truth", "target_0"} <= frames and "anchor_0_est" not in frames
    wires = msgs["/scene/wires"][-1][1]["entities"][0]["lines"]
    assert len(wires) == 1 and len(wires[0]["points"]) >= 3


def _short_wire() -> StackConfig:
    s = StackConfig()
    return s.model_copy(update={"wire_drive": s.wire_drive.model_copy(update={"max_length_m": 1.5})})


class _Counting:
    """Wraps a drone link or winch and counts every call that would move something."""

    def __init__(self, inner: Any, calls: list[str], moves: tuple[str, ...]) -> None:
        self._inner, self._calls, self._moves = inner, calls, moves

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if name in self._moves:
            def wrapped(*a: Any, **k: Any) -> Any:
                self._calls.append(name)
                return attr(*a, **k)
            return wrapped
        return attr


def test_target_out_of_wire_reach_is_refused_before_take_off_and_recording_changes_nothing(tmp_path: Path) -> None:
    world = SimWorld(SCENE, SEED, camera_rate_hz=CAMERA_HZ)
    try:
        rig = SimRig(world)
        calls: list[str] = []
        rig.drones = [_Counting(d, calls, ("takeoff", "send_rc", "land", "emergency")) for d in rig.drones]
        rig.winches = [_Counting(w, calls, ("command_length",)) for w in rig.winches]
        helipad_q0 = world.data.qpos[[world.model.jnt_qposadr[j] for j in world.index.helipad_joint_ids]].copy()
        p0 = world.truth.p_world_drone(0)
        paid0 = world.winches[0].paid_out_m
        det = OracleDetector.from_scene(world.camera, world.data, world.index)
        runner = MissionRunner(rig, det, _short_wire(), FRONT)
        log = runner.run()
        f = log["failure"]
        assert f["phase"] == "plan" and f["anchor"] == 0 and "out of wire reach" in f["reason"]
        assert calls == []  # no take-off, no rc, no winch command
        assert world.drones[0].mode == "landed" and np.linalg.norm(world.truth.p_world_drone(0) - p0) < 0.005
        assert world.winches[0].paid_out_m == pytest.approx(paid0, abs=1e-9)
        q = world.data.qpos[[world.model.jnt_qposadr[j] for j in world.index.helipad_joint_ids]]
        assert np.allclose(q, helipad_q0, atol=1e-3)  # helipads never unfolded
        (bar,) = [g for g in world.index.targets if g.is_target]
        (tgt,) = runner.targets.targets
        err = distance_to_line(tgt.p_world, bar.p0_world, bar.p1_world)
        assert err <= 0.02
    finally:
        world.close()
    # The same run (the lock-step loop of the SimRig above), recorded, through run_simulated_mission: the
    # same refusal, the same target estimate.
    r = run_simulated_mission(SCENE, SEED, detector="oracle", camera_rate_hz=CAMERA_HZ, stack_config=_short_wire(),
                              mission_config=FRONT, out_dir=tmp_path / "rec", record=RecordingConfig(camera_rate_hz=5.0),
                              sim_loop="lockstep")
    on_disk = check_report(_strict_json(tmp_path / "rec" / "report.json"))
    # the report names the failure as the runner did, its time on the simulated clock
    assert on_disk["failure"] == {**{k: v for k, v in f.items() if k != "time_s"}, "sim_time_s": f["time_s"]}
    assert on_disk["success"] is False and r["recording"]["frames"] >= 5
    assert on_disk["safe_state"]["drone_modes"] == ["landed"]
    (t,) = on_disk["targets"]
    assert t["position_error_m"] == pytest.approx(err, abs=1e-12)  # identical run with the recorder attached


def test_ctrl_c_mid_run_leaves_a_readable_recording_and_a_partial_report(tmp_path: Path) -> None:
    class CtrlCAfter:
        name = "oracle-then-ctrl-c"

        def __init__(self, world: SimWorld) -> None:
            self.inner, self.n = OracleDetector.from_scene(world.camera, world.data, world.index), 0

        def detect(self, rgb: np.ndarray) -> list:
            self.n += 1
            if self.n == 6:
                raise KeyboardInterrupt
            return self.inner.detect(rgb)

    out = tmp_path / "ctrl_c"
    with pytest.raises(KeyboardInterrupt):
        run_simulated_mission(SCENE, SEED, detector=CtrlCAfter, camera_rate_hz=CAMERA_HZ, out_dir=out,
                              record=RecordingConfig(camera_rate_hz=5.0), mission_config=FRONT)
    msgs = _messages(out / "recording.mcap")
    t_rgb = {t for t, _ in msgs["/camera/rgb"]}
    t_det = [t for t, _ in msgs["/camera/detections"]]
    assert len(t_rgb) >= 4 and len(t_det) >= 3 and set(t_det) <= t_rgb  # written up to the interrupt, boxes with their frame
    r = check_report(_strict_json(out / "report.json"))
    assert r["interrupted"] is True and r["success"] is False
    assert r["failure"] == {"phase": "scan", "anchor": None, "reason": "interrupted (Ctrl-C)", "sim_time_s": r["sim_time_s"]}


class DivergingWorld:
    """Oracle boxes; on its 3rd frame it makes wire 0's solve blow up (tension NaN), as the cliff climb did."""

    name = "oracle-then-diverge"

    def __init__(self, world: SimWorld) -> None:
        self.world, self.calls = world, 0
        self.inner = OracleDetector.from_scene(world.camera, world.data, world.index)

    def detect(self, rgb: np.ndarray) -> list:
        self.calls += 1
        if self.calls == 3:
            self.world.wires[0].tension_at_exit_n = float("nan")
        return self.inner.detect(rgb)


def test_a_diverged_simulation_is_a_reported_failure_not_a_crash(tmp_path: Path) -> None:
    report = run_simulated_mission(SCENE, SEED, detector=DivergingWorld, camera_rate_hz=CAMERA_HZ, out_dir=tmp_path,
                                   mission_config=FRONT, world_config=COARSE_WIRE, figures=False)
    on_disk = check_report(_strict_json(tmp_path / "report.json"))
    f = on_disk["failure"]
    assert f["phase"] == "scan" and f["reason"].startswith("simulator: simulation diverged") and "wire 0" in f["reason"]
    assert on_disk["success"] is False and report["success"] is False
