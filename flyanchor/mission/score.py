"""Score a finished simulated mission against the simulator's truth (never used by the stack)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.frames import distance_to_line
from flyanchor.mission.runner import MissionRunner
from flyanchor.planner.tying import path_clearance_m
from flyanchor.sim.tie_judge import wire_geometry
from flyanchor.sim.wire import Capsule
from flyanchor.sim.world import SimWorld


@dataclass
class TruthRecorder:
    """Samples the world's truth after every rig wait (attach with ``rig.on_wait.append(rec)``)."""

    world: SimWorld
    t_s: list[float] = field(default_factory=list)
    p_world_drones: list[NDArray[np.float64]] = field(default_factory=list)
    p_world_cubix: list[NDArray[np.float64]] = field(default_factory=list)
    #: CubiX's true V-SLAM drift (3,) [m; world] at each sample.
    vslam_drift_m: list[NDArray[np.float64]] = field(default_factory=list)
    max_tension_n: float = 0.0
    max_paid_out_m: float = 0.0
    #: The runner whose anchors' tying flights are watched (set once it exists; read-only).
    runner: MissionRunner | None = None
    #: Each anchor's wire (N, 3) [m; world] as its tying flight left it, before any tension.
    wire_laid: dict[int, NDArray[np.float64]] = field(default_factory=dict)

    def __call__(self) -> None:
        w = self.world
        if self.runner is not None:
            for a in self.runner.anchors:
                if a.t_tying_done is not None and a.index not in self.wire_laid:
                    self.wire_laid[a.index] = w.truth.wire_nodes(a.index).copy()
        self.t_s.append(w.t)
        self.p_world_drones.append(np.array([w.truth.p_world_drone(i) for i in range(len(w.drones))]))
        self.p_world_cubix.append(w.truth.T_world_cubix()[:3, 3].copy())
        self.vslam_drift_m.append(w.truth.vslam_drift_m())
        for i in range(len(w.wires)):
            self.max_tension_n = max(self.max_tension_n, w.truth.wire_tension_n(i))
            self.max_paid_out_m = max(self.max_paid_out_m, w.winches[i].paid_out_m)


def _neighbour_gap_m(truth_p: NDArray[np.float64], times: NDArray[np.float64], a: Any, truths: list[Any],
                     match: dict[int, Any]) -> float | None:
    """Smallest distance [m] from the drone's true centre (N, 3) [m; world] at ``times`` (N,) [s] while
    it tied to the surface of a true capsule other than its target's; None without one or no tying."""
    if a.t_tying_start is None or a.target_id is None or not len(truth_p):
        return None
    own = match.get(a.target_id)
    t_end = a.t_tying_done if a.t_tying_done is not None else math.inf
    sel = (times >= a.t_tying_start) & (times <= t_end)
    others = [g for g in truths if g is not own]
    if not sel.any() or not others:
        return None
    return path_clearance_m(truth_p[sel], [g.p0_world for g in others], [g.p1_world for g in others],
                            [g.radius_m for g in others], samples_per_segment=1)


#: a recognised target within this of a true target's axis [m] ...
REAL_TARGET_MAX_ERROR_M = 0.10
#: ... and this of its direction [deg] is that target; any other is none of the scene's
REAL_TARGET_MAX_AXIS_DEG = 20.0


def score(world: SimWorld, runner: MissionRunner, log: dict[str, Any], rec: TruthRecorder) -> dict[str, Any]:
    """Report fields against truth: targets, wires (tie judge on the simulated wire), anchors, drive."""
    truths = [t for t in world.index.targets]
    targets = []
    match: dict[int, Any] = {}
    for t in runner.targets.targets:
        best = min(truths, key=lambda g: distance_to_line(t.p_world, g.p0_world, g.p1_world)
                   + float(np.linalg.norm(t.p_world - 0.5 * (g.p0_world + g.p1_world))))
        match[t.id] = best
        axis = (best.p1_world - best.p0_world) / np.linalg.norm(best.p1_world - best.p0_world)
        pos_err = distance_to_line(t.p_world, best.p0_world, best.p1_world)
        axis_err = math.degrees(math.acos(min(1.0, abs(float(t.T_world_target[:3, 1] @ axis)))))
        targets.append({
            "id": t.id, "label": t.label, "truth": best.name,
            "position_error_m": pos_err, "axis_error_deg": axis_err,
            "radius_error_m": abs(t.diameter_m / 2 - best.radius_m),
            # a target of the map that is none of the scene's (e.g. from false boxes): far from every true one
            "real": bool(pos_err <= REAL_TARGET_MAX_ERROR_M and axis_err <= REAL_TARGET_MAX_AXIS_DEG),
        })
    real = {t["id"]: t["real"] for t in targets}
    times = np.asarray(rec.t_s)
    wires, anchors = [], []
    for a in runner.anchors:
        truth_p = np.array([p[a.index] for p in rec.p_world_drones]) if rec.p_world_drones else np.zeros((0, 3))
        errs, errs_all = [], []
        for t_est, p_est in a.estimates:
            k = int(np.clip(np.searchsorted(times, t_est), 0, len(times) - 1)) if len(times) else 0
            if not (len(times) and abs(times[k] - t_est) < 1e-6):
                continue
            err = float(np.linalg.norm(p_est - truth_p[k]))
            errs_all.append(err)
            if a.t_tying_start is None or t_est < a.t_tying_start or (a.t_tying_done and t_est > a.t_tying_done):
                continue
            errs.append(err)
        # RMSE / max while tying (the figure); None when the anchor never tied (e.g. never recognised).
        e = np.asarray(errs)
        e_all = np.asarray(errs_all)
        anchors.append({"id": a.index, "position_rmse_m": float(np.sqrt(np.mean(e**2))) if e.size else None,
                        "max_error_m": float(np.max(e)) if e.size else None,
                        "flight_rmse_m": float(np.sqrt(np.mean(e_all**2))) if e_all.size else None,
                        "state": a.state, "target": a.target_id, "recognised": bool(a.ekf.initialized),
                        "camera_fixes": int(a.ekf.n_camera_accepted), "camera_fixes_unconfirmed": int(a.ekf.n_camera_unconfirmed),
                        "max_camera_gap_s": float(a.max_camera_gap_s),
                        "drone_mode": world.drones[a.index].mode,
                        # the tail winding after the tying path: turns flown, and whether it came in close
                        "tail_wind_turns": None if a.winder is None else float(a.winder.turns),
                        "tail_wind_reached": None if a.winder is None else bool(a.winder.reached),
                        # the planner's shift of the path along its target, away from other known targets
                        "path_shift_m": float(a.path_shift_m),
                        "planned_clearance_m": float(a.path_clearance_m) if math.isfinite(a.path_clearance_m) else None,
                        # truth: the drone's closest approach (its centre) to any capsule other than its own
                        # target while tying [m to the surface]; below the drone's half-size it touched it
                        "neighbour_gap_m": _neighbour_gap_m(truth_p, times, a, truths, match)})
        if a.target_id is None:
            continue
        g = match[a.target_id]
        nodes = world.truth.wire_nodes(a.index)
        p_anchor = world.data.site_xpos[world.index.anchor_site_ids[a.index]]
        time_to_tie = (a.t_tying_done - a.t_tying_start) if (a.t_tying_done and a.t_tying_start) else None
        if not (np.all(np.isfinite(nodes)) and np.all(np.isfinite(p_anchor))):
            # the simulation diverged (reported as the failure): the wire has no geometry left to judge
            wires.append({"anchor": a.index, "target": a.target_id, "truth": g.name, "target_real": real[a.target_id],
                          "tied": False, "wrap_turns": None,
                          "crossing": False, "crossing_laid": False, "crossing_now": False, "anchor_at_target": False,
                          "anchor_caught": False, "anchor_to_axis_m": None, "time_to_tie_s": time_to_tie})
            continue
        cap = Capsule(g.p0_world, g.p1_world, g.radius_m)
        geo = wire_geometry(nodes, cap)
        # the crossing the drone laid (the tie judge's rule: a crossing pulled tight by the tension can
        # end with its two parts side by side, the anchor caught between them)
        laid = rec.wire_laid.get(a.index)
        crossing_laid = bool(wire_geometry(laid, cap).crossing) if laid is not None and np.all(np.isfinite(laid)) else False
        d_anchor = float(distance_to_line(p_anchor, g.p0_world, g.p1_world))
        at_target = d_anchor < 0.15
        # ... or the one the anchor is caught on: the simulator's hook catch needs the wire's earlier
        # part across the anchor's tail at the hook, the two parts held apart by the hook itself
        caught = bool(world.truth.anchor_caught(a.index))
        crossing = bool(geo.crossing or crossing_laid or caught)
        wires.append({
            "anchor": a.index, "target": a.target_id, "truth": g.name, "target_real": real[a.target_id],
            "tied": bool(abs(geo.wrap_turns) >= 1.0 and crossing and at_target and a.state == "locked"),
            "wrap_turns": float(geo.wrap_turns), "crossing": crossing, "crossing_laid": crossing_laid,
            "crossing_now": bool(geo.crossing), "anchor_at_target": bool(at_target),
            "anchor_caught": caught, "anchor_to_axis_m": d_anchor,
            "time_to_tie_s": time_to_tie,
        })
    cubix = np.asarray(rec.p_world_cubix) if rec.p_world_cubix else np.zeros((1, 3))
    moves = []
    for m in log.get("drive", []):
        # what CubiX truly did during each drive move, against what the stack commanded
        k0 = int(np.clip(np.searchsorted(times, m["t_start_s"]), 0, len(cubix) - 1))
        k1 = int(np.clip(np.searchsorted(times, m["t_end_s"]), 0, len(cubix) - 1))
        true_m = cubix[k1] - cubix[k0]
        moves.append({"move": m["move"], "commanded_m": m["commanded_m"], "true_m": true_m.tolist(),
                      "error_m": float(np.linalg.norm(true_m - np.asarray(m["commanded_m"])))})
    drive = {"completed": log["failure"] is None, "displacement_m": float(np.linalg.norm(cubix[-1] - cubix[0])),
             "rise_m": float(cubix[:, 2].max() - cubix[0, 2]), "max_tension_n": rec.max_tension_n,
             "max_paid_out_m": rec.max_paid_out_m, "moves": moves}
    reloc = None
    if runner.reloc is not None:
        # the stack's drift estimate when it last changed, against the true drift then
        r = runner.reloc
        t_last = runner.reloc_t_last_s
        k = int(np.clip(np.searchsorted(times, t_last), 0, len(times) - 1)) if (t_last is not None and len(times)) else None
        truth_d = rec.vslam_drift_m[k] if k is not None and rec.vslam_drift_m else None
        reloc = {"updates": r.n_accepted, "rejected": r.n_rejected, "t_last_update_s": t_last,
                 "poles": len(getattr(runner, "poles", [])), "pole_updates": getattr(runner, "pole_updates", 0),
                 "drift_estimate_m": r.delta_world.tolist(),
                 "drift_truth_m": None if truth_d is None else truth_d.tolist(),
                 "drift_error_m": None if truth_d is None else float(np.linalg.norm(r.delta_world - truth_d))}
    obstacles = getattr(runner, "obstacles", None)
    obstacle_map = None if obstacles is None else {"voxels": len(obstacles), "frames": obstacles.n_frames}
    return {"targets": targets, "wires": wires, "anchors": anchors, "drive": drive, "relocalise": reloc,
            "obstacle_map": obstacle_map,
            "success": bool(log["failure"] is None and wires and all(w["tied"] for w in wires) and len(wires) == len(runner.anchors))}
