"""Flying Anchor Control: state estimation (EKF) of each flying anchor."""

from flyanchor.anchor_control.ekf import (
    AnchorEkf,
    AnchorEkfConfig,
    AnchorOdometry,
    OdometryLike,
    UpdateKind,
    assign_observations,
    h,
    jacobian_h,
    yaw_world,
)

__all__ = [
    "AnchorEkf",
    "AnchorEkfConfig",
    "AnchorOdometry",
    "OdometryLike",
    "UpdateKind",
    "assign_observations",
    "h",
    "jacobian_h",
    "yaw_world",
]
