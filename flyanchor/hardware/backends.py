"""Adapter points for CubiX's own devices besides the winches: the pan-tilt head, the helipad drive and
the pose source (V-SLAM).

CubiX's module protocols are not public, so flyanchor ships no driver for them and no stand-in. A
driver is plugged in the same way as a winch back-end (:mod:`flyanchor.hardware.winch`): a factory
``factory(settings, config) -> device`` registered under a name, either in code with
:func:`register_device_backend` or as an entry point of the driver's package in the group of its kind:

============== ============================== ========================================================
kind           entry-point group              device protocol (:mod:`flyanchor.hardware.protocols`)
============== ============================== ========================================================
``head``        ``flyanchor.head_backends``     :class:`~flyanchor.hardware.protocols.PanTiltHead`
``helipad_drive`` ``flyanchor.helipad_backends`` :class:`~flyanchor.hardware.protocols.HelipadDrive`
``pose_source`` ``flyanchor.pose_backends``     :class:`~flyanchor.hardware.protocols.PoseSource`
============== ============================== ========================================================

``settings`` is the config section of that kind (e.g. :class:`~flyanchor.hardware.config.HeadSettings`),
``config`` the whole :class:`~flyanchor.hardware.config.HardwareConfig`. The config names the back-end
(``head.backend: cubix``); :func:`make_device` raises ``ValueError`` "no ... driver configured" when
no such back-end is installed. The names ``manual`` (helipads) and ``static`` (pose) are built in
(:class:`ManualHelipads`, :class:`StaticPose` below).
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import metadata
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.validate import check_transform

__all__ = [
    "DEVICE_KINDS",
    "ManualHelipads",
    "StaticPose",
    "device_backends",
    "make_device",
    "register_device_backend",
    "unregister_device_backend",
]

#: kind → (entry-point group, words for messages, built-in names that cannot be registered).
DEVICE_KINDS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "head": ("flyanchor.head_backends", "pan-tilt head", ()),
    "helipad_drive": ("flyanchor.helipad_backends", "helipad", ("manual",)),
    "pose_source": ("flyanchor.pose_backends", "pose (V-SLAM)", ("static",)),
}

DeviceFactory = Callable[[Any, Any], Any]
_REGISTRY: dict[str, dict[str, DeviceFactory]] = {kind: {} for kind in DEVICE_KINDS}


def _check_kind(kind: str) -> None:
    if kind not in DEVICE_KINDS:
        raise ValueError(f"kind must be one of {sorted(DEVICE_KINDS)}, got {kind!r}")


def register_device_backend(kind: str, name: str, factory: DeviceFactory) -> None:
    """Register driver ``name`` for device ``kind`` (``head``, ``helipad_drive``, ``pose_source``):
    ``factory(settings, config)`` returns the device. ValueError for an unknown kind, an empty name, a
    built-in name or a non-callable factory."""
    _check_kind(kind)
    builtin = DEVICE_KINDS[kind][2]
    if not isinstance(name, str) or not name or name in builtin or name == "none":
        raise ValueError(f"name must be a non-empty back-end name other than {sorted({*builtin, 'none'})}, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory must be callable (settings, config) -> device, got {factory!r}")
    _REGISTRY[kind][name] = factory


def unregister_device_backend(kind: str, name: str) -> None:
    """Forget an in-process registration (entry points stay installed); no-op if absent."""
    _check_kind(kind)
    _REGISTRY[kind].pop(name, None)


def device_backends(kind: str) -> dict[str, DeviceFactory]:
    """Back-ends of ``kind`` available: registered in-process, then the entry points of its group."""
    _check_kind(kind)
    found = dict(_REGISTRY[kind])
    try:
        for ep in metadata.entry_points(group=DEVICE_KINDS[kind][0]):
            found.setdefault(ep.name, ep.load())
    except Exception:  # a broken plug-in must not hide the others
        pass
    return found


def make_device(kind: str, settings: Any, config: Any) -> Any:
    """The device of ``kind`` named by ``settings.backend``; ValueError "no <kind> driver configured"
    naming the field ``<kind>.backend`` and the installed back-ends when it is not installed."""
    _check_kind(kind)
    group, words, _ = DEVICE_KINDS[kind]
    name = settings.backend
    factories = device_backends(kind)
    if name not in factories:
        raise ValueError(
            f"no {words} driver configured: {kind}.backend = {name!r} is not an installed back-end "
            f"(installed: {sorted(factories) or 'none'}). CubiX's module protocol is not public, so flyanchor ships no "
            f"driver for it: implement the device protocol and register it with "
            f"flyanchor.hardware.backends.register_device_backend({kind!r}, {name!r}, factory) or the '{group}' "
            f"entry point; see flyanchor/hardware/README.md")
    return factories[name](settings, config)


# ---------------------------------------------------------------------------------- built-in back-ends
class StaticPose:
    """:class:`~flyanchor.hardware.protocols.PoseSource` of a CubiX that stands still at ``T_world_cubix`` (4, 4) — valid until CubiX
    moves (the mission's drive phase); the world frame is whatever this pose is given in."""

    def __init__(self, T_world_cubix: NDArray[np.float64]) -> None:
        self._T = check_transform("T_world_cubix", T_world_cubix).copy()

    def T_world_cubix(self) -> NDArray[np.float64]:
        """The fixed pose (4, 4) [world]."""
        return self._T.copy()


class ManualHelipads:
    """:class:`~flyanchor.hardware.protocols.HelipadDrive` for helipads the operator unfolds by hand before confirming the mission:
    nothing is actuated; :attr:`requests` records what the mission asked for (True = unfolded)."""

    operator_action = "unfold the helipads by hand (helipad_drive: manual)"

    def __init__(self) -> None:
        self.requests: list[bool] = []

    def set_unfolded(self, unfolded: bool) -> None:
        """Record the request (the helipads are already unfolded by the operator)."""
        self.requests.append(bool(unfolded))
