"""Emulated Tello EDU swarm on loopback, for exercising the real links without drones.

:class:`EmulatedTellos` builds a MuJoCo scene with one simulated Tello per address (on a ground
plane), serves each through :class:`~flyanchor.sim.tello_sdk.TelloSdkServer` at ``127.0.0.N:8889``
with its state sent to ``state_port``, and steps the physics in a daemon thread at ``rtf`` × real
time (bounded by ``max_wall_s``). Use :meth:`EmulatedTellos.sim_clock` as a link's ``clock`` so that
its odometry integrates simulated time. Call :func:`flyanchor.sim.tello_sdk.prepare_djitellopy_loopback`
once per process before the first DJITelloPy client (see that function).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import mujoco
import numpy as np

from flyanchor.sim.tello import TELLO_SIZE_M, TelloDrone, TelloParams, tello_mjcf
from flyanchor.sim.tello_sdk import TelloSdkServer

__all__ = ["EmulatedTellos"]


class EmulatedTellos:
    """Drones ``hosts[i]`` (loopback addresses) with ``params[i]`` (default :class:`TelloParams`)."""

    def __init__(self, hosts: Sequence[str], state_port: int, params: Sequence[TelloParams | None] | None = None,
                 *, rtf: float = 4.0, max_wall_s: float = 60.0, dt_s: float = 0.002, seed: int = 0) -> None:
        params = list(params) if params is not None else [None] * len(hosts)
        if len(params) != len(hosts):
            raise ValueError(f"params must have one entry per host ({len(hosts)}), got {len(params)}")
        bodies = "".join(tello_mjcf(f"t{i}", (1.0 * i, 0.0, TELLO_SIZE_M[2] / 2), 0.2 * i, p) for i, p in enumerate(params))
        xml = (f'<mujoco><option timestep="{dt_s}"/><worldbody><geom type="plane" size="30 30 0.1"/>'
               f"{bodies}</worldbody></mujoco>")
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        rng = np.random.default_rng(seed)
        self.drones = [TelloDrone(self.model, self.data, f"t{i}", p, np.random.default_rng(int(rng.integers(2**31))))
                       for i, p in enumerate(params)]
        self.hosts = list(hosts)
        self.state_port = state_port
        self.rtf, self.max_wall_s, self.dt_s = float(rtf), float(max_wall_s), float(dt_s)
        self.error: BaseException | None = None
        self.servers: list[TelloSdkServer] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated-tellos", daemon=True)

    def _run(self) -> None:
        try:
            t0 = time.monotonic()
            n = 0
            while not self._stop.is_set() and time.monotonic() - t0 < self.max_wall_s:
                target = int((time.monotonic() - t0) * self.rtf / self.dt_s)
                for _ in range(min(target - n, 4000)):
                    for d in self.drones:
                        d.step(self.dt_s)
                    mujoco.mj_step(self.model, self.data)
                    n += 1
                time.sleep(0.001)
        except BaseException as exc:  # surfaced by close()
            self.error = exc

    def sim_clock(self) -> float:
        """Simulated time [s]."""
        return self.drones[0].sim_time_s

    def __enter__(self) -> "EmulatedTellos":
        try:
            for drone, host in zip(self.drones, self.hosts):
                self.servers.append(TelloSdkServer(drone, host, state_port=self.state_port))
        except BaseException:
            self.close()
            raise
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the physics and the servers; re-raise a physics-thread error."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        for s in self.servers:
            s.close()
        self.servers = []
        if self.error is not None:
            err, self.error = self.error, None
            raise err

    def __exit__(self, *exc: object) -> None:
        self.close()
