"""Statics of CubiX hanging on its wires: geometry, structure matrix, tension distribution.

Frames: the body frame has its origin at the cube's centre, x forward, y left, z up; ``T_world_body``
(4, 4) maps body points into the world (z up). Exit points are where the wires leave the body
[m; body frame]; tie points are where the flying anchors tied them [m; world].

Wire i pulls the body with tension ``t_i`` ≥ 0 along the unit vector ``u_i`` from its exit toward
its tie, so the wires exert the wrench ``A t`` with the structure matrix (6, m)

    A[:, i] = [ u_i ; r_i × u_i ],       r_i = p_world_exit_i - p_world_com       [world frame]

(forces in N, torques in N·m about the centre of mass). Static balance with an external wrench
``w_ext`` (gravity, plus whatever else acts) and a commanded net wrench ``w_cmd`` (e.g. m·a for a
motion) reads ``A t + w_ext = w_cmd``; :func:`solve_tensions` solves ``A t = b`` with
``t_min ≤ t ≤ t_max`` and reports, never clips, what it cannot balance.

Default geometry (:data:`DEFAULT_EXITS_BODY`): a 0.4 m cube whose eight winch modules sit along its
edges, with one exit at each corner, 0.2 m from the centre on every axis. Names read
``<top|bottom>_<front|back>_<left|right>``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy.optimize import lsq_linear, minimize

from flyanchor.frames import transform_points
from flyanchor.limits import CUBIX_MAX_TENSION_N, CUBIX_MAX_WINCH_SPEED_MPS, CUBIX_MAX_WIRE_LENGTH_M
from flyanchor.validate import check_matrix, check_points, check_positive, check_transform, check_vector

#: Standard gravity [m/s²].
G_MPS2 = 9.80665

_HALF = 0.2
#: Default wire exits [m; body frame] of a 0.4 m cube: one at each corner.
DEFAULT_EXITS_BODY: dict[str, tuple[float, float, float]] = {
    f"{zn}_{xn}_{yn}": (sx * _HALF, sy * _HALF, sz * _HALF)
    for zn, sz in (("top", 1.0), ("bottom", -1.0))
    for xn, sx in (("front", 1.0), ("back", -1.0))
    for yn, sy in (("left", 1.0), ("right", -1.0))
}


class WireDriveConfig(BaseModel):
    """CubiX's winches and body. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t_min_n: float = Field(5.0, ge=0.0, description="Smallest tension kept on a wire in use, so it stays taut [N].")
    t_max_n: float = Field(CUBIX_MAX_TENSION_N, gt=0.0, le=CUBIX_MAX_TENSION_N, description="Largest continuous winch tension [N] (paper: 18 kgf; at most CubiX's).")
    max_length_m: float = Field(CUBIX_MAX_WIRE_LENGTH_M, gt=0.0, le=CUBIX_MAX_WIRE_LENGTH_M, description="Wire stored on one winch [m] (at most CubiX's).")
    max_speed_mps: float = Field(CUBIX_MAX_WINCH_SPEED_MPS, gt=0.0, le=CUBIX_MAX_WINCH_SPEED_MPS, description="Largest winding speed [m/s] (at most CubiX's).")
    mass_kg: float = Field(10.0, gt=0.0, description="Mass of the robot body [kg].")
    gravity_mps2: float = Field(G_MPS2, gt=0.0, description="Gravitational acceleration [m/s²].")
    p_body_com: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="Centre of mass [m; body frame].")
    exits_body: dict[str, tuple[float, float, float]] = Field(
        default_factory=lambda: dict(DEFAULT_EXITS_BODY), description="Wire exit points: name → [x, y, z] [m; body frame]."
    )

    @field_validator("exits_body")
    @classmethod
    def _check_exits(cls, v: dict[str, tuple[float, float, float]]) -> dict[str, tuple[float, float, float]]:
        if not v:
            raise ValueError(f"exits_body must name at least one exit, got {v!r}")
        for name, p in v.items():
            if not name:
                raise ValueError(f"exits_body names must be non-empty, got {name!r}")
            if not np.all(np.isfinite(p)):
                raise ValueError(f"exits_body[{name!r}] must be finite, got {p!r}")
        return v

    @model_validator(mode="after")
    def _check_bounds(self) -> "WireDriveConfig":
        if not self.t_min_n < self.t_max_n:
            raise ValueError(f"t_min_n must be < t_max_n ({self.t_max_n!r}), got {self.t_min_n!r}")
        if not np.all(np.isfinite(self.p_body_com)):
            raise ValueError(f"p_body_com must be finite, got {self.p_body_com!r}")
        return self

    def exit_points_body(self, names: Sequence[str]) -> NDArray[np.float64]:
        """Exit points (m, 3) [m; body frame] for the wire ``names``; unknown names raise ValueError."""
        unknown = [n for n in names if n not in self.exits_body]
        if unknown:
            raise ValueError(f"unknown wire name(s) {unknown!r}; known: {sorted(self.exits_body)}")
        return np.array([self.exits_body[n] for n in names], dtype=np.float64).reshape(-1, 3)


def _ties(ties_world: Mapping[str, ArrayLike]) -> tuple[tuple[str, ...], NDArray[np.float64]]:
    if not isinstance(ties_world, Mapping) or len(ties_world) == 0:
        raise ValueError(f"ties_world must be a non-empty mapping name → [x, y, z], got {ties_world!r}")
    names = tuple(ties_world)
    pts = np.array([check_vector(f"ties_world[{n!r}]", ties_world[n], 3) for n in names])
    return names, pts


def wire_geometry(
    T_world_body: ArrayLike, p_body_exits: ArrayLike, p_world_ties: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Straight-wire geometry.

    T_world_body (4, 4); p_body_exits (m, 3) [m; body]; p_world_ties (m, 3) [m; world]. Returns
    (lengths (m,) [m], u_world (m, 3) unit vectors exit → tie [world], p_world_exits (m, 3) [m; world]).
    A tie that coincides with its exit raises ValueError (direction undefined).
    """
    T = check_transform("T_world_body", T_world_body)
    exits_b = check_points("p_body_exits", p_body_exits)
    ties_w = check_points("p_world_ties", p_world_ties)
    if exits_b.shape != ties_w.shape:
        raise ValueError(f"p_body_exits and p_world_ties must have the same shape, got {exits_b.shape} and {ties_w.shape}")
    exits_w = transform_points(T, exits_b)
    d = ties_w - exits_w
    lengths = np.linalg.norm(d, axis=1)
    if np.any(lengths < 1e-9):
        i = int(np.argmin(lengths))
        raise ValueError(f"p_world_ties[{i}] coincides with its exit {exits_w[i]}; wire direction undefined")
    return lengths, d / lengths[:, None], exits_w


def structure_matrix(
    T_world_body: ArrayLike,
    p_body_exits: ArrayLike,
    p_world_ties: ArrayLike,
    p_body_com: ArrayLike = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """Structure matrix A (6, m): column i = [u_i; (p_exit_i - p_com) × u_i] [world frame; torque about the COM]."""
    T = check_transform("T_world_body", T_world_body)
    _, u, exits_w = wire_geometry(T, p_body_exits, p_world_ties)
    com_w = transform_points(T, check_vector("p_body_com", p_body_com, 3)[None, :])[0]
    return np.vstack([u.T, np.cross(exits_w - com_w, u).T])


def gravity_wrench(mass_kg: float, gravity_mps2: float = G_MPS2) -> NDArray[np.float64]:
    """Gravity as a wrench (6,) [N, N·m; world, about the COM]: (0, 0, -m·g, 0, 0, 0)."""
    m = check_positive("mass_kg", mass_kg)
    g = check_positive("gravity_mps2", gravity_mps2)
    return np.array([0.0, 0.0, -m * g, 0.0, 0.0, 0.0])


Bound = Literal["none", "t_min", "t_max", "span"]
Mode = Literal["full", "force_only"]


@dataclass(frozen=True)
class TensionResult:
    """Outcome of a tension distribution.

    tensions_n: (m,) [N], within [t_min, t_max] always; the best bounded attempt when infeasible.
    residual_wrench: (6,) [N, N·m; world] = b - A t, the part of the required wrench left unbalanced
        (its torque part is not required to vanish in ``force_only`` mode but is still reported).
    violated_bound: 'none' if feasible; 't_max' / 't_min' when balancing would need a tension above
        the winch limit / below the minimum (a push); 'span' when no tensions whatsoever can produce
        the wrench (fewer or badly placed wires: the body would swing or rest on the ground).
    wire_names: names of the columns of A, if known.
    """

    feasible: bool
    tensions_n: NDArray[np.float64]
    residual_wrench: NDArray[np.float64]
    violated_bound: Bound
    reason: str
    mode: Mode
    wire_names: tuple[str, ...] = ()


def solve_tensions(
    A: ArrayLike,
    b: ArrayLike,
    t_min_n: float,
    t_max_n: float,
    mode: Mode = "full",
    tol: float = 1e-7,
    wire_names: Sequence[str] = (),
) -> TensionResult:
    """Tensions t (m,) [N] with ``A t = b`` and ``t_min ≤ t ≤ t_max``, of least ``‖t‖²``.

    A (6, m): structure matrix; b (6,) [N, N·m]: required wire wrench (= -w_ext for pure balance).
    ``mode='force_only'`` balances only the three force rows (torque residual reported, not required).
    ``tol`` [N, N·m] is the largest residual norm still called balanced. Infeasible requests return
    ``feasible=False`` with the bound that blocks and the residual of the best bounded attempt.
    """
    A_ = np.asarray(A, dtype=np.float64)
    if A_.ndim != 2 or A_.shape[0] != 6 or A_.shape[1] < 1:
        raise ValueError(f"A must have shape (6, m) with m >= 1, got shape {A_.shape}")
    A_ = check_matrix("A", A_, A_.shape)
    b_ = check_vector("b", b, 6)
    lo = check_positive("t_min_n", t_min_n, allow_zero=True)
    hi = check_positive("t_max_n", t_max_n)
    if not lo < hi:
        raise ValueError(f"t_min_n must be < t_max_n ({hi!r}), got {lo!r}")
    if mode not in ("full", "force_only"):
        raise ValueError(f"mode must be 'full' or 'force_only', got {mode!r}")
    tol = check_positive("tol", tol)
    names = tuple(wire_names)
    m = A_.shape[1]
    rows = slice(0, 3) if mode == "force_only" else slice(0, 6)
    Ar, br = A_[rows], b_[rows]

    def result(t: NDArray[np.float64], ok: bool, bound: Bound, reason: str) -> TensionResult:
        return TensionResult(ok, t, b_ - A_ @ t, bound, reason, mode, names)

    # Best bounded fit: the smallest residual the winches can reach.
    fit = lsq_linear(Ar, br, bounds=(np.full(m, lo), np.full(m, hi)), method="bvls", tol=1e-12)
    t_fit = np.clip(fit.x, lo, hi)
    r_fit = float(np.linalg.norm(br - Ar @ t_fit))
    if r_fit > tol:
        # Which constraint blocks? Unbounded fit → geometry; one-sided fits → the bound.
        t_free, *_ = np.linalg.lstsq(Ar, br, rcond=None)
        if np.linalg.norm(br - Ar @ t_free) > tol:
            return result(t_fit, False, "span", f"wrench outside the span of the {m} wire direction(s); residual {r_fit:.4g}")
        up = lsq_linear(Ar, br, bounds=(np.full(m, lo), np.full(m, np.inf)), method="bvls", tol=1e-12)
        if np.linalg.norm(br - Ar @ up.x) <= tol:
            worst = int(np.argmax(up.x))
            who = names[worst] if names else str(worst)
            return result(
                t_fit, False, "t_max",
                f"needs {up.x[worst]:.1f} N on wire {who} > t_max {hi:g} N; residual {r_fit:.4g}",
            )
        return result(t_fit, False, "t_min", f"needs a wire to push (tension < t_min {lo:g} N); residual {r_fit:.4g}")

    # Feasible: least-norm tensions on the affine set A t = b, searched in its null space.
    t_p = np.linalg.pinv(Ar) @ br
    if np.linalg.norm(br - Ar @ t_p) > tol:  # rank-deficient numerics: keep the verified bounded fit
        t_p = t_fit
    _, sv, Vt = np.linalg.svd(Ar)
    rank = int(np.sum(sv > 1e-10 * max(1.0, sv.max())))
    N = Vt[rank:].T  # (m, m - rank)
    if np.all(t_p >= lo) and np.all(t_p <= hi):
        t = t_p
    elif N.shape[1] == 0:
        t = t_fit
    else:
        z0 = N.T @ (t_fit - t_p)
        cons = [
            {"type": "ineq", "fun": lambda z: t_p + N @ z - lo, "jac": lambda z: N},
            {"type": "ineq", "fun": lambda z: hi - (t_p + N @ z), "jac": lambda z: -N},
        ]
        sol = minimize(
            lambda z: float(np.sum((t_p + N @ z) ** 2)),
            z0,
            jac=lambda z: 2.0 * N.T @ (t_p + N @ z),
            constraints=cons,
            method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 200},
        )
        t = t_p + N @ sol.x
        if not (np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)):
            t = t_fit
        t = np.clip(t, lo, hi)
        if np.linalg.norm(br - Ar @ t) > tol:
            t = t_fit
    return result(t, True, "none", "balanced")


def tension_distribution(
    config: WireDriveConfig,
    T_world_body: ArrayLike,
    ties_world: Mapping[str, ArrayLike],
    f_world_cmd: ArrayLike = (0.0, 0.0, 0.0),
    tau_world_cmd: ArrayLike = (0.0, 0.0, 0.0),
    w_world_extra: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    mode: Mode = "full",
    tol: float = 1e-7,
) -> TensionResult:
    """Tensions for the wires in ``ties_world`` (name → tie point (3,) [m; world]).

    Balances gravity (``config.mass_kg`` at ``config.p_body_com``) plus ``w_world_extra`` (6,)
    [N, N·m] so that the net wrench is the commanded motion wrench ``(f_world_cmd, tau_world_cmd)``
    [N; N·m; world, about the COM]: ``A t = w_cmd - w_gravity - w_extra``.
    """
    T = check_transform("T_world_body", T_world_body)
    names, ties = _ties(ties_world)
    exits = config.exit_points_body(names)
    A = structure_matrix(T, exits, ties, config.p_body_com)
    w_cmd = np.concatenate([check_vector("f_world_cmd", f_world_cmd, 3), check_vector("tau_world_cmd", tau_world_cmd, 3)])
    w_ext = gravity_wrench(config.mass_kg, config.gravity_mps2) + check_vector("w_world_extra", w_world_extra, 6)
    return solve_tensions(A, w_cmd - w_ext, config.t_min_n, config.t_max_n, mode=mode, tol=tol, wire_names=names)


@dataclass(frozen=True)
class WireLengths:
    """Wire lengths for one pose. lengths_m (m,) [m]; u_world (m, 3) unit exit → tie [world];
    within_max (m,) bool: length ≤ max_length_m; ok: all within."""

    wire_names: tuple[str, ...]
    lengths_m: NDArray[np.float64]
    u_world: NDArray[np.float64]
    within_max: NDArray[np.bool_]
    max_length_m: float

    @property
    def ok(self) -> bool:
        return bool(np.all(self.within_max))

    def as_dict(self) -> dict[str, float]:
        """name → length [m]."""
        return {n: float(v) for n, v in zip(self.wire_names, self.lengths_m)}


def wire_lengths_for_pose(
    config: WireDriveConfig, T_world_body: ArrayLike, ties_world: Mapping[str, ArrayLike]
) -> WireLengths:
    """Inverse kinematics: desired body pose ``T_world_body`` (4, 4) → straight wire lengths [m]."""
    T = check_transform("T_world_body", T_world_body)
    names, ties = _ties(ties_world)
    lengths, u, _ = wire_geometry(T, config.exit_points_body(names), ties)
    return WireLengths(names, lengths, u, lengths <= config.max_length_m, config.max_length_m)


def winding_time_s(config: WireDriveConfig, lengths_from_m: ArrayLike, lengths_to_m: ArrayLike) -> float:
    """Shortest time [s] for all winches to go from ``lengths_from_m`` (m,) to ``lengths_to_m`` (m,) [m]
    at ``config.max_speed_mps``."""
    a = np.asarray(lengths_from_m, dtype=np.float64)
    b = np.asarray(lengths_to_m, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"lengths_from_m and lengths_to_m must be equal-length vectors, got shapes {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"lengths must be finite, got {a} and {b}")
    return float(np.max(np.abs(b - a), initial=0.0) / config.max_speed_mps)


__all__ = [
    "DEFAULT_EXITS_BODY",
    "G_MPS2",
    "TensionResult",
    "WireDriveConfig",
    "WireLengths",
    "gravity_wrench",
    "solve_tensions",
    "structure_matrix",
    "tension_distribution",
    "winding_time_s",
    "wire_geometry",
    "wire_lengths_for_pose",
]
