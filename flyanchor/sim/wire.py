r"""Physical wire from a winch exit to a flying anchor: an XPBD rope (numpy, with numba kernels).

A winch pays the wire out and winds it while the world runs, so its rest length changes every
step; MuJoCo's rods (a 1D ``flexcomp``) fix theirs when the model is compiled. The wire is therefore
a position-based rope (XPBD) that exchanges forces with the two MuJoCo bodies at its ends:

* node 0 is kinematically attached to the winch exit on CubiX (a world point supplied each step);
* the last node is either kinematically attached to the drone's anchor point (supplied each step;
  the lead applies :attr:`Wire.force_on_anchor_world` to the drone as ``xfrc_applied``), or — with
  ``p_world_anchor=None`` — it is a free point mass ``anchor_mass_kg`` (drone + hook with motors
  off, or a test mass) solved inside the rope, which is what the tie judge's hold test uses;
* :attr:`Wire.force_on_exit_world` is the pull on CubiX at the exit.

A substep is one numba kernel (:func:`flyanchor.sim.wire_kernels.substep`: prediction, bar-contact
capture, chain solves, Coulomb and capstan passes, collisions, self-contact and hook, end forces),
and the substeps of a step up to the next node change are one call
(:func:`~flyanchor.sim.wire_kernels.substeps`, no GIL held; :attr:`Wire.fused_substeps`). Every phase
keeps its numpy ``_reference`` method and :meth:`Wire._substep_phases` runs them one by one. The
kernels reproduce the numpy code bit for bit on x86-64 with AVX2 / AVX-512 (numpy's summation
orders; the capstan angle through libm's ``acos`` in numpy's summation order), because a rope tied round a bar is
chaotic: a 1e-13 m change of the start moves the tie flight's end state by centimetres and flips
whether the crossing forms. Why this design, and its speed: ``docs/simulator.md`` ("The wire's
design and speed").

Model
-----
* **Discretisation.** Nodes (N, 3) [m; world] and velocities (N, 3) [m/s; world]. The nominal
  segment length ``l_seg`` is fixed at construction (``paid_out / (n_nodes - 1)``); the winch's
  paid-out length L(t) is realised by the *first* segment (at the exit): winding shortens it and
  removes a node when it drops below ``l_seg/2``, paying out lengthens it and inserts a node when it
  exceeds ``1.5 l_seg``. Rescaling every segment to L/(N-1) instead would shrink the part of the
  wire that is wrapped around a bar while CubiX climbs, which over-stretches the wrap; reeling at
  the exit keeps the material where it is, as a real winch does.
* **Mass.** ``mass_per_m_kg`` (default 2 g/m, a 1.5 mm Dyneema/UHMWPE braid is ≈ 1.5–2 g/m) lumped
  on the nodes; gravity; linear velocity damping ``damping_per_s``.
* **Stretch.** XPBD distance constraints C_k = |x_{k+1}-x_k| - r_k with compliance
  α_k = r_k / EA. They are *unilateral*: a constraint only acts while its segment is longer than
  rest (a rope sags and never pushes). Instead of Gauss–Seidel sweeps, which need ~N iterations to
  carry a pull along a 100-node chain, each iteration solves the chain's tridiagonal system
  (J W Jᵀ + α/h²) Δλ = C - α λ/h² exactly (LAPACK ``gtsv``, O(N)); the transverse part of each
  node's correction is divided by 1 + w Σ λ/l (a Jacobi geometric-stiffness term), without which
  the simultaneous update makes a taut wire zig-zag and explode above ≈ 100 N. With EA = 18 kN the wire
  stretches 1 % at the winch's 180 N — that is the elastic tolerance (real Dyneema is ~10× stiffer;
  the stiffness is capped so that force coupling with a 90 g drone at a 2 ms MuJoCo step stays
  stable). Tension in segment k is λ_k / h² [N]; the end tensions are averaged over the substeps.
* **Bending** is neglected (a thin braid).
* **Bar contacts** (:class:`Capsule`: bars, branches, trunks) are inside the chain solve: a node
  whose prediction (or whose motion over the substep) reaches a capsule is put on its surface at
  R_c = (R + r) / cos(l / 2(R + r)) and *pinned* (zero mobility, so the tension may differ on its
  two sides). After every solve Coulomb's law decides: a node the wire pulls off the bar (N ≤ 0)
  is freed; a node whose tangential force exceeds μ·N slides along it; a whole run of pinned
  nodes slides along its path when its end tensions break the capstan law T₂ ≤ e^{μθ}·T₁
  (``tests/test_sim_wire.py``: one turn holds 1:6 and slips at 1:20). The wire inside the exit's
  fairlead (``exit_free_length_m``) and a flying drone's own tail (``hook_exclusion_m``) never pin.
* **Other contacts** with :class:`Box` (walls, CubiX) and :class:`Plane` (ground), and capsule
  penetrations of unpinned nodes and segment interiors: nodes are projected out of the primitive
  inflated by the rope radius; on boxes and planes Coulomb friction acts on each node's tangential
  displacement over the substep (static: cancelled while below μ_s × penetration; dynamic: reduced
  by μ_d × penetration).
* **Self-contact** between non-adjacent segments (candidate pairs from a ``cKDTree`` on segment
  midpoints): their closest points are kept ≥ ``self_contact_thickness_m`` apart, so the wire's
  crossing over a bar exists physically.
* **Hook.** The anchor node carries a hook of radius ``hook_radius_m``: it collides with the rope's
  own segments (except the last ``hook_exclusion_m`` of wire, its own tail) at that radius and with
  the primitives at ``anchor_radius_m``. Pulled along its tail by the winch, the hook stops against
  the standing part where the wire crosses itself: that is the lock of the paper's tying method;
  without the crossing nothing stops it and the wire slides off the bar.
* **Hook catch** (``hook_catch``). A sphere colliding with a 1.5 mm wire rides over it under load,
  so the lock itself is a rule: a *free* anchor with its motors off (no ``f_world_anchor_ext``) that lies on a bar (within
  ``hook_catch_bar_gap_m`` of its surface) and touches the wire's earlier part beyond its own tail
  at an angle of at least ``hook_catch_min_angle_deg`` (a crossing, not a neighbouring turn) is
  caught. From then on the knot is held still: the nodes from the wire's first contact with that bar
  to the anchor get zero mobility, so the standing part pulls on a fixed knot (a jammed hitch does
  not move; releasing it would need the drone to fly, which makes the anchor kinematic again). The
  catch happens where the paper's does: a slippery wire (the simulator's μ 0.15 / 0.1) lets the
  winch draw the hanging drone in along its tail until the hook reaches the crossing
  (``tests/test_sim_wire_catch.py``: caught on the bar, holds 150 N; without the catch the same wire
  pulls through).

Known limitations
-----------------
* A wire slipping fast over a bar stretches transiently by up to ≈ 5 % (the run slides are
  quasi-static, at most half a segment a pass). Self-contact has no friction.
* Box and plane contacts keep the displacement friction above, which fights the chain solve: a
  wire resting on CubiX jitters at a few cm/s and does not fall asleep.
* Projections out of boxes can fling a node: the velocity after a substep is (p − x)/h, so a deep
  box penetration resolved in one substep gives a node > 100 m/s for a substep (seen in
  ``test_wire_collides_with_ground_and_box``; it is damped at once there). A velocity cap was tried
  and dropped: it left nodes inside the box. A drone falling on its short tail round a bar with the
  motors off (the mission's hang phase, cliff seed 0) has made the rope diverge (tension → ∞);
  the cause is not isolated, such flings are the suspect.
* Boxes collide with nodes only (no segment interiors); self-contact is resolved only near
  capsules (``self_contact_margin_m``); a rope dragged very fast (> ~5 m/s) into a taut state
  stretches past the 1 % tolerance, as a real elastic line with this EA would.

Units are SI; every position is in the world frame (z up).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg.lapack import dgtsv
from scipy.spatial import cKDTree

from flyanchor.sim.wire_kernels import (
    begin_capsule_contacts,
    broadphase_keep,
    capsule_friction,
    collide_box,
    collide_capsule,
    collide_plane,
    contact_forces,
    predict_positions,
    project_capsule_contacts,
    self_contact,
    solve_chain,
    substep,
    substeps,
)
from flyanchor.sim.wire_kernels import OBSTACLE_BOX, OBSTACLE_CAPSULE, OBSTACLE_PLANE
from flyanchor.validate import check_int_at_least, check_points, check_positive, check_vector

G_MPS2 = 9.80665
_EYE3 = np.eye(3)
_ORTHO_TOL = 1e-6 + 1e-5 * _EYE3  # np.allclose's atol + rtol·|I|


# --------------------------------------------------------------------------------------------------
# Collision primitives (plain numpy, so the lead can build them from the MuJoCo model's geoms)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Capsule:
    """Capsule / cylinder: segment p0 → p1 (3,) [m; world] inflated by ``radius_m`` [m].

    A MuJoCo cylinder is treated as a capsule (its flat ends become hemispheres), which only
    matters at a bar's very end.
    """

    p0_world: NDArray[np.float64]
    p1_world: NDArray[np.float64]
    radius_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p0_world", check_vector("p0_world", self.p0_world, 3))
        object.__setattr__(self, "p1_world", check_vector("p1_world", self.p1_world, 3))
        object.__setattr__(self, "radius_m", check_positive("radius_m", self.radius_m))
        if np.linalg.norm(self.p1_world - self.p0_world) < 1e-9:
            raise ValueError(f"Capsule p0_world and p1_world must differ, got {self.p0_world} twice")

    @property
    def axis_world(self) -> NDArray[np.float64]:
        """Unit axis (3,) from p0 to p1 [world]."""
        d = self.p1_world - self.p0_world
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class Box:
    """Oriented box: centre (3,) [m; world], ``R_world_box`` (3, 3) (columns = box axes in world),
    ``half_size_m`` (3,) [m] along the box axes."""

    center_world: NDArray[np.float64]
    R_world_box: NDArray[np.float64]
    half_size_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_world", check_vector("center_world", self.center_world, 3))
        R = np.asarray(self.R_world_box, dtype=np.float64)
        # = np.allclose(R Rᵀ, I, atol=1e-6) (rtol 1e-5), without its overhead (a Box per physics step for CubiX)
        if R.shape != (3, 3) or not bool((np.abs(R @ R.T - _EYE3) <= _ORTHO_TOL).all()):
            raise ValueError(f"R_world_box must be a (3, 3) rotation, got {R!r}")
        object.__setattr__(self, "R_world_box", R)
        h = check_vector("half_size_m", self.half_size_m, 3)
        if np.any(h <= 0):
            raise ValueError(f"half_size_m must be > 0 on every axis, got {h}")
        object.__setattr__(self, "half_size_m", h)

    @classmethod
    def of_rigid_body(cls, center_world: NDArray[np.float64], R_world_box: NDArray[np.float64],
                      half_size_m: NDArray[np.float64]) -> "Box":
        """A box of a rigid body's geom, taken as it is (no check): ``center_world`` (3,) [m; world],
        ``R_world_box`` (3, 3) a rotation from MuJoCo's kinematics, ``half_size_m`` (3,) > 0 [m] of a box
        already built once with the checks (a body's box every physics step)."""
        box = object.__new__(cls)
        object.__setattr__(box, "center_world", np.asarray(center_world, dtype=np.float64))
        object.__setattr__(box, "R_world_box", np.asarray(R_world_box, dtype=np.float64))
        object.__setattr__(box, "half_size_m", np.asarray(half_size_m, dtype=np.float64))
        return box


@dataclass(frozen=True)
class Plane:
    """Half-space boundary {x : n·x = offset}; the free side is n·x > offset. Default: ground z = 0."""

    normal_world: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    offset_m: float = 0.0

    def __post_init__(self) -> None:
        n = check_vector("normal_world", self.normal_world, 3)
        if np.linalg.norm(n) < 1e-9:
            raise ValueError(f"Plane normal_world must be non-zero, got {n}")
        object.__setattr__(self, "normal_world", n / np.linalg.norm(n))
        object.__setattr__(self, "offset_m", float(self.offset_m))


Primitive = Capsule | Box | Plane


class WireParams(BaseModel):
    """Physical and numerical parameters of one wire. SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mass_per_m_kg: float = Field(0.002, gt=0.0, le=1.0, description="Linear density [kg/m] (1.5 mm Dyneema braid ≈ 0.0015–0.002).")
    diameter_m: float = Field(0.0015, gt=0.0, le=0.05, description="Wire diameter [m]; contacts use half of it.")
    axial_stiffness_n: float = Field(18000.0, gt=0.0, description="EA [N]: strain = tension / EA (18 kN → 1 % at 180 N).")
    damping_per_s: float = Field(1.0, ge=0.0, le=1000.0, description="Linear velocity damping of the nodes [1/s] (air drag, internal losses).")
    gravity_mps2: float = Field(G_MPS2, ge=0.0, description="Gravity magnitude [m/s²], along -z world.")
    friction_static: float = Field(0.5, ge=0.0, le=5.0, description="Static Coulomb coefficient, wire on primitives.")
    friction_dynamic: float = Field(0.35, ge=0.0, le=5.0, description="Dynamic Coulomb coefficient, wire on primitives.")
    self_contact: bool = Field(True, description="Enable segment–segment self-contact and the hook–wire contact.")
    self_contact_thickness_m: float = Field(0.004, gt=0.0, le=0.1, description="Minimum distance between non-adjacent segments [m] (≥ diameter; a little more resists tunnelling).")
    hook_radius_m: float = Field(0.025, ge=0.0, le=0.2, description="Radius of the anchor's hook against the wire's own segments [m].")
    hook_exclusion_m: float = Field(0.12, ge=0.0, le=2.0, description="Wire length next to the anchor that the hook ignores (its own tail) [m].")
    hook_catch: bool = Field(True, description="A free anchor with its motors off (no external force) lying on a bar whose hook touches the wire's earlier part crossing it (see hook_catch_min_angle_deg) is caught there, jammed under the crossing (the lock of the paper's tying method): from then on the knot (the wire from its first contact with that bar to the anchor) is held still, until the drone flies again (a kinematic anchor). False: the hook only collides.")
    hook_catch_min_angle_deg: float = Field(25.0, ge=0.0, le=90.0, description="Smallest angle between the touched earlier wire and the anchor's own tail for a catch [deg]: a neighbouring turn lying alongside does not catch, a crossing does.")
    hook_catch_bar_gap_m: float = Field(0.03, ge=0.0, le=0.5, description="A catch needs the anchor within this of a bar's (capsule's) surface [m].")
    self_contact_margin_m: float = Field(0.15, gt=0.0, le=5.0, description="Self-contact is resolved only for segments within this distance of a capsule's surface (where crossings matter) [m].")
    anchor_radius_m: float = Field(0.01, gt=0.0, le=0.3, description="Contact radius of the anchor node against primitives [m].")
    anchor_mass_kg: float = Field(0.092, gt=0.0, le=100.0, description="Mass of the free anchor end (Tello 87 g + 5 g hook) [kg]; used only in free mode.")
    capsule_contact_gap_m: float = Field(0.001, ge=0.0, le=0.05, description="A node whose predicted position is within this gap of a capsule's (bar's) surface is a contact node for the substep: it moves in the surface's tangent plane inside the chain solve, and sticks or slides by Coulomb's law [m].")
    exit_free_length_m: float = Field(0.05, ge=0.0, le=1.0, description="Wire next to the winch exit that collides with nothing: it runs inside the exit's fairlead [m].")
    sleep_after_s: float = Field(0.2, ge=0.0, le=60.0, description="A wire whose nodes have all been slower than sleep_speed_mps for this long, with both ends and the paid-out length still, sleeps until something moves [s] (0: never).")
    sleep_speed_mps: float = Field(0.002, ge=0.0, le=1.0, description="Node speed below which a wire counts as at rest [m/s].")
    friction_tolerance_n: float = Field(0.01, ge=0.0, le=10.0, description="Force by which a contact node (or run) must exceed its friction cone before it slides [N] (keeps the solver from chasing micro-slips).")
    friction_passes: int = Field(3, ge=0, le=20, description="Coulomb passes (lift-off, slide, re-solve) on the bar contacts after each chain solve.")
    substeps: int = Field(4, ge=1, le=100, description="XPBD substeps per call of Wire.step.")
    iterations: int = Field(2, ge=1, le=20, description="Chain-solve + contact iterations per substep.")


# --------------------------------------------------------------------------------------------------
# Geometry helpers (vectorised)
# --------------------------------------------------------------------------------------------------
def closest_points_segments(
    p0: NDArray[np.float64], p1: NDArray[np.float64], q0: NDArray[np.float64], q1: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Parameters (s, t) in [0, 1] of the closest points of segments p0→p1 and q0→q1 (all (K, 3)).

    Clamped closed-form solution; parallel segments take s from the projection of q0.
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    den = a * e - b * b
    tiny = 1e-14
    a_s = np.maximum(a, tiny)
    e_s = np.maximum(e, tiny)
    s = np.where(den > 1e-12 * np.maximum(a * e, tiny), np.clip((b * f - c * e) / np.maximum(den, tiny), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    lo = t < 0.0
    hi = t > 1.0
    s = np.where(lo, np.clip(-c / a_s, 0.0, 1.0), np.where(hi, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    return s, t


def point_segment_param(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Parameter t in [0, 1] of the point of segments a→b (K, 3) closest to p ((K, 3) or (3,))."""
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    return np.clip(np.einsum("ij,ij->i", p - a, ab) / den, 0.0, 1.0)


def _capsule_gaps_m(points: NDArray[np.float64], c: Capsule) -> NDArray[np.float64]:
    """Distance (K,) [m] of points (K, 3) [m; world] from capsule ``c``'s surface (< 0 inside)."""
    a = np.broadcast_to(c.p0_world, points.shape)
    b = np.broadcast_to(c.p1_world, points.shape)
    t = point_segment_param(points, a, b)
    return np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1) - c.radius_m


def _point_capsules_gaps_m(p: NDArray[np.float64], p0: NDArray[np.float64], p1: NDArray[np.float64],
                           radius_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (K,) [m] of one point ``p`` (3,) [m; world] from the surfaces of K capsules ``p0`` → ``p1``
    (K, 3) [m; world] of ``radius_m`` (K,) [m]; row k equals ``_capsule_gaps_m(p[None], capsule k)`` bit for bit."""
    pts = np.broadcast_to(p, p0.shape)
    t = point_segment_param(pts, p0, p1)
    return np.linalg.norm(pts - (p0 + t[:, None] * (p1 - p0)), axis=1) - radius_m


# --------------------------------------------------------------------------------------------------
# The wire
# --------------------------------------------------------------------------------------------------
class Wire:
    """One wire from a winch exit (node 0) to an anchor (last node).

    Parameters
    ----------
    n_nodes: number of nodes at the initial paid-out length; fixes the nominal segment length
        ``l_seg = paid_out_m / (n_nodes - 1)`` [m] (the node count then follows the paid-out length).
    params: :class:`WireParams`.
    p_world_exit: (3,) [m; world] winch exit.
    p_world_anchor: (3,) [m; world] anchor end (also where a free anchor starts).
    paid_out_m: free wire between exit and anchor [m]; default |anchor - exit|. If it exceeds the
        straight distance, the initial rope is a parabola sagging downward with that arc length.
    nodes_world: optional (n_nodes, 3) [m; world] initial polyline (overrides the straight/sagging
        start; its ends should be the exit and the anchor).
    obstacles: collision primitives (:class:`Capsule`, :class:`Box`, :class:`Plane`).
    """

    def __init__(
        self,
        n_nodes: int,
        params: WireParams | None = None,
        p_world_exit: ArrayLike = (0.0, 0.0, 0.0),
        p_world_anchor: ArrayLike = (0.0, 0.0, -1.0),
        paid_out_m: float | None = None,
        nodes_world: ArrayLike | None = None,
        obstacles: Sequence[Primitive] = (),
    ) -> None:
        n = check_int_at_least("n_nodes", n_nodes, 2)
        self.params = params if params is not None else WireParams()
        pe = check_vector("p_world_exit", p_world_exit, 3)
        pa = check_vector("p_world_anchor", p_world_anchor, 3)
        dist = float(np.linalg.norm(pa - pe))
        L = dist if paid_out_m is None else check_positive("paid_out_m", paid_out_m)
        if L <= 1e-6:
            raise ValueError(f"paid_out_m must be > 1e-6 m, got {L!r}")
        self.l_seg = L / (n - 1)
        if nodes_world is not None:
            x = check_points("nodes_world", nodes_world).copy()
            if len(x) != n:
                raise ValueError(f"nodes_world must have n_nodes={n} rows, got {len(x)}")
        else:
            x = _sagging_polyline(pe, pa, L, n)
        self._x = x
        self._v = np.zeros_like(x)
        self._rest = np.full(n - 1, self.l_seg)
        self._mu = np.zeros(n - 1)
        self._mu_prev = np.zeros(n - 1)
        self._stick = np.zeros(n, dtype=bool)
        self._lifted = np.zeros(n, dtype=bool)
        self._sliding = np.zeros(n, dtype=bool)
        self.obstacles: list[Primitive] = list(obstacles)
        self._free_anchor = False
        self._pe = pe.copy()
        self._pa = pa.copy()
        self._f_anchor = np.zeros(3)
        self.tension_at_exit_n = 0.0
        self.tension_at_anchor_n = 0.0
        self.force_on_exit_world = np.zeros(3)
        self.force_on_anchor_world = np.zeros(3)
        self.time_s = 0.0
        self._rest_time = 0.0  # how long the wire has been at rest with still ends [s]
        self._near_obstacles = list(self.obstacles)
        self._obs_items: tuple[Primitive, ...] = ()  # broadphase cache (see _obstacle_bounds)
        self._obs_c, self._obs_r, self._obs_plane = np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=bool)
        self._last_h = 1.0
        # hook catch: (nodes of the held knot, counted from the anchor end; the anchor at the catch (3,) [m; world])
        self._caught: tuple[int, NDArray[np.float64]] | None = None
        self._update_masses()

    # ------------------------------------------------------------------ state
    @property
    def _near_obstacles(self) -> list[Primitive]:
        """The obstacles the broadphase kept for this step; setting it also sets the capsule arrays
        of the bar contacts (:meth:`_set_near_capsules`)."""
        return self._near_list

    @_near_obstacles.setter
    def _near_obstacles(self, obstacles: list[Primitive]) -> None:
        prev = getattr(self, "_near_list", None)
        self._near_list = obstacles
        if prev is not None and len(prev) == len(obstacles):
            changed = [o for o, (a, b) in enumerate(zip(obstacles, prev)) if a is not b]
            if not changed:
                return
            if all(isinstance(obstacles[o], Box) and isinstance(prev[o], Box) for o in changed):
                # only boxes moved (CubiX's box is new every physics step): update their rows
                c, R, hs = self._box_c.copy(), self._box_R.copy(), self._box_h.copy()
                for o in changed:
                    b, k = obstacles[o], int(self._obs_index[o])
                    c[k], R[k], hs[k] = b.center_world, b.R_world_box, b.half_size_m
                self._box_c, self._box_R, self._box_h = c, R, hs
                return
        # the same obstacles as arrays for wire_kernels.substep: kind and index per obstacle, in order
        caps: list[Capsule] = []
        boxes: list[Box] = []
        planes: list[Plane] = []
        kind: list[int] = []
        index: list[int] = []
        for prim in obstacles:
            if isinstance(prim, Capsule):
                kind.append(OBSTACLE_CAPSULE)
                index.append(len(caps))
                caps.append(prim)
            elif isinstance(prim, Box):
                kind.append(OBSTACLE_BOX)
                index.append(len(boxes))
                boxes.append(prim)
            else:
                kind.append(OBSTACLE_PLANE)
                index.append(len(planes))
                planes.append(prim)
        self._set_near_capsules(caps)
        self._obs_kind, self._obs_index = np.array(kind, dtype=np.int64), np.array(index, dtype=np.int64)
        self._cap_radius = np.array([c.radius_m for c in caps], dtype=np.float64)
        if boxes:
            self._box_c = np.stack([b.center_world for b in boxes])
            self._box_R = np.stack([b.R_world_box for b in boxes])
            self._box_h = np.stack([b.half_size_m for b in boxes])
        else:
            self._box_c, self._box_R, self._box_h = np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
        if planes:
            self._plane_n = np.stack([q.normal_world for q in planes])
            self._plane_d = np.array([q.offset_m for q in planes], dtype=np.float64)
        else:
            self._plane_n, self._plane_d = np.zeros((0, 3)), np.zeros(0)

    def _set_near_capsules(self, caps: list[Capsule]) -> None:
        """Contact surfaces of the K near capsules, in order: axis start ``_cap_a`` and end ``_cap_b``
        (K, 3) [m; world], axis ``_cap_ab`` (K, 3) [m], ``_cap_ab2`` = |ab|² (K,) [m²] and ``_cap_R``
        (K,) [m]: R_c − r, R_c = (R + r) / cos(l_seg / 2(R + r)) the radius of the contact nodes' centres
        (r the wire radius), so that the chord between two contact nodes clears the bar."""
        r_wire = 0.5 * self.params.diameter_m
        K = len(caps)
        if K == 0:
            z3 = np.zeros((0, 3))
            self._cap_a, self._cap_b, self._cap_ab, self._cap_ab2, self._cap_R = z3, z3, z3, np.zeros(0), np.zeros(0)
            return
        a, b = np.zeros((K, 3)), np.zeros((K, 3))
        ab2, R = np.zeros(K), np.zeros(K)
        for k, c in enumerate(caps):
            a[k], b[k] = c.p0_world, c.p1_world
            d = c.p1_world - c.p0_world
            ab2[k] = float(d @ d)
            Rr = c.radius_m + r_wire
            R[k] = Rr / math.cos(min(0.5 * self.l_seg / Rr, 0.7)) - r_wire
        self._cap_a, self._cap_b, self._cap_ab, self._cap_ab2, self._cap_R = a, b, b - a, ab2, R

    @property
    def nodes_world(self) -> NDArray[np.float64]:
        """Node positions (N, 3) [m; world], exit first (a copy)."""
        return self._x.copy()

    @property
    def velocities_world(self) -> NDArray[np.float64]:
        """Node velocities (N, 3) [m/s; world] (a copy)."""
        return self._v.copy()

    @property
    def n_nodes(self) -> int:
        """Current node count (changes with the paid-out length)."""
        return len(self._x)

    @property
    def paid_out_m(self) -> float:
        """Rest length of the free wire, exit → anchor [m]."""
        return float(self._rest.sum())

    @property
    def p_world_anchor(self) -> NDArray[np.float64]:
        """Anchor node (3,) [m; world]."""
        return self._x[-1].copy()

    @property
    def anchor_is_free(self) -> bool:
        """Whether the last step treated the anchor as a free point mass."""
        return self._free_anchor

    @property
    def anchor_caught(self) -> bool:
        """Whether the free anchor's hook is caught on the wire's crossing (``WireParams.hook_catch``):
        the knot is then held still, the anchor at :attr:`p_world_catch` [m; world]."""
        return self._caught is not None

    @property
    def p_world_catch(self) -> NDArray[np.float64] | None:
        """Where the hook was caught (3,) [m; world], or None."""
        return None if self._caught is None else self._caught[1].copy()

    @property
    def segment_tensions_n(self) -> NDArray[np.float64]:
        """Tension (N-1,) [N] of every segment after the last substep (0 for slack segments)."""
        h = self._last_h
        return np.maximum(self._mu, 0.0) / (h * h)

    def length_m(self) -> float:
        """Current geometric length (sum of segment lengths) [m]."""
        return float(np.linalg.norm(np.diff(self._x, axis=0), axis=1).sum())

    def max_segment_stretch(self) -> float:
        """Largest segment strain (|segment| / rest - 1) [-]; ≤ 0 when everything is slack."""
        ln = np.linalg.norm(np.diff(self._x, axis=0), axis=1)
        return float((ln / self._rest - 1.0).max())

    # ------------------------------------------------------------------ length changes
    def _update_masses(self) -> None:
        rho = self.params.mass_per_m_kg
        m = np.zeros(len(self._x))
        m[:-1] += 0.5 * rho * self._rest
        m[1:] += 0.5 * rho * self._rest
        m = np.maximum(m, 1e-9)
        self._m = m
        w = 1.0 / m
        w[0] = 0.0
        if self._free_anchor:
            w[-1] = 1.0 / (m[-1] + self.params.anchor_mass_kg)
        else:
            w[-1] = 0.0
        self._w = w
        self._wk = w.copy()
        self._nu = np.zeros((len(self._x), 3))
        self._radius = np.full(len(self._x), 0.5 * self.params.diameter_m)
        self._radius[-1] = max(self.params.anchor_radius_m, 0.5 * self.params.diameter_m)

    def _update_exit_masses(self) -> None:
        """:meth:`_update_masses` after a change of the exit segment's rest length only (same node
        count): the masses and inverse masses of nodes 0 and 1, with the same arithmetic. The
        contact state it would reset (``_wk``, ``_nu``) is rebuilt at every substep's start."""
        N = len(self._x)
        if N < 3 or len(self._m) != N:
            self._update_masses()
            return
        c = 0.5 * self.params.mass_per_m_kg
        r = self._rest
        self._m[0] = max(c * r[0], 1e-9)
        m1 = max(c * r[1] + c * r[0], 1e-9)
        self._m[1] = m1
        self._w[1] = 1.0 / m1

    def _set_paid_out(self, L: float) -> None:
        """Realise paid-out length L [m] at the exit segment, inserting/removing nodes."""
        L = max(float(L), 1e-4)
        n0 = len(self._x)
        tail = float(self._rest[1:].sum())
        r0 = L - tail
        while r0 > 1.5 * self.l_seg:
            # insert a node on segment 0, l_seg away from node 1 (material comes off the drum)
            x0, x1 = self._x[0], self._x[1]
            d = x1 - x0
            ln = float(np.linalg.norm(d))
            frac = max(0.0, 1.0 - self.l_seg / max(r0, 1e-12))
            xn = x0 + frac * d if ln > 0 else x0.copy()
            self._x = np.insert(self._x, 1, xn, axis=0)
            self._v = np.insert(self._v, 1, 0.5 * (self._v[0] + self._v[1]), axis=0)
            self._rest = np.insert(self._rest, 1, self.l_seg)
            self._mu = np.insert(self._mu, 1, self._mu[0])
            self._mu_prev = np.insert(self._mu_prev, 1, self._mu_prev[0])
            self._stick = np.insert(self._stick, 1, False)
            self._lifted = np.insert(self._lifted, 1, False)
            self._sliding = np.insert(self._sliding, 1, False)
            r0 -= self.l_seg
        while r0 < 0.5 * self.l_seg and len(self._x) > 2:
            # node 1 goes onto the drum: merge segments 0 and 1
            r0 += self._rest[1]
            self._x = np.delete(self._x, 1, axis=0)
            self._v = np.delete(self._v, 1, axis=0)
            self._rest = np.delete(self._rest, 1)
            self._mu = np.delete(self._mu, 1)
            self._mu_prev = np.delete(self._mu_prev, 1)
            self._stick = np.delete(self._stick, 1)
            self._lifted = np.delete(self._lifted, 1)
            self._sliding = np.delete(self._sliding, 1)
        self._rest[0] = max(r0, 1e-4)
        # the exit segment's rest length changed even without a node change
        if len(self._x) == n0:
            self._update_exit_masses()
        else:
            self._update_masses()

    # ------------------------------------------------------------------ stepping
    def step(
        self,
        dt: float,
        p_world_exit: ArrayLike,
        p_world_anchor: ArrayLike | None = None,
        paid_out_m: float | None = None,
        f_world_anchor_ext: ArrayLike | None = None,
    ) -> None:
        """Advance the wire by ``dt`` [s] (split into ``params.substeps``).

        p_world_exit: (3,) [m; world] exit at the end of the step (linearly interpolated from the
            previous one over the substeps).
        p_world_anchor: (3,) [m; world] kinematic anchor at the end of the step, or None for a free
            anchor point mass (``params.anchor_mass_kg``) driven by gravity, the wire and
            ``f_world_anchor_ext`` (3,) [N; world].
        paid_out_m: winch's paid-out length [m] at the end of the step (None: unchanged).
        """
        h_out = check_positive("dt", dt)
        pe1 = check_vector("p_world_exit", p_world_exit, 3)
        free = p_world_anchor is None
        pa1 = self._x[-1].copy() if free else check_vector("p_world_anchor", p_world_anchor, 3)
        f_ext = np.zeros(3) if f_world_anchor_ext is None else check_vector("f_world_anchor_ext", f_world_anchor_ext, 3)
        # a catch needs the motors off: a free anchor with no thrust on it
        may_catch = free and f_world_anchor_ext is None
        if not free:
            self._caught = None  # a flying drone carries its hook away
        elif self._caught is not None:
            free, pa1 = False, self._x[-1].copy()  # jammed under the crossing: the knot stays
        if free != self._free_anchor:
            self._free_anchor = free
            self._update_masses()
        if self._caught is not None:
            self._freeze_knot()
        L0 = self.paid_out_m
        L1 = L0 if paid_out_m is None else check_positive("paid_out_m", paid_out_m, allow_zero=True)
        pe0, pa0 = self._x[0].copy(), self._x[-1].copy()
        if self._can_sleep(h_out, pe1, pa1, L1 - L0, free):
            self.time_s += h_out
            return
        ns = self.params.substeps
        h = h_out / ns
        self._last_h = h
        self._near_obstacles = self._broadphase(pe1, pa1, h_out)
        acc = np.zeros(8)  # end tensions and end forces summed over the substeps
        dpe = pe1 - pe0
        dpa = pa1 - pa0
        kernel = self._uses_substep_kernel()
        if kernel:
            fp, ip = self._kernel_params(h)
        k = 1
        while k <= ns:
            if kernel and self.fused_substeps:
                # the substeps up to the next node change in one compiled call (it releases the GIL)
                k = self._substeps_kernel(k, ns, h, pe0, dpe, pa0, dpa, free, L0, L1, f_ext, acc, fp, ip)
                if k > ns:
                    break
            a = k / ns
            if L1 != L0:
                self._set_paid_out(L0 + a * (L1 - L0))
                if self._caught is not None:
                    self._freeze_knot()
            pe, pa = pe0 + a * dpe, None if free else pa0 + a * dpa
            if kernel:
                self._substep_kernel(h, pe, pa, f_ext, acc, fp, ip)
            else:
                self._substep_phases(h, pe, pa, f_ext)
                self._accumulate_end_forces(acc, h)
            k += 1
        self.tension_at_exit_n = float(acc[0]) / ns
        self.tension_at_anchor_n = float(acc[1]) / ns
        self.force_on_exit_world = acc[2:5] / ns
        self.force_on_anchor_world = acc[5:8] / ns
        self.time_s += h_out
        if may_catch and self._caught is None and self.params.hook_catch:
            self._try_catch()

    def _hook_reach_m(self) -> float:
        return self.params.hook_radius_m + 0.5 * self.params.diameter_m

    def _freeze_knot(self) -> None:
        """Hold the caught knot still: the wire from its first contact with the bar to the anchor
        (the last ``n`` nodes) neither moves nor falls (zero mobility, zero velocity)."""
        assert self._caught is not None
        n = min(self._caught[0], len(self._x) - 1)
        self._w[-n:] = 0.0
        self._wk[-n:] = 0.0
        self._v[-n:] = 0.0

    def _try_catch(self) -> None:
        """Catch the free anchor's hook on the wire's earlier part if it lies on a bar and touches
        that part across its own tail (a crossing, not a neighbouring turn alongside)."""
        P = self.params
        x = self._x
        N = len(x)
        if N < 4 or P.hook_radius_m <= 0.0:
            return
        pa = x[-1]
        caps = [o for o in self._near_obstacles if isinstance(o, Capsule)]
        if not caps:
            return
        if self._cap_a.shape[0] == len(caps):  # the near capsules' arrays (:meth:`_set_near_capsules`), in order
            p0, p1, radius = self._cap_a, self._cap_b, self._cap_radius
        else:
            p0, p1 = np.array([c.p0_world for c in caps]), np.array([c.p1_world for c in caps])
            radius = np.array([c.radius_m for c in caps], dtype=np.float64)
        gaps = _point_capsules_gaps_m(pa, p0, p1, radius)
        ib = int(np.argmin(gaps))
        if float(gaps[ib]) > P.hook_catch_bar_gap_m:
            return
        p_catch = pa.copy()
        arc_from_anchor = np.cumsum(self._rest[::-1])[::-1]
        far = np.nonzero(arc_from_anchor - self._rest > P.hook_exclusion_m)[0]
        if not len(far):
            return
        a, b = x[far], x[far + 1]
        t = point_segment_param(pa, a, b)
        dist = np.linalg.norm(pa - (a + t[:, None] * (b - a)), axis=1)
        touch = dist <= self._hook_reach_m() + 0.5 * P.self_contact_thickness_m
        if not touch.any():
            return
        # the anchor's own tail direction over its last hook_exclusion_m of wire
        near_end = np.nonzero(arc_from_anchor <= P.hook_exclusion_m)[0]
        k0 = int(near_end[0]) if len(near_end) else N - 2
        tail = x[-1] - x[k0]
        nt = float(np.linalg.norm(tail))
        if nt < 1e-9:
            return
        tail /= nt
        cos_min = math.cos(math.radians(P.hook_catch_min_angle_deg))
        for k in far[touch][np.argsort(dist[touch])]:
            d = x[k + 1] - x[k]
            nd = float(np.linalg.norm(d))
            if nd > 1e-9 and abs(float(d @ tail)) / nd <= cos_min:
                # the knot: every node from the wire's first contact with this bar to the anchor
                on_bar = _capsule_gaps_m(x, caps[ib]) <= P.hook_catch_bar_gap_m
                k_first = int(np.argmax(on_bar))
                self._caught = (N - k_first, p_catch)
                return

    def _accumulate_end_forces(self, acc: NDArray[np.float64], h: float) -> None:
        """Add this substep's (``h`` [s]) exit and anchor segment tensions [N] and their pulls on the
        exit and the anchor [N; world] to ``acc`` (8,) (the compiled substep does this in its kernel)."""
        x = self._x
        hh = h * h
        T0 = max(float(self._mu[0]), 0.0) / hh
        Tn = max(float(self._mu[-1]), 0.0) / hh
        d0 = x[1] - x[0]
        dn = x[-2] - x[-1]
        acc[0] += T0
        acc[1] += Tn
        acc[2:5] += T0 * d0 / max(float(np.linalg.norm(d0)), 1e-12)
        acc[5:8] += Tn * dn / max(float(np.linalg.norm(dn)), 1e-12)

    def _can_sleep(self, dt: float, pe1: NDArray[np.float64], pa1: NDArray[np.float64], dL: float, free: bool) -> bool:
        """Sleeping (as rigid-body engines do): a wire at rest whose two kinematic ends and paid-out
        length stay put keeps its state, velocities and tensions instead of being re-solved; after
        ``sleep_after_s`` of every node slower than ``sleep_speed_mps``. Any motion wakes it."""
        P = self.params
        if P.sleep_after_s <= 0.0 or free:
            self._rest_time = 0.0
            return False
        still = (abs(dL) < 1e-9 and float(np.abs(pe1 - self._x[0]).max()) < 1e-7
                 and float(np.abs(pa1 - self._x[-1]).max()) < 1e-7)
        if not still:
            self._rest_time = 0.0
            return False
        if self._rest_time >= P.sleep_after_s:
            return True
        self._rest_time = self._rest_time + dt if float(np.abs(self._v).max()) < P.sleep_speed_mps else 0.0
        return False

    #: nodes per bounding box of the broadphase (the wire is tested as a chain of such boxes)
    _BROADPHASE_CHUNK = 8

    def _obstacle_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Bounding spheres of :attr:`obstacles`: centres (K, 3) [m; world], radii (K,) [m] and a
        plane mask (K,). Cached per obstacle object: callers may reassign or edit the list (the world
        hands every wire a new list with CubiX's moved box each step), and only the primitives not
        seen in the previous call are measured again (primitives are frozen)."""
        obs = self.obstacles
        items = self._obs_items
        if len(obs) == len(items):
            changed = [k for k, (a, b) in enumerate(zip(obs, items)) if a is not b]
            if not changed:
                return self._obs_c, self._obs_r, self._obs_plane
            if len(changed) <= 2:  # e.g. CubiX's box, new every step: measure only what changed
                c, r, plane = self._obs_c.copy(), self._obs_r.copy(), self._obs_plane.copy()
                for k in changed:
                    c[k], r[k], plane[k] = self._bounding_sphere(obs[k])
                self._obs_items = tuple(obs)
                self._obs_c, self._obs_r, self._obs_plane = c, r, plane
                return c, r, plane
        # the previous items are still referenced here, so their ids cannot have been reused
        seen = {id(o): k for k, o in enumerate(items)}
        K = len(obs)
        c = np.zeros((K, 3))
        r = np.zeros(K)
        plane = np.zeros(K, dtype=bool)
        for k, o in enumerate(obs):
            j = seen.get(id(o))
            if j is not None:
                c[k], r[k], plane[k] = self._obs_c[j], self._obs_r[j], self._obs_plane[j]
            else:
                c[k], r[k], plane[k] = self._bounding_sphere(o)
        self._obs_items = tuple(obs)
        self._obs_c, self._obs_r, self._obs_plane = c, r, plane
        return c, r, plane

    @staticmethod
    def _bounding_sphere(o: Primitive) -> tuple[NDArray[np.float64] | float, float, bool]:
        """Centre (3,) [m; world], radius [m] and whether it is a plane (no sphere: always near)."""
        if isinstance(o, Plane):
            return 0.0, 0.0, True
        if isinstance(o, Capsule):
            return 0.5 * (o.p0_world + o.p1_world), 0.5 * float(np.linalg.norm(o.p1_world - o.p0_world)) + o.radius_m, False
        return o.center_world, float(np.linalg.norm(o.half_size_m)), False

    def _broadphase(self, pe1: NDArray[np.float64], pa1: NDArray[np.float64], dt: float) -> list[Primitive]:
        """The obstacles that can touch the wire during this step, in the order of :attr:`obstacles`:
        planes always; the others when their bounding sphere meets the wire's bounding box grown by
        how far its nodes and ends can move in ``dt`` [s] (as :meth:`_broadphase_reference`) *and*
        one of the boxes around every ``_BROADPHASE_CHUNK`` consecutive nodes (the first with the
        exit's, the last with the anchor's new position), grown further by the reach of every
        obstacle effect (the self-contact margin around capsules, the capture gap, a node's radius),
        so that only obstacles that no node can reach or mark this step are dropped (compiled:
        :func:`wire_kernels.broadphase_keep`)."""
        c, r, plane = self._obstacle_bounds()
        P = self.params
        keep = broadphase_keep(self._x, self._v, pe1, pa1, self._radius, self._rest, dt, c, r, plane, self._BROADPHASE_CHUNK,
                               P.self_contact_margin_m + P.capsule_contact_gap_m + 0.25 * self.l_seg)
        obs = self.obstacles
        return [obs[k] for k in np.nonzero(keep)[0].tolist()]

    def _broadphase_reference(self, pe1: NDArray[np.float64], pa1: NDArray[np.float64], dt: float) -> list[Primitive]:
        """Numpy reference of :meth:`_broadphase` (one bounding box for the whole wire): the obstacles
        whose bounding sphere meets the wire's bounding box grown by how far its nodes and ends can
        move in ``dt`` [s]."""
        lo = np.minimum(self._x.min(axis=0), np.minimum(pe1, pa1))
        hi = np.maximum(self._x.max(axis=0), np.maximum(pe1, pa1))
        grow = float(np.abs(self._v).max()) * dt + 0.1 + float(self._radius.max()) + float(self._rest.max())
        lo, hi = lo - grow, hi + grow
        out: list[Primitive] = []
        for o in self.obstacles:
            if isinstance(o, Plane):
                out.append(o)
                continue
            if isinstance(o, Capsule):
                c = 0.5 * (o.p0_world + o.p1_world)
                r = 0.5 * float(np.linalg.norm(o.p1_world - o.p0_world)) + o.radius_m
            else:
                c, r = o.center_world, float(np.linalg.norm(o.half_size_m))
            if np.all(c + r >= lo) and np.all(c - r <= hi):
                out.append(o)
        return out

    @property
    def sleeping(self) -> bool:
        """Whether the last :meth:`step` kept the wire asleep (at rest, ends still)."""
        return self._rest_time >= self.params.sleep_after_s > 0.0

    def _predict(self, h: float, pe: NDArray[np.float64], pa: NDArray[np.float64] | None,
                 f_ext: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gravity, the free anchor's force and damping on the velocities (in place), then the
        predictions (N, 3) [m] with the ends imposed (compiled: :func:`wire_kernels.predict_positions`,
        as :meth:`_predict_reference`)."""
        P = self.params
        damp = math.exp(-P.damping_per_s * h) if P.damping_per_s > 0 else 1.0
        return predict_positions(self._x, self._v, self._w, h, P.gravity_mps2, damp, pe, pe if pa is None else pa,
                                 pa is not None, f_ext)

    def _predict_reference(self, h: float, pe: NDArray[np.float64], pa: NDArray[np.float64] | None,
                           f_ext: NDArray[np.float64]) -> NDArray[np.float64]:
        """Numpy reference of :meth:`_predict`."""
        P = self.params
        x, v, w = self._x, self._v, self._w
        dyn = w > 0
        v[:, 2] -= np.where(dyn, h * P.gravity_mps2, 0.0)
        if pa is None:
            v[-1] += h * w[-1] * f_ext
        if P.damping_per_s > 0:
            v *= math.exp(-P.damping_per_s * h)
        p = x + h * v
        p[0] = pe
        if pa is not None:
            p[-1] = pa
        return p

    #: Whether :meth:`_substep` runs as one compiled kernel (:func:`wire_kernels.substep`); False, or
    #: any of :data:`_PHASES` replaced on the instance (e.g. by its ``_reference``), runs
    #: :meth:`_substep_phases`, which calls the phase methods one by one (the same result).
    compiled_substep: bool = True
    #: Whether :meth:`step` runs its compiled substeps up to the next node change in one call
    #: (:func:`wire_kernels.substeps`, which holds no GIL) rather than one call per substep (the same result).
    fused_substeps: bool = True
    #: The phase methods that :func:`wire_kernels.substep` inlines.
    _PHASES: tuple[str, ...] = ("_predict", "_begin_capsule_contacts", "_solve_chain", "_capsule_friction", "_collide",
                                "_collide_capsule", "_collide_box", "_collide_plane", "_self_contact",
                                "_project_capsule_contacts", "_contact_forces")

    def _uses_substep_kernel(self) -> bool:
        """Whether :meth:`_substep` runs the compiled kernel (see :attr:`compiled_substep`)."""
        inst = self.__dict__
        return self.compiled_substep and not any(name in inst for name in self._PHASES)

    def _kernel_params(self, h: float) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The float and int parameter vectors of :func:`wire_kernels.substep` for substeps of ``h``
        [s] (cached per params object; the damping factor set for ``h``)."""
        P = self.params
        cached = getattr(self, "_kparams", None)
        if cached is None or cached[0] is not P:
            fp = np.array([P.gravity_mps2, math.nan, P.axial_stiffness_n, P.friction_static, P.friction_dynamic,
                           P.friction_tolerance_n, P.self_contact_thickness_m, P.hook_radius_m, P.diameter_m,
                           P.hook_exclusion_m, P.self_contact_margin_m, P.exit_free_length_m, P.capsule_contact_gap_m,
                           self.l_seg, P.anchor_mass_kg], dtype=np.float64)
            ip = np.array([P.iterations, P.friction_passes, int(P.self_contact), self._SELF_CONTACT_BRUTE_MAX], dtype=np.int64)
            cached = (P, fp, ip, None)
            self._kparams = cached
        fp = cached[1]
        if cached[3] != h:
            fp[1] = math.exp(-P.damping_per_s * h) if P.damping_per_s > 0 else 1.0
            self._kparams = (P, fp, cached[2], h)
        if self._caught is not None:  # jammed under the crossing: the hook no longer pushes the wire
            fp = fp.copy()
            fp[7] = 0.0
        return fp, cached[2]

    def _hook_contact_radius_m(self) -> float:
        """Radius of the hook's contact with the wire [m]: 0 while it is caught (the crossing lies on it)."""
        return 0.0 if self._caught is not None else self.params.hook_radius_m

    def _substep(self, h: float, pe: NDArray[np.float64], pa: NDArray[np.float64] | None, f_ext: NDArray[np.float64],
                 end_acc: NDArray[np.float64]) -> None:
        """One XPBD substep of ``h`` [s] to exit ``pe`` and anchor ``pa`` (3,) [m] (None: free, driven
        by ``f_ext`` (3,) [N]), adding its end forces to ``end_acc`` (8,) (:meth:`_accumulate_end_forces`):
        compiled as one kernel, see :meth:`_substep_phases` for the steps."""
        if not self._uses_substep_kernel():
            self._substep_phases(h, pe, pa, f_ext)
            self._accumulate_end_forces(end_acc, h)
            return
        fp, ip = self._kernel_params(h)
        self._substep_kernel(h, pe, pa, f_ext, end_acc, fp, ip)

    def _substep_kernel(self, h: float, pe: NDArray[np.float64], pa: NDArray[np.float64] | None, f_ext: NDArray[np.float64],
                        end_acc: NDArray[np.float64], fp: NDArray[np.float64], ip: NDArray[np.int64]) -> None:
        """:meth:`_substep` through :func:`wire_kernels.substep` with the parameters of :meth:`_kernel_params`."""
        N = len(self._x)
        stick = self._stick if len(self._stick) == N else np.zeros(N, dtype=bool)
        lifted = self._lifted if len(self._lifted) == N else np.zeros(N, dtype=bool)
        if len(self._sliding) != N:
            self._sliding = np.zeros(N, dtype=bool)
        (p, self._mu_prev, self._cmask, self._nu, self._ccap, self._wk, self._stick, self._lifted, self._slid,
         self._contact_N, self._dyn_contact, self._near_mask, self._sliding) = substep(
            self._x, self._v, self._w, self._m, self._rest, self._radius, self._mu, stick, lifted, self._sliding,
            self._free_anchor, h, pe, pe if pa is None else pa, f_ext, fp, ip, self._cap_a, self._cap_b, self._cap_ab,
            self._cap_ab2, self._cap_R, self._cap_radius, self._box_c, self._box_R, self._box_h, self._plane_n,
            self._plane_d, self._obs_kind, self._obs_index, end_acc)
        self._x = p

    def _substeps_kernel(self, k: int, ns: int, h: float, pe0: NDArray[np.float64], dpe: NDArray[np.float64],
                         pa0: NDArray[np.float64], dpa: NDArray[np.float64], free: bool, L0: float, L1: float,
                         f_ext: NDArray[np.float64], end_acc: NDArray[np.float64], fp: NDArray[np.float64],
                         ip: NDArray[np.int64]) -> int:
        """Substeps ``k`` … ``ns`` of :meth:`step` through :func:`wire_kernels.substeps` (the same
        arithmetic as :meth:`_set_paid_out`, :meth:`_freeze_knot` and :meth:`_substep_kernel` one by
        one), up to the first that inserts or removes a node. Returns the next substep to do."""
        N = len(self._x)
        stick = self._stick if len(self._stick) == N else np.zeros(N, dtype=bool)
        lifted = self._lifted if len(self._lifted) == N else np.zeros(N, dtype=bool)
        if len(self._sliding) != N:
            self._sliding = np.zeros(N, dtype=bool)
        knot_n = 0 if self._caught is None else int(self._caught[0])
        out = substeps(
            self._x, self._v, self._w, self._m, self._rest, self._radius, self._mu, stick, lifted, self._sliding,
            self._free_anchor, h, k, ns, pe0, dpe, pa0, dpa, L0, L1, float(self._rest[1:].sum()), knot_n,
            0.5 * self.params.mass_per_m_kg, f_ext, fp, ip, self._cap_a, self._cap_b, self._cap_ab, self._cap_ab2,
            self._cap_R, self._cap_radius, self._box_c, self._box_R, self._box_h, self._plane_n, self._plane_d,
            self._obs_kind, self._obs_index, end_acc)
        k_next = int(out[0])
        if k_next > k:
            (self._x, self._mu_prev, self._cmask, self._nu, self._ccap, self._wk, self._stick, self._lifted,
             self._slid, self._contact_N, self._dyn_contact, self._near_mask, self._sliding) = out[1:]
        return k_next

    def _substep_phases(self, h: float, pe: NDArray[np.float64], pa: NDArray[np.float64] | None,
                        f_ext: NDArray[np.float64]) -> None:
        """:meth:`_substep` phase by phase: prediction, bar contacts, ``iterations`` × (chain solve,
        Coulomb passes on the bar contacts, collisions), self-contact."""
        P = self.params
        x = self._x
        p = self._predict(h, pe, pa, f_ext)
        self._mu_prev = self._mu.copy()
        self._mu[:] = 0.0
        self._begin_capsule_contacts(p, x)
        for it in range(P.iterations):
            res = self._solve_chain(p, h)
            last = it == P.iterations - 1
            if last:
                # extra Newton steps only when the chain is far from converged (a wire snapping taut)
                extra = 0
                while res > 1e-4 * self.l_seg and extra < 8:
                    res_new = self._solve_chain(p, h)
                    extra += 1
                    if res_new > 0.5 * res:  # not converging (contacts fight it): leave it to the next substep
                        break
                    res = res_new
            for _ in range(P.friction_passes if last else 1):
                if not self._capsule_friction(p, h, f_ext):
                    break
                self._solve_chain(p, h)  # nodes lifted off or slid: solve again with the new pins
            self._collide(p, x, friction=last)
            if P.self_contact and last:
                self._self_contact(p)
        self._sliding = self._slid & self._cmask
        self._v = (p - x) / h
        self._x = p

    def _solve_chain(self, p: NDArray[np.float64], h: float) -> float:
        """One exact Newton step of the distance constraints (compiled: :func:`wire_kernels.solve_chain`,
        the same algorithm as :meth:`_solve_chain_reference`). Updates ``p`` and the multipliers;
        returns the largest active residual before the step [m]."""
        return solve_chain(p, self._wk, self._nu, self._mu, self._mu_prev, self._rest, self.params.axial_stiffness_n, h)

    def _solve_chain_reference(self, p: NDArray[np.float64], h: float) -> float:
        """One exact Newton step of all (active, unilateral) distance constraints (numpy reference).

        Active set: segments stretched now, or taut in the previous substep (warm start, so a
        hanging rope is solved as one piece), refined by a few passes that drop segments whose
        multiplier would push and add slack ones that the solve would stretch.
        """
        w = self._wk
        nu = self._nu
        mu = self._mu
        d = p[1:] - p[:-1]
        ln = np.sqrt(np.einsum("ij,ij->i", d, d))
        n = d / np.maximum(ln, 1e-12)[:, None]
        C = ln - self._rest
        active = (C > 0.0) | (mu > 0.0) | (self._mu_prev > 0.0)
        if not active.any():
            return 0.0
        at = self._rest / (self.params.axial_stiffness_n * h * h)
        # node mobility W_k = w_k (I - ν_k ν_kᵀ): a node on a bar moves in the surface's tangent plane
        # (ν = 0 for free nodes, w = 0 for fixed and stuck ones); each node joins two segments, so
        # the system stays tridiagonal with the bar contacts inside it
        a_here = np.einsum("ij,ij->i", n, nu[:-1])  # n_k · ν_k
        a_next = np.einsum("ij,ij->i", n, nu[1:])  # n_k · ν_{k+1}
        diag0 = w[:-1] * (1.0 - a_here**2) + w[1:] * (1.0 - a_next**2) + at
        rhs0 = C - at * mu
        off0 = -w[1:-1] * (np.einsum("ij,ij->i", n[:-1], n[1:]) - a_next[:-1] * a_here[1:])
        for _ in range(6):
            off = np.where(active[:-1] & active[1:], off0, 0.0)
            diag = np.where(active, diag0, 1.0)
            rhs = np.where(active, rhs0, 0.0)
            if len(diag) == 1:
                dmu = rhs / diag
            else:
                _, _, _, dmu, info = dgtsv(off.copy(), diag, off.copy(), rhs)
                if info != 0:  # singular (cannot happen with α > 0); fall back to Jacobi
                    dmu = rhs / diag
            # a slack, previously taut segment whose multiplier would push goes slack
            push = active & (mu + dmu < 0.0) & (C <= 0.0)
            # linearised constraint change of the inactive rows: ΔC = -(A Δμ)
            dC = np.zeros_like(dmu)
            dC[:-1] -= off0 * dmu[1:]
            dC[1:] -= off0 * dmu[:-1]
            pull = ~active & (C + dC > 0.0)
            if not push.any() and not pull.any():
                break
            active = (active & ~push) | pull
        # stretched segments are solved as bilateral within the step (a multiplier may come out
        # slightly negative in a folded, snapping wire; the segment then just ends at rest length)
        dmu = np.where(active, dmu, 0.0)
        mu += dmu
        corr = n * dmu[:, None]
        D = np.zeros_like(p)
        D[:-1] += corr
        D[1:] -= corr
        D -= np.einsum("ij,ij->i", D, nu)[:, None] * nu
        D *= w[:, None]
        # Geometric stiffness (Jacobi): a taut wire resists sideways node motion with stiffness
        # μ/l from each neighbouring segment; without it the simultaneous (Jacobi-like) Newton
        # update amplifies zig-zag modes once T h² / (m l) ≳ 1. Scale the transverse part of each
        # node's correction by 1 / (1 + w Σ μ/l).
        g = np.zeros(len(p))
        mpos = np.maximum(mu, 0.0) / np.maximum(ln, 1e-12)
        g[:-1] += mpos
        g[1:] += mpos
        tang = np.zeros_like(p)
        tang[:-1] += n
        tang[1:] += n
        tang /= np.maximum(np.linalg.norm(tang, axis=1), 1e-12)[:, None]
        par = np.einsum("ij,ij->i", D, tang)[:, None] * tang
        p += par + (D - par) / (1.0 + w * g)[:, None]
        return float(np.abs(np.where(active, rhs0, 0.0)).max())

    # ------------------------------------------------------------------ bar (capsule) contacts
    def _begin_capsule_contacts(self, p: NDArray[np.float64], x: NDArray[np.float64]) -> None:
        """Compiled :meth:`_begin_capsule_contacts_reference` (:func:`wire_kernels.begin_capsule_contacts`)."""
        N = len(p)
        prev = self._stick if len(self._stick) == N else np.zeros(N, dtype=bool)
        lifted = self._lifted if len(self._lifted) == N else np.zeros(N, dtype=bool)
        if len(self._sliding) != N:
            self._sliding = np.zeros(N, dtype=bool)
        P = self.params
        cmask, nu, ccap, dyn, wk = begin_capsule_contacts(
            p, x, self._w, self._rest, self._radius, prev, lifted, self._free_anchor, P.exit_free_length_m,
            P.hook_exclusion_m, P.capsule_contact_gap_m, self._cap_a, self._cap_b, self._cap_ab, self._cap_ab2,
            self._cap_R, self._cap_R)
        self._cmask, self._nu, self._ccap, self._dyn_contact, self._wk = cmask, nu, ccap, dyn, wk
        self._stick = cmask.copy()
        self._lifted = lifted & ~cmask  # until it touches the bar again
        self._slid = np.zeros(N, dtype=bool)
        self._contact_N = np.zeros(N)

    def _begin_capsule_contacts_reference(self, p: NDArray[np.float64], x: NDArray[np.float64]) -> None:
        """Find the nodes on capsules (bars, branches) for this substep and pin them.

        A dynamic node whose prediction ``p`` lies within ``capsule_contact_gap_m`` of a capsule's
        surface is a contact node with outward normal ν: it is pinned (zero mobility in the chain
        solve, so the tension may differ on its two sides — static friction). A node that was on the
        bar in the previous substep stays where it was; a node arriving is put on the surface.
        :meth:`_capsule_friction` then frees the nodes the wire lifts off and slides the ones whose
        needed friction leaves Coulomb's cone. Contact nodes sit at
        R_c = (R + r) / cos(l / (2 (R + r))), so that the chord between two of them clears the bar.
        Sets ``_cmask`` (N,), ``_nu`` (N, 3), ``_ccap`` (N,) (capsule index into the ``_cap_*`` arrays
        of :meth:`_set_near_capsules`, or -1) and ``_wk`` (N,).
        """
        N = len(p)
        nu = np.zeros((N, 3))
        cmask = np.zeros(N, dtype=bool)
        ccap = np.full(N, -1, dtype=np.intp)
        prev = self._stick if len(self._stick) == N else np.zeros(N, dtype=bool)
        # a node the wire lifted off a bar in the last substep is caught again only when it really
        # reaches the surface: the capture gap alone would put it back every substep (slack wire
        # would stick to a bar's underside, since a node falls ≈ g h² ≪ the gap per substep)
        lifted = self._lifted.copy() if len(self._lifted) == N else np.zeros(N, dtype=bool)
        if len(self._sliding) != N:
            self._sliding = np.zeros(N, dtype=bool)
        dyn = self._w > 0
        if self.params.exit_free_length_m > 0.0:  # inside the fairlead
            dyn = dyn & (np.concatenate([[0.0], np.cumsum(self._rest)]) > self.params.exit_free_length_m)
        self._dyn_contact = dyn
        if not self._free_anchor and self.params.hook_exclusion_m > 0.0:
            # a flying drone's own tail (the last hook_exclusion_m of wire) slides over a bar without
            # pinning: dragged by the drone's thrust, and otherwise pulled into the bar by its own
            # tension whenever the drone's hook passes under it
            from_anchor = np.concatenate([np.cumsum(self._rest[::-1])[::-1], [0.0]])
            dyn = dyn & (from_anchor > self.params.hook_exclusion_m)
        gap = self.params.capsule_contact_gap_m
        for k in range(len(self._cap_ab2)):
            a, ab, ab2, R_surf = self._cap_a[k], self._cap_ab[k], float(self._cap_ab2[k]), float(self._cap_R[k])
            t = np.clip((p - a) @ ab / ab2, 0.0, 1.0)
            dv = p - (a + t[:, None] * ab)
            dist = np.sqrt(np.einsum("ij,ij->i", dv, dv))
            reach = R_surf + self._radius + np.where(lifted, 0.0, gap)
            m = dyn & ~cmask & (dist < reach)
            # a fast node whose motion x → p passes through the bar is caught too (no tunnelling)
            far = np.nonzero(dyn & ~cmask & ~m)[0]
            if len(far):
                mid = 0.5 * (x[far] + p[far])
                half = 0.5 * np.linalg.norm(p[far] - x[far], axis=1)
                tm = np.clip((mid - a) @ ab / ab2, 0.0, 1.0)
                cand = far[np.linalg.norm(mid - (a + tm[:, None] * ab), axis=1) < reach[far] + half]
                if len(cand):
                    s_, t_ = closest_points_segments(x[cand], p[cand], np.broadcast_to(a, (len(cand), 3)),
                                                     np.broadcast_to(self._cap_b[k], (len(cand), 3)))
                    q = x[cand] + s_[:, None] * (p[cand] - x[cand]) - (a + t_[:, None] * ab)
                    m[cand[np.linalg.norm(q, axis=1) < reach[cand]]] = True
            if m.any():
                idx = np.nonzero(m)[0]
                cmask[idx] = True
                ccap[idx] = k
        stay = prev & cmask
        p[stay] = x[stay]  # resting nodes keep their place (static friction)
        self._cmask, self._nu, self._ccap = cmask, nu, ccap
        self._project_capsule_contacts_reference(p, x_side=x)
        self._stick = cmask.copy()
        self._lifted = lifted & ~cmask  # until it touches the bar again
        self._slid = np.zeros(N, dtype=bool)
        wk = self._w.copy()
        wk[cmask] = 0.0
        self._wk = wk
        self._contact_N = np.zeros(N)

    def _project_capsule_contacts(self, p: NDArray[np.float64], idx: NDArray[np.intp] | None = None,
                                  x_side: NDArray[np.float64] | None = None) -> None:
        """Compiled :meth:`_project_capsule_contacts_reference` (:func:`wire_kernels.project_capsule_contacts`)."""
        idx = np.nonzero(self._cmask)[0] if idx is None else idx
        project_capsule_contacts(p, np.asarray(idx, dtype=np.int64), self._ccap, self._cap_a, self._cap_ab, self._cap_ab2,
                                 self._cap_R, self._radius, self._nu, p if x_side is None else x_side, x_side is not None)

    def _project_capsule_contacts_reference(self, p: NDArray[np.float64], idx: NDArray[np.intp] | None = None,
                                            x_side: NDArray[np.float64] | None = None) -> None:
        """Put contact nodes (all, or ``idx``) on their capsule's contact surface and refresh ν.

        ``x_side`` (N, 3): positions at the substep start; a node predicted deep inside the bar
        (closer than half its radius to the axis) leaves on the side it came from, never through."""
        if idx is None:
            idx = np.nonzero(self._cmask)[0]
        if not len(idx):
            return
        for k in np.unique(self._ccap[idx]):
            sel = idx[self._ccap[idx] == k]
            a, ab, ab2, R = self._cap_a[k], self._cap_ab[k], float(self._cap_ab2[k]), float(self._cap_R[k])
            t = np.clip((p[sel] - a) @ ab / ab2, 0.0, 1.0)
            c = a + t[:, None] * ab
            dv = p[sel] - c
            dist = np.linalg.norm(dv, axis=1)
            if x_side is not None:
                tx0 = np.clip((x_side[sel] - a) @ ab / ab2, 0.0, 1.0)
                dvx = x_side[sel] - (a + tx0[:, None] * ab)
                # deep inside, or on the far side of where it came from: it leaves on its own side
                deep = (dist < 0.5 * R) | (np.einsum("ij,ij->i", dv, dvx) < 0.0)
                if deep.any():
                    dv[deep] = dvx[deep]
                    dist[deep] = np.linalg.norm(dv[deep], axis=1)
            dist = np.maximum(dist, 1e-12)
            nrm = dv / dist[:, None]
            self._nu[sel] = nrm
            p[sel] = c + (R + self._radius[sel])[:, None] * nrm

    def _contact_forces(self, p: NDArray[np.float64], h: float, f_ext: NDArray[np.float64],
                        idx: NDArray[np.intp]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Compiled :meth:`_contact_forces_reference` (:func:`wire_kernels.contact_forces`)."""
        free = self._free_anchor
        return contact_forces(p, self._mu, h, idx.astype(np.int64), self._m, self._nu, self._rest, self._wk,
                              self.params.axial_stiffness_n, self.params.gravity_mps2,
                              self.params.anchor_mass_kg if free else 0.0, f_ext if free else np.zeros(3))

    def _contact_forces_reference(self, p: NDArray[np.float64], h: float, f_ext: NDArray[np.float64],
                                  idx: NDArray[np.intp]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Bar reaction on contact nodes ``idx`` from the segment tensions, gravity (and the free
        anchor's external force): normal N (K,) [N] (> 0 while the wire presses on the bar), the
        tangential force F_t (K, 3) [N] that static friction must cancel, and the tangential
        stiffness k (K,) [N/m] of the node's two segments (axial EA/r, transverse T/l)."""
        d = p[1:] - p[:-1]
        ln = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-12)
        T = np.maximum(self._mu, 0.0) / (h * h)
        n = d / ln[:, None]
        tn = T[:, None] * n  # T_k n_k (N-1, 3)
        F = np.zeros((len(idx), 3))
        has_out = idx < len(p) - 1
        F[has_out] += tn[idx[has_out]]
        has_in = idx > 0
        F[has_in] -= tn[idx[has_in] - 1]
        mass = self._m[idx].copy()
        last = idx == len(p) - 1
        if last.any() and self._free_anchor:
            mass[last] += self.params.anchor_mass_kg
            F[last] += f_ext
        F[:, 2] -= mass * self.params.gravity_mps2
        nu = self._nu[idx]
        fn = np.einsum("ij,ij->i", F, nu)
        Ft = F - fn[:, None] * nu
        ft = np.linalg.norm(Ft, axis=1)
        sdir = Ft / np.maximum(ft, 1e-15)[:, None]
        # stiffness of the wire on either side up to the next node that does not move (pin, exit,
        # kinematic anchor): EA / L for the axial part, T / l for the transverse part
        EA = self.params.axial_stiffness_n
        cum = np.concatenate([[0.0], np.cumsum(self._rest)])
        fixed = np.nonzero(self._wk == 0.0)[0]
        j = np.searchsorted(fixed, idx)
        prev = np.where(j > 0, fixed[np.maximum(j - 1, 0)], 0)
        j2 = np.searchsorted(fixed, idx, side="right")
        nxt = np.where(j2 < len(fixed), fixed[np.minimum(j2, len(fixed) - 1)], len(p) - 1)
        L_in = np.maximum(cum[idx] - cum[prev], 1e-6)
        L_out = np.maximum(cum[nxt] - cum[idx], 1e-6)
        k = np.zeros(len(idx))
        for sel, seg, L in ((has_out, idx[has_out], L_out[has_out]), (has_in, idx[has_in] - 1, L_in[has_in])):
            c2 = np.einsum("ij,ij->i", n[seg], sdir[sel]) ** 2
            k[sel] += EA / L * c2 + T[seg] / ln[seg] * (1.0 - c2)
        return -fn, Ft, k

    def _capsule_friction(self, p: NDArray[np.float64], h: float, f_ext: NDArray[np.float64]) -> bool:
        """Compiled :meth:`_capsule_friction_reference` (:func:`wire_kernels.capsule_friction`, with
        :func:`wire_kernels.slide_capstan_runs` for :meth:`_slide_capstan_runs_reference`)."""
        if not self._cmask.any():
            return False
        P = self.params
        free = self._free_anchor
        return capsule_friction(p, h, f_ext if free else np.zeros(3), P.anchor_mass_kg if free else 0.0, self._m, self._w,
                                self._wk, self._nu, self._rest, self._mu, self._cmask, self._stick, self._lifted, self._ccap,
                                self._contact_N, self._sliding, self._slid, self._cap_a, self._cap_ab, self._cap_ab2,
                                self._cap_R, self._radius, P.axial_stiffness_n, P.gravity_mps2, P.friction_static,
                                P.friction_dynamic, P.friction_tolerance_n)

    def _capsule_friction_reference(self, p: NDArray[np.float64], h: float, f_ext: NDArray[np.float64]) -> bool:
        """Coulomb's law on the pinned contact nodes after a chain solve; returns whether any moved.

        A node the wire pulls off the bar (N ≤ 0) becomes free. A pinned node whose tangential
        force exceeds μ N (μ_s when it was at rest, μ_d while sliding) slides along that force by
        (|F_t| − μ_d N) / k (half of it: neighbours slide too), at most a quarter segment per pass,
        and stays pinned at its new place. A run of pinned nodes therefore holds tension ratios up
        to ≈ e^{μ θ} across its wrap angle θ (the capstan) and slips beyond.
        """
        idx = np.nonzero(self._cmask)[0]
        if not len(idx):
            return False
        P = self.params
        N, Ft, k = self._contact_forces(p, h, f_ext, idx)
        self._contact_N[idx] = np.maximum(N, 0.0)
        lift = N <= 0.0
        mu = np.where(self._sliding[idx] | self._slid[idx], P.friction_dynamic, P.friction_static)
        ft = np.linalg.norm(Ft, axis=1)
        slip = ~lift & (ft > mu * N + self.params.friction_tolerance_n)
        if not lift.any() and not slip.any():
            return False
        if lift.any():
            free = idx[lift]
            self._cmask[free] = False
            self._stick[free] = False
            self._lifted[free] = True
            self._nu[free] = 0.0
            self._ccap[free] = -1
            self._contact_N[free] = 0.0
            self._wk[free] = self._w[free]
        moved_runs = self._slide_capstan_runs_reference(p, h) if not lift.any() else np.zeros(0, dtype=np.intp)
        if len(moved_runs):
            slip &= ~np.isin(idx, moved_runs)
        if slip.any():
            js = idx[slip]
            ds = 0.5 * (ft[slip] - P.friction_dynamic * N[slip]) / np.maximum(k[slip], 1e-9)
            ds = np.minimum(ds, 0.25 * self._rest[np.minimum(js, len(self._rest) - 1)])
            p[js] += (ds / np.maximum(ft[slip], 1e-15))[:, None] * Ft[slip]
            self._project_capsule_contacts_reference(p, js)
            self._slid[js] = True
        return bool(lift.any() or slip.any() or len(moved_runs))

    def _slide_capstan_runs_reference(self, p: NDArray[np.float64], h: float) -> NDArray[np.intp]:
        """Capstan law on every run a..b of pinned nodes on one capsule: with T_A, T_B the tensions
        entering and leaving it and θ the angle the wire turns through over the run, the run holds
        while T_B ≤ e^{μ θ} T_A and T_A ≤ e^{μ θ} T_B (μ_s at rest, μ_d sliding). Otherwise the whole
        run slides along its own path toward the tighter side by δ, chosen from the two legs'
        stiffness EA / L so that the ratio comes back to e^{μ_d θ} (at most half a segment a pass).
        Returns the nodes moved."""
        idx = np.nonzero(self._cmask)[0]
        N = len(p)
        if len(idx) < 2:
            return np.zeros(0, dtype=np.intp)
        P = self.params
        EA = P.axial_stiffness_n
        T = np.maximum(self._mu, 0.0) / (h * h)
        br = np.nonzero((np.diff(idx) > 1) | (np.diff(self._ccap[idx]) != 0))[0]
        starts = np.concatenate([[idx[0]], idx[br + 1]])
        ends = np.concatenate([idx[br], [idx[-1]]])
        cum = np.concatenate([[0.0], np.cumsum(self._rest)])
        # legs reach to the truly fixed nodes (exit, kinematic anchor): the pins beyond slide too
        fixed = np.nonzero(self._w == 0.0)[0]
        moved: list[NDArray[np.intp]] = []
        for a, b in zip(starts.tolist(), ends.tolist()):
            if a < 1 or b > N - 2 or b - a < 1:
                continue
            seg = p[a : b + 2] - p[a - 1 : b + 1]  # segments a-1 .. b
            sl = np.sqrt(np.einsum("ij,ij->i", seg, seg))
            nn = seg / np.maximum(sl, 1e-12)[:, None]
            cosines = np.clip(np.einsum("ij,ij->i", nn[:-1], nn[1:]), -1.0, 1.0)
            # libm's acos (numpy's arccos is a SIMD one on some CPUs), summed by numpy
            theta = float(np.fromiter(map(math.acos, cosines.tolist()), np.float64, len(cosines)).sum())
            TA, TB = float(T[a - 1]), float(T[b])
            sliding = bool(self._sliding[a : b + 1].any() or self._slid[a : b + 1].any())
            bs = math.exp((P.friction_dynamic if sliding else P.friction_static) * theta)
            bd = math.exp(P.friction_dynamic * theta)
            tol = P.friction_tolerance_n
            if TB <= bs * TA + tol and TA <= bs * TB + tol:
                continue
            before = fixed[fixed < a]
            after = fixed[fixed > b]
            LA = cum[a] - cum[int(before[-1]) if len(before) else 0]
            LB = (cum[int(after[0])] if len(after) else cum[-1]) - cum[b]
            kA, kB = EA / max(LA, 1e-6), EA / max(LB, 1e-6)
            if TB > bs * TA:
                delta = (TB - bd * TA) / (kB + bd * kA)  # toward b (the anchor side)
            else:
                delta = -(TA - bd * TB) / (kA + bd * kB)  # toward a (the exit side)
            lim = 0.5 * float(sl.min())
            delta = max(-lim, min(lim, delta))
            s = np.concatenate([[0.0], np.cumsum(sl)])
            path = p[a - 1 : b + 2].copy()
            tgt = s[1:-1] + delta
            p[a : b + 1] = np.stack([np.interp(tgt, s, path[:, c]) for c in range(3)], axis=1)
            run = np.arange(a, b + 1)
            self._project_capsule_contacts_reference(p, run)
            self._slid[run] = True
            moved.append(run)
        return np.concatenate(moved) if moved else np.zeros(0, dtype=np.intp)

    # ------------------------------------------------------------------ contacts
    def _collide(self, p: NDArray[np.float64], x_start: NDArray[np.float64], friction: bool) -> None:
        dyn = self._dyn_contact
        self._near_mask = np.zeros(len(p), dtype=bool)
        for prim in self._near_obstacles:
            if isinstance(prim, Capsule):
                self._collide_capsule(p, x_start, prim, dyn, friction)
            elif isinstance(prim, Box):
                self._collide_box(p, x_start, prim, dyn, friction)
            else:
                self._collide_plane(p, x_start, prim, dyn, friction)

    def _apply_friction(self, p, x_start, idx, normal, depth) -> None:
        if not len(idx):
            return
        P = self.params
        disp = p[idx] - x_start[idx]
        tang = disp - np.einsum("ij,ij->i", disp, normal)[:, None] * normal
        tl = np.linalg.norm(tang, axis=1)
        static = tl < P.friction_static * depth
        scale = np.where(static, 1.0, np.minimum(P.friction_dynamic * depth / np.maximum(tl, 1e-15), 1.0))
        p[idx] -= scale[:, None] * tang

    def _collide_capsule(self, p, x_start, c: Capsule, dyn, friction: bool) -> None:
        """Compiled :meth:`_collide_capsule_reference` (:func:`wire_kernels.collide_capsule`), in place."""
        P = self.params
        collide_capsule(p, c.p0_world, c.p1_world, c.radius_m, self._radius, float(self._radius.max()),
                        float(self._rest.max()), P.self_contact_margin_m, P.diameter_m, dyn, self._cmask, self._wk,
                        self._near_mask)

    def _collide_capsule_reference(self, p, x_start, c: Capsule, dyn, friction: bool) -> None:
        """Numpy reference of :meth:`_collide_capsule`: push the unpinned nodes and the segment
        interiors out of the capsule (frictionless), mark the nodes near it for the self-contact."""
        a, b = c.p0_world, c.p1_world
        ab = b - a
        ab2 = float(ab @ ab)
        R = c.radius_m
        r_max = float(self._radius.max())
        seg_max = float(self._rest.max())
        # quick reject on the capsule's bounding sphere
        mid = 0.5 * (a + b)
        reach = 0.5 * math.sqrt(ab2) + R + seg_max + r_max
        dm = p - mid
        near = np.nonzero(np.einsum("ij,ij->i", dm, dm) < reach * reach)[0]
        if not len(near):
            return
        # nodes
        pn = p[near]
        t = np.clip((pn - a) @ ab / ab2, 0.0, 1.0)
        dv = pn - (a + t[:, None] * ab)
        dist = np.sqrt(np.einsum("ij,ij->i", dv, dv))
        self._near_mask[near[dist < R + self.params.self_contact_margin_m]] = True
        pen = R + self._radius[near] - dist
        m = (pen > 0.0) & dyn[near] & ~self._cmask[near]  # contact nodes are handled in the chain solve
        if m.any():
            hit = near[m]
            nrm = self._normals(dv[m], dist[m], ab)
            p[hit] += pen[m, None] * nrm  # frictionless: capsule friction is Coulomb's law on the pinned nodes
        # segment interiors (a segment bridging over the bar with both nodes outside): both
        # endpoints must then lie within R + segment length of the axis
        close = np.zeros(len(p), dtype=bool)
        close[near[dist < R + seg_max + r_max]] = True
        # a chord between two nodes resting on the bar is the discretised wrap itself, not a bridge
        on = self._cmask
        si = np.nonzero(close[:-1] & close[1:] & ~(on[:-1] & on[1:]))[0]
        if not len(si):
            return
        p0, p1 = p[si], p[si + 1]
        aa = np.broadcast_to(a, p0.shape)
        bb = np.broadcast_to(b, p0.shape)
        s, tt = closest_points_segments(p0, p1, aa, bb)
        cp = p0 + s[:, None] * (p1 - p0)
        dv = cp - (a + tt[:, None] * ab)
        dist = np.sqrt(np.einsum("ij,ij->i", dv, dv))
        pen = R + 0.5 * self.params.diameter_m - dist
        m = (s > 0.02) & (s < 0.98) & (pen > 0.0)
        if not m.any():
            return
        si, s, dv, dist, pen = si[m], s[m], dv[m], dist[m], pen[m]
        nrm = self._normals(dv, dist, ab)
        w0, w1 = self._wk[si], self._wk[si + 1]
        # a segment touching next to its fixed end would lever its free node by pen / s: bound the
        # lever (each node moves at most ≈ 4 × the penetration)
        den = np.maximum((1 - s) ** 2 * w0 + s**2 * w1, 0.25 * np.maximum(w0, w1))
        lam = np.where(den > 0, pen / np.maximum(den, 1e-18), 0.0)
        acc = np.zeros((len(p), 3))
        cnt = np.zeros(len(p))
        np.add.at(acc, si, ((1 - s) * w0 * lam)[:, None] * nrm)
        np.add.at(acc, si + 1, (s * w1 * lam)[:, None] * nrm)
        np.add.at(cnt, si, 1.0)
        np.add.at(cnt, si + 1, 1.0)
        sel = cnt > 0
        p[sel] += acc[sel] / cnt[sel, None]

    @staticmethod
    def _normals(dv: NDArray[np.float64], dist: NDArray[np.float64], axis: NDArray[np.float64]) -> NDArray[np.float64]:
        nrm = dv / np.maximum(dist, 1e-12)[:, None]
        bad = dist < 1e-9
        if bad.any():  # pragma: no cover - degenerate  # on the axis: push perpendicular to it, upward when possible
            up = np.array([0.0, 0.0, 1.0])
            perp = up - (up @ axis) / (axis @ axis) * axis
            if np.linalg.norm(perp) < 1e-6:
                perp = np.array([1.0, 0.0, 0.0])
            nrm[bad] = perp / np.linalg.norm(perp)
        return nrm

    def _collide_box(self, p, x_start, bx: Box, dyn, friction: bool) -> None:
        """Compiled :meth:`_collide_box_reference` (:func:`wire_kernels.collide_box`), in place."""
        P = self.params
        collide_box(p, x_start, bx.center_world, bx.R_world_box, bx.half_size_m, self._radius, dyn, friction,
                    P.friction_static, P.friction_dynamic)

    def _collide_plane(self, p, x_start, pl: Plane, dyn, friction: bool) -> None:
        """Compiled :meth:`_collide_plane_reference` (:func:`wire_kernels.collide_plane`), in place."""
        P = self.params
        collide_plane(p, x_start, pl.normal_world, pl.offset_m, self._radius, dyn, friction,
                      P.friction_static, P.friction_dynamic)

    def _collide_box_reference(self, p, x_start, bx: Box, dyn, friction: bool) -> None:
        """Numpy reference of :meth:`_collide_box`: project the dynamic nodes out of the box inflated
        by their radius, then (``friction``) the displacement friction."""
        Rw = bx.R_world_box
        hs = bx.half_size_m
        loc = (p - bx.center_world) @ Rw
        r = self._radius
        outside_far = np.any(np.abs(loc) > hs + r[:, None], axis=1)
        cand = np.nonzero(~outside_far & dyn)[0]
        if not len(cand):
            return
        lc = loc[cand]
        q = np.clip(lc, -hs, hs)
        d = lc - q
        dist = np.linalg.norm(d, axis=1)
        inside = dist < 1e-12
        nrm_l = np.zeros_like(lc)
        pen = np.zeros(len(cand))
        out = ~inside
        nrm_l[out] = d[out] / dist[out, None]
        pen[out] = r[cand][out] - dist[out]
        if inside.any():
            gap = hs - np.abs(lc[inside])
            ax = np.argmin(gap, axis=1)
            sgn = np.sign(lc[inside, ax])
            sgn[sgn == 0] = 1.0
            nl = np.zeros((inside.sum(), 3))
            nl[np.arange(len(ax)), ax] = sgn
            nrm_l[inside] = nl
            pen[inside] = gap[np.arange(len(ax)), ax] + r[cand][inside]
        m = pen > 0
        if not m.any():
            return
        idx = cand[m]
        nrm = nrm_l[m] @ Rw.T
        p[idx] += pen[m, None] * nrm
        if friction:
            self._apply_friction(p, x_start, idx, nrm, pen[m])

    def _collide_plane_reference(self, p, x_start, pl: Plane, dyn, friction: bool) -> None:
        """Numpy reference of :meth:`_collide_plane`."""
        n = pl.normal_world
        pen = self._radius - (p @ n - pl.offset_m)
        idx = np.nonzero((pen > 0) & dyn)[0]
        if not len(idx):
            return
        p[idx] += pen[idx, None] * n
        if friction:
            self._apply_friction(p, x_start, idx, np.broadcast_to(n, (len(idx), 3)), pen[idx])

    #: up to this many candidate segments the self-contact pairs are found by brute force, above by a k-d tree
    _SELF_CONTACT_BRUTE_MAX = 48

    def _self_contact(self, p: NDArray[np.float64]) -> None:
        """Compiled :meth:`_self_contact_reference` (:func:`wire_kernels.self_contact`), in place."""
        P = self.params
        self_contact(p, self._near_mask, self._w, self._wk, self._rest, self._cmask, self._stick, self._lifted, self._nu,
                     self._ccap, P.self_contact_thickness_m, self._hook_contact_radius_m(), P.diameter_m, P.hook_exclusion_m,
                     self._SELF_CONTACT_BRUTE_MAX)

    def _self_contact_reference(self, p: NDArray[np.float64]) -> None:
        """Numpy reference of :meth:`_self_contact`: segment–segment contact between non-adjacent
        segments near a capsule, then the anchor's hook against the rest of the wire."""
        P = self.params
        w = self._wk
        M = len(p) - 1
        seg_ids = np.nonzero(self._near_mask[:-1] | self._near_mask[1:])[0]
        if M >= 3 and len(seg_ids) >= 3:
            thick = P.self_contact_thickness_m
            mids = 0.5 * (p[seg_ids + 1] + p[seg_ids])
            dseg = p[seg_ids + 1] - p[seg_ids]
            seg_len = np.sqrt(np.einsum("ij,ij->i", dseg, dseg))
            rad = float(seg_len.max()) + thick
            if len(seg_ids) > self._SELF_CONTACT_BRUTE_MAX:
                pairs = cKDTree(mids).query_pairs(rad, output_type="ndarray")
            else:  # brute force is cheaper than building a tree for a few segments
                dd = mids[:, None, :] - mids[None, :, :]
                ii, jj = np.nonzero(np.triu((dd * dd).sum(axis=2) < rad * rad, k=2))
                pairs = np.stack([ii, jj], axis=1)
            if len(pairs):
                i, j = seg_ids[pairs[:, 0]], seg_ids[pairs[:, 1]]
                keep = np.abs(i - j) >= 2
                i, j = i[keep], j[keep]
                if len(i):
                    self._push_segments(p, i, j, thick)
        # hook on the anchor against the rest of the wire
        hook_r = self._hook_contact_radius_m()
        if hook_r > 0 and M >= 2:
            arc_from_anchor = np.cumsum(self._rest[::-1])[::-1]  # wire from segment k's start to the anchor
            far = np.nonzero(arc_from_anchor - self._rest > P.hook_exclusion_m)[0]
            if len(far):
                a, b = p[far], p[far + 1]
                t = point_segment_param(p[-1], a, b)
                cp = a + t[:, None] * (b - a)
                dv = p[-1] - cp
                dist = np.linalg.norm(dv, axis=1)
                pen = hook_r + 0.5 * P.diameter_m - dist
                m = pen > 0
                if m.any():
                    k, t, dv, dist, pen = far[m], t[m], dv[m], dist[m], pen[m]
                    nrm = dv / np.maximum(dist, 1e-12)[:, None]
                    if w[-1] > 0.0:
                        # free anchor: the wire it meets is held by tension and the bar, so only
                        # the hook moves (the deepest contact decides; the others follow)
                        worst = int(np.argmax(pen))
                        p[-1] += pen[worst] * nrm[worst]
                    else:
                        # kinematic anchor (a flying drone): it pushes the wire aside, also wire
                        # resting on a bar (a pinned node it pushes is unpinned)
                        w0, w1 = self._w[k], self._w[k + 1]
                        pushed = np.unique(np.concatenate([k, k + 1]))
                        pushed = pushed[self._cmask[pushed]]
                        if len(pushed):
                            self._cmask[pushed] = False
                            self._stick[pushed] = False
                            self._lifted[pushed] = True
                            self._nu[pushed] = 0.0
                            self._ccap[pushed] = -1
                            self._wk[pushed] = self._w[pushed]
                        den = np.maximum((1 - t) ** 2 * w0 + t**2 * w1, 0.25 * np.maximum(w0, w1))
                        lam = np.where(den > 0, pen / np.maximum(den, 1e-18), 0.0)
                        np.add.at(p, k, -((1 - t) * w0 * lam)[:, None] * nrm)
                        np.add.at(p, k + 1, -(t * w1 * lam)[:, None] * nrm)

    def _push_segments(self, p, i, j, thick: float) -> None:
        w = self._wk
        s, t = closest_points_segments(p[i], p[i + 1], p[j], p[j + 1])
        cp = p[i] + s[:, None] * (p[i + 1] - p[i])
        cq = p[j] + t[:, None] * (p[j + 1] - p[j])
        dv = cp - cq
        dist = np.linalg.norm(dv, axis=1)
        pen = thick - dist
        m = pen > 0
        if not m.any():
            return
        i, j, s, t, dv, dist, pen = i[m], j[m], s[m], t[m], dv[m], dist[m], pen[m]
        nrm = dv / np.maximum(dist, 1e-12)[:, None]
        bad = dist < 1e-12
        if bad.any():
            nrm[bad] = np.array([0.0, 0.0, 1.0])
        wi0, wi1, wj0, wj1 = w[i], w[i + 1], w[j], w[j + 1]
        den = (1 - s) ** 2 * wi0 + s**2 * wi1 + (1 - t) ** 2 * wj0 + t**2 * wj1
        den = np.maximum(den, 0.25 * np.maximum(np.maximum(wi0, wi1), np.maximum(wj0, wj1)))
        lam = np.where(den > 0, pen / np.maximum(den, 1e-18), 0.0)
        acc = np.zeros_like(p)
        cnt = np.zeros(len(p))
        for idx, wt, sign in ((i, (1 - s) * wi0, 1.0), (i + 1, s * wi1, 1.0), (j, (1 - t) * wj0, -1.0), (j + 1, t * wj1, -1.0)):
            np.add.at(acc, idx, (sign * wt * lam)[:, None] * nrm)
            np.add.at(cnt, idx, 1.0)
        sel = cnt > 0
        p[sel] += acc[sel] / cnt[sel, None]


def _sagging_polyline(pe: NDArray[np.float64], pa: NDArray[np.float64], L: float, n: int) -> NDArray[np.float64]:
    """n points from pe to pa whose polyline length is ≈ L, sagging in -z (a parabola) if L > chord."""
    u = np.linspace(0.0, 1.0, n)
    line = pe[None, :] + u[:, None] * (pa - pe)[None, :]
    chord = float(np.linalg.norm(pa - pe))
    if L <= chord * (1 + 1e-9) or n < 3:
        return line
    down = np.array([0.0, 0.0, -1.0])
    if chord > 1e-9:
        e = (pa - pe) / chord
        down = down - (down @ e) * e
        down = down / np.linalg.norm(down) if np.linalg.norm(down) > 1e-6 else np.array([1.0, 0.0, 0.0])
    shape = 4.0 * u * (1.0 - u)

    def length(depth: float) -> float:
        pts = line + depth * shape[:, None] * down
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    lo, hi = 0.0, max(L, 1e-3)
    while length(hi) < L:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if length(mid) < L else (lo, mid)
    # resample by arc length so that every segment starts at its rest length
    uf = np.linspace(0.0, 1.0, 40 * n)
    fine = pe[None, :] + uf[:, None] * (pa - pe)[None, :] + 0.5 * (lo + hi) * (4.0 * uf * (1.0 - uf))[:, None] * down
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, fine[:, k]) for k in range(3)], axis=1)


def measure_wire_steps_per_s(
    n_wires: int = 1, n_nodes: int = 126, steps: int = 300, dt: float = 0.002, params: WireParams | None = None
) -> dict[str, float]:
    """Benchmark (not asserted): ``n_wires`` 5 m wires draped over a 4 cm bar, stepped ``steps`` times.

    Returns ``steps_per_s`` (outer steps of all wires together per wall second), ``real_time_factor``
    (= steps_per_s · dt), ``n_nodes`` and ``substeps``.
    """
    P = params if params is not None else WireParams()
    wires = []
    for k in range(n_wires):
        y = 0.5 * k
        bar = Capsule(np.array([0.0, y - 1.0, 1.5]), np.array([0.0, y, 1.5]), 0.02)  # along y
        pe = np.array([1.0, y - 0.5, 0.3])
        pa = np.array([-0.6, y - 0.5, 0.2])
        # over the bar (across it), resampled to the rest length so that it starts unstretched
        fine = np.vstack([np.linspace(pe, [0.03, y - 0.5, 1.535], 200), np.linspace([-0.03, y - 0.5, 1.535], pa, 200)])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
        nodes = np.stack([np.interp(np.linspace(0.0, s[-1], n_nodes), s, fine[:, c]) for c in range(3)], axis=1)
        L = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
        wires.append(Wire(n_nodes, P, pe, pa, paid_out_m=L, nodes_world=nodes, obstacles=[bar, Plane()]))
    for wi in wires:  # warm-up
        wi.step(dt, wi.nodes_world[0], wi.p_world_anchor)
    t0 = time.perf_counter()
    for _ in range(steps):
        for wi in wires:
            wi.step(dt, wi._pe, wi._pa)
    el = time.perf_counter() - t0
    sps = steps / el
    return {"steps_per_s": sps, "real_time_factor": sps * dt, "n_nodes": float(n_nodes), "substeps": float(P.substeps)}


__all__ = [
    "Box",
    "Capsule",
    "Plane",
    "Primitive",
    "Wire",
    "WireParams",
    "closest_points_segments",
    "measure_wire_steps_per_s",
    "point_segment_param",
]

if __name__ == "__main__":  # pragma: no cover
    for nw in (1, 4):
        print(nw, measure_wire_steps_per_s(nw))
