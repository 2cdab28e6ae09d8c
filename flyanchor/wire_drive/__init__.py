"""Wire drive of CubiX: statics of the body hanging on its wires (geometry, structure matrix, tensions)."""

from flyanchor.wire_drive.statics import (
    DEFAULT_EXITS_BODY,
    G_MPS2,
    TensionResult,
    WireDriveConfig,
    WireLengths,
    gravity_wrench,
    solve_tensions,
    structure_matrix,
    tension_distribution,
    winding_time_s,
    wire_geometry,
    wire_lengths_for_pose,
)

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
