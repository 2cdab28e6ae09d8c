"""Flying-anchor EKF: fuses CubiX's camera detection of a drone with the drone's own visual odometry.

Frames
------
* ``world`` — CubiX's world frame (z up). The camera detection ``p̂_anchor`` arrives here [m].
* ``odom`` — the drone's visual-odometry frame; origin and heading are (approximately) the take-off
  pose on the helipad, i.e. the helipad's ``init`` frame ``T_world_init``, but the exact offset is
  unknown and drifts.
* The chain is ``p_odom = T(φ) p_world + u`` and ``ṗ_odom = T(φ) ṗ_world``, with ``T = yaw_matrix``.
  ``T(φ)`` maps world vectors into odom, so a heading turns as ``yaw_odom = yaw_world + φ``.

State ``x`` (11,), exactly the paper's ordering:

====== ===================== ===========================================================
index  symbol                meaning
====== ===================== ===========================================================
0:3    p_anchor              anchor position [m; world]
3:6    ṗ_anchor              anchor velocity [m/s; world]
6      anchorθodom           yaw of the odom frame seen from the anchor [rad] (= −θ_odom)
7:10   odom u                translation of the world→odom map [m; odom]
10     odom φ                yaw of the world→odom map [rad]
====== ===================== ===========================================================

Observation ``z`` (10,): camera ``p̂_anchor`` [m; world] (rows 0:3), odom position [m; odom]
(3:6), odom velocity [m/s; odom] (6:9), odom yaw θ_anchor [rad; odom] (9), with

``h(x) = [p; T(φ) p + u; T(φ) ṗ; −anchorθodom]``  and ``H = ∂h/∂x`` (analytic, :func:`jacobian_h`).

The anchor's world yaw is not a state: ``yaw_world = θ_odom − φ = −anchorθodom − φ``
(:func:`yaw_world`); it is what rotates a world-frame controller output into the body frame.

Motion / noise model
--------------------
``F = [[I3, Δt I3, 0(3×5)], [0(8×3), I8]]`` (constant velocity, static θ, u, φ). Process noise is
``G Q Gᵀ`` with ``G`` (11×8) = blockdiag([Δt²/2 I3; Δt I3], 1, I3, 1) and
``Q = diag(σ_a² I3, σ_θ² Δt, σ_u² Δt I3, σ_φ² Δt)``: a white acceleration held constant over each
prediction step (σ_a [m/s²]) drives p and v; θ, u and φ are random walks with densities σ_θ
[rad/√s], σ_u [m/√s] (the odometry position drift) and σ_φ [rad/√s] (odometry heading drift).

Update
------
``e = z − h(x)`` (odom-yaw residual wrapped to [−π, π)), ``S = R + H P Hᵀ``, ``K = P Hᵀ S⁻¹``
(computed with a linear solve), ``x ← x + K e``. The covariance uses the Joseph form
``P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ`` (algebraically the corrected ``(I − K H) P`` of the paper,
whose text drops the parentheses, but it keeps ``P`` symmetric positive semi-definite), then ``P``
is symmetrised and the angle states are wrapped. When only one source has data the corresponding
rows of ``h``, ``H`` and ``R`` are used: camera rows 0:3, odometry rows 3:10, or all 10.

Gating (so several drones can be observed at once): the first camera detection is accepted only
within ``c_anchor_m`` of the ``init`` frame's z axis (and not below the pad); afterwards only within
the gate radius of the current estimate ``p``: ``c_anchor_m`` (the paper's gate), grown by
``gate_growth_mps`` per second without an accepted fix up to ``gate_max_m``; a fix re-acquired
beyond ``c_anchor_m`` widens the position and velocity covariance first, so it pulls the estimate back.
A detection beyond ``c_anchor_m``, or one after ``confirm_after_s`` without a fix, is fused only when
a second one confirms it: at the same offset from the estimate (``confirm_radius_m``) within
``confirm_window_s``. Among several detections a filter takes the nearest one
that passes its gate (:meth:`AnchorEkf.select_observation`); :func:`assign_observations` resolves
several filters jointly with a unique assignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import lapack
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from flyanchor.frames import wrap_angle, yaw_matrix, yaw_matrix_derivative, yaw_of_rotation
from flyanchor.validate import check_covariance, check_points, check_positive, check_transform, check_vector, vector3_as_floats

__all__ = [
    "AnchorEkfConfig",
    "AnchorOdometry",
    "OdometryLike",
    "AnchorEkf",
    "UpdateKind",
    "h",
    "jacobian_h",
    "yaw_world",
    "assign_observations",
    "STATE_DIM",
    "OBS_DIM",
]

STATE_DIM = 11
OBS_DIM = 10
# State indices.
IP = slice(0, 3)
IV = slice(3, 6)
ITHETA = 6
IU = slice(7, 10)
IPHI = 10
# Observation row blocks.
ROWS_CAMERA = slice(0, 3)
ROWS_ODOM = slice(3, 10)
ROWS_ALL = slice(0, 10)

UpdateKind = Literal["none", "init", "camera", "odom", "both"]


class AnchorEkfConfig(BaseModel):
    """Parameters of :class:`AnchorEkf` (SI units; σ are one standard deviation)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    c_anchor_m: float = Field(
        0.3, gt=0.0, description="Gate radius c_anchor [m]: first detection within this of the init z axis, "
        "later ones within this of the estimated position."
    )
    gate_growth_mps: float = Field(
        0.1, ge=0.0, description="Once initialised, the gate radius grows by this much per second without an "
        "accepted camera fix [m/s] (0: the paper's fixed gate), so an estimate knocked off by more than "
        "c_anchor (a drone whipped round by its wire) re-acquires its drone instead of refusing it for ever."
    )
    gate_max_m: float = Field(
        0.8, gt=0.0, description="Largest gate radius the growth reaches [m]."
    )
    confirm_after_s: float | None = Field(
        0.5, gt=0.0, description="A camera detection that comes after this long without an accepted fix [s], or "
        "one beyond c_anchor_m, is fused only once a second detection within confirm_window_s lies at the same "
        "offset from the estimate (within confirm_radius_m): a drone seen again stays where it was seen, a spurious "
        "box on the background lands elsewhere each frame. None: every detection in the gate is fused at once."
    )
    confirm_radius_m: float = Field(
        0.1, gt=0.0, description="Largest difference of the two offsets from the estimate [m; world] that confirms "
        "a detection (a few camera σ plus the drone's motion that the odometry does not explain)."
    )
    confirm_window_s: float = Field(
        0.5, gt=0.0, description="Longest time between a detection and the one that confirms it [s]."
    )
    init_gate_min_height_m: float = Field(
        0.0, description="Smallest height [m] along the init frame's z axis at which a first detection is "
        "accepted (0: not below the pad)."
    )
    accel_sigma_mps2: float = Field(
        1.0, gt=0.0, description="σ_a [m/s²] of the white acceleration held constant over each predict step."
    )
    theta_rw_sigma_rad_per_sqrt_s: float = Field(
        0.05, ge=0.0, description="Random-walk density of anchorθodom [rad/√s] (drone yaw changes)."
    )
    u_rw_sigma_m_per_sqrt_s: float = Field(
        0.01, ge=0.0, description="Random-walk density of odom u [m/√s] (odometry position drift)."
    )
    phi_rw_sigma_rad_per_sqrt_s: float = Field(
        0.002, ge=0.0, description="Random-walk density of odom φ [rad/√s] (odometry heading drift)."
    )
    camera_sigma_m: float = Field(0.02, gt=0.0, description="σ of the camera detection p̂_anchor [m; world], per axis.")
    odom_p_sigma_m: float = Field(0.02, gt=0.0, description="σ of the odometry position [m; odom], per axis.")
    odom_v_sigma_mps: float = Field(0.05, gt=0.0, description="σ of the odometry velocity [m/s; odom], per axis.")
    odom_theta_sigma_rad: float = Field(0.01, gt=0.0, description="σ of the odometry yaw θ_anchor [rad].")
    init_sigma_p_m: float = Field(0.03, gt=0.0, description="Initial σ of p_anchor [m; world], per axis.")
    init_sigma_v_mps: float = Field(0.1, gt=0.0, description="Initial σ of ṗ_anchor [m/s; world], per axis.")
    init_sigma_theta_rad: float = Field(0.05, gt=0.0, description="Initial σ of anchorθodom [rad].")
    init_sigma_odom_origin_m: float = Field(
        0.1, gt=0.0, description="Prior σ [m; world] of the odom origin about the init frame origin, per axis."
    )
    init_sigma_odom_yaw_rad: float = Field(
        0.1, gt=0.0, description="Prior σ [rad] of the odom heading about the init frame's yaw."
    )


class OdometryLike(Protocol):
    """Anything carrying one odometry message (e.g. :class:`AnchorOdometry`)."""

    p_odom: NDArray[np.float64]
    v_odom: NDArray[np.float64]
    yaw_odom: float


@dataclass(frozen=True)
class AnchorOdometry:
    """One visual-odometry message: ``p_odom`` (3,) [m; odom], ``v_odom`` (3,) [m/s; odom], ``yaw_odom`` [rad; odom]."""

    p_odom: NDArray[np.float64]
    v_odom: NDArray[np.float64]
    yaw_odom: float

    @classmethod
    def from_quaternion(cls, p_odom: ArrayLike, v_odom: ArrayLike, q_odom_xyzw: ArrayLike) -> AnchorOdometry:
        """Build from the odometry orientation quaternion (x, y, z, w); yaw is its x-axis heading."""
        q = check_vector("q_odom_xyzw", q_odom_xyzw, 4)
        return cls(np.asarray(p_odom, dtype=np.float64), np.asarray(v_odom, dtype=np.float64),
                   yaw_of_rotation(Rotation.from_quat(q)))


def _check_state(x: ArrayLike) -> NDArray[np.float64]:
    return check_vector("x", x, STATE_DIM)


def h(x: ArrayLike) -> NDArray[np.float64]:
    """Observation function h(x) (10,) for state ``x`` (11,); see the module docstring."""
    x = _check_state(x)
    T = yaw_matrix(float(x[IPHI]))
    z = np.empty(OBS_DIM)
    z[0:3] = x[IP]
    z[3:6] = T @ x[IP] + x[IU]
    z[6:9] = T @ x[IV]
    z[9] = -x[ITHETA]
    return z


def _fill_jacobian(H: NDArray[np.float64], x: NDArray[np.float64], T: NDArray[np.float64],
                   dT: NDArray[np.float64]) -> None:
    """Write the state-dependent entries of H (10, 11) in place (constant entries must be set already)."""
    H[3:6, 0:3] = T
    H[3:6, IPHI] = dT @ x[IP]
    H[6:9, 3:6] = T
    H[6:9, IPHI] = dT @ x[IV]


def _constant_jacobian() -> NDArray[np.float64]:
    H = np.zeros((OBS_DIM, STATE_DIM))
    H[0:3, 0:3] = np.eye(3)
    H[3:6, 7:10] = np.eye(3)
    H[9, ITHETA] = -1.0
    return H


def jacobian_h(x: ArrayLike) -> NDArray[np.float64]:
    """Analytic Jacobian H = ∂h/∂x (10, 11) at state ``x`` (11,)."""
    x = _check_state(x)
    phi = float(x[IPHI])
    H = _constant_jacobian()
    _fill_jacobian(H, x, yaw_matrix(phi), yaw_matrix_derivative(phi))
    return H


def yaw_world(x: ArrayLike) -> float:
    """Anchor yaw in the world frame [rad], ``θ_odom − φ = −anchorθodom − φ``, wrapped to [−π, π)."""
    x = _check_state(x)
    return float(wrap_angle(-float(x[ITHETA]) - float(x[IPHI])))


def _check_finitevector3_as_floats(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """Fast path of :func:`check_vector` for (3,) inputs in the hot loop (same errors)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (3,) and math.isfinite(float(a @ a)):
        return a
    return check_vector(name, value, 3)


_TWO_PI = 2.0 * math.pi




def _solve_spd(S: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """``S⁻¹ rhs`` for the innovation covariance ``S`` (symmetric positive definite: R > 0, P ⪰ 0).

    One LAPACK call (Cholesky, ``dposv``) instead of :func:`numpy.linalg.solve`'s wrapper; falls back
    to LU (``dgesv``) if rounding made ``S`` numerically indefinite.
    """
    _, sol, info = _dposv(S, rhs)
    if info == 0:
        return sol
    _, _, sol, info = _dgesv(S, rhs)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular innovation covariance S (LAPACK info {info})")
    return sol


_dposv = lapack.dposv
_dgesv = lapack.dgesv
# Flat indices into H (10, 11) of the state-dependent entries, in the order _correct writes them:
# T(φ) in H[3:5, 0:2] and H[6:8, 3:5], then the φ column H[3, 10], H[4, 10], H[6, 10], H[7, 10].
_H_VAR_FLAT = np.array([3 * 11 + 0, 3 * 11 + 1, 4 * 11 + 0, 4 * 11 + 1,
                        6 * 11 + 3, 6 * 11 + 4, 7 * 11 + 3, 7 * 11 + 4,
                        3 * 11 + 10, 4 * 11 + 10, 6 * 11 + 10, 7 * 11 + 10])


class AnchorEkf:
    """EKF of one flying anchor (one instance per drone). See the module docstring for the model.

    Construct with the helipad's ``T_world_init`` (4, 4). The filter initialises itself once it has an
    accepted camera detection (near the init z axis) and an odometry message; until then
    :meth:`predict` is a no-op and :attr:`initialized` is False.
    """

    def __init__(self, T_world_init: ArrayLike, config: AnchorEkfConfig | None = None) -> None:
        self.config = config if config is not None else AnchorEkfConfig()
        c = self.config
        self.T_world_init: NDArray[np.float64] = check_transform("T_world_init", T_world_init).copy()
        self._init_origin_world = self.T_world_init[:3, 3].copy()
        self._init_z_world = self.T_world_init[:3, 2].copy()
        self._init_yaw_world = yaw_of_rotation(Rotation.from_matrix(self.T_world_init[:3, :3]))

        # x and P are fixed buffers (always updated in place), so views of them can be kept.
        self._x = np.zeros(STATE_DIM)
        self._P = np.eye(STATE_DIM)
        self._x_p, self._x_v = self._x[IP], self._x[IV]
        self._P_rows_p, self._P_rows_v = self._P[0:3, :], self._P[3:6, :]
        self._P_cols_p, self._P_cols_v = self._P[:, 0:3], self._P[:, 3:6]
        self._tmp3 = np.empty(3)
        self._tmp_rows = np.empty((3, STATE_DIM))
        self._tmp_cols = np.empty((STATE_DIM, 3))
        self._initialized = False
        self._pending_camera: NDArray[np.float64] | None = None
        self._pending_odom: NDArray[np.float64] | None = None  # (7,) p_odom, v_odom, yaw

        self._H = _constant_jacobian()
        self._H_flat = self._H.reshape(-1)  # view, for writing the state-dependent entries at once
        self._H[3:6, 0:3] = np.eye(3)  # T(0); the z row of T never changes
        self._H[6:9, 3:6] = np.eye(3)
        self._r_diag = np.array(
            [c.camera_sigma_m**2] * 3 + [c.odom_p_sigma_m**2] * 3 + [c.odom_v_sigma_mps**2] * 3
            + [c.odom_theta_sigma_rad**2]
        )  # diagonal of R (10,)
        self._I = np.eye(STATE_DIM)
        # Per row block (camera, odometry, both): the rows Hs of H and Hsᵀ (views), the rows of R's
        # diagonal, the row-selected R block, and the transposed right-hand side [P Hsᵀ; eᵀ] (12, m)
        # of the solve (C order, so its transpose is the Fortran-ordered (m, 12) matrix LAPACK wants).
        self._blocks = {}
        for kind, rows in (("camera", ROWS_CAMERA), ("odom", ROWS_ODOM), ("both", ROWS_ALL)):
            Hs = self._H[rows]
            rhs_t = np.zeros((STATE_DIM + 1, rows.stop - rows.start))
            self._blocks[kind] = (Hs, Hs.T, self._r_diag[rows], np.diag(self._r_diag[rows]), rhs_t)
        self._Qd_dt = -1.0
        self._Qd = np.zeros((STATE_DIM, STATE_DIM))
        self._c_anchor = c.c_anchor_m

        self.last_nis: float | None = None
        self.last_innovation: NDArray[np.float64] | None = None
        self.last_update: UpdateKind = "none"
        self.n_camera_accepted = 0
        self.n_camera_rejected = 0
        self.n_reacquired = 0
        self.n_camera_unconfirmed = 0
        self._s_since_fix = 0.0  # time since the last accepted camera fix [s]
        self._candidate_offset: NDArray[np.float64] | None = None  # detection − estimate awaiting confirmation [m; world]
        self._s_since_candidate = 0.0  # its age [s]

    # -- read access -------------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """Whether the state has been initialised."""
        return self._initialized

    @property
    def x(self) -> NDArray[np.float64]:
        """Copy of the state (11,)."""
        return self._x.copy()

    @property
    def P(self) -> NDArray[np.float64]:
        """Copy of the covariance (11, 11)."""
        return self._P.copy()

    @property
    def p_world(self) -> NDArray[np.float64]:
        """Estimated anchor position (3,) [m; world]."""
        return self._x[IP].copy()

    @property
    def v_world(self) -> NDArray[np.float64]:
        """Estimated anchor velocity (3,) [m/s; world]."""
        return self._x[IV].copy()

    @property
    def u_odom(self) -> NDArray[np.float64]:
        """Estimated odom translation u (3,) [m; odom]."""
        return self._x[IU].copy()

    @property
    def phi(self) -> float:
        """Estimated odom yaw offset φ [rad]."""
        return float(self._x[IPHI])

    @property
    def yaw_world(self) -> float:
        """Estimated anchor yaw in the world frame [rad] (see :func:`yaw_world`)."""
        x = self._x
        return (-float(x[ITHETA]) - float(x[IPHI]) + math.pi) % _TWO_PI - math.pi  # wrap_angle

    def set_state(self, x: ArrayLike, P: ArrayLike) -> None:
        """Overwrite state (11,) and covariance (11, 11) and mark the filter initialised (tests, restarts)."""
        self._x[:] = _check_state(x)
        self._P[:] = check_covariance("P", P, STATE_DIM)
        for i in (ITHETA, IPHI):
            if not -math.pi <= self._x[i] < math.pi:
                self._x[i] = wrap_angle(float(self._x[i]))
        self._initialized = True

    # -- gating ------------------------------------------------------------------------------------
    def init_axis_distance(self, p_world: NDArray[np.float64]) -> float:
        """Distance [m] of ``p_world`` (3,) to the init frame's z axis; ``inf`` below the minimum height."""
        d = p_world - self._init_origin_world
        along = float(d @ self._init_z_world)
        if along < self.config.init_gate_min_height_m:
            return math.inf
        perp = d - along * self._init_z_world
        return math.sqrt(float(perp @ perp))

    def gate_distance(self, p_world: ArrayLike) -> float:
        """Gate distance [m] of a camera detection (3,) [m; world]: to the init z axis before
        initialisation, to the estimate afterwards."""
        p = _check_finitevector3_as_floats("camera_p_world", p_world)
        return self._gate_distance(p)

    def _gate_distance(self, p: NDArray[np.float64]) -> float:
        if not self._initialized:
            return self.init_axis_distance(p)
        d = p - self._x[IP]
        return math.sqrt(float(d @ d))

    def accepts(self, p_world: ArrayLike) -> bool:
        """Whether a camera detection (3,) [m; world] passes this filter's gate."""
        return self.gate_distance(p_world) <= self.gate_radius_m

    def select_observation(self, candidates: ArrayLike) -> int | None:
        """Index of the nearest candidate (M, 3) [m; world] that passes the gate, or None."""
        cand = check_points("candidates", candidates)
        if cand.shape[0] == 0:
            return None
        if self._initialized:
            d = np.linalg.norm(cand - self._x[IP], axis=1)
        else:
            d = np.array([self.init_axis_distance(c) for c in cand])
        i = int(np.argmin(d))
        return i if d[i] <= self.gate_radius_m else None

    # -- prediction --------------------------------------------------------------------------------
    def process_noise(self, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(G (11, 8), Q (8, 8))`` for a step of ``dt`` [s] (see the module docstring)."""
        c = self.config
        G = np.zeros((STATE_DIM, 8))
        G[0:3, 0:3] = 0.5 * dt * dt * np.eye(3)
        G[3:6, 0:3] = dt * np.eye(3)
        G[6:11, 3:8] = np.eye(5)
        Q = np.diag(
            [c.accel_sigma_mps2**2] * 3 + [c.theta_rw_sigma_rad_per_sqrt_s**2 * dt]
            + [c.u_rw_sigma_m_per_sqrt_s**2 * dt] * 3 + [c.phi_rw_sigma_rad_per_sqrt_s**2 * dt]
        )
        return G, Q

    def transition_matrix(self, dt: float) -> NDArray[np.float64]:
        """The paper's F (11, 11) for a step of ``dt`` [s]."""
        F = np.eye(STATE_DIM)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        return F

    @property
    def s_since_camera_fix(self) -> float:
        """Time since the last accepted camera fix [s] (predictions counted; 0 before initialisation)."""
        return float(self._s_since_fix)

    @property
    def gate_radius_m(self) -> float:
        """Current gate radius [m]: ``c_anchor_m``, after initialisation grown by ``gate_growth_mps``
        per second since the last accepted camera fix, at most ``gate_max_m`` (never below c_anchor_m)."""
        if not self._initialized:
            return self._c_anchor
        c = self.config
        return max(self._c_anchor, min(c.gate_max_m, self._c_anchor + c.gate_growth_mps * self._s_since_fix))

    def predict(self, dt: float) -> None:
        """``x ← F x``, ``P ← F P Fᵀ + G Q Gᵀ`` for ``dt`` [s] ≥ 0 (no-op before initialisation)."""
        dt = check_positive("dt", dt, allow_zero=True)
        if not self._initialized or dt == 0.0:
            return
        self._s_since_fix += dt
        self._s_since_candidate += dt
        x_p = self._x_p
        x_p += np.multiply(self._x_v, dt, out=self._tmp3)  # p += dt v
        # F P Fᵀ with F = I + dt·E (E copies v into p): rows then columns, in place.
        P_rows_p = self._P_rows_p
        P_rows_p += np.multiply(self._P_rows_v, dt, out=self._tmp_rows)
        P_cols_p = self._P_cols_p
        P_cols_p += np.multiply(self._P_cols_v, dt, out=self._tmp_cols)
        if dt != self._Qd_dt:
            G, Q = self.process_noise(dt)
            self._Qd = G @ Q @ G.T
            self._Qd_dt = dt
        P = self._P
        P += self._Qd

    # -- update ------------------------------------------------------------------------------------
    def _initialise(self, p_cam: NDArray[np.float64], odom7: NDArray[np.float64]) -> None:
        c = self.config
        phi0 = float(wrap_angle(-self._init_yaw_world))
        T0 = yaw_matrix(phi0)
        dT0 = yaw_matrix_derivative(phi0)
        x = np.zeros(STATE_DIM)
        x[IP] = p_cam
        x[IV] = T0.T @ odom7[3:6]
        x[ITHETA] = wrap_angle(-float(odom7[6]))
        x[IU] = -T0 @ self._init_origin_world
        x[IPHI] = phi0
        P = np.zeros((STATE_DIM, STATE_DIM))
        P[IP, IP] = c.init_sigma_p_m**2 * np.eye(3)
        P[IV, IV] = c.init_sigma_v_mps**2 * np.eye(3)
        P[ITHETA, ITHETA] = c.init_sigma_theta_rad**2
        # Prior on (u, φ) from the odom origin o ~ N(p_init, σo² I) and odom heading ~ N(yaw_init, σψ²):
        # φ = −ψ, u = −T(φ) o  ⇒  δu ≈ −T δo − (dT p_init) δφ.
        s_phi2 = c.init_sigma_odom_yaw_rad**2
        j = dT0 @ self._init_origin_world
        P[IU, IU] = c.init_sigma_odom_origin_m**2 * np.eye(3) + s_phi2 * np.outer(j, j)
        P[IU, IPHI] = -s_phi2 * j
        P[IPHI, IU] = -s_phi2 * j
        P[IPHI, IPHI] = s_phi2
        self._x[:] = x
        self._P[:] = P
        self._initialized = True

    def update(self, camera_p_world: ArrayLike | None = None, odom: OdometryLike | None = None,
               *, gate: bool = True) -> UpdateKind:
        """Fuse a camera detection (3,) [m; world] and/or an odometry message.

        The camera detection is dropped when it fails the gate (``gate=False`` skips the check).
        Returns what was done: "init", "camera", "odom", "both" or "none".
        """
        cam = None if camera_p_world is None else vector3_as_floats("camera_p_world", camera_p_world)
        od = None if odom is None else self._check_odom(odom)
        xl = self._x.tolist()
        if cam is not None and gate:
            if self._initialized:
                d0, d1, d2 = cam[0] - xl[0], cam[1] - xl[1], cam[2] - xl[2]
                dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            else:
                dist = self.init_axis_distance(np.array(cam))
            if dist <= self.gate_radius_m and self._initialized and not self._confirmed(cam, xl, dist):
                self.n_camera_unconfirmed += 1
                cam = None
            elif dist <= self.gate_radius_m:
                self.n_camera_accepted += 1
                if self._initialized and dist > self._c_anchor:
                    # re-acquired beyond the nominal gate: the estimate was off by about dist, so its
                    # position and velocity covariance is widened to let this fix pull it back
                    self.n_reacquired += 1
                    self._P[IP, IP] += dist**2 * np.eye(3)
                    self._P[IV, IV] += (dist / max(self._s_since_fix, 0.1)) ** 2 * np.eye(3)
                self._s_since_fix = 0.0
            else:
                self.n_camera_rejected += 1
                cam = None
        if not self._initialized:
            if cam is not None:
                self._pending_camera = np.array(cam)
            if od is not None:
                self._pending_odom = np.array(od)
            if self._pending_camera is not None and self._pending_odom is not None:
                self._initialise(self._pending_camera, self._pending_odom)
                self._pending_camera = self._pending_odom = None
                self.last_update = "init"
                return "init"
            self.last_update = "none"
            return "none"
        if cam is None and od is None:
            self.last_update = "none"
            return "none"
        kind: UpdateKind = "both" if (cam is not None and od is not None) else ("camera" if cam is not None else "odom")
        self._correct(kind, xl, cam, od)
        self.last_update = kind
        return kind

    def _confirmed(self, cam: tuple[float, float, float], xl: list[float], dist: float) -> bool:
        """Whether the in-gate detection ``cam`` [m; world] may be fused now (see
        ``AnchorEkfConfig.confirm_after_s``); an unconfirmed one is kept as the candidate for the next."""
        c = self.config
        if c.confirm_after_s is None or (dist <= self._c_anchor and self._s_since_fix <= c.confirm_after_s):
            return True
        off = np.array([cam[0] - xl[0], cam[1] - xl[1], cam[2] - xl[2]])
        prev = self._candidate_offset
        if prev is not None and self._s_since_candidate <= c.confirm_window_s:
            d = off - prev
            if math.sqrt(float(d @ d)) <= c.confirm_radius_m:
                self._candidate_offset = None
                return True
        self._candidate_offset = off
        self._s_since_candidate = 0.0
        return False

    @staticmethod
    def _check_odom(odom: OdometryLike) -> tuple[float, float, float, float, float, float, float]:
        """``(p_odom (3), v_odom (3), yaw_odom)`` as floats, validated."""
        try:
            p0, p1, p2 = vector3_as_floats("odom.p_odom", odom.p_odom)
            v0, v1, v2 = vector3_as_floats("odom.v_odom", odom.v_odom)
            yaw = odom.yaw_odom
        except AttributeError:
            raise ValueError(f"odom must carry p_odom, v_odom and yaw_odom, got {odom!r}") from None
        try:
            yaw_f = float(yaw)
        except (TypeError, ValueError):
            raise ValueError(f"odom.yaw_odom must be a number, got {yaw!r}") from None
        if not math.isfinite(yaw_f):
            raise ValueError(f"odom.yaw_odom must be finite, got {yaw!r}")
        return p0, p1, p2, v0, v1, v2, yaw_f

    def _correct(self, kind: UpdateKind, xl: list[float], cam: tuple[float, float, float] | None,
                 od: tuple[float, float, float, float, float, float, float] | None) -> None:
        """EKF correction with the camera rows (``cam``), the odometry rows (``od``) or both.

        The innovation ``e = z − h(x)`` and the state-dependent entries of ``H`` are formed on Python
        floats (same expressions as :func:`h` and :func:`jacobian_h`); the matrix part is the module
        docstring's update verbatim: ``K = P Hᵀ S⁻¹`` from one solve of ``S [Kᵀ | S⁻¹e] = [(P Hᵀ)ᵀ | e]``
        and the Joseph form.
        """
        x, P = self._x, self._P
        p0, p1, p2, v0, v1, v2, th, u0, u1, u2, phi = xl  # x as floats
        if od is None:
            e_list = [cam[0] - p0, cam[1] - p1, cam[2] - p2]
        else:
            c, s = math.cos(phi), math.sin(phi)
            tp0, tp1 = c * p0 - s * p1, s * p0 + c * p1  # T(φ) p
            tv0, tv1 = c * v0 - s * v1, s * v0 + c * v1  # T(φ) ṗ
            # T(φ) blocks and the φ column ∂(T(φ) a)/∂φ = dT a = (−(T a)_y, (T a)_x, 0).
            self._H_flat[_H_VAR_FLAT] = (c, -s, s, c, c, -s, s, c, -tp1, tp0, -tv1, tv0)
            ey = od[6] + th  # z₉ − h₉ = θ_odom − (−anchorθodom), wrapped to [−π, π)
            e_odom = [od[0] - (tp0 + u0), od[1] - (tp1 + u1), od[2] - (p2 + u2),
                      od[3] - tv0, od[4] - tv1, od[5] - v2, (ey + math.pi) % _TWO_PI - math.pi]
            e_list = e_odom if cam is None else [cam[0] - p0, cam[1] - p1, cam[2] - p2, *e_odom]
        Hs, Hs_t, r, R, rhs_t = self._blocks[kind]
        PHt = rhs_t[:STATE_DIM]  # (11, m) view
        np.dot(P, Hs_t, out=PHt)  # P Hᵀ
        rhs_t[STATE_DIM] = e_list
        e = rhs_t[STATE_DIM].copy()
        S = np.dot(Hs, PHt)
        S += R  # S = H P Hᵀ + R
        sol = _solve_spd(S, rhs_t.T)  # [Kᵀ | S⁻¹ e]  (m, 12)
        K = sol[:, :STATE_DIM].T  # (11, m)
        # [P Hᵀ; eᵀ] S⁻¹ e = [K e; eᵀ S⁻¹ e]: the state step and the NIS in one product.
        dx_nis = np.dot(rhs_t, sol[:, STATE_DIM])
        x += dx_nis[:STATE_DIM]
        KH = np.dot(K, Hs)
        A = np.subtract(self._I, KH, out=KH)  # I − K H
        P_new = np.dot(np.dot(A, P), A.T)
        P_new += np.dot(K * r, K.T)  # Joseph form: (I − K H) P (I − K H)ᵀ + K R Kᵀ
        np.add(P_new, P_new.T, out=P)  # symmetrise in place: P = 0.5 (P_new + P_newᵀ)
        P *= 0.5
        for i in (ITHETA, IPHI):  # wrap only when outside [-π, π), so in-range values stay bit-exact
            if not -math.pi <= x[i] < math.pi:
                x[i] = (x[i] + math.pi) % (2.0 * math.pi) - math.pi
        self.last_nis = float(dx_nis[STATE_DIM])
        self.last_innovation = e

    def tick(self, dt: float, camera_p_world: ArrayLike | None = None,
             odom: OdometryLike | None = None) -> UpdateKind:
        """:meth:`predict` by ``dt`` [s], then :meth:`update` with whatever arrived."""
        self.predict(dt)
        return self.update(camera_p_world, odom)


def assign_observations(filters: Sequence[AnchorEkf], candidates: ArrayLike) -> list[int | None]:
    """Jointly assign camera detections (M, 3) [m; world] to filters, each detection at most once.

    Minimises the summed gate distance over pairs that pass each filter's gate
    (:func:`scipy.optimize.linear_sum_assignment`). Returns, per filter, a candidate index or None.
    """
    cand = check_points("candidates", candidates)
    n, m = len(filters), cand.shape[0]
    out: list[int | None] = [None] * n
    if n == 0 or m == 0:
        return out
    big = 1e9
    cost = np.full((n, m), big)
    for i, f in enumerate(filters):
        for j in range(m):
            d = f._gate_distance(cand[j])
            if d <= f.gate_radius_m:
                cost[i, j] = d
    rows, cols = linear_sum_assignment(cost)
    for i, j in zip(rows, cols):
        if cost[i, j] < big:
            out[int(i)] = int(j)
    return out
