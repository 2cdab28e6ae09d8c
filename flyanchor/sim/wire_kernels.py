"""Compiled inner loops of the wire (numba): the whole XPBD substep of :class:`flyanchor.sim.wire.Wire`
(:func:`substep`) and its phases — prediction, bar-contact capture / projection, the chain solve,
the bar contact forces with Coulomb / capstan friction, the capsule, box and plane collisions,
self-contact and the hook — and the obstacle broadphase.

The numpy versions of the same steps (``Wire._*_reference``) are the readable references;
``tests/test_sim_wire.py`` and ``tests/test_sim_wire_kernels.py`` check that both give the same
results (bit for bit where numpy sums with AVX2 / AVX-512, see the section on capsule contacts).
The kernels are compiled on first use and cached next to this file (``cache=True``; a cold compile
of all of them takes ≈ 20 s of CPU).

Shapes: N nodes, N-1 segments. Units SI; positions [m; world]."""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic
from numpy.typing import NDArray

from flyanchor.numeric_kernels import pairwise_sum as _pairwise_sum


@njit(cache=True, nogil=True)
def _thomas(lower: NDArray[np.float64], diag: NDArray[np.float64], upper: NDArray[np.float64],
            rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve the tridiagonal system (sub-diagonal ``lower`` (M-1,), ``diag`` (M,), super-diagonal
    ``upper`` (M-1,)) · x = ``rhs`` (M,). The wire's matrix is diagonally dominant (its compliance
    term is > 0 on every row), so no pivoting is needed."""
    m = diag.shape[0]
    c = np.empty(m)
    d = np.empty(m)
    c[0] = upper[0] / diag[0] if m > 1 else 0.0
    d[0] = rhs[0] / diag[0]
    for i in range(1, m):
        den = diag[i] - lower[i - 1] * c[i - 1]
        c[i] = upper[i] / den if i < m - 1 else 0.0
        d[i] = (rhs[i] - lower[i - 1] * d[i - 1]) / den
    x = np.empty(m)
    x[m - 1] = d[m - 1]
    for i in range(m - 2, -1, -1):
        x[i] = d[i] - c[i] * x[i + 1]
    return x


@njit(cache=True, nogil=True)
def solve_chain(p: NDArray[np.float64], w: NDArray[np.float64], nu: NDArray[np.float64], mu: NDArray[np.float64],
                mu_prev: NDArray[np.float64], rest: NDArray[np.float64], axial_stiffness_n: float, h: float) -> float:
    """One exact Newton step of the wire's unilateral distance constraints, in place.

    p (N, 3) node predictions [m] (updated), w (N,) inverse masses [1/kg] (0: fixed or pinned),
    nu (N, 3) contact normals (0 for free nodes: a node on a bar moves in its tangent plane),
    mu (N-1,) multipliers of this substep (updated), mu_prev (N-1,) those of the previous substep,
    rest (N-1,) rest lengths [m], EA [N], h substep [s]. Returns the largest constraint residual
    of the active segments before the step [m].
    """
    n_seg = rest.shape[0]
    n = np.empty((n_seg, 3))
    ln = np.empty(n_seg)
    C = np.empty(n_seg)
    active = np.empty(n_seg, dtype=np.bool_)
    any_active = False
    for k in range(n_seg):
        dx = p[k + 1, 0] - p[k, 0]
        dy = p[k + 1, 1] - p[k, 1]
        dz = p[k + 1, 2] - p[k, 2]
        L = math.sqrt(dx * dx + dy * dy + dz * dz)
        ln[k] = L
        inv = 1.0 / max(L, 1e-12)
        n[k, 0] = dx * inv
        n[k, 1] = dy * inv
        n[k, 2] = dz * inv
        C[k] = L - rest[k]
        active[k] = (C[k] > 0.0) or (mu[k] > 0.0) or (mu_prev[k] > 0.0)
        any_active = any_active or active[k]
    if not any_active:
        return 0.0
    at = np.empty(n_seg)
    diag0 = np.empty(n_seg)
    rhs0 = np.empty(n_seg)
    for k in range(n_seg):
        at[k] = rest[k] / (axial_stiffness_n * h * h)
        a_here = n[k, 0] * nu[k, 0] + n[k, 1] * nu[k, 1] + n[k, 2] * nu[k, 2]
        a_next = n[k, 0] * nu[k + 1, 0] + n[k, 1] * nu[k + 1, 1] + n[k, 2] * nu[k + 1, 2]
        diag0[k] = w[k] * (1.0 - a_here * a_here) + w[k + 1] * (1.0 - a_next * a_next) + at[k]
        rhs0[k] = C[k] - at[k] * mu[k]
    off0 = np.empty(max(n_seg - 1, 0))
    for k in range(n_seg - 1):
        # segments k and k+1 share node k+1
        nn = n[k, 0] * n[k + 1, 0] + n[k, 1] * n[k + 1, 1] + n[k, 2] * n[k + 1, 2]
        a_next = n[k, 0] * nu[k + 1, 0] + n[k, 1] * nu[k + 1, 1] + n[k, 2] * nu[k + 1, 2]
        a_here = n[k + 1, 0] * nu[k + 1, 0] + n[k + 1, 1] * nu[k + 1, 1] + n[k + 1, 2] * nu[k + 1, 2]
        off0[k] = -w[k + 1] * (nn - a_next * a_here)
    dmu = np.zeros(n_seg)
    off = np.empty(max(n_seg - 1, 0))
    diag = np.empty(n_seg)
    rhs = np.empty(n_seg)
    for _ in range(6):
        for k in range(n_seg):
            diag[k] = diag0[k] if active[k] else 1.0
            rhs[k] = rhs0[k] if active[k] else 0.0
        for k in range(n_seg - 1):
            off[k] = off0[k] if (active[k] and active[k + 1]) else 0.0
        if n_seg == 1:
            dmu[0] = rhs[0] / diag[0]
        else:
            dmu = _thomas(off, diag, off, rhs)
        changed = False
        for k in range(n_seg):
            if active[k]:
                # a slack, previously taut segment whose multiplier would push goes slack
                if mu[k] + dmu[k] < 0.0 and C[k] <= 0.0:
                    active[k] = False
                    changed = True
            else:
                # linearised constraint change of an inactive row: ΔC = -(A Δμ)
                dC = 0.0
                if k < n_seg - 1:
                    dC -= off0[k] * dmu[k + 1]
                if k > 0:
                    dC -= off0[k - 1] * dmu[k - 1]
                if C[k] + dC > 0.0:
                    active[k] = True
                    changed = True
        if not changed:
            break
    res = 0.0
    for k in range(n_seg):
        if active[k]:
            res = max(res, abs(rhs0[k]))
        else:
            dmu[k] = 0.0
        mu[k] += dmu[k]
    # node corrections, projected on the contact tangent planes, with the geometric-stiffness
    # damping of their transverse part (see Wire._solve_chain_reference)
    n_node = n_seg + 1
    for i in range(n_node):
        Dx = 0.0
        Dy = 0.0
        Dz = 0.0
        g = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        if i < n_seg:
            Dx += n[i, 0] * dmu[i]
            Dy += n[i, 1] * dmu[i]
            Dz += n[i, 2] * dmu[i]
            g += max(mu[i], 0.0) / max(ln[i], 1e-12)
            tx += n[i, 0]
            ty += n[i, 1]
            tz += n[i, 2]
        if i > 0:
            Dx -= n[i - 1, 0] * dmu[i - 1]
            Dy -= n[i - 1, 1] * dmu[i - 1]
            Dz -= n[i - 1, 2] * dmu[i - 1]
            g += max(mu[i - 1], 0.0) / max(ln[i - 1], 1e-12)
            tx += n[i - 1, 0]
            ty += n[i - 1, 1]
            tz += n[i - 1, 2]
        dn = Dx * nu[i, 0] + Dy * nu[i, 1] + Dz * nu[i, 2]
        Dx = (Dx - dn * nu[i, 0]) * w[i]
        Dy = (Dy - dn * nu[i, 1]) * w[i]
        Dz = (Dz - dn * nu[i, 2]) * w[i]
        tl = math.sqrt(tx * tx + ty * ty + tz * tz)
        tl = max(tl, 1e-12)
        tx /= tl
        ty /= tl
        tz /= tl
        par = Dx * tx + Dy * ty + Dz * tz
        s = 1.0 / (1.0 + w[i] * g)
        p[i, 0] += par * tx + (Dx - par * tx) * s
        p[i, 1] += par * ty + (Dy - par * ty) * s
        p[i, 2] += par * tz + (Dz - par * tz) * s
    return res


@njit(cache=True, nogil=True)
def contact_forces(p: NDArray[np.float64], mu: NDArray[np.float64], h: float, idx: NDArray[np.int64],
                   mass: NDArray[np.float64], nu: NDArray[np.float64], rest: NDArray[np.float64], wk: NDArray[np.float64],
                   axial_stiffness_n: float, gravity_mps2: float, anchor_extra_mass_kg: float,
                   f_ext: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Bar reaction on contact nodes ``idx`` (K,): normal N (K,) [N], tangential force F_t (K, 3) [N] and
    tangential stiffness k (K,) [N/m] — see :meth:`flyanchor.sim.wire.Wire._contact_forces_reference`.

    ``anchor_extra_mass_kg`` and ``f_ext`` (3,) [N] act on the last node (a free anchor; 0 otherwise)."""
    N = p.shape[0]
    K = idx.shape[0]
    cum = np.empty(N)
    cum[0] = 0.0
    for i in range(N - 1):
        cum[i + 1] = cum[i] + rest[i]
    Nn = np.empty(K)
    Ft = np.empty((K, 3))
    k = np.zeros(K)
    seg_n = np.empty(3)
    for q in range(K):
        i = idx[q]
        F = np.zeros(3)
        for side in range(2):
            s = i if side == 0 else i - 1
            if s < 0 or s > N - 2:
                continue
            dx = p[s + 1, 0] - p[s, 0]
            dy = p[s + 1, 1] - p[s, 1]
            dz = p[s + 1, 2] - p[s, 2]
            L = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
            T = max(mu[s], 0.0) / (h * h)
            sign = 1.0 if side == 0 else -1.0
            F[0] += sign * T * dx / L
            F[1] += sign * T * dy / L
            F[2] += sign * T * dz / L
        m_i = mass[i]
        if i == N - 1:
            m_i += anchor_extra_mass_kg
            F[0] += f_ext[0]
            F[1] += f_ext[1]
            F[2] += f_ext[2]
        F[2] -= m_i * gravity_mps2
        fn = F[0] * nu[i, 0] + F[1] * nu[i, 1] + F[2] * nu[i, 2]
        for c in range(3):
            Ft[q, c] = F[c] - fn * nu[i, c]
        Nn[q] = -fn
        ft = max(math.sqrt(Ft[q, 0] ** 2 + Ft[q, 1] ** 2 + Ft[q, 2] ** 2), 1e-15)
        # the wire on either side, up to the next node that does not move (pin, exit, kinematic anchor)
        prev = 0
        for j in range(i - 1, -1, -1):
            if wk[j] == 0.0:
                prev = j
                break
        nxt = N - 1
        for j in range(i + 1, N):
            if wk[j] == 0.0:
                nxt = j
                break
        for side in range(2):
            s = i if side == 0 else i - 1
            if s < 0 or s > N - 2:
                continue
            Lside = max(cum[nxt] - cum[i], 1e-6) if side == 0 else max(cum[i] - cum[prev], 1e-6)
            dx = p[s + 1, 0] - p[s, 0]
            dy = p[s + 1, 1] - p[s, 1]
            dz = p[s + 1, 2] - p[s, 2]
            L = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
            seg_n[0] = dx / L
            seg_n[1] = dy / L
            seg_n[2] = dz / L
            c = (seg_n[0] * Ft[q, 0] + seg_n[1] * Ft[q, 1] + seg_n[2] * Ft[q, 2]) / ft
            c2 = c * c
            T = max(mu[s], 0.0) / (h * h)
            k[q] += axial_stiffness_n / Lside * c2 + T / L * (1.0 - c2)
    return Nn, Ft, k


@njit(cache=True, nogil=True)
def _displacement_friction(p: NDArray[np.float64], x_start: NDArray[np.float64], i: int, nx: float, ny: float,
                           nz: float, depth: float, friction_static: float, friction_dynamic: float) -> None:
    """Coulomb friction on node ``i``'s tangential displacement since ``x_start`` (contact normal
    n, penetration ``depth`` [m]), in place — :meth:`flyanchor.sim.wire.Wire._apply_friction` for one node."""
    dx = p[i, 0] - x_start[i, 0]
    dy = p[i, 1] - x_start[i, 1]
    dz = p[i, 2] - x_start[i, 2]
    dn = dx * nx + dy * ny + dz * nz
    tx = dx - dn * nx
    ty = dy - dn * ny
    tz = dz - dn * nz
    tl = math.sqrt(tx * tx + ty * ty + tz * tz)
    if tl < friction_static * depth:
        scale = 1.0  # static: the tangential displacement is cancelled
    else:
        scale = min(friction_dynamic * depth / max(tl, 1e-15), 1.0)
    p[i, 0] -= scale * tx
    p[i, 1] -= scale * ty
    p[i, 2] -= scale * tz


@njit(cache=True, nogil=True)
def collide_box(p: NDArray[np.float64], x_start: NDArray[np.float64], center: NDArray[np.float64],
                R_world_box: NDArray[np.float64], half_size: NDArray[np.float64], radius: NDArray[np.float64],
                dyn: NDArray[np.bool_], friction: bool, friction_static: float, friction_dynamic: float) -> None:
    """Project the dynamic nodes (``dyn`` (N,)) of ``p`` (N, 3) [m] out of an oriented box inflated by
    each node's ``radius`` (N,) [m], in place, then (``friction``) apply the displacement friction
    relative to ``x_start`` (N, 3) — :meth:`flyanchor.sim.wire.Wire._collide_box_reference`.

    Box: ``center`` (3,) [m; world], ``R_world_box`` (3, 3) (columns = box axes), ``half_size`` (3,) [m]."""
    N = p.shape[0]
    loc = np.empty(3)
    nl = np.empty(3)
    for i in range(N):
        if not dyn[i]:
            continue
        r = radius[i]
        dx = p[i, 0] - center[0]
        dy = p[i, 1] - center[1]
        dz = p[i, 2] - center[2]
        far = False
        for j in range(3):
            loc[j] = dx * R_world_box[0, j] + dy * R_world_box[1, j] + dz * R_world_box[2, j]
            if abs(loc[j]) > half_size[j] + r:
                far = True
        if far:
            continue
        d2 = 0.0
        for j in range(3):
            q = min(max(loc[j], -half_size[j]), half_size[j])
            nl[j] = loc[j] - q
            d2 += nl[j] * nl[j]
        dist = math.sqrt(d2)
        if dist < 1e-12:
            # inside the box: out through the nearest face
            ax = 0
            gmin = half_size[0] - abs(loc[0])
            for j in range(1, 3):
                g = half_size[j] - abs(loc[j])
                if g < gmin:
                    gmin = g
                    ax = j
            sgn = 1.0 if loc[ax] >= 0.0 else -1.0
            nl[0] = 0.0
            nl[1] = 0.0
            nl[2] = 0.0
            nl[ax] = sgn
            pen = gmin + r
        else:
            for j in range(3):
                nl[j] /= dist
            pen = r - dist
        if not pen > 0.0:
            continue
        nx = R_world_box[0, 0] * nl[0] + R_world_box[0, 1] * nl[1] + R_world_box[0, 2] * nl[2]
        ny = R_world_box[1, 0] * nl[0] + R_world_box[1, 1] * nl[1] + R_world_box[1, 2] * nl[2]
        nz = R_world_box[2, 0] * nl[0] + R_world_box[2, 1] * nl[1] + R_world_box[2, 2] * nl[2]
        p[i, 0] += pen * nx
        p[i, 1] += pen * ny
        p[i, 2] += pen * nz
        if friction:
            _displacement_friction(p, x_start, i, nx, ny, nz, pen, friction_static, friction_dynamic)


@njit(cache=True, nogil=True)
def collide_plane(p: NDArray[np.float64], x_start: NDArray[np.float64], normal: NDArray[np.float64], offset: float,
                  radius: NDArray[np.float64], dyn: NDArray[np.bool_], friction: bool, friction_static: float,
                  friction_dynamic: float) -> None:
    """Project the dynamic nodes of ``p`` (N, 3) [m] onto the free side n·x ≥ offset + radius of a plane
    (unit ``normal`` (3,)), in place, then (``friction``) the displacement friction relative to
    ``x_start`` — :meth:`flyanchor.sim.wire.Wire._collide_plane_reference`."""
    nx = normal[0]
    ny = normal[1]
    nz = normal[2]
    for i in range(p.shape[0]):
        if not dyn[i]:
            continue
        pen = radius[i] - (p[i, 0] * nx + p[i, 1] * ny + p[i, 2] * nz - offset)
        if not pen > 0.0:
            continue
        p[i, 0] += pen * nx
        p[i, 1] += pen * ny
        p[i, 2] += pen * nz
        if friction:
            _displacement_friction(p, x_start, i, nx, ny, nz, pen, friction_static, friction_dynamic)


@njit(cache=True, nogil=True)
def broadphase_keep(x: NDArray[np.float64], v: NDArray[np.float64], pe1: NDArray[np.float64], pa1: NDArray[np.float64],
                    radius: NDArray[np.float64], rest: NDArray[np.float64], dt: float, centers: NDArray[np.float64],
                    radii: NDArray[np.float64], is_plane: NDArray[np.bool_], chunk: int,
                    extra_reach: float) -> NDArray[np.bool_]:
    """Which obstacles (K bounding spheres: ``centers`` (K, 3) [m], ``radii`` (K,) [m]; planes always)
    the wire (nodes ``x`` (N, 3), velocities ``v`` (N, 3), new exit ``pe1`` and anchor ``pa1`` (3,))
    can reach within ``dt`` [s] — :meth:`flyanchor.sim.wire.Wire._broadphase`.

    Kept: the sphere meets the wire's bounding box grown by grow = max|v|·dt + 0.1 + max radius +
    max rest length (the same test as ``Wire._broadphase_reference``) *and* it lies within
    grow + ``extra_reach`` + max radius of the box of one run of ``chunk`` consecutive nodes (the
    first run with ``pe1``, the last with ``pa1``). Returns a (K,) mask."""
    N = x.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = min(pe1[a], pa1[a])
        hi[a] = max(pe1[a], pa1[a])
    vmax = 0.0
    for i in range(N):
        for a in range(3):
            lo[a] = min(lo[a], x[i, a])
            hi[a] = max(hi[a], x[i, a])
            vmax = max(vmax, abs(v[i, a]))
    r_max = radius[0]
    for i in range(1, N):
        r_max = max(r_max, radius[i])
    rest_max = rest[0]
    for i in range(1, rest.shape[0]):
        rest_max = max(rest_max, rest[i])
    grow = vmax * dt + 0.1 + r_max + rest_max
    for a in range(3):
        lo[a] = lo[a] - grow
        hi[a] = hi[a] + grow
    nc = (N + chunk - 1) // chunk
    clo = np.empty((nc, 3))
    chi = np.empty((nc, 3))
    for j in range(nc):
        i0 = j * chunk
        for a in range(3):
            clo[j, a] = x[i0, a]
            chi[j, a] = x[i0, a]
        for i in range(i0 + 1, min(N, i0 + chunk)):
            for a in range(3):
                clo[j, a] = min(clo[j, a], x[i, a])
                chi[j, a] = max(chi[j, a], x[i, a])
    for a in range(3):
        clo[0, a] = min(clo[0, a], pe1[a])
        chi[0, a] = max(chi[0, a], pe1[a])
        clo[nc - 1, a] = min(clo[nc - 1, a], pa1[a])
        chi[nc - 1, a] = max(chi[nc - 1, a], pa1[a])
    reach = grow + extra_reach + r_max
    K = radii.shape[0]
    keep = np.zeros(K, dtype=np.bool_)
    for k in range(K):
        if is_plane[k]:
            keep[k] = True
            continue
        r = radii[k]
        inside = True
        for a in range(3):
            if not (centers[k, a] + r >= lo[a] and centers[k, a] - r <= hi[a]):
                inside = False
        if not inside:
            continue
        lim = r + reach
        for j in range(nc):
            d2 = 0.0
            for a in range(3):
                g = max(clo[j, a] - centers[k, a], 0.0) + max(centers[k, a] - chi[j, a], 0.0)
                d2 += g * g
            if d2 < lim * lim:
                keep[k] = True
                break
    return keep



# --------------------------------------------------------------------------------------------------
# Capsule (bar) contacts, self-contact and the substep's prediction
#
# These kernels reproduce their numpy references bit for bit on x86-64 with AVX2 / AVX-512 (the
# tie tests follow one rope trajectory, and a rope on a bar is chaotic: a 1e-13 m change of the
# start moves the end state by centimetres). So each sum of three terms is taken in the order numpy
# takes it: ``np.einsum("ij,ij->i", a, b)`` as (a0 b0 + a2 b2) + a1 b1 (its SIMD horizontal sum:
# :func:`_dot3`), ``np.linalg.norm(v, axis=1)`` and ``.sum(axis=1)`` left to right, and the capstan
# angle as libm's ``acos`` summed in numpy's pairwise order (:func:`_wrap_angle`).
# --------------------------------------------------------------------------------------------------
@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a · b + c rounded once (LLVM ``llvm.fma.f64``: the FMA instruction, or libm's exact ``fma``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def _norm3_blas(a0: float, a1: float, a2: float) -> float:
    """|a| of a 3-vector as ``np.linalg.norm`` of a 1-D array computes it: √(a·a) with the BLAS
    ``ddot`` of three terms, fma(a2, a2, fma(a1, a1, a0²))."""
    return math.sqrt(_fma(a2, a2, _fma(a1, a1, a0 * a0)))


@njit(cache=True, inline="always")
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    """a · b of two 3-vectors summed as ``np.einsum("ij,ij->i", ...)`` sums three products: (a0 b0 + a2 b2) + a1 b1."""
    return (a0 * b0 + a2 * b2) + a1 * b1


@njit(cache=True, nogil=True)
def segment_closest_params(p0: NDArray[np.float64], p1: NDArray[np.float64], q0: NDArray[np.float64],
                           q1: NDArray[np.float64]) -> tuple[float, float]:
    """Parameters (s, t) in [0, 1] of the closest points of segments p0→p1 and q0→q1 (each (3,) [m]):
    one pair of :func:`flyanchor.sim.wire.closest_points_segments` (same clamped closed form)."""
    d10, d11, d12 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d20, d21, d22 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    r0, r1, r2 = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = _dot3(d10, d11, d12, d10, d11, d12)
    e = _dot3(d20, d21, d22, d20, d21, d22)
    f = _dot3(d20, d21, d22, r0, r1, r2)
    c = _dot3(d10, d11, d12, r0, r1, r2)
    b = _dot3(d10, d11, d12, d20, d21, d22)
    den = a * e - b * b
    tiny = 1e-14
    a_s = max(a, tiny)
    e_s = max(e, tiny)
    if den > 1e-12 * max(a * e, tiny):
        s = min(max((b * f - c * e) / max(den, tiny), 0.0), 1.0)
    else:
        s = 0.0
    t = (b * s + f) / e_s
    if t < 0.0:
        s = min(max(-c / a_s, 0.0), 1.0)
    elif t > 1.0:
        s = min(max((b - c) / a_s, 0.0), 1.0)
    t = min(max(t, 0.0), 1.0)
    return s, t


@njit(cache=True, nogil=True)
def predict_positions(x: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64], h: float, gravity_mps2: float,
                      damping_factor: float, pe: NDArray[np.float64], pa: NDArray[np.float64], kinematic_anchor: bool,
                      f_ext: NDArray[np.float64]) -> NDArray[np.float64]:
    """Start of an XPBD substep ``h`` [s]: gravity on the dynamic nodes (w > 0), the free anchor's
    external force ``f_ext`` (3,) [N] (when not ``kinematic_anchor``), velocity damping by
    ``damping_factor`` (= exp(-damping · h), 1 for none) on ``v`` (N, 3) [m/s] in place; returns the
    predictions p = x + h v (N, 3) [m] with the exit ``pe`` and (kinematic) anchor ``pa`` (3,) imposed."""
    N = x.shape[0]
    hg = h * gravity_mps2
    for i in range(N):
        if w[i] > 0:
            v[i, 2] -= hg
    if not kinematic_anchor:
        hw = h * w[N - 1]
        for j in range(3):
            v[N - 1, j] += hw * f_ext[j]
    if damping_factor != 1.0:
        for i in range(N):
            for j in range(3):
                v[i, j] *= damping_factor
    p = np.empty_like(x)
    for i in range(N):
        for j in range(3):
            p[i, j] = x[i, j] + h * v[i, j]
    for j in range(3):
        p[0, j] = pe[j]
        if kinematic_anchor:
            p[N - 1, j] = pa[j]
    return p


@njit(cache=True, nogil=True)
def project_capsule_contacts(p: NDArray[np.float64], idx: NDArray[np.int64], ccap: NDArray[np.int64],
                             cap_a: NDArray[np.float64], cap_ab: NDArray[np.float64], cap_ab2: NDArray[np.float64],
                             cap_R: NDArray[np.float64], radius: NDArray[np.float64], nu: NDArray[np.float64],
                             x_side: NDArray[np.float64], use_x_side: bool) -> None:
    """Put contact nodes ``idx`` (K,) on their capsule's contact surface and refresh their normals
    ``nu`` (N, 3), in place — :meth:`flyanchor.sim.wire.Wire._project_capsule_contacts_reference`.

    Capsule c of node i = ``ccap[i]``: axis start ``cap_a[c]`` (3,) [m], axis ``cap_ab[c]`` (3,) [m],
    ``cap_ab2[c]`` = |ab|² [m²], ``cap_R[c]`` surface radius of the node centres less the wire radius [m].
    With ``use_x_side``, a node predicted deep inside the bar leaves on the side of ``x_side`` (N, 3)."""
    for q in range(idx.shape[0]):
        i = idx[q]
        k = ccap[i]
        ab2 = cap_ab2[k]
        R = cap_R[k]
        t = 0.0
        for j in range(3):
            t += (p[i, j] - cap_a[k, j]) * cap_ab[k, j]
        t = min(max(t / ab2, 0.0), 1.0)
        c0 = cap_a[k, 0] + t * cap_ab[k, 0]
        c1 = cap_a[k, 1] + t * cap_ab[k, 1]
        c2 = cap_a[k, 2] + t * cap_ab[k, 2]
        d0 = p[i, 0] - c0
        d1 = p[i, 1] - c1
        d2 = p[i, 2] - c2
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if use_x_side:
            tx = 0.0
            for j in range(3):
                tx += (x_side[i, j] - cap_a[k, j]) * cap_ab[k, j]
            tx = min(max(tx / ab2, 0.0), 1.0)
            e0 = x_side[i, 0] - (cap_a[k, 0] + tx * cap_ab[k, 0])
            e1 = x_side[i, 1] - (cap_a[k, 1] + tx * cap_ab[k, 1])
            e2 = x_side[i, 2] - (cap_a[k, 2] + tx * cap_ab[k, 2])
            if dist < 0.5 * R or _dot3(d0, d1, d2, e0, e1, e2) < 0.0:
                d0, d1, d2 = e0, e1, e2
                dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        dist = max(dist, 1e-12)
        n0 = d0 / dist
        n1 = d1 / dist
        n2 = d2 / dist
        nu[i, 0] = n0
        nu[i, 1] = n1
        nu[i, 2] = n2
        rr = R + radius[i]
        p[i, 0] = c0 + rr * n0
        p[i, 1] = c1 + rr * n1
        p[i, 2] = c2 + rr * n2


@njit(cache=True, nogil=True)
def begin_capsule_contacts(p: NDArray[np.float64], x: NDArray[np.float64], w: NDArray[np.float64], rest: NDArray[np.float64],
                           radius: NDArray[np.float64], stick_prev: NDArray[np.bool_], lifted: NDArray[np.bool_],
                           free_anchor: bool, exit_free_length_m: float, hook_exclusion_m: float, gap_m: float,
                           cap_a: NDArray[np.float64], cap_b: NDArray[np.float64], cap_ab: NDArray[np.float64],
                           cap_ab2: NDArray[np.float64], cap_R: NDArray[np.float64], cap_reach0: NDArray[np.float64]
                           ) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64]]:
    """Contact nodes of this substep on the K capsules, pinned —
    :meth:`flyanchor.sim.wire.Wire._begin_capsule_contacts_reference`.

    p (N, 3) predictions [m] (resting contact nodes are put back to ``x`` (N, 3) and every contact
    node onto its surface, in place), w (N,) inverse masses, rest (N-1,) [m], radius (N,) [m],
    ``stick_prev`` / ``lifted`` (N,) flags of the last substep. Capsules: ``cap_a`` / ``cap_b`` (K, 3)
    axis ends [m], ``cap_ab`` (K, 3), ``cap_ab2`` (K,), ``cap_R`` (K,) as in
    :func:`project_capsule_contacts`, ``cap_reach0`` (K,) = R_c - r of the capture test [m].
    Returns (cmask (N,), nu (N, 3), ccap (N,) capsule index or -1, dyn (N,) nodes that may collide,
    wk (N,) inverse masses with the contact nodes pinned)."""
    N = p.shape[0]
    nu = np.zeros((N, 3))
    cmask = np.zeros(N, dtype=np.bool_)
    ccap = np.full(N, -1, dtype=np.int64)
    dyn = np.empty(N, dtype=np.bool_)
    cum = 0.0
    for i in range(N):
        dyn[i] = w[i] > 0
        if exit_free_length_m > 0.0:
            dyn[i] = dyn[i] and cum > exit_free_length_m
        if i < N - 1:
            cum += rest[i]
    dyn_pin = dyn.copy()
    if not free_anchor and hook_exclusion_m > 0.0:
        dyn_pin[N - 1] = False  # from_anchor = 0
        acc = 0.0
        for i in range(N - 2, -1, -1):
            acc += rest[i]
            dyn_pin[i] = dyn_pin[i] and acc > hook_exclusion_m
    K = cap_a.shape[0]
    for i in range(N):
        if not dyn_pin[i]:
            continue
        for k in range(K):
            ab2 = cap_ab2[k]
            reach = cap_reach0[k] + radius[i] + (0.0 if lifted[i] else gap_m)
            t = 0.0
            for j in range(3):
                t += (p[i, j] - cap_a[k, j]) * cap_ab[k, j]
            t = min(max(t / ab2, 0.0), 1.0)
            e0 = p[i, 0] - (cap_a[k, 0] + t * cap_ab[k, 0])
            e1 = p[i, 1] - (cap_a[k, 1] + t * cap_ab[k, 1])
            e2 = p[i, 2] - (cap_a[k, 2] + t * cap_ab[k, 2])
            hit = math.sqrt(_dot3(e0, e1, e2, e0, e1, e2)) < reach
            if not hit:
                # a fast node whose motion x → p passes through the bar is caught too (no tunnelling)
                tm = 0.0
                hl2 = 0.0
                for j in range(3):
                    mid = 0.5 * (x[i, j] + p[i, j])
                    tm += (mid - cap_a[k, j]) * cap_ab[k, j]
                    dd = p[i, j] - x[i, j]
                    hl2 += dd * dd
                half = 0.5 * math.sqrt(hl2)
                tm = min(max(tm / ab2, 0.0), 1.0)
                dm2 = 0.0
                for j in range(3):
                    dj = 0.5 * (x[i, j] + p[i, j]) - (cap_a[k, j] + tm * cap_ab[k, j])
                    dm2 += dj * dj
                if math.sqrt(dm2) < reach + half:
                    s_, t_ = segment_closest_params(x[i], p[i], cap_a[k], cap_b[k])
                    q2 = 0.0
                    for j in range(3):
                        qj = x[i, j] + s_ * (p[i, j] - x[i, j]) - (cap_a[k, j] + t_ * cap_ab[k, j])
                        q2 += qj * qj
                    hit = math.sqrt(q2) < reach
            if hit:
                cmask[i] = True
                ccap[i] = k
                break
    n_c = 0
    for i in range(N):
        if cmask[i]:
            n_c += 1
            if stick_prev[i]:
                for j in range(3):
                    p[i, j] = x[i, j]  # resting nodes keep their place (static friction)
    idx = np.empty(n_c, dtype=np.int64)
    q = 0
    for i in range(N):
        if cmask[i]:
            idx[q] = i
            q += 1
    project_capsule_contacts(p, idx, ccap, cap_a, cap_ab, cap_ab2, cap_R, radius, nu, x, True)
    wk = w.copy()
    for i in range(N):
        if cmask[i]:
            wk[i] = 0.0
    return cmask, nu, ccap, dyn, wk


@njit(cache=True, nogil=True)
def _interp_sorted(xv: float, xp: NDArray[np.float64], fp: NDArray[np.float64]) -> float:
    """``np.interp(xv, xp, fp)`` for increasing ``xp`` (same formula: slope · (x − xp[j]) + fp[j])."""
    n = xp.shape[0]
    if xv < xp[0]:
        return fp[0]
    if xv > xp[n - 1]:
        return fp[n - 1]
    j = 0
    while j < n - 1 and xp[j + 1] <= xv:
        j += 1
    if j == n - 1:
        return fp[n - 1]
    if xp[j] == xv:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (xv - xp[j]) + fp[j]


@njit(cache=True, nogil=True)
def _wrap_angle(cosines: NDArray[np.float64]) -> float:
    """Σ acos(cosines) [rad] for the cosines (M,) of the turns between consecutive segments: libm's
    ``acos`` of each, summed as numpy sums an array (:func:`_pairwise_sum`), as
    :meth:`flyanchor.sim.wire.Wire._slide_capstan_runs_reference` takes it."""
    n = cosines.shape[0]
    angles = np.empty(n)
    for i in range(n):
        angles[i] = math.acos(cosines[i])
    return _pairwise_sum(angles)


@njit(cache=True, nogil=True)
def slide_capstan_runs(p: NDArray[np.float64], h: float, mu: NDArray[np.float64], w: NDArray[np.float64],
                       rest: NDArray[np.float64], cmask: NDArray[np.bool_], ccap: NDArray[np.int64],
                       sliding: NDArray[np.bool_], slid: NDArray[np.bool_], cap_a: NDArray[np.float64],
                       cap_ab: NDArray[np.float64], cap_ab2: NDArray[np.float64], cap_R: NDArray[np.float64],
                       radius: NDArray[np.float64], nu: NDArray[np.float64], axial_stiffness_n: float,
                       friction_static: float, friction_dynamic: float, friction_tolerance_n: float) -> NDArray[np.bool_]:
    """Capstan law on every run of pinned nodes on one capsule, in place — see
    :meth:`flyanchor.sim.wire.Wire._slide_capstan_runs_reference` (same arguments as its state:
    multipliers ``mu`` (N-1,), inverse masses ``w`` (N,) without the pins, flags (N,)). Returns the
    (N,) mask of the nodes moved (and marks them in ``slid``)."""
    N = p.shape[0]
    moved = np.zeros(N, dtype=np.bool_)
    n_c = 0
    for i in range(N):
        if cmask[i]:
            n_c += 1
    if n_c < 2:
        return moved
    idx = np.empty(n_c, dtype=np.int64)
    q = 0
    for i in range(N):
        if cmask[i]:
            idx[q] = i
            q += 1
    hh = h * h
    cum = np.empty(N)
    cum[0] = 0.0
    for i in range(N - 1):
        cum[i + 1] = cum[i] + rest[i]
    q0 = 0
    while q0 < n_c:
        q1 = q0
        while q1 + 1 < n_c and idx[q1 + 1] == idx[q1] + 1 and ccap[idx[q1 + 1]] == ccap[idx[q1]]:
            q1 += 1
        a = idx[q0]
        b = idx[q1]
        q0 = q1 + 1
        if a < 1 or b > N - 2 or b - a < 1:
            continue
        ns = b - a + 2  # segments a-1 .. b
        sl = np.empty(ns)
        nn = np.empty((ns, 3))
        for m in range(ns):
            for j in range(3):
                nn[m, j] = p[a + m, j] - p[a - 1 + m, j]
            sl[m] = math.sqrt(_dot3(nn[m, 0], nn[m, 1], nn[m, 2], nn[m, 0], nn[m, 1], nn[m, 2]))
            inv = max(sl[m], 1e-12)
            for j in range(3):
                nn[m, j] /= inv
        cosines = np.empty(ns - 1)
        for m in range(ns - 1):
            cosines[m] = min(max(_dot3(nn[m, 0], nn[m, 1], nn[m, 2], nn[m + 1, 0], nn[m + 1, 1], nn[m + 1, 2]), -1.0), 1.0)
        theta = _wrap_angle(cosines)
        TA = max(mu[a - 1], 0.0) / hh
        TB = max(mu[b], 0.0) / hh
        is_sliding = False
        for i in range(a, b + 1):
            if sliding[i] or slid[i]:
                is_sliding = True
        bs = math.exp((friction_dynamic if is_sliding else friction_static) * theta)
        bd = math.exp(friction_dynamic * theta)
        tol = friction_tolerance_n
        if TB <= bs * TA + tol and TA <= bs * TB + tol:
            continue
        # legs reach to the truly fixed nodes (exit, kinematic anchor): the pins beyond slide too
        i_before = 0
        for i in range(a - 1, -1, -1):
            if w[i] == 0.0:
                i_before = i
                break
        c_after = cum[N - 1]
        for i in range(b + 1, N):
            if w[i] == 0.0:
                c_after = cum[i]
                break
        LA = cum[a] - cum[i_before]
        LB = c_after - cum[b]
        kA = axial_stiffness_n / max(LA, 1e-6)
        kB = axial_stiffness_n / max(LB, 1e-6)
        if TB > bs * TA:
            delta = (TB - bd * TA) / (kB + bd * kA)  # toward b (the anchor side)
        else:
            delta = -(TA - bd * TB) / (kA + bd * kB)  # toward a (the exit side)
        lim = 0.5 * sl.min()
        delta = max(-lim, min(lim, delta))
        s = np.empty(ns + 1)
        s[0] = 0.0
        for m in range(ns):
            s[m + 1] = s[m] + sl[m]
        path = p[a - 1:b + 2].copy()
        for m in range(b - a + 1):
            tgt = s[m + 1] + delta
            for j in range(3):
                p[a + m, j] = _interp_sorted(tgt, s, path[:, j])
        run = np.arange(a, b + 1)
        project_capsule_contacts(p, run, ccap, cap_a, cap_ab, cap_ab2, cap_R, radius, nu, p, False)
        for i in range(a, b + 1):
            slid[i] = True
            moved[i] = True
    return moved


@njit(cache=True, nogil=True)
def capsule_friction(p: NDArray[np.float64], h: float, f_ext: NDArray[np.float64], anchor_extra_mass_kg: float,
                     mass: NDArray[np.float64], w: NDArray[np.float64], wk: NDArray[np.float64], nu: NDArray[np.float64],
                     rest: NDArray[np.float64], mu: NDArray[np.float64], cmask: NDArray[np.bool_], stick: NDArray[np.bool_],
                     lifted: NDArray[np.bool_], ccap: NDArray[np.int64], contact_N: NDArray[np.float64],
                     sliding: NDArray[np.bool_], slid: NDArray[np.bool_], cap_a: NDArray[np.float64],
                     cap_ab: NDArray[np.float64], cap_ab2: NDArray[np.float64], cap_R: NDArray[np.float64],
                     radius: NDArray[np.float64], axial_stiffness_n: float, gravity_mps2: float, friction_static: float,
                     friction_dynamic: float, friction_tolerance_n: float) -> bool:
    """Coulomb's law on the pinned contact nodes after a chain solve, in place; whether any moved —
    :meth:`flyanchor.sim.wire.Wire._capsule_friction_reference` (its state passed as arrays: N nodes,
    flags (N,), normals ``nu`` (N, 3), capsules as in :func:`project_capsule_contacts`).
    ``anchor_extra_mass_kg`` and ``f_ext`` (3,) [N] act on the last node (a free anchor; 0 otherwise)."""
    N = p.shape[0]
    n_c = 0
    for i in range(N):
        if cmask[i]:
            n_c += 1
    if n_c == 0:
        return False
    idx = np.empty(n_c, dtype=np.int64)
    q = 0
    for i in range(N):
        if cmask[i]:
            idx[q] = i
            q += 1
    Nn, Ft, k = contact_forces(p, mu, h, idx, mass, nu, rest, wk, axial_stiffness_n, gravity_mps2,
                               anchor_extra_mass_kg, f_ext)
    ft = np.empty(n_c)
    slip = np.zeros(n_c, dtype=np.bool_)
    any_lift = False
    any_slip = False
    for q in range(n_c):
        i = idx[q]
        contact_N[i] = max(Nn[q], 0.0)
        ft[q] = math.sqrt(Ft[q, 0] * Ft[q, 0] + Ft[q, 1] * Ft[q, 1] + Ft[q, 2] * Ft[q, 2])
        if Nn[q] <= 0.0:
            any_lift = True
            continue
        m_f = friction_dynamic if (sliding[i] or slid[i]) else friction_static
        if ft[q] > m_f * Nn[q] + friction_tolerance_n:
            slip[q] = True
            any_slip = True
    if not any_lift and not any_slip:
        return False
    if any_lift:
        for q in range(n_c):
            if Nn[q] <= 0.0:
                i = idx[q]
                cmask[i] = False
                stick[i] = False
                lifted[i] = True
                nu[i, 0] = 0.0
                nu[i, 1] = 0.0
                nu[i, 2] = 0.0
                ccap[i] = -1
                contact_N[i] = 0.0
                wk[i] = w[i]
    any_moved = False
    if not any_lift:
        moved = slide_capstan_runs(p, h, mu, w, rest, cmask, ccap, sliding, slid, cap_a, cap_ab, cap_ab2, cap_R,
                                   radius, nu, axial_stiffness_n, friction_static, friction_dynamic, friction_tolerance_n)
        for q in range(n_c):
            if moved[idx[q]]:
                any_moved = True
                slip[q] = False
    n_s = 0
    for q in range(n_c):
        if slip[q]:
            n_s += 1
    if n_s:
        js = np.empty(n_s, dtype=np.int64)
        r = 0
        n_rest = rest.shape[0]
        for q in range(n_c):
            if not slip[q]:
                continue
            i = idx[q]
            js[r] = i
            r += 1
            ds = 0.5 * (ft[q] - friction_dynamic * Nn[q]) / max(k[q], 1e-9)
            ds = min(ds, 0.25 * rest[min(i, n_rest - 1)])
            coef = ds / max(ft[q], 1e-15)
            for j in range(3):
                p[i, j] += coef * Ft[q, j]
        project_capsule_contacts(p, js, ccap, cap_a, cap_ab, cap_ab2, cap_R, radius, nu, p, False)
        for q in range(n_s):
            slid[js[q]] = True
    return any_lift or any_slip or any_moved


@njit(cache=True, nogil=True)
def _capsule_normal(d0: float, d1: float, d2: float, dist: float, ab: NDArray[np.float64]) -> tuple[float, float, float]:
    """Outward unit normal from a capsule's axis point to a point at offset d (3 components) and
    distance ``dist`` [m]; on the axis: perpendicular to it, upward when possible (``Wire._normals``)."""
    if dist < 1e-9:
        ab_ab = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
        f = ab[2] / ab_ab  # (up · axis) / (axis · axis)
        px = -f * ab[0]
        py = -f * ab[1]
        pz = 1.0 - f * ab[2]
        pl = math.sqrt(px * px + py * py + pz * pz)
        if pl < 1e-6:
            return 1.0, 0.0, 0.0
        return px / pl, py / pl, pz / pl
    inv = max(dist, 1e-12)
    return d0 / inv, d1 / inv, d2 / inv


@njit(cache=True, nogil=True)
def _apply_mean_pushes(p: NDArray[np.float64], acc: NDArray[np.float64], cnt: NDArray[np.float64]) -> None:
    """Move each node of ``p`` (N, 3) by the mean of its pushes: ``acc`` (N, 3) summed pushes [m],
    ``cnt`` (N,) how many; nodes without a push stay (in place)."""
    for i in range(p.shape[0]):
        if cnt[i] > 0:
            for j in range(3):
                p[i, j] += acc[i, j] / cnt[i]


@njit(cache=True, nogil=True)
def collide_capsule(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64], R: float,
                    radius: NDArray[np.float64], r_max: float, seg_max: float, self_contact_margin_m: float,
                    diameter_m: float, dyn: NDArray[np.bool_], cmask: NDArray[np.bool_], wk: NDArray[np.float64],
                    near_mask: NDArray[np.bool_]) -> None:
    """Capsule a→b (3,) [m] of radius R [m] against the unpinned nodes and the segment interiors of
    ``p`` (N, 3) [m], in place; marks ``near_mask`` (N,) for the nodes within the self-contact margin
    — :meth:`flyanchor.sim.wire.Wire._collide_capsule_reference` (``r_max`` / ``seg_max``: largest
    node radius and rest length [m], ``wk`` (N,) inverse masses with pins)."""
    N = p.shape[0]
    ab = b - a
    ab2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    reach = 0.5 * math.sqrt(ab2) + R + seg_max + r_max
    reach2 = reach * reach
    close = np.zeros(N, dtype=np.bool_)
    any_near = False
    m0, m1, m2 = 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])
    for i in range(N):
        e0, e1, e2 = p[i, 0] - m0, p[i, 1] - m1, p[i, 2] - m2
        if not _dot3(e0, e1, e2, e0, e1, e2) < reach2:
            continue
        any_near = True
        t = 0.0
        for j in range(3):
            t += (p[i, j] - a[j]) * ab[j]
        t = min(max(t / ab2, 0.0), 1.0)
        d0 = p[i, 0] - (a[0] + t * ab[0])
        d1 = p[i, 1] - (a[1] + t * ab[1])
        d2 = p[i, 2] - (a[2] + t * ab[2])
        dist = math.sqrt(_dot3(d0, d1, d2, d0, d1, d2))
        if dist < R + self_contact_margin_m:
            near_mask[i] = True
        close[i] = dist < R + seg_max + r_max
        pen = R + radius[i] - dist
        if pen > 0.0 and dyn[i] and not cmask[i]:
            n0, n1, n2 = _capsule_normal(d0, d1, d2, dist, ab)
            p[i, 0] += pen * n0  # frictionless: capsule friction is Coulomb's law on the pinned nodes
            p[i, 1] += pen * n1
            p[i, 2] += pen * n2
    if not any_near:
        return
    # segment interiors (a segment bridging over the bar with both nodes outside); a chord between two
    # nodes resting on the bar is the discretised wrap itself, not a bridge
    acc = np.zeros((N, 3))
    cnt = np.zeros(N)
    n_seg = 0
    si = np.empty(N - 1, dtype=np.int64)
    for k in range(N - 1):
        if close[k] and close[k + 1] and not (cmask[k] and cmask[k + 1]):
            si[n_seg] = k
            n_seg += 1
    if n_seg == 0:
        return
    ss = np.empty(n_seg)
    lam = np.empty(n_seg)
    nrm = np.empty((n_seg, 3))
    hit = np.zeros(n_seg, dtype=np.bool_)
    any_hit = False
    for q in range(n_seg):
        k = si[q]
        s, tt = segment_closest_params(p[k], p[k + 1], a, b)
        d = np.empty(3)
        for j in range(3):
            d[j] = (p[k, j] + s * (p[k + 1, j] - p[k, j])) - (a[j] + tt * ab[j])
        dist = math.sqrt(_dot3(d[0], d[1], d[2], d[0], d[1], d[2]))
        pen = R + 0.5 * diameter_m - dist
        if not (s > 0.02 and s < 0.98 and pen > 0.0):
            continue
        hit[q] = True
        any_hit = True
        ss[q] = s
        n0, n1, n2 = _capsule_normal(d[0], d[1], d[2], dist, ab)
        nrm[q, 0] = n0
        nrm[q, 1] = n1
        nrm[q, 2] = n2
        w0 = wk[k]
        w1 = wk[k + 1]
        # a segment touching next to its fixed end would lever its free node by pen / s: bound the
        # lever (each node moves at most ≈ 4 × the penetration)
        den = max((1 - s) ** 2 * w0 + s**2 * w1, 0.25 * max(w0, w1))
        lam[q] = pen / max(den, 1e-18) if den > 0 else 0.0
    if not any_hit:
        return
    for side in range(2):
        for q in range(n_seg):
            if not hit[q]:
                continue
            k = si[q]
            s = ss[q]
            node = k + side
            c = (1 - s) * wk[k] * lam[q] if side == 0 else s * wk[k + 1] * lam[q]
            for j in range(3):
                acc[node, j] += c * nrm[q, j]
            cnt[node] += 1.0
    _apply_mean_pushes(p, acc, cnt)


@njit(cache=True, nogil=True)
def _push_segment_pairs(p: NDArray[np.float64], wk: NDArray[np.float64], I: NDArray[np.int64], J: NDArray[np.int64],
                        thick: float) -> None:
    """Keep segments I[q] and J[q] (pairs (Q,)) at least ``thick`` [m] apart, all pairs from the same
    positions, each node moved by the mean of its pushes (``Wire._push_segments``), in place."""
    Q = I.shape[0]
    N = p.shape[0]
    hit = np.zeros(Q, dtype=np.bool_)
    S = np.empty(Q)
    T = np.empty(Q)
    lam = np.empty(Q)
    nrm = np.empty((Q, 3))
    any_hit = False
    for q in range(Q):
        i = I[q]
        j = J[q]
        s, t = segment_closest_params(p[i], p[i + 1], p[j], p[j + 1])
        d0 = (p[i, 0] + s * (p[i + 1, 0] - p[i, 0])) - (p[j, 0] + t * (p[j + 1, 0] - p[j, 0]))
        d1 = (p[i, 1] + s * (p[i + 1, 1] - p[i, 1])) - (p[j, 1] + t * (p[j + 1, 1] - p[j, 1]))
        d2 = (p[i, 2] + s * (p[i + 1, 2] - p[i, 2])) - (p[j, 2] + t * (p[j + 1, 2] - p[j, 2]))
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        pen = thick - dist
        if not pen > 0:
            continue
        hit[q] = True
        any_hit = True
        S[q] = s
        T[q] = t
        if dist < 1e-12:
            nrm[q, 0] = 0.0
            nrm[q, 1] = 0.0
            nrm[q, 2] = 1.0
        else:
            inv = max(dist, 1e-12)
            nrm[q, 0] = d0 / inv
            nrm[q, 1] = d1 / inv
            nrm[q, 2] = d2 / inv
        wi0, wi1, wj0, wj1 = wk[i], wk[i + 1], wk[j], wk[j + 1]
        den = (1 - s) ** 2 * wi0 + s**2 * wi1 + (1 - t) ** 2 * wj0 + t**2 * wj1
        den = max(den, 0.25 * max(max(wi0, wi1), max(wj0, wj1)))
        lam[q] = pen / max(den, 1e-18) if den > 0 else 0.0
    if not any_hit:
        return
    acc = np.zeros((N, 3))
    cnt = np.zeros(N)
    for role in range(4):
        for q in range(Q):
            if not hit[q]:
                continue
            if role == 0:
                node, c = I[q], (1 - S[q]) * wk[I[q]] * lam[q]
            elif role == 1:
                node, c = I[q] + 1, S[q] * wk[I[q] + 1] * lam[q]
            elif role == 2:
                node, c = J[q], -1.0 * ((1 - T[q]) * wk[J[q]]) * lam[q]
            else:
                node, c = J[q] + 1, -1.0 * (T[q] * wk[J[q] + 1]) * lam[q]
            for j in range(3):
                acc[node, j] += c * nrm[q, j]
            cnt[node] += 1.0
    _apply_mean_pushes(p, acc, cnt)


@njit(cache=True, nogil=True)
def self_contact(p: NDArray[np.float64], near_mask: NDArray[np.bool_], w: NDArray[np.float64], wk: NDArray[np.float64],
                 rest: NDArray[np.float64], cmask: NDArray[np.bool_], stick: NDArray[np.bool_], lifted: NDArray[np.bool_],
                 nu: NDArray[np.float64], ccap: NDArray[np.int64], thick: float, hook_radius_m: float, diameter_m: float,
                 hook_exclusion_m: float, brute_force_max: int) -> None:
    """Segment–segment self-contact near capsules and the anchor's hook against the wire, in place —
    :meth:`flyanchor.sim.wire.Wire._self_contact_reference`.

    p (N, 3) [m]; ``near_mask`` (N,) nodes near a capsule; w / wk (N,) inverse masses without / with
    the pins; rest (N-1,) [m]; the contact state (flags (N,), ``nu`` (N, 3), ``ccap`` (N,)) of the
    pinned nodes the kinematic hook pushes off a bar is cleared. Candidate segment pairs: midpoints
    closer than the longest segment + ``thick``, at least two segments apart; up to
    ``brute_force_max`` candidate segments the reference's brute-force search (pairs two or more
    apart in the candidate list, distance < radius), above it its k-d tree's (≤ radius)."""
    N = p.shape[0]
    M = N - 1
    n_ids = 0
    seg_ids = np.empty(max(M, 0), dtype=np.int64)
    for k in range(M):
        if near_mask[k] or near_mask[k + 1]:
            seg_ids[n_ids] = k
            n_ids += 1
    if M >= 3 and n_ids >= 3:
        mids = np.empty((n_ids, 3))
        rad = 0.0
        for q in range(n_ids):
            k = seg_ids[q]
            for j in range(3):
                mids[q, j] = 0.5 * (p[k + 1, j] + p[k, j])
            e0, e1, e2 = p[k + 1, 0] - p[k, 0], p[k + 1, 1] - p[k, 1], p[k + 1, 2] - p[k, 2]
            rad = max(rad, math.sqrt(_dot3(e0, e1, e2, e0, e1, e2)))
        rad = rad + thick
        rad2 = rad * rad
        brute = n_ids <= brute_force_max
        gap = 2 if brute else 1
        cap = 16
        I = np.empty(cap, dtype=np.int64)
        J = np.empty(cap, dtype=np.int64)
        n_p = 0
        for qa in range(n_ids):
            for qb in range(qa + gap, n_ids):
                if seg_ids[qb] - seg_ids[qa] < 2:
                    continue
                d2 = 0.0
                for j in range(3):
                    d = mids[qa, j] - mids[qb, j]
                    d2 += d * d
                if (d2 < rad2) if brute else (d2 <= rad2):
                    if n_p == cap:
                        cap *= 2
                        I2 = np.empty(cap, dtype=np.int64)
                        J2 = np.empty(cap, dtype=np.int64)
                        I2[:n_p] = I[:n_p]
                        J2[:n_p] = J[:n_p]
                        I, J = I2, J2
                    I[n_p] = seg_ids[qa]
                    J[n_p] = seg_ids[qb]
                    n_p += 1
        if n_p:
            _push_segment_pairs(p, wk, I[:n_p], J[:n_p], thick)
    # hook on the anchor against the rest of the wire
    if hook_radius_m > 0 and M >= 2:
        far = np.empty(M, dtype=np.int64)
        n_far = 0
        arc = 0.0  # wire from segment k's start to the anchor
        for k in range(M - 1, -1, -1):
            arc += rest[k]
            if arc - rest[k] > hook_exclusion_m:
                far[n_far] = k
                n_far += 1
        if n_far == 0:
            return
        far = far[:n_far][::-1].copy()  # increasing, as the reference
        reach = hook_radius_m + 0.5 * diameter_m
        tk = np.empty(n_far)
        pen = np.empty(n_far)
        nrm = np.empty((n_far, 3))
        hit = np.zeros(n_far, dtype=np.bool_)
        any_hit = False
        for q in range(n_far):
            k = far[q]
            e0, e1, e2 = p[k + 1, 0] - p[k, 0], p[k + 1, 1] - p[k, 1], p[k + 1, 2] - p[k, 2]
            ab2 = _dot3(e0, e1, e2, e0, e1, e2)
            pab = _dot3(p[M, 0] - p[k, 0], p[M, 1] - p[k, 1], p[M, 2] - p[k, 2], e0, e1, e2)
            t = min(max(pab / max(ab2, 1e-18), 0.0), 1.0)
            d0 = p[M, 0] - (p[k, 0] + t * (p[k + 1, 0] - p[k, 0]))
            d1 = p[M, 1] - (p[k, 1] + t * (p[k + 1, 1] - p[k, 1]))
            d2 = p[M, 2] - (p[k, 2] + t * (p[k + 1, 2] - p[k, 2]))
            dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            pq = reach - dist
            if pq > 0:
                hit[q] = True
                any_hit = True
                tk[q] = t
                pen[q] = pq
                inv = max(dist, 1e-12)
                nrm[q, 0] = d0 / inv
                nrm[q, 1] = d1 / inv
                nrm[q, 2] = d2 / inv
        if not any_hit:
            return
        if wk[M] > 0.0:
            # free anchor: the wire it meets is held by tension and the bar, so only the hook moves
            # (the deepest contact decides; the others follow)
            worst = -1
            for q in range(n_far):
                if hit[q] and (worst < 0 or pen[q] > pen[worst]):
                    worst = q
            for j in range(3):
                p[M, j] += pen[worst] * nrm[worst, j]
            return
        # kinematic anchor (a flying drone): it pushes the wire aside, also wire resting on a bar
        # (a pinned node it pushes is unpinned)
        lam = np.empty(n_far)
        for q in range(n_far):
            if not hit[q]:
                continue
            k = far[q]
            for node in (k, k + 1):
                if cmask[node]:
                    cmask[node] = False
                    stick[node] = False
                    lifted[node] = True
                    nu[node, 0] = 0.0
                    nu[node, 1] = 0.0
                    nu[node, 2] = 0.0
                    ccap[node] = -1
                    wk[node] = w[node]
            t = tk[q]
            w0 = w[k]
            w1 = w[k + 1]
            den = max((1 - t) ** 2 * w0 + t**2 * w1, 0.25 * max(w0, w1))
            lam[q] = pen[q] / max(den, 1e-18) if den > 0 else 0.0
        for side in range(2):
            for q in range(n_far):
                if not hit[q]:
                    continue
                k = far[q]
                t = tk[q]
                if side == 0:
                    c = -((1 - t) * w[k] * lam[q])
                else:
                    c = -(t * w[k + 1] * lam[q])
                for j in range(3):
                    p[k + side, j] += c * nrm[q, j]



#: ``obs_kind`` codes of :func:`substep`'s obstacle list
OBSTACLE_CAPSULE, OBSTACLE_BOX, OBSTACLE_PLANE = 0, 1, 2


@njit(cache=True, nogil=True)
def substep(x: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64], mass: NDArray[np.float64],
            rest: NDArray[np.float64], radius: NDArray[np.float64], mu: NDArray[np.float64], stick_prev: NDArray[np.bool_],
            lifted_prev: NDArray[np.bool_], sliding: NDArray[np.bool_], free_anchor: bool, h: float,
            pe: NDArray[np.float64], pa: NDArray[np.float64], f_ext: NDArray[np.float64], fparams: NDArray[np.float64],
            iparams: NDArray[np.int64], cap_a: NDArray[np.float64], cap_b: NDArray[np.float64], cap_ab: NDArray[np.float64],
            cap_ab2: NDArray[np.float64], cap_R: NDArray[np.float64], cap_radius: NDArray[np.float64],
            box_c: NDArray[np.float64], box_R: NDArray[np.float64], box_h: NDArray[np.float64],
            plane_n: NDArray[np.float64], plane_d: NDArray[np.float64], obs_kind: NDArray[np.int64],
            obs_idx: NDArray[np.int64], end_acc: NDArray[np.float64]):
    """One XPBD substep of :meth:`flyanchor.sim.wire.Wire._substep_phases` (same kernels in the same
    order): prediction, bar contacts, ``iterations`` × (chain solve, Coulomb passes, collisions),
    self-contact. ``v`` (N, 3) and ``mu`` (N-1,) are updated in place.

    N nodes: x (N, 3) [m], v [m/s], w / mass / radius (N,), rest (N-1,) [m], last substep's flags
    ``stick_prev`` / ``lifted_prev`` / ``sliding`` (N,); exit ``pe`` and kinematic anchor ``pa`` (3,)
    [m] (``pa`` unused with ``free_anchor``), ``f_ext`` (3,) [N] on a free anchor. ``fparams``: gravity,
    damping factor exp(-d h), EA, μ_s, μ_d, friction tolerance, self-contact thickness, hook radius,
    diameter, hook exclusion, self-contact margin, exit free length, capture gap, l_seg, anchor mass
    (free: added to the last node's contact mass); ``iparams``: iterations, friction passes,
    self-contact on (1/0), brute-force limit. Near capsules as in :func:`begin_capsule_contacts`
    (``cap_radius`` (K,) bar radius [m]); boxes ``box_c`` (B, 3), ``box_R`` (B, 3, 3), ``box_h``
    (B, 3); planes ``plane_n`` (P, 3), ``plane_d`` (P,); collision order ``obs_kind`` / ``obs_idx``
    (O,) (kind code, index into its arrays). ``end_acc`` (8,) sums over the substeps, in place: the
    tensions of the exit and anchor segments [N], then their pulls on the exit (3,) and on the
    anchor (3,) [N; world] (see :meth:`flyanchor.sim.wire.Wire._accumulate_end_forces`).

    Returns (p (N, 3) new positions, mu_prev, cmask, nu, ccap, wk, stick, lifted, slid, contact_N,
    dyn_contact, near_mask, sliding_new)."""
    g, damp, EA, mu_s, mu_d, ftol = fparams[0], fparams[1], fparams[2], fparams[3], fparams[4], fparams[5]
    thick, hook_r, diam, hook_ex, margin = fparams[6], fparams[7], fparams[8], fparams[9], fparams[10]
    exit_free, gap, l_seg, anchor_mass = fparams[11], fparams[12], fparams[13], fparams[14]
    iterations, friction_passes, self_on, brute_max = iparams[0], iparams[1], iparams[2], iparams[3]
    N = x.shape[0]
    p = predict_positions(x, v, w, h, g, damp, pe, pa, not free_anchor, f_ext)
    mu_prev = mu.copy()
    mu[:] = 0.0
    cmask, nu, ccap, dyn, wk = begin_capsule_contacts(p, x, w, rest, radius, stick_prev, lifted_prev, free_anchor,
                                                      exit_free, hook_ex, gap, cap_a, cap_b, cap_ab, cap_ab2, cap_R, cap_R)
    stick = cmask.copy()
    lifted = lifted_prev & ~cmask
    slid = np.zeros(N, dtype=np.bool_)
    contact_N = np.zeros(N)
    near_mask = np.zeros(N, dtype=np.bool_)
    f_cf = f_ext if free_anchor else np.zeros(3)
    m_cf = anchor_mass if free_anchor else 0.0
    r_max = radius.max()
    for it in range(iterations):
        res = solve_chain(p, wk, nu, mu, mu_prev, rest, EA, h)
        last = it == iterations - 1
        if last:
            # extra Newton steps only when the chain is far from converged (a wire snapping taut)
            extra = 0
            while res > 1e-4 * l_seg and extra < 8:
                res_new = solve_chain(p, wk, nu, mu, mu_prev, rest, EA, h)
                extra += 1
                if res_new > 0.5 * res:
                    break
                res = res_new
        for _ in range(friction_passes if last else 1):
            if not capsule_friction(p, h, f_cf, m_cf, mass, w, wk, nu, rest, mu, cmask, stick, lifted, ccap, contact_N,
                                    sliding, slid, cap_a, cap_ab, cap_ab2, cap_R, radius, EA, g, mu_s, mu_d, ftol):
                break
            solve_chain(p, wk, nu, mu, mu_prev, rest, EA, h)
        near_mask = np.zeros(N, dtype=np.bool_)
        seg_max = rest.max()
        for o in range(obs_kind.shape[0]):
            k = obs_idx[o]
            if obs_kind[o] == OBSTACLE_CAPSULE:
                collide_capsule(p, cap_a[k], cap_b[k], cap_radius[k], radius, r_max, seg_max, margin, diam, dyn, cmask,
                                wk, near_mask)
            elif obs_kind[o] == OBSTACLE_BOX:
                collide_box(p, x, box_c[k], box_R[k], box_h[k], radius, dyn, last, mu_s, mu_d)
            else:
                collide_plane(p, x, plane_n[k], plane_d[k], radius, dyn, last, mu_s, mu_d)
        if self_on and last:
            self_contact(p, near_mask, w, wk, rest, cmask, stick, lifted, nu, ccap, thick, hook_r, diam, hook_ex, brute_max)
    sliding_new = slid & cmask
    for i in range(N):
        for j in range(3):
            v[i, j] = (p[i, j] - x[i, j]) / h
    hh = h * h
    T0 = max(mu[0], 0.0) / hh
    Tn = max(mu[N - 2], 0.0) / hh
    end_acc[0] += T0
    end_acc[1] += Tn
    e0, e1, e2 = p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2]
    n0 = max(_norm3_blas(e0, e1, e2), 1e-12)
    end_acc[2] += T0 * e0 / n0
    end_acc[3] += T0 * e1 / n0
    end_acc[4] += T0 * e2 / n0
    e0, e1, e2 = p[N - 2, 0] - p[N - 1, 0], p[N - 2, 1] - p[N - 1, 1], p[N - 2, 2] - p[N - 1, 2]
    n1 = max(_norm3_blas(e0, e1, e2), 1e-12)
    end_acc[5] += Tn * e0 / n1
    end_acc[6] += Tn * e1 / n1
    end_acc[7] += Tn * e2 / n1
    return p, mu_prev, cmask, nu, ccap, wk, stick, lifted, slid, contact_N, dyn, near_mask, sliding_new

@njit(cache=True, nogil=True)
def substeps(x: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64], mass: NDArray[np.float64],
             rest: NDArray[np.float64], radius: NDArray[np.float64], mu: NDArray[np.float64], stick: NDArray[np.bool_],
             lifted: NDArray[np.bool_], sliding: NDArray[np.bool_], free_anchor: bool, h: float, k_start: int, ns: int,
             pe0: NDArray[np.float64], dpe: NDArray[np.float64], pa0: NDArray[np.float64], dpa: NDArray[np.float64],
             L0: float, L1: float, tail: float, knot_n: int, half_mass_per_m: float, f_ext: NDArray[np.float64],
             fparams: NDArray[np.float64], iparams: NDArray[np.int64], cap_a: NDArray[np.float64],
             cap_b: NDArray[np.float64], cap_ab: NDArray[np.float64], cap_ab2: NDArray[np.float64],
             cap_R: NDArray[np.float64], cap_radius: NDArray[np.float64], box_c: NDArray[np.float64],
             box_R: NDArray[np.float64], box_h: NDArray[np.float64], plane_n: NDArray[np.float64],
             plane_d: NDArray[np.float64], obs_kind: NDArray[np.int64], obs_idx: NDArray[np.int64],
             end_acc: NDArray[np.float64]):
    """Substeps ``k_start`` … ``ns`` of :meth:`flyanchor.sim.wire.Wire.step` in one call, as its loop
    does them one by one: substep k of ``h`` [s] moves the exit to ``pe0 + (k/ns)·dpe`` and a
    kinematic anchor to ``pa0 + (k/ns)·dpa`` (3,) [m; world]; when the paid-out length changes
    (``L1 != L0`` [m]), it first realises ``L0 + (k/ns)(L1 - L0)`` at the exit segment (``rest[0]``
    and the exit nodes' ``mass`` / ``w``, as ``Wire._set_paid_out`` without a node change; ``tail``
    = ``rest[1:].sum()`` [m], which that leaves alone; ``half_mass_per_m`` = ½ mass per length
    [kg/m]) and holds the caught knot's last ``knot_n``
    nodes still (0: no knot). It stops before a substep whose length needs a node inserted or
    removed (or with fewer than 3 nodes), which the caller does itself.

    State arrays as in :func:`substep` (``rest``, ``mass``, ``w``, ``v`` and ``mu`` in place; ``stick``
    / ``lifted`` / ``sliding`` the last substep's flags, length N). Returns (the next substep to do —
    ``ns + 1`` when all are done — then :func:`substep`'s arrays after the last substep done; with no
    substep done they are placeholders of the right types)."""
    N = x.shape[0]
    l_seg = fparams[13]
    p = x
    mu_prev = mu.copy()
    cmask = np.zeros(N, dtype=np.bool_)
    nu = np.zeros((N, 3))
    ccap = np.full(N, -1, dtype=np.int64)
    wk = w.copy()
    slid = np.zeros(N, dtype=np.bool_)
    contact_N = np.zeros(N)
    dyn = np.zeros(N, dtype=np.bool_)
    near_mask = np.zeros(N, dtype=np.bool_)
    pe = np.empty(3)
    pa = np.empty(3)
    k = k_start
    while k <= ns:
        a = k / ns
        if L1 != L0:
            L = max(L0 + a * (L1 - L0), 1e-4)
            r0 = L - tail
            if N < 3 or r0 > 1.5 * l_seg or r0 < 0.5 * l_seg:
                return k, p, mu_prev, cmask, nu, ccap, wk, stick, lifted, slid, contact_N, dyn, near_mask, sliding
            rest[0] = max(r0, 1e-4)
            mass[0] = max(half_mass_per_m * rest[0], 1e-9)
            m1 = max(half_mass_per_m * rest[1] + half_mass_per_m * rest[0], 1e-9)
            mass[1] = m1
            w[1] = 1.0 / m1
            if knot_n > 0:
                n = min(knot_n, N - 1)
                for i in range(N - n if n > 0 else 0, N):
                    w[i] = 0.0
                    v[i, 0] = 0.0
                    v[i, 1] = 0.0
                    v[i, 2] = 0.0
        for j in range(3):
            pe[j] = pe0[j] + a * dpe[j]
            pa[j] = pe[j] if free_anchor else pa0[j] + a * dpa[j]
        (p, mu_prev, cmask, nu, ccap, wk, stick, lifted, slid, contact_N, dyn, near_mask, sliding) = substep(
            x, v, w, mass, rest, radius, mu, stick, lifted, sliding, free_anchor, h, pe, pa, f_ext, fparams, iparams,
            cap_a, cap_b, cap_ab, cap_ab2, cap_R, cap_radius, box_c, box_R, box_h, plane_n, plane_d, obs_kind, obs_idx,
            end_acc)
        x = p
        k += 1
    return k, p, mu_prev, cmask, nu, ccap, wk, stick, lifted, slid, contact_N, dyn, near_mask, sliding


__all__ = [
    "begin_capsule_contacts",
    "broadphase_keep",
    "capsule_friction",
    "collide_box",
    "collide_capsule",
    "collide_plane",
    "contact_forces",
    "predict_positions",
    "project_capsule_contacts",
    "segment_closest_params",
    "self_contact",
    "slide_capstan_runs",
    "solve_chain",
    "substep",
    "substeps",
]
