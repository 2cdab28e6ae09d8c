"""Compiled inner loops of the wire (numba): the chain solve, the bar contact forces, the box /
plane collisions and the obstacle broadphase of :class:`flyanchor.sim.wire.Wire`.

The numpy versions of the same steps (``Wire._solve_chain_reference``, ``_contact_forces_reference``,
``_collide_box_reference``, ``_collide_plane_reference``) are the readable references;
``tests/test_sim_wire.py`` checks that both give the same results. The kernels are compiled on
first use and cached next to this file (``cache=True``).

Shapes: N nodes, N-1 segments. Units SI; positions [m; world].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


__all__ = ["broadphase_keep", "collide_box", "collide_plane", "contact_forces", "solve_chain"]
