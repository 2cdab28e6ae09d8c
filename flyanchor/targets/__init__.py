"""Targets Manager: Kalman filtering of recognised wire-attachment target frames."""

from flyanchor.targets.manager import (
    TargetEstimate,
    TargetFilter,
    TargetObservation,
    TargetsConfig,
    TargetsManager,
    orientation_residual,
    resolve_twin,
)
from flyanchor.targets.obstacle_map import ObstacleMap, ObstacleMapConfig

__all__ = [
    "ObstacleMap",
    "ObstacleMapConfig",
    "TargetEstimate",
    "TargetFilter",
    "TargetObservation",
    "TargetsConfig",
    "TargetsManager",
    "orientation_residual",
    "resolve_twin",
]
