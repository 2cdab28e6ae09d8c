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

__all__ = [
    "TargetEstimate",
    "TargetFilter",
    "TargetObservation",
    "TargetsConfig",
    "TargetsManager",
    "orientation_residual",
    "resolve_twin",
]
