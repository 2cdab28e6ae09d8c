"""The wires stepped side by side on several threads give the same world, bit for bit, as one thread."""

import numpy as np
import pytest

from flyanchor.sim.world import SimWorld, SimWorldConfig

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


def _four_frames_with_a_hanging_drone(wire_threads: int) -> SimWorld:
    """four_frames seed 3, all four drones flying on 1.5 m of wire, then drone 1's motors off for 0.2 s:
    it falls on its wire (the wire's end mass, whose body follows the wire), between wires that fly."""
    world = SimWorld("four_frames", 3, SimWorldConfig(wire_threads=wire_threads), width=212, height=120)
    world.set_helipads(True)
    for i in range(len(world.drones)):
        world.winch_command(i, 1.5)
    world.advance(0.5)
    for i in range(len(world.drones)):
        assert world.takeoff(i)
    world.advance(2.0)
    world.drones[1].emergency()
    world.advance(0.2)
    return world


def _state(world: SimWorld) -> list[np.ndarray]:
    out = [world.data.qpos.copy(), world.data.qvel.copy()]
    for w in world.wires:
        out += [w.nodes_world.copy(), w.velocities_world.copy(),
                np.array([w.tension_at_exit_n, w.tension_at_anchor_n, w.paid_out_m])]
    return out


def test_wires_stepped_on_two_threads_give_the_same_world_as_on_one() -> None:
    serial, parallel = _four_frames_with_a_hanging_drone(1), _four_frames_with_a_hanging_drone(2)
    try:
        assert serial._wire_pool is None
        assert parallel._wire_pool is not None  # the wires did step side by side
        assert parallel._hanging(1) and not parallel._hanging(0)  # the group is cut after the hanging wire
        # the hanging drone fell against its wire, the others fly: the wires differ from one another
        assert parallel.truth.p_world_drone(1)[2] < parallel.truth.p_world_drone(0)[2] - 0.1
        for a, b in zip(_state(serial), _state(parallel)):
            assert np.array_equal(a, b)
    finally:
        serial.close()
        parallel.close()
