"""Compiled flight controller of the simulated Tello (:class:`flyanchor.sim.tello.TelloDrone`).

:func:`flight_control` is one physics step of the controller described in :mod:`flyanchor.sim.tello`
(velocity set-point from the rc sticks or the take-off / landing profile, first-order lags, PI velocity
loop with a second integrator and gravity compensation, thrust and tilt limits with anti-windup,
geometric attitude PD on SO(3)), in scalar arithmetic, compiled with numba. It holds no state: the
controller's references and integrators are passed in and updated in place. All SI, world frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

#: Controller modes of :func:`flight_control` (the flight modes that run the motors, and one for off).
MODE_OFF, MODE_TAKING_OFF, MODE_LANDING, MODE_RC = 0, 1, 2, 3

#: Layout of the parameter vector of :func:`flight_control` (:func:`control_params`).
PARAM_NAMES: tuple[str, ...] = (
    "v_at_rc100_mps", "vz_at_rc100_mps", "max_speed_mps", "yaw_rate_at_rc100_rps", "tau_velocity_s", "tau_yaw_s",
    "velocity_gain_per_s", "velocity_integral_gain_per_s2", "position_integral_gain_per_s3",
    "velocity_integral_limit_mps2", "max_thrust_to_weight", "max_tilt_rad", "attitude_bandwidth_rps",
    "attitude_damping", "takeoff_height_m", "takeoff_speed_mps", "landing_speed_mps",
)


def control_params(params: object) -> NDArray[np.float64]:
    """The parameter vector (len(:data:`PARAM_NAMES`),) of :func:`flight_control` from a
    :class:`~flyanchor.sim.tello.TelloParams` (same names, same units)."""
    return np.array([float(getattr(params, name)) for name in PARAM_NAMES], dtype=np.float64)


@njit(cache=True, inline="always")
def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def flight_control(mode: int, rc: NDArray[np.float64], h_above_takeoff_m: float, v_world: NDArray[np.float64],
                   R_world_body: NDArray[np.float64], omega_body: NDArray[np.float64], yaw_world: float,
                   v_ref_world: NDArray[np.float64], integ_world: NDArray[np.float64], integ2_world: NDArray[np.float64],
                   yaw_state: NDArray[np.float64], p: NDArray[np.float64], mass_kg: float, g_mps2: float,
                   gravity_world: NDArray[np.float64], inertia_body: NDArray[np.float64], dt_s: float,
                   wrench_world: NDArray[np.float64]) -> None:
    """One controller step of ``dt_s`` [s]; writes the motor force and torque [N, N m; world] into
    ``wrench_world`` (6,).

    ``mode``: :data:`MODE_OFF` (motors off: zero wrench, integrators reset), :data:`MODE_TAKING_OFF`
    (climb to ``takeoff_height_m`` above the take-off point; ``h_above_takeoff_m`` [m] is the height
    now), :data:`MODE_LANDING` (descend at ``landing_speed_mps``) or :data:`MODE_RC` (the sticks ``rc``
    (4,) a right, b forward, c up, d clockwise, each −100..100). State: ``v_world`` (3,) [m/s],
    ``R_world_body`` (3, 3), ``omega_body`` (3,) [rad/s; body], ``yaw_world`` [rad]. Updated in place:
    ``v_ref_world`` (3,) [m/s] the lagged velocity reference, ``integ_world`` / ``integ2_world`` (3,)
    the velocity-error integrals, ``yaw_state`` (2,) (yaw-rate reference [rad/s], yaw reference [rad]).
    ``p``: :func:`control_params`; ``mass_kg`` the subtree mass, ``g_mps2`` |gravity|,
    ``gravity_world`` (3,) [m/s²], ``inertia_body`` (3,) [kg m²] the principal inertia.
    """
    if mode == MODE_OFF:
        for k in range(3):
            integ_world[k] = 0.0
            integ2_world[k] = 0.0
        for k in range(6):
            wrench_world[k] = 0.0
        return
    v_rc, vz_rc, v_max, yaw_rate_rc, tau_v, tau_yaw = p[0], p[1], p[2], p[3], p[4], p[5]
    kv, ki, ki2, i_lim, t2w, tilt_max = p[6], p[7], p[8], p[9], p[10], p[11]
    wn, zeta, h_takeoff, v_takeoff, v_landing = p[12], p[13], p[14], p[15], p[16]

    # velocity set-point [world] and yaw-rate set-point [rad/s, about +z]
    sx = sy = sz = 0.0
    r_sp = 0.0
    if mode == MODE_TAKING_OFF:
        sz = min(max(2.0 * (h_takeoff - h_above_takeoff_m), -0.2), v_takeoff)
    elif mode == MODE_LANDING:
        sz = -v_landing
    else:
        a, b, c, d = rc[0] / 100.0, rc[1] / 100.0, rc[2] / 100.0, rc[3] / 100.0
        bx, by, bz = b * v_rc, -a * v_rc, c * vz_rc
        cy, syw = math.cos(yaw_world), math.sin(yaw_world)
        sx = cy * bx - syw * by
        sy = syw * bx + cy * by
        sz = bz
        n = math.sqrt(sx * sx + sy * sy + sz * sz)
        if n > v_max:
            f = v_max / n
            sx *= f
            sy *= f
            sz *= f
        r_sp = -d * yaw_rate_rc

    alpha = 1.0 - math.exp(-dt_s / tau_v)
    a_ff0 = (sx - v_ref_world[0]) / tau_v
    a_ff1 = (sy - v_ref_world[1]) / tau_v
    a_ff2 = (sz - v_ref_world[2]) / tau_v
    v_ref_world[0] += alpha * (sx - v_ref_world[0])
    v_ref_world[1] += alpha * (sy - v_ref_world[1])
    v_ref_world[2] += alpha * (sz - v_ref_world[2])
    alpha_yaw = 1.0 - math.exp(-dt_s / tau_yaw)
    yaw_rate_ref = yaw_state[0] + alpha_yaw * (r_sp - yaw_state[0])
    yaw_ref = _wrap(yaw_state[1] + yaw_rate_ref * dt_s)
    yaw_err = _wrap(yaw_ref - yaw_world)
    if abs(yaw_err) > 0.5:  # blocked yaw: do not wind the reference up
        yaw_ref = _wrap(yaw_world + math.copysign(0.5, yaw_err))
    yaw_state[0] = yaw_rate_ref
    yaw_state[1] = yaw_ref

    # PI velocity loop with gravity compensation and thrust/tilt limits
    e0 = v_ref_world[0] - v_world[0]
    e1 = v_ref_world[1] - v_world[1]
    e2 = v_ref_world[2] - v_world[2]
    f0 = mass_kg * (a_ff0 + kv * e0 + ki * integ_world[0] + ki2 * integ2_world[0] - gravity_world[0])
    f1 = mass_kg * (a_ff1 + kv * e1 + ki * integ_world[1] + ki2 * integ2_world[1] - gravity_world[1])
    f2 = mass_kg * (a_ff2 + kv * e2 + ki * integ_world[2] + ki2 * integ2_world[2] - gravity_world[2])
    t_max = t2w * mass_kg * g_mps2
    fz = min(max(f2, 0.05 * mass_kg * g_mps2), t_max)
    fxy_max = min(fz * math.tan(tilt_max), math.sqrt(max(t_max * t_max - fz * fz, 0.0)))
    nxy = math.hypot(f0, f1)
    saturated = fz != f2 or nxy > fxy_max
    if nxy > fxy_max:
        f0 *= fxy_max / nxy
        f1 *= fxy_max / nxy
    if not saturated:  # anti-windup: integrate only while the motors have authority
        if ki > 0:
            lim = i_lim / ki
            integ_world[0] = min(max(integ_world[0] + e0 * dt_s, -lim), lim)
            integ_world[1] = min(max(integ_world[1] + e1 * dt_s, -lim), lim)
            integ_world[2] = min(max(integ_world[2] + e2 * dt_s, -lim), lim)
        if ki2 > 0:
            lim2 = i_lim / ki2
            for k in range(3):
                integ2_world[k] = min(max(integ2_world[k] + integ_world[k] * dt_s, -lim2), lim2)

    # attitude: body z along the force, heading yaw_ref (geometric PD on SO(3))
    nf = math.sqrt(f0 * f0 + f1 * f1 + fz * fz)
    b30, b31, b32 = f0 / nf, f1 / nf, fz / nf
    c0, c1 = math.cos(yaw_ref), math.sin(yaw_ref)
    b20, b21, b22 = b31 * 0.0 - b32 * c1, b32 * c0 - b30 * 0.0, b30 * c1 - b31 * c0
    nb2 = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    b20 /= nb2
    b21 /= nb2
    b22 /= nb2
    b10, b11, b12 = b21 * b32 - b22 * b31, b22 * b30 - b20 * b32, b20 * b31 - b21 * b30
    Rd = np.empty((3, 3))
    Rd[0, 0], Rd[1, 0], Rd[2, 0] = b10, b11, b12
    Rd[0, 1], Rd[1, 1], Rd[2, 1] = b20, b21, b22
    Rd[0, 2], Rd[1, 2], Rd[2, 2] = b30, b31, b32
    R = R_world_body
    # E = Rdᵀ R − Rᵀ Rd (skew); e_rot = ½ vee(E)
    e_rot = np.empty(3)
    for k in range(3):
        i, j = (k + 2) % 3, (k + 1) % 3  # (2, 1), (0, 2), (1, 0)
        s = 0.0
        for m in range(3):
            s += Rd[m, i] * R[m, j] - R[m, i] * Rd[m, j]
        e_rot[k] = 0.5 * s
    torque_body = np.empty(3)
    for k in range(3):
        omega_des = R[2, k] * yaw_rate_ref  # Rᵀ (0, 0, yaw_rate_ref)
        torque_body[k] = inertia_body[k] * (-(wn * wn) * e_rot[k] - 2.0 * zeta * wn * (omega_body[k] - omega_des))
    wrench_world[0], wrench_world[1], wrench_world[2] = f0, f1, fz
    for k in range(3):
        wrench_world[3 + k] = R[k, 0] * torque_body[0] + R[k, 1] * torque_body[1] + R[k, 2] * torque_body[2]
