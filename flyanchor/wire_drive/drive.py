r"""Driving CubiX on its tied wires: winch speeds that move the body to a reference position.

Pure numeric core (numpy in, numpy out). The wires are modelled as straight lines from their exits
``p_body_exits`` [m; body frame] to their tie points ``p_world_ties`` [m; world] (where each leaves
its bar). The paid-out length of a real wire also holds its wrap, tail and sag, so the controller
never uses absolute lengths, only the change in straight length between the measured pose and the
reference pose (:func:`winch_speeds`):

    v_i = dℓ_ref,i/dt + k_p·[(‖tie_i − exit_i(T_ref)‖ − ‖tie_i − exit_i(T_meas)‖) + c·(t_i − t_share,i)]

— the reference's feed-forward plus a position feedback through the cable kinematics, clipped to the
winch speed — with a tension compliance ``c`` [m/N]: a wire pulling more than its share ``t_share``
of the weight (:func:`tension_distribution_force`) pays out a little, one pulling less winds in.
Without it, four wires whose tie points are known only to a few centimetres pull the body against
each other — in the simulator the wires wound by equal lengths reached 167 N and two ties slipped
off. A wire at or above ``tension_limit_n`` is never wound further, and pays out in proportion to
the excess (a software slip clutch that keeps jerks below the winches' 180 N).

With a single wire (cliff, tree) only the exit–tie distance is controlled (the caller then passes
the measured tension as the share: no compliance); the reference moves the exit straight toward the
tie and the body goes wherever the wire takes it (up a wall, into the air under a branch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.frames import transform_points
from flyanchor.limits import CUBIX_MAX_WINCH_SPEED_MPS
from flyanchor.validate import check_points, check_positive, check_transform, check_vector
from flyanchor.wire_drive.statics import WireDriveConfig, gravity_wrench, solve_tensions, structure_matrix


class DriveConfig(BaseModel):
    """The drive controller. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_mps: float = Field(0.06, gt=0.0, le=CUBIX_MAX_WINCH_SPEED_MPS, description="Speed of the body's reference position along a move [m/s] (the winches wind at ≤ 0.242 m/s).")
    gain_per_s: float = Field(1.5, gt=0.0, le=20.0, description="Feedback gain from length error to winch speed [1/s].")
    max_winch_speed_mps: float = Field(0.12, gt=0.0, le=CUBIX_MAX_WINCH_SPEED_MPS, description="Largest winch speed the drive commands [m/s] (≤ the winches' 0.242 m/s): a body that lags its reference (dragged on the ground, stuck on a wall) is not jerked free by winding at full speed.")
    compliance_m_per_n: float = Field(0.001, ge=0.0, le=0.1, description="Wire paid out per newton above its share of the load (wound in below it) [m/N]; keep gain·compliance·stiffness·dt well below 1 (the simulated wires: ≈ 7000 N/m).")
    max_compliance_m: float = Field(0.15, ge=0.0, le=1.0, description="Largest length correction the compliance may make [m].")
    tension_damping_m_per_n: float = Field(4e-5, ge=0.0, le=1e-2, description="Winch speed per rate of tension change [(m/s)/(N/s) = m/N]: a rising tension pays out, a falling one winds in, so the winches damp CubiX bouncing on its elastic wires; 0 = off.")
    tension_rate_filter_s: float = Field(0.05, ge=0.0, le=2.0, description="Time constant of the low-pass on the measured tension's rate [s].")
    tension_limit_n: float = Field(150.0, gt=0.0, description="A wire above this tension is never wound further [N] (the winches' continuous limit is 180 N).")
    tension_relief_mps_per_n: float = Field(0.004, ge=0.0, le=0.1, description="Above tension_limit_n a wire pays out at least this fast per newton over [(m/s)/N] (0.004: the drive's 0.12 m/s at 30 N over), so a jerk (CubiX swinging under its tie as it tops a ledge) is let out instead of held; 0 = only stop winding.")
    settle_s: float = Field(2.0, ge=0.0, description="Time the reference stays at the end of a move before the next [s].")
    single_wire_approach_m: float = Field(0.6, gt=0.0, description="With one wire: the climb brings the exit this far from the tie point (straight line) [m].")
    climb_extra_s: float = Field(20.0, ge=0.0, le=600.0, description="With one wire: after the climb's planned time, the reference waits at its goal this long at most while CubiX still comes closer (by 1 cm per climb_stall_s) [s].")
    climb_stall_s: float = Field(3.0, gt=0.0, le=60.0, description="See climb_extra_s [s].")
    climb_tolerance_m: float = Field(0.15, gt=0.0, description="With one wire: the climb has failed when the exit ends farther than this beyond single_wire_approach_m [m].")
    lift_m: float = Field(0.3, ge=0.0, le=2.0, description="With several wires: first lift the body this high above where it stands [m].")
    step_m: float = Field(0.1, ge=0.0, le=1.0, description="With several wires: then move this far up, down, forward, back, left and right of the lifted pose and back [m].")


@dataclass(frozen=True)
class Move:
    """One straight move of the body's reference position: ``name``, end point ``p_world_goal`` (3,) [m; world]."""

    name: str
    p_world_goal: NDArray[np.float64]


def _exits_world(T_world_body: NDArray[np.float64], p_body_exits: NDArray[np.float64]) -> NDArray[np.float64]:
    return transform_points(T_world_body, p_body_exits)


def straight_lengths_m(T_world_body: ArrayLike, p_body_exits: ArrayLike, p_world_ties: ArrayLike) -> NDArray[np.float64]:
    """Straight exit → tie distances (m,) [m] for the body at ``T_world_body`` (4, 4); exits (m, 3)
    [m; body], ties (m, 3) [m; world]."""
    T = check_transform("T_world_body", T_world_body)
    ex = check_points("p_body_exits", p_body_exits)
    ti = check_points("p_world_ties", p_world_ties)
    if ex.shape != ti.shape:
        raise ValueError(f"p_body_exits and p_world_ties must have the same shape, got {ex.shape} and {ti.shape}")
    return np.linalg.norm(ti - _exits_world(T, ex), axis=1)


def with_position(T_world_body: ArrayLike, p_world: ArrayLike) -> NDArray[np.float64]:
    """``T_world_body`` (4, 4) with its translation replaced by ``p_world`` (3,) [m; world]."""
    T = check_transform("T_world_body", T_world_body).copy()
    T[:3, 3] = check_vector("p_world", p_world, 3)
    return T


def plan_moves(T_world_body_start: ArrayLike, p_body_exits: ArrayLike, p_world_ties: ArrayLike,
               config: DriveConfig) -> list[Move]:
    """The drive's moves of the body's reference position [m; world].

    One wire: a single move 'climb' that brings the exit straight toward the tie until
    ``single_wire_approach_m`` from it. Several wires: 'lift' by ``lift_m``, then up, down, forward
    (+x world), back, left (+y), right by ``step_m``, each followed by the return to the lifted point.
    """
    T0 = check_transform("T_world_body_start", T_world_body_start)
    ex = check_points("p_body_exits", p_body_exits)
    ti = check_points("p_world_ties", p_world_ties)
    p0 = T0[:3, 3]
    if len(ex) == 1:
        e = _exits_world(T0, ex)[0]
        d = ti[0] - e
        L = float(np.linalg.norm(d))
        if L <= config.single_wire_approach_m:
            return []
        return [Move("climb", p0 + d / L * (L - config.single_wire_approach_m))]
    lifted = p0 + np.array([0.0, 0.0, config.lift_m])
    moves = [Move("lift", lifted)]
    for name, axis in (("up", (0, 0, 1)), ("down", (0, 0, -1)), ("forward", (1, 0, 0)), ("back", (-1, 0, 0)),
                       ("left", (0, 1, 0)), ("right", (0, -1, 0))):
        if config.step_m > 0.0:
            moves.append(Move(name, lifted + config.step_m * np.asarray(axis, float)))
            moves.append(Move(f"{name} return", lifted.copy()))
    return moves


def reference_along(p_world_from: ArrayLike, p_world_to: ArrayLike, elapsed_s: float, speed_mps: float) -> NDArray[np.float64]:
    """Reference position (3,) [m; world] ``elapsed_s`` [s] into a straight move at ``speed_mps`` [m/s]."""
    a = check_vector("p_world_from", p_world_from, 3)
    b = check_vector("p_world_to", p_world_to, 3)
    d = b - a
    L = float(np.linalg.norm(d))
    if L == 0.0:
        return b.copy()
    return a + d * min(1.0, max(0.0, elapsed_s) * speed_mps / L)


def winch_speeds(T_world_body_meas: ArrayLike, p_world_ref: ArrayLike, v_world_ref: ArrayLike,
                 p_body_exits: ArrayLike, p_world_ties: ArrayLike, tension_n: ArrayLike,
                 tension_share_n: ArrayLike, config: DriveConfig, max_speed_mps: float,
                 tension_rate_nps: ArrayLike | None = None) -> NDArray[np.float64]:
    """Signed winch speeds (m,) [m/s] (+ pays out, − winds in) for a measured body pose (4, 4), the
    reference position (3,) [m; world] and its velocity (3,) [m/s; world], exits (m, 3) [m; body],
    ties (m, 3) [m; world], measured tensions (m,) [N], each wire's share of the load (m,) [N] and
    the (filtered) rate of the measured tensions (m,) [N/s] (None = 0):

        v_i = dℓ_ref,i/dt + k_p·[(ℓ_ref,i − ℓ_meas,i) + c·(t_i − t_share,i)] + b·dt_i/dt

    clipped to ±``max_speed_mps``; a wire at or above ``tension_limit_n`` is never wound in and pays
    out at least ``tension_relief_mps_per_n`` per newton over it.
    """
    T = check_transform("T_world_body_meas", T_world_body_meas)
    t = np.asarray(tension_n, dtype=np.float64)
    share = np.asarray(tension_share_n, dtype=np.float64)
    m = len(check_points("p_body_exits", p_body_exits))
    for name, v in (("tension_n", t), ("tension_share_n", share)):
        if v.shape != (m,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be {m} finite values, got {v!r}")
    p_ref = check_vector("p_world_ref", p_world_ref, 3)
    v_ref = check_vector("v_world_ref", v_world_ref, 3)
    T_ref = with_position(T, p_ref)
    l_meas = straight_lengths_m(T, p_body_exits, p_world_ties)
    l_ref = straight_lengths_m(T_ref, p_body_exits, p_world_ties)
    u = check_points("p_world_ties", p_world_ties) - transform_points(T_ref, check_points("p_body_exits", p_body_exits))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    feed_forward = -(u @ v_ref)  # moving toward a tie shortens its wire
    comp = np.clip(config.compliance_m_per_n * (t - share), -config.max_compliance_m, config.max_compliance_m)
    v = feed_forward + config.gain_per_s * ((l_ref - l_meas) + comp)
    if tension_rate_nps is not None:
        rate = np.asarray(tension_rate_nps, dtype=np.float64)
        if rate.shape != (m,) or not np.all(np.isfinite(rate)):
            raise ValueError(f"tension_rate_nps must be {m} finite values, got {rate!r}")
        v = v + config.tension_damping_m_per_n * rate
    return np.array([_relieve(float(vi), float(ti), config, max_speed_mps) for vi, ti in zip(v, t)])


def _relieve(v_mps: float, tension_n: float, config: DriveConfig, max_speed_mps: float) -> float:
    """Clip a signed winch speed [m/s] to ±``max_speed_mps``; a wire at or above ``tension_limit_n``
    [N] is never wound and pays out at least ``tension_relief_mps_per_n`` per newton over."""
    v = float(np.clip(v_mps, -max_speed_mps, max_speed_mps))
    over = tension_n - config.tension_limit_n
    if over >= 0.0:
        v = max(v, min(max_speed_mps, config.tension_relief_mps_per_n * over))
    return v


def climb_speed(gap_m: float, tension_n: float, tension_rate_nps: float, config: DriveConfig, max_speed_mps: float) -> float:
    """One wire, after the climb's planned time: the signed winch speed [m/s] (− winds in) that brings
    the exit the remaining ``gap_m`` [m] (measured exit → tie line minus ``single_wire_approach_m``)
    toward its tie, ``gain_per_s · gap`` clipped to ``max_speed_mps``, with the tension damping; never
    winding at or above ``tension_limit_n`` (and paying out above it, as in :func:`winch_speeds`). Here the body's position no longer matters: a CubiX that
    hangs tilted has reached its goal position with its exit still short of the tie (tree climb:
    0.16 m short, the position loop at rest)."""
    for name, v in (("gap_m", gap_m), ("tension_n", tension_n), ("tension_rate_nps", tension_rate_nps)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
    v = -min(check_positive("max_speed_mps", max_speed_mps), config.gain_per_s * max(gap_m, 0.0))
    v += config.tension_damping_m_per_n * tension_rate_nps
    return _relieve(v, tension_n, config, max_speed_mps)


def tension_distribution_force(config: WireDriveConfig, T_world_body: ArrayLike, p_body_exits: ArrayLike,
                               p_world_ties: ArrayLike) -> NDArray[np.float64]:
    """Each wire's share of CubiX's weight (m,) [N] at ``T_world_body`` (4, 4): the least-norm tensions
    within [t_min, t_max] that balance gravity's force (torques are left to the body's attitude),
    the best bounded attempt where that is infeasible (e.g. a single wire)."""
    A = structure_matrix(T_world_body, p_body_exits, p_world_ties, config.p_body_com)
    res = solve_tensions(A, -gravity_wrench(config.mass_kg, config.gravity_mps2), config.t_min_n, config.t_max_n,
                         mode="force_only")
    return res.tensions_n
