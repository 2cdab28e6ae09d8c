"""CubiX's physical limits, defined once (the paper's winch: 18 kgf, 5.3 m of wire, 242 mm/s).

Every configuration field that sets a winch tension, a wire length or a winch speed — in the stack,
the simulator and the hardware adapters — is bounded by (and defaults to at most) these.
"""

from __future__ import annotations

__all__ = ["CUBIX_MAX_TENSION_N", "CUBIX_MAX_WINCH_SPEED_MPS", "CUBIX_MAX_WIRE_LENGTH_M"]

#: Largest continuous winch tension [N].
CUBIX_MAX_TENSION_N: float = 180.0
#: Wire stored on one winch's drum [m].
CUBIX_MAX_WIRE_LENGTH_M: float = 5.3
#: Largest pay-out / winding speed [m/s].
CUBIX_MAX_WINCH_SPEED_MPS: float = 0.242
