"""Hardware room: the real robot (RealSense D455, Tello EDU swarm, CubiX winches) behind the same
typed protocols as the simulator.

* :mod:`.protocols` — :class:`RgbdSource`, :class:`DroneLink`, :class:`WinchDrive` and their
  conformance checks.
* :mod:`.sim` — simulated implementations over :class:`~flyanchor.sim.world.SimWorld`.
* :mod:`.realsense` — :class:`RealSenseD455Source` (pyrealsense2, live or recorded).
* :mod:`.tello` — :class:`TelloLink` (DJITelloPy, station mode).
* :mod:`.winch` — :class:`WinchLimits`, :class:`LimitedWinch`, the back-end factory.
* :mod:`.config` — the hardware registry YAML (:class:`HardwareConfig`).
* :mod:`.safety` — :class:`SafetyGuard`, geofence check.
* :mod:`.cli` — ``flyanchor check-hardware CONFIG``.
* :mod:`.rig` — :class:`HardwareRig`, the mission's ``Rig`` over these devices (imports the mission).
* :mod:`.backends` — adapter points for CubiX's pan-tilt head, helipad drive and pose source.
* :mod:`.mission` — ``flyanchor run --hardware CONFIG``: prompt, geofence, safe stop, report.

pyrealsense2 and DJITelloPy are imported lazily, only by the real drivers.
"""

from flyanchor.hardware.config import Geofence, GeofenceViolation, HardwareConfig, load_hardware_config
from flyanchor.hardware.protocols import (
    ConformanceError,
    DroneLink,
    DroneLinkError,
    OdomReading,
    RgbdSource,
    TakeoffRefused,
    WinchDrive,
    WinchState,
    check_conformance,
    check_drone_link,
    check_rgbd_source,
    check_winch_drive,
)
from flyanchor.hardware.safety import SafetyGuard, SafetyStop, check_geofence
from flyanchor.hardware.winch import LimitedWinch, WinchFault, WinchLimits, make_winch_drive, make_winch_drives

__all__ = [
    "ConformanceError", "DroneLink", "DroneLinkError", "Geofence", "GeofenceViolation", "HardwareConfig",
    "LimitedWinch", "OdomReading", "RgbdSource", "SafetyGuard", "SafetyStop", "TakeoffRefused", "WinchDrive",
    "WinchFault", "WinchLimits", "WinchState", "check_conformance", "check_drone_link", "check_geofence",
    "check_rgbd_source", "check_winch_drive", "load_hardware_config", "make_winch_drive", "make_winch_drives",
]
