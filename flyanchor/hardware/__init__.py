"""Hardware room: the real robot (RealSense D455, Tello EDU swarm, CubiX winches) behind the same
typed protocols as the simulator.

* :mod:`.protocols` — :class:`RgbdSource`, :class:`DroneLink`, :class:`WinchDrive` and their
  conformance checks; :class:`PanTiltHead`, :class:`HelipadDrive`, :class:`PoseSource`.
* :mod:`.realsense` — :class:`RealSenseD455Source` (pyrealsense2, live or recorded).
* :mod:`.tello` — :class:`TelloLink` (DJITelloPy, station mode).
* :mod:`.winch` — :class:`WinchLimits`, :class:`LimitedWinch`, the back-end factory.
* :mod:`.config` — the hardware registry YAML (:class:`HardwareConfig`).
* :mod:`.safety` — :class:`SafetyGuard`, geofence check.
* :mod:`.cli` — ``flyanchor check-hardware CONFIG``.
* :mod:`.backends` — adapter points for CubiX's pan-tilt head, helipad drive and pose source.

The data the devices deliver (:class:`~flyanchor.sensors.RgbdFrame`, :class:`OdomReading`,
:class:`WinchState`) is defined in :mod:`flyanchor.sensors`. This package imports neither the
simulator nor the mission: the simulated devices are :mod:`flyanchor.sim.devices` (and
:mod:`flyanchor.sim.emulation`, an emulated Tello swarm on loopback), the mission's rig over these
devices is :mod:`flyanchor.mission.hardware_rig` and ``flyanchor run --hardware CONFIG`` is
:mod:`flyanchor.mission.hardware_run`.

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
