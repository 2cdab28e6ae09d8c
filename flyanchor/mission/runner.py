"""The mission: scan → assign → launch and recognise → re-observe → tie (all anchors of a side in
parallel) → tension → drive → land, on any :class:`~flyanchor.mission.rig.Rig`.

The stack runs exactly as in :mod:`flyanchor.demo.mission` (recognition, targets manager, planner,
EKF, sequencer, PID), but against devices: RGB-D frames and a detector, drone links, winches, the
pan-tilt head and CubiX's V-SLAM pose. Every phase has a timeout; any failure raises
:class:`~flyanchor.mission.errors.PhaseFailure` and the runner leaves the robot safe (drones land,
winches hold). The runner never reads simulator truth and imports no simulator module;
:mod:`flyanchor.mission.score` scores a finished run against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment

from flyanchor.anchor_control.ekf import AnchorEkf, assign_observations
from flyanchor.anchor_control.pid import AnchorPid
from flyanchor.anchor_control.watch import DroneWatch, DroneWatchConfig
from flyanchor.config import StackConfig
from flyanchor.config_loader import load_model
from flyanchor.frames import invert_transform
from flyanchor.limits import CUBIX_MAX_WINCH_SPEED_MPS, CUBIX_MAX_WIRE_LENGTH_M
from flyanchor.mission.errors import PhaseFailure
from flyanchor.mission.rig import Rig, head_angles_to
from flyanchor.planner.sequencer import ApproachMonitor, WaypointSequencer
from flyanchor.planner.tail_wind import TailWinder
from flyanchor.planner.tying import check_wire_budget, choose_mirror, path_world_to_target, plan_clear_tying_path_world
from flyanchor.recognition.detection import Detector
from flyanchor.sensors import OdomReading
from flyanchor.recognition.cloud import strided_depth_to_points
from flyanchor.recognition.known_targets import KnownCapsule, mask_known_targets
from flyanchor.recognition.pipeline import recognise_anchor_candidates, recognise_targets
from flyanchor.recognition.target_frame import TargetObservation
from flyanchor.targets.manager import TargetsManager
from flyanchor.targets.obstacle_map import ObstacleMap
from flyanchor.targets.poles import Pole, extract_poles, observe_pole, pole_reference
from flyanchor.targets.relocalise import MapRelocaliser, MapTarget
from flyanchor.wire_drive.drive import (climb_speed, plan_moves, reference_along, straight_lengths_m,
                                        tension_distribution_force, winch_speeds, with_position)


class MissionConfig(BaseModel):
    """Timing and thresholds of the mission phases."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    control_rate_hz: float = Field(30.0, gt=0.0, le=200.0, description="EKF / PID / rc rate [Hz]")
    head_settle_s: float = Field(0.6, ge=0.0, description="wait after moving the head before using frames [s]")
    scan_aims_cubix: list[tuple[float, float, float]] | None = Field(
        None, description="points the head looks at while scanning [m; CubiX frame]; null = the front (2, 0, 1.4) "
                          "with up to two drones, else the front and the back (-2, 0, 1.4)")
    scan_views_deg: list[tuple[float, float]] = Field(
        [(0.0, 0.0), (14.0, 0.0), (-14.0, 0.0), (14.0, 10.0), (-14.0, 10.0)], min_length=1,
        description="(pan, tilt) offsets [deg] of the views swept around each scan aim (tilt positive = up): the "
                    "detector sees the scene from several directions, because its score for a target depends on "
                    "where the target lies in the image and a single view can leave it below the threshold")
    scan_frames_per_aim: int = Field(6, ge=1, description="frames used per scan view")
    max_target_tilt_deg: float = Field(25.0, ge=0.0, le=90.0, description="targets steeper than this are not tied to [deg]")
    anchor_mask_margin_m: float = Field(0.05, ge=0.0, le=1.0, description="depth pixels in an anchor's box within this of a known target's surface are ignored (a drone behind a bar shares its box) [m]")
    hover_height_m: float = Field(0.8, gt=0.0, description="climb above the helipad before recognition [m]")
    reobserve_fixes: int = Field(8, ge=1, description="camera fixes accepted while hovering at rest before tying")
    exit_height_above_ground_m: float = Field(0.37, ge=0.0, le=5.0, description="height of the wire exits above the ground CubiX stands on [m] (its top exits); the slack wire is budgeted as lying on that ground")
    wire_margin_m: float = Field(0.5, ge=0.0, description="wire paid out beyond the planner's need before take-off [m]")
    lock_tension_n: float = Field(20.0, gt=0.0, description="winch tension that locks the anchor [N]: the drone hanging on its tail (motors off) is drawn in by the slow winding until its hook catches at the crossing; then the tension rises to this and the wire is held")
    tying_stall_s: float = Field(3.0, gt=0.0, description="the tying flight ends when the drone, heading for its last waypoint, has not come closer for this long (the wire holds it: the loop has closed on the bar; or it overshot); it then holds at its closest approach to that waypoint [s]")
    tying_stall_progress_m: float = Field(0.02, gt=0.0, description="progress toward the last waypoint that counts as moving [m]")
    wind_speed_mps: float = Field(0.1, gt=0.0, le=CUBIX_MAX_WINCH_SPEED_MPS, description="winding speed while tensioning [m/s]")
    take_up_tension_n: float = Field(1.0, gt=0.0, description="winch tension at which the slack between the exit and the target is taken up: the winch holds and the drone winds its tail (stack tail_wind) [N]")
    hang_tension_n: float = Field(1.0, gt=0.0, description="winch tension at which the slack between the exit and the target is taken up: the drone's motors go off and it hangs on its tail, and the winch winds on slowly (keep_taut_speed_mps) toward lock_tension_n [N]")
    keep_taut_speed_mps: float = Field(0.02, gt=0.0, le=CUBIX_MAX_WINCH_SPEED_MPS, description="a locked wire that falls below keep_taut_tension_n while the others are tied is wound in at this speed [m/s] (also the slow winding that draws a hanging drone in to its crossing)")
    keep_taut_tension_n: float = Field(5.0, gt=0.0, description="a locked wire below this tension while the others are tied is wound in slowly [N]; below lock_tension_n, since the caught knot holds without it and wires kept at the lock tension can drag CubiX across the ground")
    keep_taut_hysteresis: float = Field(1.5, ge=1.0, description="... until its tension is back above keep_taut_tension_n times this, then held [-]")
    draw_in_max_m: float = Field(2.0, gt=0.0, le=CUBIX_MAX_WIRE_LENGTH_M, description="after the motors go off, the winch draws the hanging drone in by at most this much wire while waiting for lock_tension_n; past it the tie has failed (the hook never caught: the wire pulls through) [m]")
    lock_settle_s: float = Field(1.0, ge=0.0, description="after the motors go off (the winch holding), the drone settles on its wire this long; then the wire is locked once it holds lock_tension_n, wound in at keep_taut_speed_mps until it does [s]")
    slip_tension_n: float = Field(2.0, gt=0.0, description="while driving, a locked wire below this tension [N] for slip_time_s has slipped off its target")
    slip_time_s: float = Field(0.5, gt=0.0, description="see slip_tension_n [s]")
    phase_timeout_s: float = Field(60.0, gt=0.0, description="timeout of each phase [s]")
    tying_timeout_s: float = Field(120.0, gt=0.0, description="timeout of the tying flight [s]; longer than phase_timeout_s, because a path with the planner's extra turn takes close to a minute to fly, and sometimes more")
    tension_timeout_s: float = Field(120.0, gt=0.0, description="timeout of the tension phase: slack take-up, tail winding (up to tail_wind.max_turns) and locking [s]")
    recognise_timeout_s: float = Field(20.0, gt=0.0, description="a drone not recognised in the camera this long after "
                                       "take-off fails the mission (it is reported, every drone lands) [s]")
    camera_loss_timeout_s: float | None = Field(None, gt=0.0, le=600.0,
                                                description="a flying drone without an accepted camera fix this long fails the phase, naming it "
                                                            "(its EKF coasts on odometry until then) [s]; null: never (each anchor's longest gap "
                                                            "is reported as max_camera_gap_s)")
    drone_watch: DroneWatchConfig = Field(default_factory=DroneWatchConfig,
                                          description="when a flying drone counts as lost (its link says it no longer "
                                                      "flies, its odometry froze or it falls): the mission then fails "
                                                      "safe, naming it")


MISSION_YAML_HEADER = """flyanchor mission configuration (defaults): timing and thresholds of the mission phases.
Generated by `flyanchor config-dump --mission`; edit a copy and pass it with --mission. Units in the
field names and comments; SI throughout."""


def default_scan_aims(n_drones: int) -> list[tuple[float, float, float]]:
    """Where the head looks while scanning [m; CubiX frame] when ``scan_aims_cubix`` is null: the front
    with up to two drones (one side's helipads), else the front and the back."""
    return [(2.0, 0.0, 1.4), (-2.0, 0.0, 1.4)] if n_drones > 2 else [(2.0, 0.0, 1.4)]


def load_mission_config(path: str | Path) -> MissionConfig:
    """Load and validate a mission config YAML (:class:`MissionConfig`); errors name the file, field and value."""
    return load_model(path, MissionConfig)


#: anchor states in which its drone flies with its motors on: tracked, controlled and watched
#: (:class:`DroneWatch`) every control period
AIRBORNE_STATES = ("takeoff", "hold", "tying", "flown", "tension", "winding", "seating")


@dataclass
class Anchor:
    """Per-drone stack state: its own EKF, PID and sequencer; nothing shared."""

    index: int
    ekf: AnchorEkf
    pid: AnchorPid
    state: str = "parked"
    target_id: int | None = None
    sequencer: WaypointSequencer | None = None
    path_world: NDArray[np.float64] | None = None
    winder: TailWinder | None = None  # winding the wire's tail onto the target after the tying path
    t_tying_start: float | None = None
    t_tying_done: float | None = None
    p_hold_world: NDArray[np.float64] | None = None  # position held while the wire is tensioned [m; world]
    path_shift_m: float = 0.0  # the tying path's shift along its target, away from other known targets [m]
    path_clearance_m: float = math.inf  # its drone-centre distance to the nearest other known target's surface [m]
    p_world_tie: NDArray[np.float64] | None = None  # where the standing part meets its target (first pass) [m; world]
    t_hang: float = 0.0  # when its motors went off [s]
    paid_out_at_hang_m: float = 0.0  # its winch's paid-out length then [m]
    rewinding: bool = False  # locked, and being wound in again because its tension fell below the lock tension
    estimates: list[tuple[float, NDArray[np.float64]]] = field(default_factory=list)
    watch: DroneWatch = field(default_factory=DroneWatch)  # whether it is still a live, airborne drone
    max_camera_gap_s: float = 0.0  # longest time without an accepted camera fix while flying, once recognised [s]


class MissionRunner:
    """One run of the mission on ``rig`` with ``detector``; :meth:`run` returns the stack's own log."""

    def __init__(self, rig: Rig, detector: Detector, stack: StackConfig, config: MissionConfig | None = None,
                 progress: Callable[[str], None] | None = None) -> None:
        self.rig, self.detector, self.stack = rig, detector, stack
        self.config = config or MissionConfig()
        self.progress = progress or (lambda _m: None)
        self.dt = 1.0 / self.config.control_rate_hz
        self.targets = TargetsManager(stack.targets)
        #: every surface the scan's depth frames saw [m; world]: obstacles the detector may have missed
        self.obstacles = ObstacleMap(stack.obstacles)
        T_wc = rig.T_world_cubix()
        self.anchors = [Anchor(i, AnchorEkf(T_wc @ rig.T_cubix_init(i), stack.anchor_ekf), AnchorPid(stack.pid),
                               watch=DroneWatch(self.config.drone_watch)) for i in range(len(rig.drones))]
        self.phase = "init"
        self.phase_log: list[tuple[str, float]] = []
        self.drive_log: list[dict[str, Any]] = []  # one entry per drive move (stack side: commanded, measured)
        #: V-SLAM drift against the target map, from targets seen again after the scan (None until then, or off)
        self.reloc: MapRelocaliser | None = None
        self.reloc_t_last_s: float | None = None  # when a sighting last updated it [s]
        #: the obstacle map's vertical poles, relocalisation landmarks across them [m; map frame]
        self.poles: list[Pole] = []
        self.pole_updates = 0  # pole sightings the relocaliser used
        self._scan_points: list[NDArray[np.float64]] = []  # each scan view's last frame (N, 3) [m; world], for the poles

    # -------------------------------------------------------------------------------- helpers
    def _T_world_cubix(self) -> NDArray[np.float64]:
        """CubiX's V-SLAM pose (4, 4), in the target map's frame once the drift is being estimated."""
        T = self.rig.T_world_cubix()
        return self.reloc.correct_transform(T) if self.reloc is not None else T

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_log.append((phase, self.rig.time_s))
        self.progress(f"{self.rig.time_s:6.1f} s  {phase}")

    def _aim(self, p_world: NDArray[np.float64]) -> None:
        pan, tilt = head_angles_to(self._T_world_cubix(), self.rig.p_cubix_head(), p_world)
        self.rig.point_head(pan, tilt)

    def _p_world_exit(self, i: int) -> NDArray[np.float64]:
        return (self._T_world_cubix() @ np.append(self.rig.p_cubix_exit(i), 1.0))[:3]

    def _tick(self, active: list[Anchor]) -> None:
        """One control period: frame (if any) → anchor recognition → EKFs (camera + odometry) → PIDs."""
        self.rig.wait(self.dt)
        self._keep_locked_taut()
        flying = [a for a in self.anchors if a.state in AIRBORNE_STATES]
        frame = self.rig.camera.read() if flying else None  # a frame nobody looks at is not taken
        cands = np.zeros((0, 3))
        if self.reloc is not None:
            self.reloc.predict(self.dt)
        if frame is not None and flying:
            all_dets = self.detector.detect(frame.rgb)
            self._relocalise(frame, all_dets)
            T_world_camera = self.reloc.correct_transform(frame.T_world_camera) if self.reloc is not None else frame.T_world_camera
            dets = [d for d in all_dets if d.label == "anchor"]
            if dets:
                depth = frame.depth_m
                known = self._known_capsules()
                if known:  # a drone behind a bar shares its box with it: drop the bar's pixels
                    depth = mask_known_targets(depth, frame.intrinsics, T_world_camera, [d.box_xyxy for d in dets],
                                               known, self.config.anchor_mask_margin_m)
                # every box's nearest clusters: each EKF's gate picks its own (the nearest one can be the
                # target and the wire on it, in front of a drone behind it)
                per_box = recognise_anchor_candidates(depth, dets, frame.intrinsics, T_world_camera, self.stack.recognition)
                cands = np.array([o.p_world for obs in per_box for o in obs]).reshape(-1, 3)
        assigned = assign_observations([a.ekf for a in flying], cands) if len(cands) else [None] * len(flying)
        odometry: dict[int, OdomReading] = {}  # this period's reading of each flying drone (one per link)
        for a, j in zip(flying, assigned):
            if a.ekf.initialized:
                a.ekf.predict(self.dt)
            odometry[a.index] = self.rig.drones[a.index].odometry()
            a.ekf.update(None if j is None else cands[j], odometry[a.index])
            if a.ekf.initialized:
                a.estimates.append((self.rig.time_s, a.ekf.p_world))
        self._watch_drones(odometry)
        for a in flying:
            self._control(a, a in active)

    def _watch_drones(self, odometry: dict[int, OdomReading]) -> None:
        """Every drone that should be in the air with its motors on is checked (:class:`DroneWatch`) on
        this period's ``odometry`` reading (by anchor index); a lost one fails the phase, naming it (the
        mission then lands the others and holds the winches)."""
        for a in self.anchors:
            if a.index not in odometry:  # not flying this period
                a.watch.reset()
                continue
            fault = a.watch.update(self.rig.time_s, odometry[a.index], self.rig.drones[a.index].is_flying)
            if fault is not None:
                raise PhaseFailure(self.phase, a.index, f"drone {a.index} lost ({fault.kind.value}): {fault.reason}")
            if a.ekf.initialized:
                gap = a.ekf.s_since_camera_fix
                a.max_camera_gap_s = max(a.max_camera_gap_s, gap)
                limit = self.config.camera_loss_timeout_s
                if limit is not None and gap > limit:
                    raise PhaseFailure(self.phase, a.index, f"drone {a.index}: no camera fix for {gap:.1f} s (> "
                                                            f"camera_loss_timeout_s {limit:g} s): the camera lost it")

    def _relocalise(self, frame: Any, dets: list) -> None:
        """Targets and poles seen again in ``frame`` (its detections ``dets``) update the V-SLAM drift estimate."""
        if self.reloc is None:
            return
        target_dets = [d for d in dets if d.label in ("bar", "branch")]
        if target_dets:
            for ob in recognise_targets(frame.depth_m, target_dets, frame.intrinsics, frame.T_world_camera, self.stack.recognition):
                if isinstance(ob, TargetObservation):
                    if self.reloc.update(ob.p_world, ob.T_world_target[:3, 1]):
                        self.reloc_t_last_s = self.rig.time_s
        if self.poles:
            depth = np.array(frame.depth_m, dtype=np.float64)  # a drone in front of a post is not the post
            h, w = depth.shape
            for d in dets:
                if d.label == "anchor":
                    x0, y0, x1, y1 = d.box_xyxy
                    depth[max(0, int(y0) - 4):min(h, int(math.ceil(y1)) + 4), max(0, int(x0) - 4):min(w, int(math.ceil(x1)) + 4)] = 0.0
            c = self.stack.obstacles
            pts = strided_depth_to_points(depth, frame.intrinsics, frame.T_world_camera, self.stack.poles.pixel_stride,
                                          min_range_m=c.min_range_m, max_range_m=c.max_range_m)
            for pole in self.poles:
                p_obs = observe_pole(pts, pole, self.reloc.delta_world, self.stack.poles)
                if p_obs is not None and self.reloc.update(p_obs, np.array([0.0, 0.0, 1.0])):
                    self.reloc_t_last_s = self.rig.time_s
                    self.pole_updates += 1

    def _keep_locked_taut(self) -> None:
        """While other anchors launch and tie, each locked wire is kept taut: a held winch keeps its
        length, and a wire that relaxes (its wrap settling, CubiX shifting) below the lock tension
        would leave a slack wrap — it is wound in slowly until it is back above
        ``keep_taut_tension_n`` × ``keep_taut_hysteresis``, then held again."""
        for a in self.anchors:
            if a.state != "locked":
                continue
            w = self.rig.winches[a.index]
            st = w.read()
            if st.tension_n < self.config.keep_taut_tension_n and not a.rewinding:
                self._wind_in_slowly(a)
            elif st.tension_n >= self.config.keep_taut_tension_n * self.config.keep_taut_hysteresis and a.rewinding:
                w.hold()
                a.rewinding = False

    def _wind_in_slowly(self, a: Anchor, to_paid_out_m: float | None = None) -> None:
        """Wind ``a``'s wire in at ``keep_taut_speed_mps`` until told otherwise, or down to
        ``to_paid_out_m`` [m] (default: 1 m less than now); sets ``a.rewinding``."""
        w = self.rig.winches[a.index]
        target = w.read().paid_out_m - 1.0 if to_paid_out_m is None else to_paid_out_m
        w.command_length(max(0.05, target), self.config.keep_taut_speed_mps)
        a.rewinding = True

    def _target(self, target_id: int) -> Any:
        """The targets manager's current estimate of target ``target_id``."""
        return next(t for t in self.targets.targets if t.id == target_id)

    def _known_capsules(self, exclude_id: int | None = None) -> list[KnownCapsule]:
        """The targets the manager knows, as capsules [m; world] (for masking them out of anchor boxes, and
        as obstacles to the other targets' tying paths), less target ``exclude_id``."""
        return [KnownCapsule.from_frame(t.T_world_target, t.diameter_m, t.visible_length_m) for t in self.targets.targets
                if t.diameter_m and t.visible_length_m and t.id != exclude_id]

    def _control(self, a: Anchor, active: bool) -> None:
        link = self.rig.drones[a.index]
        if a.state == "takeoff":
            link.send_rc(0, 0, 0, 0)  # keep-alive; the drone climbs by itself
            return
        if not a.ekf.initialized:
            link.send_rc(0, 0, 0, 0)
            return
        if a.state == "tying" and active and a.sequencer is not None:
            p_ref = a.sequencer.update(a.ekf.p_world, a.ekf.v_world)
        elif a.state == "winding" and a.winder is not None and a.target_id is not None:
            # winding the tail: a velocity set-point round the target, flown without the position loop
            T_world_target = self._target(a.target_id).T_world_target
            p_target = (invert_transform(T_world_target) @ np.append(a.ekf.p_world, 1.0))[:3]
            link.send_rc(*a.pid.velocity_command(T_world_target[:3, :3] @ a.winder.update(p_target, self.dt), a.ekf.yaw_world).rc)
            return
        elif a.state in ("flown", "tension", "seating") and a.p_hold_world is not None:
            p_ref = a.p_hold_world  # hold where the tying flight ended while the slack is wound in
        else:
            p_ref = a.ekf.p_world  # hold: damp the velocity only
        cmd = a.pid.step(a.ekf.p_world, a.ekf.v_world, p_ref, a.ekf.yaw_world, self.dt)
        link.send_rc(*cmd.rc)

    def _until(self, phase: str, cond: Callable[[], bool], active: list[Anchor], anchor: int | None = None,
               timeout_s: float | None = None) -> None:
        t0 = self.rig.time_s
        timeout = self.config.phase_timeout_s if timeout_s is None else timeout_s
        while not cond():
            if self.rig.time_s - t0 > timeout:
                raise PhaseFailure(phase, anchor, f"timeout after {timeout:g} s")
            self._tick(active)

    # -------------------------------------------------------------------------------- phases
    def scan(self) -> None:
        """Sweep the head over ``scan_views_deg`` around each scan aim, feeding every frame's targets to
        the targets manager; fails unless there are as many usable converged targets as drones."""
        self._enter("scan")
        T_wc = self._T_world_cubix()
        aims = self.config.scan_aims_cubix if self.config.scan_aims_cubix is not None else default_scan_aims(len(self.anchors))
        for aim in aims:
            p_world_aim = (T_wc @ np.append(np.asarray(aim, float), 1.0))[:3]
            pan0, tilt0 = head_angles_to(T_wc, self.rig.p_cubix_head(), p_world_aim)
            for d_pan_deg, d_tilt_deg in self.config.scan_views_deg:
                self.rig.point_head(pan0 + math.radians(d_pan_deg), tilt0 + math.radians(d_tilt_deg))
                self.rig.wait(self.config.head_settle_s)
                self._scan_view()
        usable = self._usable_targets()
        if len(usable) < len(self.anchors):
            raise PhaseFailure("scan", None, f"found {len(usable)} usable converged targets "
                               f"(of {len(self.targets.targets)} seen), need {len(self.anchors)}")
        if self.stack.relocalise.enabled:  # the map is fixed from here on: the targets (and poles) become landmarks
            landmarks = [MapTarget(t.p_world, t.T_world_target[:3, 1]) for t in self.targets.targets if t.converged]
            self.poles = self._map_poles()
            landmarks += [MapTarget(p.p_world(), np.array([0.0, 0.0, 1.0])) for p in self.poles]
            self.reloc = MapRelocaliser(landmarks, self.stack.relocalise)
        self._scan_points = []

    def _map_poles(self) -> list[Pole]:
        """The obstacle map's vertical poles, placed as the scan's own frames see them (none unless the
        obstacle map and the poles are enabled)."""
        if not (self.stack.poles.enabled and self.stack.obstacles.enabled) or not self._scan_points:
            return []
        z_ground = float(self._p_world_exit(0)[2]) - self.config.exit_height_above_ground_m
        lines = [(t.p_world, t.T_world_target[:3, 1], 0.5 * (t.diameter_m or 0.1)) for t in self.targets.targets]
        found = extract_poles(self.obstacles.points_world(), z_ground, lines, self.stack.poles)
        refs = [pole_reference(self._scan_points, p, self.stack.poles) for p in found]
        return [p for p in refs if p is not None]

    def _scan_view(self) -> None:
        """Use ``scan_frames_per_aim`` frames of the head's current view: detections → targets."""
        used = 0
        t0 = self.rig.time_s
        while used < self.config.scan_frames_per_aim:
            if self.rig.time_s - t0 > self.config.phase_timeout_s:
                raise PhaseFailure("scan", None, "no camera frames")
            self.rig.wait(self.dt)
            frame = self.rig.camera.read()
            if frame is None:
                continue
            used += 1
            if self.stack.obstacles.enabled:
                self.obstacles.add_frame(frame.depth_m, frame.intrinsics, frame.T_world_camera)
                if used == self.config.scan_frames_per_aim and self.stack.poles.enabled and self.stack.relocalise.enabled:
                    c = self.stack.obstacles
                    self._scan_points.append(strided_depth_to_points(frame.depth_m, frame.intrinsics, frame.T_world_camera,
                                                                     self.stack.poles.pixel_stride, min_range_m=c.min_range_m,
                                                                     max_range_m=c.max_range_m))
            dets = [d for d in self.detector.detect(frame.rgb) if d.label in ("bar", "branch")]
            for ob in recognise_targets(frame.depth_m, dets, frame.intrinsics, frame.T_world_camera, self.stack.recognition):
                if isinstance(ob, TargetObservation):
                    self.targets.observe(ob)
            self.targets.predict(self.dt)

    def _usable_targets(self) -> list:
        out = []
        for t in self.targets.targets:
            tilt = math.degrees(math.asin(min(1.0, abs(float(t.T_world_target[2, 1])))))
            if t.converged and tilt <= self.config.max_target_tilt_deg:
                out.append(t)
        return out

    def assign_and_plan(self) -> None:
        """One anchor per target (minimum summed helipad→target distance), a tying path each, and the
        wire budget checked before anything takes off."""
        self._enter("plan")
        usable = self._usable_targets()
        T_wc = self._T_world_cubix()
        pads = np.array([(T_wc @ self.rig.T_cubix_init(a.index))[:3, 3] for a in self.anchors])
        cost = np.array([[np.linalg.norm(pads[i] - t.p_world) for t in usable] for i in range(len(pads))])
        obstacle_points = self.obstacles.points_world() if self.stack.obstacles.enabled else None
        rows, cols = linear_sum_assignment(cost)
        max_wire = self.stack.wire_drive.max_length_m
        for i, j in zip(rows, cols):
            a, t = self.anchors[int(i)], usable[int(j)]
            p_exit = self._p_world_exit(a.index)
            mirror = choose_mirror(path_world_to_target(t.T_world_target, p_exit[None, :])[0])
            # keep the path clear of the other known targets (neighbouring branches / bars)
            others = self._known_capsules(exclude_id=t.id)
            clear = plan_clear_tying_path_world(
                t.T_world_target, t.diameter_m, self.stack.planner.model_copy(update={"mirror": mirror}), p_world_exit=p_exit,
                capsules_p0_world=[c.p0_world for c in others], capsules_p1_world=[c.p1_world for c in others],
                capsules_radius_m=[c.radius_m for c in others], visible_length_m=t.visible_length_m,
                obstacle_points_world=obstacle_points)
            path = clear.path_world
            a.path_shift_m, a.path_clearance_m = clear.shift_m, clear.clearance_m
            if others or obstacle_points is not None:
                self.progress(f"{self.rig.time_s:6.1f} s  plan anchor {a.index}: target {t.id}, path shifted "
                              f"{clear.shift_m:+.2f} m along it, {clear.clearance_m:.2f} m from the nearest other target "
                              f"or mapped surface"
                              + ("" if clear.clear else " (less than the planner's obstacle gap)"))
            ground_z = p_exit[2] - self.config.exit_height_above_ground_m
            budget = check_wire_budget(path, p_exit, max_wire, max_wire_m=max_wire, p_world_bar=t.p_world,
                                       bar_diameter_m=t.diameter_m, ground_z_m=ground_z)
            if not budget.ok:
                raise PhaseFailure("plan", a.index, f"target {t.id} out of wire reach: {budget.message}")
            a.target_id, a.path_world = t.id, path
            y_first = path_world_to_target(t.T_world_target, path[1:2])[0, 1]  # the first pass's y [m; target]
            a.p_world_tie = (t.T_world_target @ np.array([0.0, y_first, 0.0, 1.0]))[:3]
            a.sequencer = WaypointSequencer(path, self.stack.sequencer.reach_radius_m, self.stack.sequencer.max_reach_speed_mps)
            self._wire_need = getattr(self, "_wire_need", {})
            self._wire_need[a.index] = min(max_wire, budget.required_m + self.config.wire_margin_m)

    def launch(self, side: list[Anchor]) -> None:
        """Pay out the wire, take off one by one, recognise each anchor (init-frame gating) and re-observe it at rest."""
        for a in side:
            self._enter(f"launch anchor {a.index}")
            self.rig.winches[a.index].command_length(self._wire_need[a.index], CUBIX_MAX_WINCH_SPEED_MPS)
            self._until("pay out", lambda a=a: self.rig.winches[a.index].read().paid_out_m >= self._wire_need[a.index] - 0.01, [], a.index)
            T_init = self._T_world_cubix() @ self.rig.T_cubix_init(a.index)
            self._aim(T_init[:3, 3] + T_init[:3, 2] * self.config.hover_height_m)
            self.rig.drones[a.index].takeoff()
            a.state = "takeoff"
            self._until("takeoff", lambda a=a: self.rig.drones[a.index].is_flying and
                        self.rig.drones[a.index].odometry().p_odom[2] >= self.config.hover_height_m * 0.9, [], a.index)
            a.state = "hold"
            try:
                self._until("recognise", lambda a=a: a.ekf.initialized, [], a.index, timeout_s=self.config.recognise_timeout_s)
            except PhaseFailure as exc:
                if exc.phase != "recognise":  # another anchor's or the rig's failure: keep its report
                    raise
                raise PhaseFailure("recognise", a.index, f"anchor {a.index} never recognised in the camera within "
                                   f"{self.config.recognise_timeout_s:g} s after take-off "
                                   f"({a.ekf.n_camera_rejected} camera fixes rejected by the gate)") from None
            n0 = a.ekf.n_camera_accepted
            self._until("reobserve", lambda a=a, n0=n0: a.ekf.n_camera_accepted - n0 >= self.config.reobserve_fixes
                        and float(np.linalg.norm(a.ekf.v_world)) < 0.05, [], a.index)

    def tie(self, side: list[Anchor]) -> None:
        """Fly the tying paths of ``side`` in parallel, then tension each wire to lock its anchor."""
        self._enter("tie " + ",".join(str(a.index) for a in side))
        est = {t.id: t for t in self.targets.targets}
        self._aim(np.mean([est[a.target_id].p_world for a in side], axis=0))
        for a in side:
            a.state, a.t_tying_start = "tying", self.rig.time_s
        approach: dict[int, ApproachMonitor] = {}  # anchor → its approach to its last waypoint

        def flown(a: Anchor) -> bool:
            seq = a.sequencer
            if seq is None:
                return False
            if seq.done:
                return True
            if seq.index < seq.n_waypoints - 1:
                return False
            # on the way to the last waypoint (over the top again) the loop closes on the bar and the
            # wire holds the drone short of it: no progress for tying_stall_s means the hitch has closed
            if a.index not in approach:
                approach[a.index] = ApproachMonitor(seq.path_world[-1], self.config.tying_stall_s,
                                                    self.config.tying_stall_progress_m)
            return approach[a.index].update(a.ekf.p_world, self.rig.time_s)

        def finished(a: Anchor) -> bool:
            # the path is flown; the drone holds where it ended (its own drift would otherwise carry it
            # off) while the others finish and while the slack is wound in. The winch cannot shorten its
            # tail (the wire between its last contact with the target and the anchor): the turns grip
            # it once the wire is taut (measured: a drone seated 6 cm from the bar fell back to a 0.27 m
            # tail when its motors went off); only the tail winding (stack tail_wind) shortens it
            if a.state == "flown":
                return True
            if not flown(a):
                return False
            # a stalled approach holds at its closest point to the last waypoint: where the wire stopped
            # the drone, or near the waypoint when it flew through too fast to count as reached and
            # overshot (tree seed 10: the stall fired 0.2 m past the waypoint, the drone held there, and
            # after the drop it hung 0.22 m along the bar from the crossing and was drawn in past it)
            mon = approach.get(a.index)
            reached = a.sequencer is not None and a.sequencer.done
            p_hold = mon.p_world_closest if mon is not None and not reached else None
            a.state, a.t_tying_done = "flown", self.rig.time_s
            a.p_hold_world = p_hold if p_hold is not None else a.ekf.p_world.copy()
            return True

        self._until("tying", lambda: all(finished(a) for a in side), side, timeout_s=self.config.tying_timeout_s)
        self._enter("tension " + ",".join(str(a.index) for a in side))
        for a in side:
            a.state = "tension"
            w = self.rig.winches[a.index]
            w.command_length(max(0.05, w.read().paid_out_m - 3.0), self.config.wind_speed_mps)
        wind_tail = self.stack.tail_wind.enabled

        def hang(a: Anchor) -> None:
            # the winch stops at once (winding on at the slack-take-up speed, a stiff wire overshoots:
            # 35 N measured, and two such wires drag CubiX toward their bars); motors off
            self.rig.winches[a.index].hold()
            a.rewinding = False
            self.rig.drones[a.index].emergency()
            a.state, a.t_hang = "hanging", self.rig.time_s
            a.paid_out_at_hang_m = self.rig.winches[a.index].read().paid_out_m

        def locked() -> bool:
            # 1. the slack between the exit and the target is taken up (take_up_tension_n) and held: from
            #    then on the turns grip the wire. 2. tail_wind: the drone winds its tail onto the target
            #    (the turns stop the winch from shortening it, and the drone from pulling wire out). 3. the
            #    wire is wound in slowly to hang_tension_n; motors off, the drone hangs on its wire.
            #    4. lock_settle_s later the wire is locked if it holds the lock tension, else wound in
            #    slowly until it does
            for a in side:
                w = self.rig.winches[a.index]
                T = w.read().tension_n
                if a.state == "tension" and T >= (self.config.take_up_tension_n if wind_tail else self.config.hang_tension_n):
                    if wind_tail:
                        w.hold()
                        radius = 0.5 * (self._target(a.target_id).diameter_m or 0.0)
                        a.winder, a.state = TailWinder(radius, self.stack.tail_wind), "winding"
                    else:
                        hang(a)
                elif a.state == "winding" and a.winder is not None and a.winder.done:
                    a.state, a.p_hold_world, a.t_tying_done = "seating", a.ekf.p_world.copy(), self.rig.time_s
                    self._wind_in_slowly(a)
                elif a.state == "seating" and T >= self.config.hang_tension_n:
                    hang(a)
                elif a.state == "hanging" and self.rig.time_s - a.t_hang >= self.config.lock_settle_s:
                    floor = a.paid_out_at_hang_m - self.config.draw_in_max_m
                    if T >= self.config.lock_tension_n:
                        w.hold()
                        a.state = "locked"
                        a.rewinding = False
                    elif not a.rewinding:  # draw the hanging drone in until its hook catches at the crossing
                        self._wind_in_slowly(a, floor)
                    elif w.read().paid_out_m <= floor + 1e-3:
                        w.hold()
                        raise PhaseFailure("tension", a.index,
                                           f"anchor {a.index}: drew its wire in {self.config.draw_in_max_m:g} m after its motors "
                                           f"went off and it still holds only {T:.1f} N < {self.config.lock_tension_n:g} N: "
                                           "its hook did not catch at the crossing (the wire pulls through)")
            return all(a.state == "locked" for a in side)

        self._until("tension", locked, side, timeout_s=self.config.tension_timeout_s)

    def drive(self) -> None:
        """Drive CubiX on its locked wires (:mod:`flyanchor.wire_drive.drive`): one wire — climb toward
        its tie (cliff: up the wall; tree: into the air); several — lift, then up, down, forward, back,
        left and right and back each time. Winch speeds from the cable kinematics with a tension
        compliance; a wire that goes slack has lost its tie and fails the drive."""
        self._enter("drive")
        locked = [a for a in self.anchors if a.state == "locked"]
        if not locked:
            raise PhaseFailure("drive", None, "no locked wire to drive on")
        cfg, wd = self.stack.drive, self.stack.wire_drive
        exits = np.array([self.rig.p_cubix_exit(a.index) for a in locked])
        ties = np.array([a.p_world_tie for a in locked])
        T0 = self._T_world_cubix()
        p_from = T0[:3, 3].copy()
        slack_since: dict[int, float] = {}
        alpha = self.dt / (cfg.tension_rate_filter_s + self.dt)
        tension_prev: NDArray[np.float64] | None = None
        rate = np.zeros(len(locked))  # low-passed rate of the measured tensions [N/s]
        try:
            for move in plan_moves(T0, exits, ties, cfg):
                self._enter(f"drive {move.name}")
                t0 = self.rig.time_s
                duration = float(np.linalg.norm(move.p_world_goal - p_from)) / cfg.speed_mps + cfg.settle_s
                p_start_meas = self._T_world_cubix()[:3, 3].copy()
                best = (math.inf, t0)  # one wire: shortest exit → tie line so far [m], and when [s]

                def climbing() -> bool:
                    # one wire: past the move's time the reference waits at its goal while CubiX still
                    # comes closer (a body dragged or bouncing lags), up to climb_extra_s
                    nonlocal best
                    if len(locked) != 1 or self.rig.time_s - t0 >= duration + cfg.climb_extra_s:
                        return False
                    gap = float(straight_lengths_m(self._T_world_cubix(), exits, ties)[0]) - cfg.single_wire_approach_m
                    if gap <= 0.0:
                        return False
                    if gap < best[0] - 0.01:
                        best = (gap, self.rig.time_s)
                    return self.rig.time_s - best[1] < cfg.climb_stall_s

                while self.rig.time_s - t0 < duration or climbing():
                    self.rig.wait(self.dt)
                    el = self.rig.time_s - t0
                    p_ref = reference_along(p_from, move.p_world_goal, el, cfg.speed_mps)
                    v_ref = (reference_along(p_from, move.p_world_goal, el + self.dt, cfg.speed_mps) - p_ref) / self.dt
                    T_meas = self._T_world_cubix()
                    states = [self.rig.winches[a.index].read() for a in locked]
                    tension = np.array([s.tension_n for s in states])
                    # each wire's share of the weight; one wire alone cannot balance it (it drags CubiX): no compliance
                    share = (tension_distribution_force(wd, with_position(T_meas, p_ref), exits, ties)
                             if len(locked) > 1 else tension)
                    # the tension's rate, low-passed: the winches damp CubiX bouncing on its wires
                    if tension_prev is not None:
                        rate = rate + alpha * ((tension - tension_prev) / self.dt - rate)
                    tension_prev = tension
                    v_max = min(cfg.max_winch_speed_mps, wd.max_speed_mps)
                    if len(locked) == 1 and el >= duration:  # the climb's extra time: wind the exit to its tie
                        gap = float(straight_lengths_m(T_meas, exits, ties)[0]) - cfg.single_wire_approach_m
                        v = np.array([climb_speed(gap, float(tension[0]), float(rate[0]), cfg, v_max)])
                    else:
                        v = winch_speeds(T_meas, p_ref, v_ref, exits, ties, tension, share, cfg, v_max, tension_rate_nps=rate)
                    for a, s, vi in zip(locked, states, v):
                        # aim two periods ahead at |v|: the winch runs at that speed until the next command
                        target = float(np.clip(s.paid_out_m + 2.0 * vi * self.dt, 0.05, wd.max_length_m))
                        self.rig.winches[a.index].command_length(target, abs(float(vi)))
                    for a, T in zip(locked, tension):
                        # a wire that goes slack while CubiX hangs on it has lost its anchor: the tie slipped off
                        if T >= self.config.slip_tension_n:
                            slack_since.pop(a.index, None)
                        elif self.rig.time_s - slack_since.setdefault(a.index, self.rig.time_s) >= self.config.slip_time_s:
                            raise PhaseFailure("drive", a.index, f"wire {a.index} went slack while driving ({T:.1f} N for "
                                               f"{self.config.slip_time_s:g} s): the tie slipped off its target")
                p_end = self._T_world_cubix()[:3, 3]
                self.drive_log.append({"move": move.name, "t_start_s": t0, "t_end_s": self.rig.time_s,
                                       "commanded_m": (move.p_world_goal - p_from).tolist(),
                                       "measured_m": (p_end - p_start_meas).tolist(),
                                       "error_m": float(np.linalg.norm(p_end - move.p_world_goal))})
                p_from = move.p_world_goal
            if len(locked) == 1 and self.drive_log:
                # one wire: the climb ends when the exit has come up to its tie
                short = float(straight_lengths_m(self._T_world_cubix(), exits, ties)[0]) - cfg.single_wire_approach_m
                if short > cfg.climb_tolerance_m:
                    raise PhaseFailure("drive", locked[0].index, f"CubiX stopped {short:.2f} m short of its climb "
                                       f"(wire at {self.rig.winches[locked[0].index].read().tension_n:.0f} N)")
        finally:
            for w in self.rig.winches:
                w.hold()

    def run(self) -> dict[str, Any]:
        """Run all phases; always leaves the robot safe. Returns the stack-side log (no truth): ``failure``
        (None, or the failed ``phase``, ``anchor`` (or None), ``reason`` and ``time_s`` [s; rig clock]),
        ``phases`` and ``drive``."""
        failure = None
        try:
            self.scan()
            self.assign_and_plan()
            self.rig.set_helipads(True)
            self.rig.wait(1.0)
            T_wc = self._T_world_cubix()
            front = [a for a in self.anchors if (T_wc @ self.rig.T_cubix_init(a.index))[0, 3] >= T_wc[0, 3]]
            back = [a for a in self.anchors if a not in front]
            for side in (front, back):
                if side:
                    self.launch(side)
                    self.tie(side)
            self.drive()
            self._enter("done")
        except PhaseFailure as exc:
            failure = {"phase": exc.phase, "anchor": exc.anchor, "reason": exc.reason, "time_s": self.rig.time_s}
            self.progress(f"FAILED {exc}")
        finally:
            self.rig.safe_stop()
        return {"failure": failure, "phases": self.phase_log, "drive": self.drive_log}
