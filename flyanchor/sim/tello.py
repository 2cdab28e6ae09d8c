"""Tello EDU flying anchor in MuJoCo: a velocity-tracking flight controller acting on a free body.

The drone is a MuJoCo body with a free joint. :class:`TelloDrone` never writes ``qpos``/``qvel``:
each physics step it computes the force and torque its motors would produce and writes them into
``data.xfrc_applied[body]`` (world frame, applied at the body's centre of mass). Gravity, contacts,
a wire's weight and its pull therefore act on the drone as real forces, and the controller fights
them within its thrust and tilt limits like the real drone does.

Flight controller (per physics step, all SI):

* rc set-point: ``a`` right, ``b`` forward, ``c`` up, ``d`` clockwise yaw, each -100..100. The body
  velocity set-point is ``[b, -a, c] / 100 * gain`` in the drone's yaw-only body frame (x forward,
  y left, z up), rotated into the world by the current yaw; the yaw-rate set-point is
  ``-d / 100 * yaw_rate_at_rc100`` (clockwise rc is a negative rotation about world +z).
* first-order lag ``tau_velocity_s`` from the rc set-point to the velocity reference ``v_ref``
  (and ``tau_yaw_s`` for the yaw rate), feed-forward of ``dv_ref/dt`` plus a PI velocity loop, gravity
  compensation with the body's MuJoCo subtree mass, and a second integrator so that a constant
  load (the wire's weight) does not leave a height offset; thrust limited to ``max_thrust_to_weight`` and
  tilt to ``max_tilt_rad`` (anti-windup while saturated).
* a geometric attitude loop (PD on SO(3), scaled by the body inertia) tilts the body along the
  commanded force and tracks the integrated yaw reference; roll and pitch stay near level.

Modes: ``landed`` → ``taking_off`` → ``flying`` → ``landing`` → ``landed``; ``emergency`` cuts the
motors (the drone falls) and becomes ``landed`` once it lies still. As on the real drone, a flying
drone that receives no command for ``command_timeout_s`` (15 s) lands by itself, and a battery below
``min_takeoff_battery_pct`` refuses take-off.

Odometry (the drone's own visual odometry, VO): expressed in the *odom frame*, whose origin and
heading are the take-off pose (reset at every take-off; unknown to the stack). With the world pose at
take-off ``(p_takeoff, yaw_takeoff)``: ``φ = -yaw_takeoff``, ``u = -T(φ) p_takeoff``,
``p_odom = T(φ) p_world + u + drift``, ``yaw_odom = yaw_world + φ + yaw drift``, the same chain as
:mod:`flyanchor.synthetic.pointmass_drone`. The drift is a random walk (density
``vo_drift_mps_per_sqrt_s``, per axis) that accumulates while the motors run; reported velocities
carry white noise ``vo_velocity_noise_mps``.

Threading: all public methods take the drone's re-entrant lock, so a link thread (e.g. the SDK
emulator) may call :meth:`TelloDrone.rc`, :meth:`TelloDrone.state_fields` etc. while another thread
steps the physics. Only :meth:`TelloDrone.step` touches ``MjData`` (it reads the state and writes the
wrench, and caches everything the other methods report), so it must be called by the thread that calls
``mj_step``, immediately *before* each ``mj_step``, with ``dt_s = model.opt.timestep``.

The drone owns ``data.xfrc_applied[body]`` (it overwrites that row every step). Apply other external
forces to another body rigidly attached to it (e.g. the ``<name>_anchor`` child from
:func:`tello_mjcf`, which is where the wire is tied) or through ``qfrc_applied``.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from numbers import Integral
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from flyanchor.frames import wrap_angle, yaw_matrix
from flyanchor.sim.tello_kernel import MODE_LANDING, MODE_OFF, MODE_RC, MODE_TAKING_OFF, control_params, flight_control
from flyanchor.validate import check_positive

#: Flight modes of :class:`TelloDrone`.
TelloMode = Literal["landed", "taking_off", "flying", "landing", "emergency"]

#: Tello EDU body dimensions (length, width, height) [m].
TELLO_SIZE_M: tuple[float, float, float] = (0.098, 0.0925, 0.041)

_RC_NAMES = ("a (right)", "b (forward)", "c (up)", "d (clockwise yaw)")

#: The controller mode (:mod:`flyanchor.sim.tello_kernel`) of each flight mode.
_KERNEL_MODES: dict[str, int] = {"landed": MODE_OFF, "emergency": MODE_OFF, "taking_off": MODE_TAKING_OFF,
                                 "landing": MODE_LANDING, "flying": MODE_RC}


class TelloParams(BaseModel):
    """Parameters of a simulated Tello EDU anchor. SI units unless the name says otherwise."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    body_mass_kg: float = Field(0.087, gt=0.0, description="Mass of the Tello EDU with battery [kg].")
    anchor_mass_kg: float = Field(0.005, ge=0.0, description="Mass of the anchor on top that holds the wire [kg].")

    v_at_rc100_mps: float = Field(1.0, gt=0.0, description="Horizontal velocity set-point at rc a or b = 100 [m/s].")
    vz_at_rc100_mps: float = Field(0.8, gt=0.0, description="Vertical velocity set-point at rc c = 100 [m/s].")
    max_speed_mps: float = Field(2.0, gt=0.0, description="Cap on the norm of the 3-D velocity set-point [m/s].")
    yaw_rate_at_rc100_rps: float = Field(
        math.radians(100.0), gt=0.0, description="Yaw-rate set-point at rc d = 100 [rad/s], clockwise positive."
    )
    tau_velocity_s: float = Field(0.25, gt=0.0, description="First-order lag of the velocity tracking [s].")
    tau_yaw_s: float = Field(0.15, gt=0.0, description="First-order lag of the yaw-rate tracking [s].")

    velocity_gain_per_s: float = Field(6.0, gt=0.0, description="P gain of the velocity loop [1/s].")
    velocity_integral_gain_per_s2: float = Field(6.0, ge=0.0, description="I gain of the velocity loop [1/s^2].")
    position_integral_gain_per_s3: float = Field(
        3.0, ge=0.0, description="Gain on the integral of the velocity-error integral (position hold under a "
        "constant load, e.g. the wire's weight) [1/s^3]."
    )
    velocity_integral_limit_mps2: float = Field(
        2.0, ge=0.0, description="Largest acceleration each integrator may add [m/s^2]."
    )
    max_thrust_to_weight: float = Field(2.0, gt=1.0, description="Maximum total thrust / own weight [-].")
    max_tilt_rad: float = Field(math.radians(25.0), gt=0.0, lt=math.pi / 2, description="Tilt limit [rad].")
    attitude_bandwidth_rps: float = Field(20.0, gt=0.0, description="Natural frequency of the attitude loop [rad/s].")
    attitude_damping: float = Field(0.9, gt=0.0, description="Damping ratio of the attitude loop [-].")

    takeoff_height_m: float = Field(0.9, ge=0.3, le=2.0, description="Hover height after take-off, above the take-off point [m].")
    takeoff_speed_mps: float = Field(0.6, gt=0.0, description="Climb speed during take-off [m/s].")
    takeoff_timeout_s: float = Field(10.0, gt=0.0, description="Take-off ends (hovering where it is) after this [s].")
    landing_speed_mps: float = Field(0.4, gt=0.0, description="Descent speed during landing [m/s].")
    touchdown_time_s: float = Field(0.25, gt=0.0, description="Stalled descent this long means touched down [s].")

    battery_initial_pct: float = Field(100.0, ge=0.0, le=100.0, description="Battery at start [%].")
    battery_drain_flying_pct_per_s: float = Field(
        100.0 / 720.0, ge=0.0, description="Battery drain with motors running [%/s] (≈ 12 min flight)."
    )
    battery_drain_idle_pct_per_s: float = Field(0.005, ge=0.0, description="Battery drain on the ground [%/s].")
    min_takeoff_battery_pct: float = Field(10.0, ge=0.0, le=100.0, description="Take-off is refused below this [%].")
    auto_land_battery_pct: float = Field(5.0, ge=0.0, le=100.0, description="A flying drone lands below this [%].")
    command_timeout_s: float = Field(15.0, gt=0.0, description="Auto-land after this long without a command [s].")

    vo_velocity_noise_mps: float = Field(0.02, ge=0.0, description="White noise σ on reported velocity, per axis [m/s].")
    vo_drift_mps_per_sqrt_s: float = Field(
        0.01, ge=0.0, description="Random-walk density of the VO position drift, per axis [m/√s]."
    )
    vo_yaw_noise_rad: float = Field(0.005, ge=0.0, description="White noise σ on reported yaw [rad].")
    vo_yaw_drift_rad_per_sqrt_s: float = Field(0.002, ge=0.0, description="Random-walk density of the yaw drift [rad/√s].")

    baro_ground_altitude_m: float = Field(100.0, description="Barometric altitude of world z = 0 [m].")
    baro_noise_m: float = Field(0.05, ge=0.0, description="White noise σ on the barometer [m].")
    height_resolution_m: float = Field(0.1, gt=0.0, description="Quantisation of the reported height h [m].")
    tof_max_m: float = Field(8.0, gt=0.0, description="Range of the downward ToF sensor [m].")
    temperature_low_c: int = Field(45, description="Reported lowest board temperature [°C].")
    temperature_high_c: int = Field(48, description="Reported highest board temperature [°C].")

    @property
    def total_mass_kg(self) -> float:
        """Drone plus anchor [kg]."""
        return self.body_mass_kg + self.anchor_mass_kg

    @model_validator(mode="after")
    def _check_consistency(self) -> "TelloParams":
        if self.auto_land_battery_pct > self.min_takeoff_battery_pct:
            raise ValueError(
                f"auto_land_battery_pct ({self.auto_land_battery_pct}) must not exceed "
                f"min_takeoff_battery_pct ({self.min_takeoff_battery_pct})"
            )
        if self.temperature_low_c > self.temperature_high_c:
            raise ValueError(
                f"temperature_low_c ({self.temperature_low_c}) must not exceed temperature_high_c ({self.temperature_high_c})"
            )
        return self


def tello_mjcf(name: str, pos_world: tuple[float, float, float], yaw_world_rad: float = 0.0,
               params: TelloParams | None = None, rgba: str = "0.85 0.85 0.85 1") -> str:
    """MJCF ``<body>`` of a Tello anchor named ``name`` at ``pos_world`` [m; world] with heading
    ``yaw_world_rad`` [rad], for inclusion in a ``<worldbody>``.

    The body (``name``, free joint ``name + "_free"``) is a box of :data:`TELLO_SIZE_M` with
    ``params.body_mass_kg``; a welded child body ``name + "_anchor"`` (a small sphere on top with
    ``params.anchor_mass_kg``) is where a wire is attached. Place it with its bottom on the ground:
    ``pos_world[2] = TELLO_SIZE_M[2] / 2`` on flat ground at z = 0.
    """
    p = params or TelloParams()
    lx, ly, lz = (s / 2 for s in TELLO_SIZE_M)
    x, y, z = (float(v) for v in pos_world)
    half = 0.5 * float(yaw_world_rad)
    quat_wxyz = f"{math.cos(half):.9f} 0 0 {math.sin(half):.9f}"
    anchor_mass = max(p.anchor_mass_kg, 1e-6)
    return (
        f'<body name="{name}" pos="{x:.6f} {y:.6f} {z:.6f}" quat="{quat_wxyz}">'
        f'<freejoint name="{name}_free"/>'
        f'<geom name="{name}_hull" type="box" size="{lx} {ly} {lz}" mass="{p.body_mass_kg}" rgba="{rgba}"/>'
        f'<body name="{name}_anchor" pos="0 0 {lz + 0.006}">'
        f'<geom name="{name}_anchor_geom" type="sphere" size="0.006" mass="{anchor_mass}" rgba="0.9 0.5 0.1 1"/>'
        f"</body></body>"
    )


def _check_rc(values: tuple[object, object, object, object]) -> NDArray[np.float64]:
    out = np.empty(4)
    for i, (label, v) in enumerate(zip(_RC_NAMES, values)):
        if isinstance(v, bool) or not isinstance(v, Integral) or not -100 <= int(v) <= 100:
            raise ValueError(f"rc {label} must be an integer in -100..100, got {v!r}")
        out[i] = int(v)
    return out


class TelloDrone:
    """Controller and sensors of one Tello anchor flying a MuJoCo free body ``body_name``.

    ``model``/``data`` are the scene's ``MjModel``/``MjData``; ``rng`` seeds all sensor noise (drift from ``rng``, reported noise from a stream spawned from it).
    Truth (``p_world`` etc.) is read from the simulation; the stack only sees :meth:`odometry` and
    :meth:`state_fields`.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, body_name: str,
                 params: TelloParams | None = None, rng: np.random.Generator | None = None) -> None:
        self.model = model
        self.data = data
        self.params = params or TelloParams()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        # reported-noise stream apart from the drift stream, so reads do not change the drift
        self._rng_report = np.random.default_rng(int(self.rng.integers(2**63)))
        self.body_name = body_name
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
        if bid < 0:
            raise ValueError(f"body_name {body_name!r} is not a body of the model")
        jadr = int(model.body_jntadr[bid])
        if model.body_jntnum[bid] < 1 or model.jnt_type[jadr] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {body_name!r} must have a free joint as its first joint")
        self.body_id = int(bid)
        self._qadr = int(model.jnt_qposadr[jadr])
        self._vadr = int(model.jnt_dofadr[jadr])
        self.mass_kg = float(model.body_subtreemass[bid])
        self._inertia_body = np.array(model.body_inertia[bid], dtype=np.float64)
        self._gravity_world = np.array(model.opt.gravity, dtype=np.float64)
        self._g = float(np.linalg.norm(self._gravity_world)) or 9.81
        self.lock = threading.RLock()

        self._t_s = 0.0
        self._mode: TelloMode = "landed"
        self._mode_since_s = 0.0
        self._rc = np.zeros(4)
        self._last_command_s = 0.0
        self._battery_pct = float(self.params.battery_initial_pct)
        self._motor_time_s = 0.0
        self.events: deque[tuple[float, str]] = deque(maxlen=200)

        self._v_ref_world = np.zeros(3)
        self._yaw_state = np.zeros(2)  # (yaw-rate reference [rad/s], yaw reference [rad]) of the controller
        self._integ_world = np.zeros(3)
        self._integ2_world = np.zeros(3)
        self._kernel_params = control_params(self.params)
        self._wrench_world = np.zeros(6)  # motor force and torque [N, N m; world] of the last step
        self._stall_s = 0.0
        self._rest_s = 0.0

        self._R = np.eye(3)
        self._read_state()
        self._accel_world = np.zeros(3)
        self._tof_m = -1.0
        self._tof_due_s = 0.0
        self._set_odom_origin()
        self._update_tof()

    # ------------------------------------------------------------------ truth and frames
    def _read_state(self) -> None:
        q = self.data.qpos
        v = self.data.qvel
        self._p_world = np.array(q[self._qadr:self._qadr + 3], dtype=np.float64)
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, np.asarray(q[self._qadr + 3:self._qadr + 7], dtype=np.float64))
        self._R = mat.reshape(3, 3)
        self._v_world = np.array(v[self._vadr:self._vadr + 3], dtype=np.float64)
        self._omega_body = np.array(v[self._vadr + 3:self._vadr + 6], dtype=np.float64)
        self._yaw_world = math.atan2(self._R[1, 0], self._R[0, 0])

    def _set_odom_origin(self) -> None:
        self._p_takeoff_world = self._p_world.copy()
        self._yaw_takeoff_world = self._yaw_world
        self._phi = -self._yaw_world
        self._T_odom = yaw_matrix(self._phi)
        self._u_odom = -self._T_odom @ self._p_takeoff_world
        self._drift_odom = np.zeros(3)
        self._yaw_drift = 0.0

    def _update_tof(self) -> None:
        """Downward range from the bottom of the hull to the nearest surface [m], -1 when none."""
        down = -self._R[:, 2]
        dist = mujoco.mj_ray(self.model, self.data, self._p_world.copy(), down, None, 1, self.body_id,
                             np.zeros(1, dtype=np.int32))
        self._tof_m = float(dist) - TELLO_SIZE_M[2] / 2 if dist >= 0 else -1.0

    # ------------------------------------------------------------------ commands
    def _log(self, text: str) -> None:
        self.events.append((self._t_s, text))

    def _set_mode(self, mode: TelloMode, why: str) -> None:
        self._mode = mode
        self._mode_since_s = self._t_s
        self._stall_s = 0.0
        self._rest_s = 0.0
        self._log(f"{mode}: {why}")

    def keepalive(self) -> None:
        """Count a received command for the 15-s watchdog (any well-formed command does)."""
        with self.lock:
            self._last_command_s = self._t_s

    def takeoff(self) -> bool:
        """Start the take-off sequence. False (nothing changes) unless landed with enough battery."""
        with self.lock:
            self._last_command_s = self._t_s
            if self._mode != "landed":
                self._log(f"takeoff refused: mode is {self._mode}")
                return False
            if self._battery_pct < self.params.min_takeoff_battery_pct:
                self._log(f"takeoff refused: battery {self._battery_pct:.1f} % < {self.params.min_takeoff_battery_pct} %")
                return False
            self._set_odom_origin()
            self._rc[:] = 0.0
            self._v_ref_world[:] = 0.0
            self._integ_world[:] = 0.0
            self._integ2_world[:] = 0.0
            self._yaw_state[:] = (0.0, self._yaw_world)
            self._set_mode("taking_off", "takeoff command")
            return True

    def land(self) -> bool:
        """Start landing. False (nothing changes) unless taking off or flying."""
        with self.lock:
            self._last_command_s = self._t_s
            if self._mode not in ("taking_off", "flying"):
                self._log(f"land refused: mode is {self._mode}")
                return False
            self._rc[:] = 0.0
            self._set_mode("landing", "land command")
            return True

    def emergency(self) -> None:
        """Cut the motors at once; the drone falls."""
        with self.lock:
            self._last_command_s = self._t_s
            if self._mode != "landed":
                self._set_mode("emergency", "emergency command")

    def rc(self, a: int, b: int, c: int, d: int) -> None:
        """Stick command (Tello order): a right, b forward, c up, d clockwise yaw; integers -100..100.

        Raises ValueError naming the channel and value; nothing changes then. Applied while flying.
        """
        values = _check_rc((a, b, c, d))
        with self.lock:
            self._last_command_s = self._t_s
            self._rc = values

    # ------------------------------------------------------------------ physics step
    def step(self, dt_s: float) -> None:
        """Advance controller and sensors by ``dt_s`` [s] and write the motor wrench into
        ``data.xfrc_applied[body]``. Call right before each ``mj_step`` with ``model.opt.timestep``.
        """
        check_positive("dt_s", dt_s)
        with self.lock:
            v_prev = self._v_world.copy()
            self._read_state()
            self._accel_world = (self._v_world - v_prev) / dt_s if self._t_s > 0 else np.zeros(3)
            self._t_s += dt_s
            self._update_mode(dt_s)
            mode = _KERNEL_MODES[self._mode]
            flight_control(mode, self._rc, float(self._p_world[2] - self._p_takeoff_world[2]), self._v_world, self._R,
                           self._omega_body, self._yaw_world, self._v_ref_world, self._integ_world, self._integ2_world,
                           self._yaw_state, self._kernel_params, self.mass_kg, self._g, self._gravity_world,
                           self._inertia_body, dt_s, self._wrench_world)
            self.data.xfrc_applied[self.body_id] = self._wrench_world
            motors_on = mode != MODE_OFF
            p = self.params
            if motors_on:
                self._motor_time_s += dt_s
                self._battery_pct = max(0.0, self._battery_pct - p.battery_drain_flying_pct_per_s * dt_s)
                sq = math.sqrt(dt_s)
                if p.vo_drift_mps_per_sqrt_s > 0:
                    self._drift_odom += self.rng.normal(0.0, p.vo_drift_mps_per_sqrt_s * sq, 3)
                if p.vo_yaw_drift_rad_per_sqrt_s > 0:
                    self._yaw_drift += float(self.rng.normal(0.0, p.vo_yaw_drift_rad_per_sqrt_s * sq))
            else:
                self._battery_pct = max(0.0, self._battery_pct - p.battery_drain_idle_pct_per_s * dt_s)
            if self._t_s >= self._tof_due_s:
                self._update_tof()
                self._tof_due_s = self._t_s + 0.05

    def _update_mode(self, dt_s: float) -> None:
        p = self.params
        mode = self._mode
        in_mode_s = self._t_s - self._mode_since_s
        if mode == "taking_off":
            h = self._p_world[2] - self._p_takeoff_world[2]
            if abs(h - p.takeoff_height_m) < 0.03 and abs(self._v_world[2]) < 0.1:
                self._set_mode("flying", f"take-off complete at h = {h:.2f} m")
            elif in_mode_s > p.takeoff_timeout_s:
                self._set_mode("flying", f"take-off timed out at h = {h:.2f} m")
        elif mode == "flying":
            if self._t_s - self._last_command_s > p.command_timeout_s:
                self._rc[:] = 0.0
                self._set_mode("landing", f"auto-land: no command for {p.command_timeout_s:g} s")
            elif self._battery_pct < p.auto_land_battery_pct:
                self._rc[:] = 0.0
                self._set_mode("landing", f"auto-land: battery {self._battery_pct:.1f} %")
        elif mode == "landing":
            stalled = self._v_world[2] > -0.25 * p.landing_speed_mps
            self._stall_s = self._stall_s + dt_s if stalled else 0.0
            if in_mode_s > 0.5 and self._stall_s >= p.touchdown_time_s:
                self._set_mode("landed", "touched down")
        elif mode == "emergency":
            still = float(np.linalg.norm(self._v_world)) < 0.05
            self._rest_s = self._rest_s + dt_s if still else 0.0
            if in_mode_s > 0.5 and self._rest_s >= 0.5:
                self._set_mode("landed", "came to rest after emergency stop")

    # ------------------------------------------------------------------ reports
    @property
    def mode(self) -> TelloMode:
        """Current flight mode."""
        with self.lock:
            return self._mode

    @property
    def battery_pct(self) -> float:
        """Battery charge [%]."""
        with self.lock:
            return self._battery_pct

    @property
    def rc_setpoint(self) -> tuple[int, int, int, int]:
        """The rc command in force (a right, b forward, c up, d clockwise yaw) [rc units]."""
        with self.lock:
            return tuple(int(v) for v in self._rc)  # type: ignore[return-value]

    @property
    def last_command_time_s(self) -> float:
        """Simulated time of the last command that fed the watchdog [s]."""
        with self.lock:
            return self._last_command_s

    @property
    def sim_time_s(self) -> float:
        """Simulated time this drone has been stepped [s]."""
        with self.lock:
            return self._t_s

    @property
    def flight_time_s(self) -> float:
        """Time the motors have run [s] (the SDK's ``time``)."""
        with self.lock:
            return self._motor_time_s

    def truth(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Simulator truth (hidden from the stack): (p_world (3,) [m], v_world (3,) [m/s], yaw_world [rad])
        of the body frame origin, as of the last :meth:`step`."""
        with self.lock:
            return self._p_world.copy(), self._v_world.copy(), self._yaw_world

    def odom_origin_world(self) -> tuple[NDArray[np.float64], float]:
        """Truth: the take-off pose defining the odom frame: (p_takeoff (3,) [m; world], yaw_takeoff [rad])."""
        with self.lock:
            return self._p_takeoff_world.copy(), self._yaw_takeoff_world

    def vo_drift(self) -> tuple[NDArray[np.float64], float]:
        """Truth: the current VO error (position drift (3,) [m; odom], yaw drift [rad])."""
        with self.lock:
            return self._drift_odom.copy(), self._yaw_drift

    def _v_odom_noisy(self) -> NDArray[np.float64]:
        return self._with_v_noise(self._T_odom @ self._v_world)

    def _yaw_odom_noisy(self) -> float:
        return self._with_yaw_noise(self._yaw_world + self._phi + self._yaw_drift)

    def _with_v_noise(self, v_odom: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.params.vo_velocity_noise_mps > 0:
            return v_odom + self._rng_report.normal(0.0, self.params.vo_velocity_noise_mps, 3)
        return v_odom

    def _with_yaw_noise(self, yaw_odom: float) -> float:
        if self.params.vo_yaw_noise_rad > 0:
            yaw_odom += float(self._rng_report.normal(0.0, self.params.vo_yaw_noise_rad))
        return float(wrap_angle(yaw_odom))

    def odometry_clean(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The odometry before its white noise, as of the last :meth:`step`: (p_odom (3,) [m] with its drift,
        v_odom (3,) [m/s], yaw_odom [rad] with its drift, not wrapped), odom frame. :meth:`odometry`
        is :meth:`odometry_noise` of it."""
        with self.lock:
            p_odom = self._T_odom @ self._p_world + self._u_odom + self._drift_odom
            return p_odom, self._T_odom @ self._v_world, self._yaw_world + self._phi + self._yaw_drift

    def odometry_noise(self, v_odom_clean: NDArray[np.float64], yaw_odom_clean: float) -> tuple[NDArray[np.float64], float]:
        """(v_odom (3,) [m/s], yaw_odom [rad] wrapped): :meth:`odometry_clean`'s velocity and yaw with the
        reported white noise, drawn from the drone's report stream (never used by :meth:`step`)."""
        v = self._with_v_noise(v_odom_clean)
        return v, self._with_yaw_noise(yaw_odom_clean)

    def odometry(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The drone's visual odometry: (p_odom (3,) [m], v_odom (3,) [m/s], yaw_odom [rad]), odom frame
        (origin and heading at take-off; x forward, y left, z up), with drift and noise."""
        with self.lock:
            p_odom, v_clean, yaw_clean = self.odometry_clean()
            v, yaw = self.odometry_noise(v_clean, yaw_clean)
            return p_odom, v, yaw

    def state_fields(self) -> dict[str, int | float]:
        """The Tello SDK state fields in the SDK's units.

        Attitude and velocities follow the SDK's x-forward / y-right / z-down convention:
        ``pitch``/``roll``/``yaw`` [deg, int] (yaw clockwise positive, relative to the take-off heading),
        ``vgx``/``vgy``/``vgz`` [dm/s, int] in the odom frame (forward at take-off, right, down),
        ``templ``/``temph`` [°C], ``tof`` [cm] (downward range, 10 at the minimum, 6553 out of range),
        ``h`` [cm] height above the take-off point (quantised to ``height_resolution_m``), ``bat`` [%],
        ``baro`` [m] barometric altitude, ``time`` [s] motor time, ``agx``/``agy``/``agz`` [0.001 g]
        accelerometer (specific force, body x-forward/y-right/z-down: ≈ (0, 0, -1000) at rest).
        """
        p = self.params
        with self.lock:
            flip = np.array([1.0, -1.0, -1.0])  # FLU -> FRD
            v_frd = flip * self._v_odom_noisy()
            yaw_deg = -math.degrees(self._yaw_odom_noisy())
            R = self._R
            roll = math.degrees(math.atan2(R[2, 1], R[2, 2]))
            # FRD: roll right-wing-down positive, pitch nose-up positive
            pitch = math.degrees(math.asin(float(np.clip(R[2, 0], -1.0, 1.0))))
            f_body = R.T @ (self._accel_world - self._gravity_world)
            ag_mg = flip * f_body / self._g * 1000.0
            h = self._p_world[2] - self._p_takeoff_world[2]
            res = p.height_resolution_m
            h_cm = int(round(round(h / res) * res * 100.0))
            if self._tof_m < -0.01 or self._tof_m > p.tof_max_m:
                tof_cm = 6553
            else:
                tof_cm = max(10, int(round(self._tof_m * 100.0)))
            baro = p.baro_ground_altitude_m + self._p_world[2]
            if p.baro_noise_m > 0:
                baro += float(self._rng_report.normal(0.0, p.baro_noise_m))
            return {
                "pitch": int(round(pitch)),
                "roll": int(round(roll)),
                "yaw": int(round(yaw_deg)),
                "vgx": int(round(v_frd[0] * 10.0)),
                "vgy": int(round(v_frd[1] * 10.0)),
                "vgz": int(round(v_frd[2] * 10.0)),
                "templ": int(p.temperature_low_c),
                "temph": int(p.temperature_high_c),
                "tof": tof_cm,
                "h": h_cm,
                "bat": int(math.floor(self._battery_pct)),
                "baro": float(baro),
                "time": int(self._motor_time_s),
                "agx": float(ag_mg[0]),
                "agy": float(ag_mg[1]),
                "agz": float(ag_mg[2]),
            }
