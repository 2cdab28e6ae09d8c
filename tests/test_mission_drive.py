"""The drive phase (flyanchor.mission.runner.MissionRunner.drive on flyanchor.wire_drive.drive).

A minimal rig without the simulator: CubiX is a point body standing on the ground or hanging on
straight elastic wires from its exits to tie points, in quasi-static equilibrium (minimum of the
wires' elastic energy plus gravity, the ground a bound) after every control period. Each wire
holds more than its straight length (wrap, tail, sag: an offset the stack does not know), and the
stack's tie points are a few centimetres off the true ones. The truth — the body's position — is
checked against what each move commanded; a tie that gives way must fail the drive naming it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from flyanchor.config import load_stack_config
from flyanchor.mission.errors import PhaseFailure
from flyanchor.mission.runner import MissionConfig, MissionRunner
from flyanchor.sensors import WinchState

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

G = 9.80665
K_N_PER_M = 4000.0  # wire stiffness (straight-line elastic)
MASS_KG = 8.0
Z_GROUND_M = 0.2  # body centre when standing


class Winch:
    def __init__(self, paid_out_m: float) -> None:
        self.paid_out_m, self.target_m, self.speed_mps, self.held = paid_out_m, paid_out_m, 0.0, True
        self.tension_n = 0.0

    def command_length(self, target_m: float, speed_mps: float) -> None:
        assert 0.0 <= speed_mps <= 0.242 + 1e-9
        self.target_m, self.speed_mps, self.held = target_m, speed_mps, False

    def hold(self) -> None:
        self.target_m, self.held = self.paid_out_m, True

    def step(self, dt: float) -> None:
        d = self.target_m - self.paid_out_m
        self.paid_out_m += float(np.clip(d, -self.speed_mps * dt, self.speed_mps * dt))

    def read(self) -> WinchState:
        return WinchState(self.paid_out_m, self.tension_n)


class QuasiStaticCubix:
    """The rig: body position ``p_world`` (3,) [m] is the truth the stack never reads directly."""

    def __init__(self, exits_body: np.ndarray, ties_world: np.ndarray, offsets_m: np.ndarray,
                 lock_tension_n: float = 8.0, slip_above_n: dict[int, float] | None = None,
                 pinned: bool = False) -> None:
        self.exits, self.ties, self.offsets = exits_body, ties_world, offsets_m
        self.p_world = np.array([0.0, 0.0, Z_GROUND_M])
        d0 = np.linalg.norm(ties_world - (self.p_world + exits_body), axis=1)
        self.winches = [Winch(float(L + off - lock_tension_n / K_N_PER_M)) for L, off in zip(d0, offsets_m)]
        self.drones = [object()] * len(exits_body)
        self.slip_above_n = dict(slip_above_n or {})
        self.slipped: set[int] = set()
        self.pinned = pinned  # standing with ground friction enough to stay put
        self.t = 0.0
        self.max_tension_n = 0.0
        self._settle()

    def _tensions(self, p: np.ndarray) -> np.ndarray:
        rest = np.array([w.paid_out_m for w in self.winches]) - self.offsets
        stretch = np.linalg.norm(self.ties - (p + self.exits), axis=1) - rest
        t = K_N_PER_M * np.maximum(stretch, 0.0)
        t[list(self.slipped)] = 0.0
        return t

    def _settle(self) -> None:
        rest = np.array([w.paid_out_m for w in self.winches]) - self.offsets
        live = np.array([i not in self.slipped for i in range(len(self.winches))])

        def energy(p: np.ndarray) -> tuple[float, np.ndarray]:
            v = self.ties - (p + self.exits)
            d = np.linalg.norm(v, axis=1)
            s = np.maximum(d - rest, 0.0) * live
            e = 0.5 * K_N_PER_M * float(s @ s) + MASS_KG * G * p[2]
            grad = -(K_N_PER_M * s / d) @ v + np.array([0.0, 0.0, MASS_KG * G])
            return e, grad

        if not self.pinned:
            res = minimize(energy, self.p_world, jac=True, method="L-BFGS-B",
                           bounds=[(None, None), (None, None), (Z_GROUND_M, None)], options={"ftol": 1e-15, "gtol": 1e-9})
            self.p_world = res.x
        t = self._tensions(self.p_world)
        for i, limit in self.slip_above_n.items():
            if t[i] > limit:
                self.slipped.add(i)
        t = self._tensions(self.p_world)
        self.max_tension_n = max(self.max_tension_n, float(t.max()))
        for w, ti in zip(self.winches, t):
            w.tension_n = float(ti)

    @property
    def time_s(self) -> float:
        return self.t

    def wait(self, dt: float) -> None:
        self.t += dt
        for w in self.winches:
            w.step(dt)
        self._settle()

    def T_world_cubix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = self.p_world
        return T

    def T_cubix_init(self, i: int) -> np.ndarray:
        return np.eye(4)

    def p_cubix_exit(self, i: int) -> np.ndarray:
        return self.exits[i].copy()


EXITS_4 = np.array([[0.2, 0.2, 0.2], [0.2, -0.2, 0.2], [-0.2, 0.2, 0.2], [-0.2, -0.2, 0.2]])  # [m; body]
TIES_4 = np.array([[2.0, 0.8, 1.8], [2.0, -0.8, 1.8], [-2.0, 0.8, 1.8], [-2.0, -0.8, 1.8]])  # four frames [m; world]


def _runner(rig: QuasiStaticCubix, tie_error_m: float = 0.03, seed: int = 0) -> MissionRunner:
    stack = load_stack_config(None)
    r = MissionRunner(rig, detector=None, stack=stack, config=MissionConfig(control_rate_hz=10.0))
    rng = np.random.default_rng(seed)
    for a, tie in zip(r.anchors, rig.ties):
        a.state = "locked"
        a.p_world_tie = tie + rng.normal(0.0, tie_error_m, 3)  # the stack knows its ties only roughly
    return r


def test_four_wires_lift_cubix_and_move_it_in_every_direction() -> None:
    rig = QuasiStaticCubix(EXITS_4, TIES_4, offsets_m=np.array([0.45, 0.5, 0.55, 0.4]))
    r = _runner(rig)
    truth: dict[str, np.ndarray] = {}
    r.progress = lambda m: truth.__setitem__(m.split("drive ", 1)[-1], rig.p_world.copy()) if "drive" in m else None
    r.drive()
    log = {m["move"]: m for m in r.drive_log}
    assert [m["move"] for m in r.drive_log][:3] == ["lift", "up", "up return"]
    assert len(r.drive_log) == 13
    p_lifted = truth["up"]  # the truth when the move after the lift began
    assert p_lifted[2] - Z_GROUND_M == pytest.approx(0.3, abs=0.03)  # lifted off the ground
    assert np.linalg.norm(p_lifted[:2]) < 0.03
    starts = [truth[m["move"]] for m in r.drive_log[1:]] + [rig.p_world]
    for m, p0, p1 in zip(r.drive_log[1:], starts[:-1], starts[1:]):
        # the truth moved as commanded (within 2 cm), although the ties are 3 cm off and the wrap unknown
        np.testing.assert_allclose(p1 - p0, m["commanded_m"], atol=0.02, err_msg=m["move"])
    assert rig.max_tension_n <= 150.0
    assert all(w.held for w in rig.winches)
    assert log["forward"]["error_m"] < 0.05


def test_one_wire_climbs_toward_its_tie() -> None:
    exits = np.array([[0.2, 0.0, 0.2]])
    ties = np.array([[0.2, 0.0, 2.4]])  # a branch above CubiX (the fake ground has no friction to drag on)
    rig = QuasiStaticCubix(exits, ties, offsets_m=np.array([0.5]))
    r = _runner(rig, tie_error_m=0.02)
    r.drive()
    d = float(np.linalg.norm(ties[0] - (rig.p_world + exits[0])))
    assert d == pytest.approx(r.stack.drive.single_wire_approach_m, abs=0.1)
    assert rig.p_world[2] > Z_GROUND_M + 0.5  # in the air under its tie
    assert rig.max_tension_n <= 150.0


def test_a_tie_that_gives_way_fails_the_drive_naming_it_and_the_winches_hold() -> None:
    rig = QuasiStaticCubix(EXITS_4, TIES_4, offsets_m=np.full(4, 0.5), slip_above_n={2: 15.0})
    r = _runner(rig)
    with pytest.raises(PhaseFailure) as exc:
        r.drive()
    assert exc.value.phase == "drive" and exc.value.anchor == 2 and "slipped" in exc.value.reason
    assert all(w.held for w in rig.winches)


def test_a_locked_wire_that_relaxes_is_wound_taut_again_and_held() -> None:
    """While the other side ties (minutes), a held wire whose wrap settles goes slack: the runner
    winds it in until it is back above its keep-taut tension, then holds it."""
    rig = QuasiStaticCubix(EXITS_4, TIES_4, offsets_m=np.full(4, 0.5), lock_tension_n=12.0, pinned=True)
    r = _runner(rig)
    rig.offsets[0] -= 0.01  # the wrap of wire 0 settles: 1 cm more wire between exit and tie, slack
    rig.wait(0.1)
    assert rig.winches[0].tension_n < 1.0
    for _ in range(200):  # 20 s at 10 Hz
        rig.wait(0.1)
        r._keep_locked_taut()
    taut = r.config.keep_taut_tension_n
    assert rig.winches[0].held and rig.winches[0].tension_n >= taut
    assert rig.winches[0].tension_n < 3.0 * taut  # not wound on once taut
    assert all(w.held for w in rig.winches[1:])


def _bounce(damping_m_per_n: float, t_end_s: float = 4.0, relief_mps_per_n: float | None = None) -> np.ndarray:
    """CubiX (8 kg) hanging on one elastic wire (7000 N/m, as the simulated wires) under its tie, kicked
    at 0.3 m/s, the drive holding its position at 30 Hz with the given tension damping: tension [N]
    every 0.1 ms. Integrated here (semi-implicit Euler), not quasi-static."""
    from flyanchor.frames import make_transform
    from flyanchor.wire_drive.drive import winch_speeds

    k, dt, dt_c = 7000.0, 1e-4, 1.0 / 30.0
    cfg = load_stack_config().drive.model_copy(update={"tension_damping_m_per_n": damping_m_per_n})
    if relief_mps_per_n is not None:
        cfg = cfg.model_copy(update={"tension_relief_mps_per_n": relief_mps_per_n})
    z_eq, tie = 1.0, np.array([[0.0, 0.0, 3.0]])
    rest = (tie[0, 2] - z_eq) - MASS_KG * G / k
    z, vz, v_cmd, rate, t_prev = z_eq, 0.3, 0.0, 0.0, None
    alpha = dt_c / (cfg.tension_rate_filter_s + dt_c)
    out = []
    for i in range(int(t_end_s / dt)):
        t = k * max(0.0, (tie[0, 2] - z) - rest)
        if i % int(round(dt_c / dt)) == 0:  # the runner's filter and control law
            if t_prev is not None:
                rate += alpha * ((t - t_prev) / dt_c - rate)
            t_prev = t
            v_cmd = winch_speeds(make_transform(np.eye(3), [0.0, 0.0, z]), np.array([0.0, 0.0, z_eq]), np.zeros(3),
                                 np.zeros((1, 3)), tie, np.array([t]), np.array([t]), cfg, 0.12,
                                 tension_rate_nps=np.array([rate]))[0]
        rest += v_cmd * dt
        vz += (t / MASS_KG - G) * dt
        z += vz * dt
        out.append(t)
    return np.array(out)


def test_tension_damping_calms_a_body_bouncing_on_its_wire() -> None:
    free, damped = _bounce(0.0, relief_mps_per_n=0.0), _bounce(load_stack_config().drive.tension_damping_m_per_n)
    late = slice(len(free) // 2, None)
    assert np.ptp(free[late]) > 250.0  # undamped: it keeps bouncing between ≈ 0 and 300 N
    assert np.ptp(damped[late]) < 0.1 * np.ptp(free[late])
    assert damped.max() < 0.5 * free.max() and damped.max() < 180.0
    # the relief alone (no damping) lets the jerks out above the 150 N limit: the peaks stay lower
    relieved = _bounce(0.0)
    assert relieved.max() < 0.8 * free.max()


def test_winch_speeds_let_out_a_wire_over_the_tension_limit() -> None:
    from flyanchor.wire_drive.drive import winch_speeds

    cfg = load_stack_config().drive
    T = np.eye(4)
    exits = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2]])
    ties = np.array([[1.0, 0.0, 2.0], [-1.0, 0.0, 2.0]])
    p_ref = np.array([0.0, 0.0, 0.5])  # the reference above the body: both wires would wind in
    tensions = np.array([100.0, cfg.tension_limit_n + 20.0])
    v = winch_speeds(T, p_ref, np.zeros(3), exits, ties, tensions, tensions, cfg, 0.12)
    assert v[0] < 0.0  # under the limit: winds toward the reference
    assert v[1] == pytest.approx(20.0 * cfg.tension_relief_mps_per_n)  # over it: pays out


def test_climb_speed_winds_the_remaining_gap_within_the_limits() -> None:
    from flyanchor.wire_drive.drive import climb_speed

    cfg = load_stack_config().drive  # gain 1.5 /s, tension limit 150 N
    assert climb_speed(0.02, 80.0, 0.0, cfg, 0.12) == pytest.approx(-0.03)  # −gain · gap
    assert climb_speed(0.5, 80.0, 0.0, cfg, 0.12) == pytest.approx(-0.12)  # clipped
    assert climb_speed(-0.1, 80.0, 0.0, cfg, 0.12) == 0.0  # there: hold
    assert climb_speed(0.5, 150.0, 0.0, cfg, 0.12) == 0.0  # at the limit: never wound further
    # over it: paid out in proportion to the excess (0.004 (m/s)/N), up to the speed limit
    assert climb_speed(0.5, 165.0, 0.0, cfg, 0.12) == pytest.approx(15.0 * cfg.tension_relief_mps_per_n)
    assert climb_speed(0.5, 250.0, 0.0, cfg, 0.12) == pytest.approx(0.12)
    assert climb_speed(0.0, 80.0, 1000.0, cfg, 0.12) == pytest.approx(cfg.tension_damping_m_per_n * 1000.0)  # damping pays out
    with pytest.raises(ValueError, match="gap_m"):
        climb_speed(math.nan, 80.0, 0.0, cfg, 0.12)
