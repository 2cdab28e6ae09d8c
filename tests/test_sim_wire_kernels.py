"""The compiled substep kernels of the wire (``flyanchor.sim.wire_kernels``) against their numpy
references (``Wire._*_reference``): on random inputs and call by call along realistic tie flights.

On x86-64 with AVX2 / AVX-512 the kernels sum in numpy's order, so they reproduce the references bit
for bit (the tie tests follow one chaotic rope trajectory); elsewhere they agree to rounding.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from flyanchor.sim.wire import Capsule, Plane, Wire, WireParams

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

#: the Wire methods with a compiled kernel and a numpy reference ``<name>_reference``
COMPILED = ("_predict", "_begin_capsule_contacts", "_capsule_friction", "_collide_capsule", "_self_contact",
            "_project_capsule_contacts")
#: the state the kernels read and write
STATE = ("_x", "_v", "_w", "_wk", "_nu", "_mu", "_mu_prev", "_cmask", "_stick", "_lifted", "_sliding", "_slid", "_ccap",
         "_contact_N", "_dyn_contact", "_near_mask", "_m")


def _numpy_sums_like_avx() -> bool:
    feats = getattr(getattr(np, "_core", None), "_multiarray_umath", None)
    feats = getattr(feats, "__cpu_features__", {}) if feats is not None else {}
    return bool(feats.get("AVX2") or feats.get("AVX512F"))


BITWISE = _numpy_sums_like_avx()
ATOL = 0.0 if BITWISE else 1e-12


def _clone(w: Wire) -> Wire:
    c = copy.copy(w)
    for k in STATE:
        if hasattr(w, k):
            setattr(c, k, getattr(w, k).copy())
    return c


def _assert_same_state(a: Wire, b: Wire, atol: float) -> None:
    for k in STATE:
        if hasattr(a, k) or hasattr(b, k):
            A, B = getattr(a, k), getattr(b, k)
            assert A.shape == B.shape, k
            np.testing.assert_allclose(A.astype(float), B.astype(float), rtol=0, atol=atol, err_msg=k)


class _Shadow:
    """Runs every compiled method of one wire also as its reference on a copy of the state and
    compares results, arguments and state after each call."""

    def __init__(self, wire: Wire, atol: float) -> None:
        self.calls = {n: 0 for n in COMPILED}
        self.moved = {n: 0 for n in COMPILED}
        self.atol = atol
        for name in COMPILED:
            setattr(wire, name, self._wrap(wire, name))

    def _wrap(self, wire: Wire, name: str):
        fast = getattr(Wire, name)
        ref = getattr(Wire, name + "_reference")

        def both(*args):
            c = _clone(wire)
            args_ref = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
            before = args[0].copy() if args and isinstance(args[0], np.ndarray) else None
            r_ref = ref(c, *args_ref)
            r = fast(wire, *args)
            self.calls[name] += 1
            if isinstance(r, np.ndarray):
                np.testing.assert_allclose(r, r_ref, rtol=0, atol=self.atol, err_msg=name)
            elif isinstance(r, (bool, np.bool_)):
                assert bool(r) == bool(r_ref), name
            for a, b in zip(args, args_ref):
                if isinstance(a, np.ndarray):
                    np.testing.assert_allclose(a, b, rtol=0, atol=self.atol, err_msg=name)
            if before is not None and before.shape == args[0].shape and not np.array_equal(before, args[0]):
                self.moved[name] += 1
            _assert_same_state(wire, c, self.atol)
            return r

        return both


def _turn_round_bar(bar_axis: np.ndarray, atol: float, steps: int) -> _Shadow:
    """One turn of wire round a 4 cm bar through (0, 0, 1) along ``bar_axis``, a 2 kg mass on the
    free end and the exit wound in at 0.2 m/s (the capstan test's set-up, slipping): ``steps`` steps of
    2 ms on a shadowed wire."""
    R, seg = 0.02, 0.01
    P = WireParams(axial_stiffness_n=6000.0, anchor_mass_kg=2.0)
    Rc = (R + 0.5 * P.diameter_m) / math.cos(0.5 * seg / (R + 0.5 * P.diameter_m)) + 2e-4
    th = np.linspace(math.pi, 3 * math.pi, 400)
    helix = np.stack([Rc * np.cos(th), np.linspace(-0.015, 0.015, 400), 1.0 + Rc * np.sin(th)], axis=1)
    fine = np.vstack([np.linspace([-Rc, -0.015, 1.4], helix[0], 200, endpoint=False), helix,
                      np.linspace(helix[-1], [-Rc, 0.015, 0.6], 200)[1:]])
    u = bar_axis / np.linalg.norm(bar_axis)
    v = np.cross(u, [0.0, 0.0, 1.0])
    v /= np.linalg.norm(v)
    Rot = np.column_stack([v, u, np.cross(v, u)])  # bar frame (x across, y along the bar, z up) → world
    fine = (fine - [0.0, 0.0, 1.0]) @ Rot.T + [0.0, 0.0, 1.0]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    n = int(round(s[-1] / seg)) + 1
    nodes = np.stack([np.interp(np.linspace(0, s[-1], n), s, fine[:, k]) for k in range(3)], axis=1)
    L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    bar = Capsule(np.array([0.0, 0.0, 1.0]) - 0.5 * u, np.array([0.0, 0.0, 1.0]) + 0.5 * u, R)
    w = Wire(n, P, nodes[0], nodes[-1], paid_out_m=L, nodes_world=nodes, obstacles=[bar, Plane()])
    shadow = _Shadow(w, atol)
    for k in range(steps):
        w.step(0.002, nodes[0], None, paid_out_m=L - 0.2 * 0.002 * k)
    assert np.isfinite(w.nodes_world).all()
    return shadow


def test_kernels_equal_the_references_call_by_call_round_a_bar() -> None:
    """An axis-aligned bar (as in the tie tests): pins, slips and capstan runs occur, and every kernel
    call gives the reference's result (bit for bit where numpy sums with AVX2 / AVX-512)."""
    shadow = _turn_round_bar(np.array([0.0, 1.0, 0.0]), ATOL, 120)
    assert all(shadow.calls[n] >= 480 for n in ("_predict", "_begin_capsule_contacts", "_self_contact"))
    assert shadow.moved["_capsule_friction"] > 50  # nodes slid / lifted off / capstan runs moved
    assert shadow.moved["_begin_capsule_contacts"] > 50  # nodes captured and projected


def test_kernels_follow_the_references_round_a_tilted_bar() -> None:
    """A bar tilted out of the axes (general dot products): equal to rounding."""
    shadow = _turn_round_bar(np.array([0.3, 1.0, 0.25]), 1e-12, 60)
    assert shadow.moved["_capsule_friction"] > 20


@pytest.mark.parametrize("free", [False, True])
def test_predict_and_contact_set_up_equal_the_references_on_random_wires(free: bool) -> None:
    """Random wires crossing two capsules (one tilted), random pin history: prediction, capture,
    projection and the self-contact / capsule pushes agree with the numpy code."""
    rng = np.random.default_rng(21 + free)
    bars = [Capsule([0.0, -1.0, 0.0], [0.0, 1.0, 0.0], 0.02), Capsule([-0.2, -0.3, 0.05], [0.3, 0.4, 0.1], 0.015)]
    for trial in range(20):
        n = int(rng.integers(8, 80))
        th = np.linspace(0.0, rng.uniform(2.0, 12.0), n)
        r = 0.0215 + rng.normal(0.0, 0.004, n)
        nodes = np.stack([r * np.cos(th), np.linspace(-0.1, 0.1, n) + rng.normal(0.0, 0.01, n), r * np.sin(th)], axis=1)
        L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
        w = Wire(n, WireParams(), nodes[0], nodes[-1], paid_out_m=L, nodes_world=nodes, obstacles=bars)
        w._free_anchor = free
        w._update_masses()
        w._near_obstacles = list(bars)
        w._v = rng.normal(0.0, 0.5, (n, 3))
        w._stick = rng.random(n) < 0.3
        w._lifted = rng.random(n) < 0.2
        w._sliding = rng.random(n) < 0.2
        h = 5e-4
        f = rng.normal(0.0, 1.0, 3)
        a, b = _clone(w), _clone(w)
        pe, pa = nodes[0] + 0.001, None if free else nodes[-1] - 0.001
        p_a = a._predict(h, pe, pa, f)
        p_b = b._predict_reference(h, pe, pa, f)
        np.testing.assert_array_equal(p_a, p_b)  # elementwise arithmetic: bit for bit everywhere
        p_a += rng.normal(0.0, 0.003, p_a.shape)
        p_b[:] = p_a
        x = nodes.copy()
        a._begin_capsule_contacts(p_a, x)
        b._begin_capsule_contacts_reference(p_b, x)
        np.testing.assert_allclose(p_a, p_b, rtol=0, atol=1e-12)
        _assert_same_state(a, b, 1e-12)
        assert a._cmask.any() or trial % 5  # most trials pin something
        for wire, pp, coll in ((a, p_a, "_collide_capsule"), (b, p_b, "_collide_capsule_reference")):
            wire._near_mask = np.zeros(n, dtype=bool)
            for bar in bars:
                getattr(wire, coll)(pp, x, bar, wire._dyn_contact, True)
        np.testing.assert_allclose(p_a, p_b, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(a._near_mask, b._near_mask)
        a._self_contact(p_a)
        b._self_contact_reference(p_b)
        np.testing.assert_allclose(p_a, p_b, rtol=0, atol=1e-12)
        _assert_same_state(a, b, 1e-12)


@pytest.mark.parametrize("n_candidates", [20, 120])
def test_self_contact_pushes_crossing_segments_apart_like_the_reference(n_candidates: int) -> None:
    """A coil of wire pressed onto itself near a bar: brute-force (≤ 48 candidate segments) and
    k-d tree (above) pair searches of the reference give the same pushes as the kernel."""
    rng = np.random.default_rng(n_candidates)
    n = n_candidates + 1
    th = np.linspace(0.0, 6 * math.pi, n)
    nodes = np.stack([0.03 * np.cos(th), 0.0005 * th + rng.normal(0.0, 0.0005, n), 0.03 * np.sin(th)], axis=1)
    L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    w = Wire(n, WireParams(hook_radius_m=0.0), nodes[0], nodes[-1], paid_out_m=L, nodes_world=nodes)
    w._update_masses()
    w._wk = w._w.copy()
    w._cmask = np.zeros(n, dtype=bool)
    w._stick, w._lifted = w._cmask.copy(), w._cmask.copy()
    w._ccap = np.full(n, -1)
    w._near_mask = np.ones(n, dtype=bool)
    p_a, p_b = nodes.copy(), nodes.copy()
    w2 = _clone(w)
    w._self_contact(p_a)
    w2._self_contact_reference(p_b)
    assert not np.allclose(p_a, nodes)  # turns 1.5 mm apart, thickness 4 mm: pushed
    np.testing.assert_allclose(p_a, p_b, rtol=0, atol=1e-15)


@pytest.mark.parametrize("free", [False, True])
def test_compiled_substep_equals_the_phase_by_phase_substep(free: bool) -> None:
    """``wire_kernels.substep`` (one kernel) and ``Wire._substep_phases`` (the phase methods one by one)
    step a wire over a bar, onto a box and the ground, winding: the state bit for bit, the end pulls to rounding."""
    from flyanchor.sim.wire import Box

    obstacles = [Capsule([0.5, -1.0, 0.21], [0.5, 1.0, 0.215], 0.02), Box([1.2, 0.0, 0.1], np.eye(3), [0.2, 0.5, 0.1]), Plane()]
    wires = [Wire(61, WireParams(), [0.0, 0.0, 1.0], [1.6, 0.0, 0.9], paid_out_m=2.4, obstacles=obstacles) for _ in range(2)]
    wires[1].compiled_substep = False
    pinned = 0
    for k in range(150):
        for w in wires:
            if free:
                w.step(0.002, [0.0, 0.0, 1.0], None, paid_out_m=2.4 - 0.001 * k, f_world_anchor_ext=[0.0, 0.05, 0.95])
            else:
                w.step(0.002, [0.0, 0.0, 1.0], [1.6 - 0.004 * k, 0.001 * k, 0.9 - 0.004 * k], paid_out_m=2.4 - 0.001 * k)
        _assert_same_state(wires[0], wires[1], 0.0)
        # the end pulls divide by |segment|: the kernel computes it as the x86 OpenBLAS ddot sums (fma
        # chain), the phases call np.linalg.norm, whose BLAS kernel depends on the CPU (one ulp apart
        # on an AMD EPYC); the state above stays bit for bit
        np.testing.assert_allclose(wires[0].force_on_exit_world, wires[1].force_on_exit_world, rtol=1e-14, atol=1e-15)
        pinned += int(wires[0]._cmask.sum())
    assert pinned > 0  # the bar contacts were exercised


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 255, 256, 300, 1000, 4099])
def test_capstan_angle_sums_libm_acos_in_numpys_order(n: int) -> None:
    """The capstan's wrap angle (no GIL, no numpy call) is the reference's: libm's ``acos`` of each
    turn's cosine, summed as numpy sums an array; the plain sum equals ``np.sum`` bit for bit."""
    from flyanchor.sim.wire_kernels import _pairwise_sum, _wrap_angle

    rng = np.random.default_rng(n)
    cosines = np.cos(rng.uniform(0.0, 0.5, n))
    expected = float(np.fromiter(map(math.acos, cosines.tolist()), np.float64, n).sum())
    assert _wrap_angle(cosines) == expected
    a = rng.standard_normal(n) * 10.0 ** rng.integers(-6, 6, n)
    assert _pairwise_sum(a) == float(a.sum())
