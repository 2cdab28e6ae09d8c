"""Targets Manager: one Kalman filter per recognised wire-attachment target (a bar or branch).

Each target is a static rigid frame ``target`` in the world frame. Its filter state is

* ``p_world`` (3,) [m; world] — origin of the target frame,
* ``R_world_target`` — a :class:`scipy.spatial.transform.Rotation` (quaternion ``q_world_xyzw``),

with a 6x6 covariance ``P`` on the error vector ``(δp [m; world], δn [rad; world])``, where ``δn``
is a *world-frame* (left) rotation-vector perturbation: ``R_true = exp(δn) * R_est``.

Observation model (the observation *is* a target frame, so ``H = I6``):

* position residual ``e_p = p_obs - p_est`` [m; world];
* orientation residual exactly as the paper, ``n_e = 2 Im(q_z q̄_x)`` [rad; world]: the vector part
  of the quaternion of ``R_z * R_x.inv()`` (scalar part made non-negative first, so the short way
  round is taken), doubled. For small errors this equals the rotation vector of the error.

The correction ``δ = K e`` is applied as ``p += δ[:3]`` and ``R ← Rotation.from_rotvec(δ[3:]) * R``
(exponential map, left perturbation — the same side as the residual).

Targets are assumed static, so :meth:`TargetsManager.predict` leaves every state unchanged and only
grows the covariance by ``Q · dt``.

Association: an observation updates the nearest known target whose position is within
``c_target_m``, whose axis (target y) is within ``c_axis_deg`` of the observed one (as lines: a twin's
flipped y counts as the same axis) and, with ``label_association="strict"``, whose label is compatible
(labels must be equal when both are known); otherwise a new target is registered with the next integer
id. With ``label_association="vote"`` (default) the detector's label does not gate association — a weak
detector that calls a bar "branch" in some boxes would otherwise register a second, duplicate target on
the same bar (two drones could then be sent to it) — and a target's label is the one most of its
observations carried. The axis gate keeps two
bars or branches that meet (limbs leaving a trunk side by side, a bar and its post) from being
merged into one filter whose frame lies between them (measured with ``scripts/scan_bench.py`` on
the tree scene: a target limb and the limb below it, 36° apart and within 0.3 m of each other at
the trunk, fused into a "target" 0.15 m / 17° off both; single observations of one bar scatter by
at most ≈ 7° about its axis).

Twin handling: a bar seen from its other side is reported as the same frame turned half a turn
about its own symmetry axis (by default the target z axis, i.e. x and y flipped). Before the
residual is formed the observation ``R_z`` is compared with its twin ``R_z * Rπ`` (a rotation of π
about the target's own axis, applied on the right) and the one closer to the current estimate is
used. The two are never averaged and a twin never registers a duplicate target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform
from flyanchor.recognition.target_frame import TargetObservation
from flyanchor.validate import check_positive

__all__ = [
    "TargetsConfig",
    "TargetObservation",
    "TargetEstimate",
    "TargetFilter",
    "TargetsManager",
    "orientation_residual",
    "resolve_twin",
]


class TargetsConfig(BaseModel):
    """Parameters of the Targets Manager (SI units; all frames are the world frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    c_target_m: float = Field(
        0.3, gt=0.0, description="Association radius c_target [m]: an observation closer than this to a "
        "known target's position updates it, otherwise a new target is registered."
    )
    init_sigma_position_m: float = Field(
        0.05, gt=0.0, description="Initial 1σ of a new target's position [m] (per axis)."
    )
    init_sigma_rotation_rad: float = Field(
        0.1, gt=0.0, description="Initial 1σ of a new target's orientation [rad] (per rotation-vector axis)."
    )
    process_sigma_position_m_per_sqrt_s: float = Field(
        1e-3, ge=0.0, description="Random-walk density of the position process noise [m/√s]: "
        "the position covariance grows by σ²·dt per predict."
    )
    process_sigma_rotation_rad_per_sqrt_s: float = Field(
        1e-3, ge=0.0, description="Random-walk density of the orientation process noise [rad/√s]."
    )
    meas_sigma_position_m: float = Field(
        0.02, gt=0.0, description="1σ measurement noise of an observed target position [m] (per axis)."
    )
    meas_sigma_rotation_rad: float = Field(
        0.05, gt=0.0, description="1σ measurement noise of an observed target orientation [rad] (per axis)."
    )
    converged_position_trace_m2: float = Field(
        1e-3, gt=0.0, description="A target is converged when trace(P_position) [m²] is at most this ..."
    )
    converged_rotation_trace_rad2: float = Field(
        1e-2, gt=0.0, description="... and trace(P_rotation) [rad²] is at most this ..."
    )
    converged_min_observations: int = Field(
        5, ge=1, description="... and it has been observed at least this many times."
    )
    c_axis_deg: float | None = Field(
        20.0, gt=0.0, le=90.0, description="Association gate on the axis [deg]: an observation whose axis (target y, "
        "as a line) is farther than this from a known target's axis does not update it; null = no gate (the paper)."
    )
    label_association: Literal["strict", "vote"] = Field(
        "vote", description="'strict': an observation only updates a target of the same label (when both are known); "
        "'vote': labels do not gate association (position and axis do) and a target's label is its observations' "
        "most frequent one, so a detector's label flips cannot register duplicate targets on one bar."
    )
    association: Literal["point", "axis"] = Field(
        "axis", description="How c_target is measured: 'point' = distance between frame origins (the paper); "
        "'axis' = distance to the known target's axis segment (its visible length along y), so a partly "
        "visible piece of a long bar is not registered as a new target."
    )
    twin_axis: Literal["x", "y", "z"] | None = Field(
        "z", description="Target-frame axis of the half-turn symmetry (bar seen from its other side); "
        "None disables twin handling."
    )


@dataclass(frozen=True)
class TargetEstimate:
    """Read-only snapshot of one managed target.

    ``p_world`` (3,) [m; world], ``q_world_xyzw`` (4,), ``T_world_target`` (4, 4), ``P`` (6, 6) on
    (position [m], world rotation vector [rad]). ``diameter_m`` is the running mean of the observed
    diameters and ``visible_length_m`` the largest visible length seen (None if never observed).
    """

    id: int
    label: str | None
    p_world: NDArray[np.float64]
    q_world_xyzw: NDArray[np.float64]
    T_world_target: NDArray[np.float64]
    P: NDArray[np.float64]
    diameter_m: float | None
    visible_length_m: float | None
    n_obs: int
    converged: bool


def orientation_residual(R_obs: Rotation, R_est: Rotation) -> NDArray[np.float64]:
    """The paper's ``n_e = 2 Im(q_z q̄_x)`` (3,) [rad; world] for observation ``R_obs`` and state ``R_est``.

    Uses the short way round (scalar part of the product made non-negative). Equals the rotation
    vector of ``R_obs * R_est.inv()`` to first order.
    """
    q = (R_obs * R_est.inv()).as_quat()
    if q[3] < 0.0:
        q = -q
    return 2.0 * q[:3]


_HALF_TURNS: dict[str, Rotation] = {
    "x": Rotation.from_rotvec([math.pi, 0.0, 0.0]),
    "y": Rotation.from_rotvec([0.0, math.pi, 0.0]),
    "z": Rotation.from_rotvec([0.0, 0.0, math.pi]),
}


def resolve_twin(R_obs: Rotation, R_est: Rotation, axis: Literal["x", "y", "z"] | None = "z") -> Rotation:
    """Return whichever of ``R_obs`` and its half-turn twin ``R_obs * Rπ(axis)`` is closer to ``R_est``.

    ``axis`` is the target-frame axis of the symmetry; None returns ``R_obs`` unchanged.
    """
    if axis is None:
        return R_obs
    twin = R_obs * _HALF_TURNS[axis]
    if (twin * R_est.inv()).magnitude() < (R_obs * R_est.inv()).magnitude():
        return twin
    return R_obs


class TargetFilter:
    """Kalman filter of one static target frame (see the module docstring for the model)."""

    def __init__(self, target_id: int, obs: TargetObservation, config: TargetsConfig) -> None:
        self.id = int(target_id)
        self.config = config
        self._label_counts: dict[str, int] = {}
        self.p_world: NDArray[np.float64] = np.array(obs.p_world, dtype=np.float64)
        self.R_world_target: Rotation = Rotation.from_quat(obs.q_world_xyzw)
        self.P: NDArray[np.float64] = np.diag(
            [config.init_sigma_position_m**2] * 3 + [config.init_sigma_rotation_rad**2] * 3
        )
        self._R_meas = np.diag([config.meas_sigma_position_m**2] * 3 + [config.meas_sigma_rotation_rad**2] * 3)
        self._Q_rate = np.diag(
            [config.process_sigma_position_m_per_sqrt_s**2] * 3
            + [config.process_sigma_rotation_rad_per_sqrt_s**2] * 3
        )
        self.n_obs = 1
        self._diameter_sum = 0.0
        self._n_diameter = 0
        self.visible_length_m: float | None = None
        self._absorb_extras(obs)

    # -- extras ----------------------------------------------------------------------------------
    def _absorb_extras(self, obs: TargetObservation) -> None:
        if obs.diameter_m is not None:
            self._diameter_sum += obs.diameter_m
            self._n_diameter += 1
        if obs.visible_length_m is not None:
            self.visible_length_m = (
                obs.visible_length_m if self.visible_length_m is None else max(self.visible_length_m, obs.visible_length_m)
            )
        if obs.label is not None:
            self._label_counts[obs.label] = self._label_counts.get(obs.label, 0) + 1

    @property
    def label(self) -> str | None:
        """The most frequent observed label (ties: the first seen), or None if no observation had one."""
        if not self._label_counts:
            return None
        return max(self._label_counts, key=lambda k: self._label_counts[k])  # dicts keep insertion order

    @property
    def diameter_m(self) -> float | None:
        """Running mean of the observed diameters [m], or None."""
        return self._diameter_sum / self._n_diameter if self._n_diameter else None

    @property
    def converged(self) -> bool:
        """True when the position/rotation covariance traces and the observation count meet the config."""
        c = self.config
        return (
            self.n_obs >= c.converged_min_observations
            and float(np.trace(self.P[:3, :3])) <= c.converged_position_trace_m2
            and float(np.trace(self.P[3:, 3:])) <= c.converged_rotation_trace_rad2
        )

    def compatible(self, label: str | None) -> bool:
        """Whether an observation with ``label`` may update this target: always with
        ``label_association="vote"``, else when the labels are equal or one is unknown."""
        if self.config.label_association == "vote":
            return True
        return label is None or self.label is None or label == self.label

    # -- filter ----------------------------------------------------------------------------------
    def predict(self, dt: float) -> None:
        """Static target: state unchanged, ``P += Q · dt`` with ``dt`` [s] ≥ 0."""
        self.P += self._Q_rate * dt

    def innovation(self, obs: TargetObservation) -> NDArray[np.float64]:
        """Residual (6,) ``[p_obs - p, n_e]`` [m, rad; world] after twin resolution."""
        R_obs = resolve_twin(Rotation.from_quat(obs.q_world_xyzw), self.R_world_target, self.config.twin_axis)
        e = np.empty(6)
        e[:3] = obs.p_world - self.p_world
        e[3:] = orientation_residual(R_obs, self.R_world_target)
        return e

    def update(self, obs: TargetObservation) -> None:
        """Kalman update with ``H = I6``; Joseph-form covariance update, then symmetrised."""
        e = self.innovation(obs)
        S = self.P + self._R_meas
        K = np.linalg.solve(S, self.P).T  # P S^-1 (P, S symmetric)
        dx = K @ e
        self.p_world = self.p_world + dx[:3]
        self.R_world_target = Rotation.from_rotvec(dx[3:]) * self.R_world_target
        I_K = np.eye(6) - K
        P = I_K @ self.P @ I_K.T + K @ self._R_meas @ K.T
        self.P = 0.5 * (P + P.T)
        self.n_obs += 1
        self._absorb_extras(obs)

    def snapshot(self) -> TargetEstimate:
        """Read-only :class:`TargetEstimate` of the current state."""
        p = self.p_world.copy()
        q = self.R_world_target.as_quat()
        T = make_transform(self.R_world_target, p)
        P = self.P.copy()
        for a in (p, q, T, P):
            a.flags.writeable = False
        return TargetEstimate(
            id=self.id,
            label=self.label,
            p_world=p,
            q_world_xyzw=q,
            T_world_target=T,
            P=P,
            diameter_m=self.diameter_m,
            visible_length_m=self.visible_length_m,
            n_obs=self.n_obs,
            converged=self.converged,
        )


class TargetsManager:
    """Manages many :class:`TargetFilter` s: association, registration, prediction, snapshots."""

    def __init__(self, config: TargetsConfig | None = None) -> None:
        self.config = config if config is not None else TargetsConfig()
        self._filters: dict[int, TargetFilter] = {}
        self._next_id = 0

    def __len__(self) -> int:
        return len(self._filters)

    @property
    def targets(self) -> list[TargetEstimate]:
        """Read-only snapshots of all targets, ordered by id."""
        return [f.snapshot() for _, f in sorted(self._filters.items())]

    def get(self, target_id: int) -> TargetEstimate:
        """Snapshot of target ``target_id``; ValueError if unknown."""
        if target_id not in self._filters:
            raise ValueError(f"target_id {target_id!r} is not a known target (known: {sorted(self._filters)})")
        return self._filters[target_id].snapshot()

    def predict(self, dt: float) -> None:
        """Grow every target's covariance by ``Q · dt``; ``dt`` [s] must be finite and ≥ 0."""
        dt = check_positive("dt", dt, allow_zero=True)
        for f in self._filters.values():
            f.predict(dt)

    def associate(self, obs: TargetObservation) -> int | None:
        """Id of the nearest label-compatible target within ``c_target_m`` of ``obs.p_world`` and within
        ``c_axis_deg`` of its axis, or None."""
        best_id: int | None = None
        best_d = self.config.c_target_m
        gate = self.config.c_axis_deg
        cos_gate = math.cos(math.radians(gate)) if gate is not None else -1.0
        y_obs = Rotation.from_quat(obs.q_world_xyzw).apply([0.0, 1.0, 0.0]) if gate is not None else None
        for tid, f in self._filters.items():
            if not f.compatible(obs.label):
                continue
            if y_obs is not None and abs(float(y_obs @ f.R_world_target.apply([0.0, 1.0, 0.0]))) < cos_gate:
                continue
            d = self._distance(obs, f)
            if d < best_d:
                best_id, best_d = tid, d
        return best_id

    def _distance(self, obs: TargetObservation, f: TargetFilter) -> float:
        """Association distance [m] from ``obs`` to filter ``f`` (see ``TargetsConfig.association``)."""
        r = obs.p_world - f.p_world
        if self.config.association == "point":
            return float(np.linalg.norm(r))
        y_world = f.R_world_target.apply([0.0, 1.0, 0.0])
        along = float(r @ y_world)
        perp = float(np.linalg.norm(r - along * y_world))
        half = 0.5 * max(f.visible_length_m or 0.0, obs.visible_length_m or 0.0)
        beyond = max(0.0, abs(along) - half)
        return math.hypot(perp, beyond)

    def observe(self, obs: TargetObservation) -> int:
        """Fuse one observation (update the associated target or register a new one); returns its id."""
        if not isinstance(obs, TargetObservation):
            raise ValueError(f"obs must be a TargetObservation, got {obs!r}")
        tid = self.associate(obs)
        if tid is None:
            tid = self._next_id
            self._next_id += 1
            self._filters[tid] = TargetFilter(tid, obs, self.config)
        else:
            self._filters[tid].update(obs)
        return tid

    def observe_many(self, observations: list[TargetObservation]) -> list[int]:
        """Fuse several observations in order; returns the target id each one went to."""
        return [self.observe(o) for o in observations]

    def observe_frame(
        self,
        p_world: ArrayLike,
        q_world_xyzw: ArrayLike,
        label: str | None = None,
        diameter_m: float | None = None,
        visible_length_m: float | None = None,
    ) -> int:
        """Convenience wrapper of :meth:`observe` from raw arrays (see :class:`TargetObservation`)."""
        return self.observe(
            TargetObservation(
                p_world=np.asarray(p_world, dtype=np.float64),
                q_world_xyzw=np.asarray(q_world_xyzw, dtype=np.float64),
                label=label,
                diameter_m=diameter_m,
                visible_length_m=visible_length_m,
            )
        )

    def remove(self, target_id: int) -> None:
        """Forget target ``target_id``; ValueError if unknown."""
        if target_id not in self._filters:
            raise ValueError(f"target_id {target_id!r} is not a known target (known: {sorted(self._filters)})")
        del self._filters[target_id]
