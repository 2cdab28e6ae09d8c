r"""Relocalisation against the target map: CubiX's V-SLAM drift estimated from re-observed targets.

CubiX's pose comes from its V-SLAM camera (a T265), which drifts slowly (a random walk, a few
centimetres over a mission). The targets the scan converged on are static, so they are landmarks:
once the map is fixed, a target seen again through the drifting pose appears shifted by the drift
``δ`` [m; world] accumulated since the scan. This filter estimates ``δ`` from those sightings, so that
later camera fixes (the anchors) and CubiX's pose can be put back into the map's frame, the frame in
which the tying paths and tie points were planned:

    p_world_obs = p_world_map + δ + noise      (for a target observation made through the drifting pose)

A bar constrains ``δ`` only across its axis (its centroid along the axis depends on what is in view),
so each observation is the residual projected on the plane perpendicular to the map target's axis
(two rows, ``B (p_obs − p_map)``, ``B`` (2, 3) an orthonormal basis of that plane). A vertical pole
(:mod:`flyanchor.targets.poles`: a frame's post) is a map target with a vertical axis: it gives the
drift in x and y, which bars that all run along one axis cannot. ``δ`` is a random
walk: ``predict`` adds ``drift_density²·dt`` per axis. The drift's rotation (yaw) is not estimated (its
effect, ≈ 1 cm over 2.5 m after 150 s at 0.02 °/√s, stays in the noise).

Only the directions the map's targets constrain well are estimated (``min_observability``): the
drift along a direction that every target's axis nearly follows is left alone, since there the
bars' small disagreements (centimetres, from different viewpoints) would be amplified into it.

Pure numeric core: numpy in, numpy out, no I/O. Association: the nearest map target whose axis line
passes within ``gate_distance_m`` of the observation and whose axis is within ``gate_axis_deg``;
then a χ² gate on the innovation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.frames import distance_to_line
from flyanchor.validate import check_positive, check_transform, check_vector


class RelocaliseConfig(BaseModel):
    """The map relocalisation filter. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(True, description="Estimate CubiX's V-SLAM drift from targets seen again after the scan and correct camera fixes and CubiX's pose by it; on by default, because the drift grows through a mission and offsets every later camera fix from the targets mapped in the scan.")
    min_observability: float = Field(0.5, ge=0.0, le=4.0, description="Directions in which the map's targets constrain the drift less than this (eigenvalues of Σ (I − u uᵀ) over the targets' axes u) are not estimated: four bars all along y say nothing about y, and nearly parallel bars would amplify their small disagreements along it [-].")
    drift_density_m_per_sqrt_s: float = Field(0.002, gt=0.0, le=1.0, description="Random-walk density of the V-SLAM position drift per axis [m/√s] (the simulated T265's: 0.002).")
    meas_sigma_m: float = Field(0.01, gt=0.0, le=1.0, description="1σ noise of a re-observed target's position across its axis [m] (about the scatter of the scan's own observations of a target).")
    gate_distance_m: float = Field(0.15, gt=0.0, le=2.0, description="An observation is associated with a map target whose axis line passes within this of it [m] ...")
    gate_axis_deg: float = Field(20.0, gt=0.0, le=90.0, description="... and whose axis is within this of the observation's [deg].")
    gate_chi2: float = Field(13.8, gt=0.0, description="Innovations with a squared Mahalanobis distance above this (2 degrees of freedom; 13.8 ≈ p 0.001) are rejected [-].")
    max_drift_m: float = Field(0.3, gt=0.0, le=5.0, description="Largest drift the estimate may reach [m] (beyond it the estimate is clipped: a wrong association, not drift).")


@dataclass(frozen=True)
class MapTarget:
    """A fixed map target: a point on its axis ``p_world`` (3,) [m; world] and its unit axis ``axis_world`` (3,)."""

    p_world: NDArray[np.float64]
    axis_world: NDArray[np.float64]


def _unit(name: str, v: ArrayLike) -> NDArray[np.float64]:
    u = check_vector(name, v, 3)
    n = float(np.linalg.norm(u))
    if n < 1e-9:
        raise ValueError(f"{name} must be a non-zero vector, got {u!r}")
    return u / n


def perpendicular_basis(axis_world: ArrayLike) -> NDArray[np.float64]:
    """Orthonormal basis (2, 3) of the plane perpendicular to ``axis_world`` (3,)."""
    u = _unit("axis_world", axis_world)
    helper = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    b1 = np.cross(u, helper)
    b1 /= np.linalg.norm(b1)
    return np.vstack([b1, np.cross(u, b1)])


class MapRelocaliser:
    """Kalman filter on the V-SLAM drift ``δ`` (3,) [m; world] against fixed ``targets``."""

    def __init__(self, targets: list[MapTarget], config: RelocaliseConfig | None = None) -> None:
        self.config = config if config is not None else RelocaliseConfig()
        self.targets = [MapTarget(check_vector("p_world", t.p_world, 3).copy(), _unit("axis_world", t.axis_world)) for t in targets]
        self.delta_world = np.zeros(3)
        self.P = np.zeros((3, 3))
        # the directions the map constrains: the drift is estimated only there
        info = sum((np.eye(3) - np.outer(t.axis_world, t.axis_world) for t in self.targets), np.zeros((3, 3)))
        lam, V = np.linalg.eigh(info)
        Vo = V[:, lam >= self.config.min_observability]
        #: projection (3, 3) onto the observable directions
        self.observable = Vo @ Vo.T
        self.n_accepted = 0
        self.n_rejected = 0

    def predict(self, dt: float) -> None:
        """Let ``dt`` [s] pass: the drift's covariance grows as a random walk."""
        h = check_positive("dt", dt, allow_zero=True)
        self.P = self.P + np.eye(3) * self.config.drift_density_m_per_sqrt_s**2 * h

    def associate(self, p_world_obs: ArrayLike, axis_world_obs: ArrayLike) -> int | None:
        """Index of the map target an observation (a point (3,) and an axis (3,) [world]) belongs to, or None."""
        p = check_vector("p_world_obs", p_world_obs, 3) - self.delta_world
        u_obs = _unit("axis_world_obs", axis_world_obs)
        cos_gate = math.cos(math.radians(self.config.gate_axis_deg))
        best, best_d = None, math.inf
        for k, t in enumerate(self.targets):
            if abs(float(u_obs @ t.axis_world)) < cos_gate:
                continue
            d = distance_to_line(p, t.p_world, t.p_world + t.axis_world)
            if d <= self.config.gate_distance_m and d < best_d:
                best, best_d = k, d
        return best

    def update(self, p_world_obs: ArrayLike, axis_world_obs: ArrayLike) -> bool:
        """Fuse one target observation made through the drifting pose; returns whether it was used."""
        k = self.associate(p_world_obs, axis_world_obs)
        if k is None:
            return False
        t = self.targets[k]
        B = perpendicular_basis(t.axis_world)
        z = B @ (check_vector("p_world_obs", p_world_obs, 3) - t.p_world)
        innov = z - B @ self.delta_world
        R = np.eye(B.shape[0]) * self.config.meas_sigma_m**2
        S = B @ self.P @ B.T + R
        if float(innov @ np.linalg.solve(S, innov)) > self.config.gate_chi2:
            self.n_rejected += 1
            return False
        K = self.observable @ self.P @ B.T @ np.linalg.inv(S)  # confined to the observable directions
        self.delta_world = self.delta_world + K @ innov
        A = np.eye(3) - K @ B
        self.P = A @ self.P @ A.T + K @ R @ K.T  # Joseph form: valid for the confined gain
        self.P = 0.5 * (self.P + self.P.T)
        n = float(np.linalg.norm(self.delta_world))
        if n > self.config.max_drift_m:
            self.delta_world *= self.config.max_drift_m / n
        self.n_accepted += 1
        return True

    def correct_transform(self, T_world_x: ArrayLike) -> NDArray[np.float64]:
        """A pose (4, 4) measured through the drifting V-SLAM pose, moved into the map's frame (its
        translation less the drift estimate)."""
        T = check_transform("T_world_x", T_world_x).copy()
        T[:3, 3] -= self.delta_world
        return T


__all__ = ["MapRelocaliser", "MapTarget", "RelocaliseConfig", "perpendicular_basis"]
