"""The wires in the D455 image: each wire polyline drawn into a MuJoCo scene as thin capsules.

A capsule costs its tessellation (``visual/quality``: 28 slices × 16 stacks) whatever its length, so
a drawn wire costs its number of capsules. Runs of nodes that lie within ``merge_m`` [m] of the
chord between their ends are drawn as one capsule along that chord (:func:`chord_nodes`): the
union drawn is within ``merge_m`` of the union of the segment capsules (Hausdorff distance), and a
taut or hanging span of a hundred 2-cm segments becomes a few capsules. Capsules that cannot be in
the camera's view are not drawn (:func:`segments_in_view`).

Units SI; positions [m; world]."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import njit
from numpy.typing import NDArray

from flyanchor.sensors import CameraIntrinsics

#: Colour of a drawn wire (RGBA, 0–1): a light polyester braid.
WIRE_RGBA = np.array([0.85, 0.85, 0.8, 1.0], dtype=np.float32)


@njit(cache=True, nogil=True)
def _gap_to_segment(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Distance [m] of point ``p`` (3,) from the segment ``a`` → ``b`` (3,) [m]."""
    d0, d1, d2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    e0, e1, e2 = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    ll = d0 * d0 + d1 * d1 + d2 * d2
    t = 0.0
    if ll > 0.0:
        t = min(1.0, max(0.0, (e0 * d0 + e1 * d1 + e2 * d2) / ll))
    f0, f1, f2 = e0 - t * d0, e1 - t * d1, e2 - t * d2
    return math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)


@njit(cache=True, nogil=True)
def _chord_nodes(nodes: NDArray[np.float64], merge_m: float) -> NDArray[np.int64]:
    keep = np.empty(nodes.shape[0], dtype=np.int64)
    n = nodes.shape[0]
    keep[0] = 0
    m = 1
    i = 0
    while i < n - 1:
        j = i + 1  # the chord i → j holds every node between them within merge_m
        while j + 1 < n:
            ok = True
            for k in range(i + 1, j + 1):
                if _gap_to_segment(nodes[k], nodes[i], nodes[j + 1]) > merge_m:
                    ok = False
                    break
            if not ok:
                break
            j += 1
        keep[m] = j
        m += 1
        i = j
    return keep[:m]


def chord_nodes(nodes_world: NDArray[np.float64], merge_m: float) -> NDArray[np.int64]:
    """Indices (K,) of the nodes of the polyline ``nodes_world`` (N, 3) [m; world] that the drawn
    capsules run between: the first and the last node and, greedily from the first, the end of each
    longest run whose inner nodes all lie within ``merge_m`` [m] of the chord between its ends.
    ``merge_m`` 0 keeps every node."""
    if merge_m < 0.0 or not math.isfinite(merge_m):
        raise ValueError(f"merge_m must be finite and >= 0, got {merge_m!r}")
    n = len(nodes_world)
    if merge_m == 0.0 or n <= 2:
        return np.arange(n, dtype=np.int64)
    return _chord_nodes(np.ascontiguousarray(nodes_world, dtype=np.float64), float(merge_m))


def draw_wires(scene: mujoco.MjvScene, nodes_world: list[NDArray[np.float64]], radius_m: float,
               intrinsics: CameraIntrinsics, merge_m: float = 0.0) -> None:
    """Add each wire polyline of ``nodes_world`` ((N_i, 3) [m; world] each) to ``scene`` as thin capsules of
    ``radius_m`` [m] between its :func:`chord_nodes` (``merge_m`` [m]), every capsule that can be in the view
    of the scene's camera (``intrinsics``: its image), as long as the scene has room.

    A capsule whose bounding sphere lies wholly outside the view frustum (behind the near plane or
    beyond a side plane, with a 5 % wider field of view) cannot cover a pixel and is not drawn, so
    the image is the same as with every capsule drawn."""
    segs = []
    for x in nodes_world:
        if len(x) > 1:
            x = x[chord_nodes(x, merge_m)]
            segs.append((x[:-1], x[1:]))
    if not segs:
        return
    p0 = np.concatenate([a for a, _ in segs])
    p1 = np.concatenate([b for _, b in segs])
    visible = segments_in_view(p0, p1, radius_m, scene.camera[0], intrinsics)
    zero3, zero9 = np.zeros(3), np.zeros(9)
    for k in np.flatnonzero(visible):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, zero3, zero3, zero9, WIRE_RGBA)
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius_m, p0[k], p1[k])
        scene.ngeom += 1


def segments_in_view(p0_world: NDArray[np.float64], p1_world: NDArray[np.float64], radius_m: float,
                     gl_camera: mujoco.MjvGLCamera, intrinsics: CameraIntrinsics, fov_margin: float = 1.05) -> NDArray[np.bool_]:
    """Which capsules ``p0_world`` → ``p1_world`` (M, 3) [m; world] of ``radius_m`` [m] may cover a pixel
    of the camera (``gl_camera``: the scene's GL camera after ``mjv_updateScene``; ``intrinsics``: the
    image's pinhole model): (M,) bool, False only when the bounding sphere lies wholly behind the near
    plane or outside a side plane of the frustum widened by ``fov_margin`` [-]."""
    pos = np.asarray(gl_camera.pos, dtype=np.float64)
    fwd = np.asarray(gl_camera.forward, dtype=np.float64)
    up = np.asarray(gl_camera.up, dtype=np.float64)
    right = np.cross(fwd, up)
    c = 0.5 * (p0_world + p1_world) - pos
    rad = 0.5 * np.linalg.norm(p1_world - p0_world, axis=1) + radius_m + 1e-3
    x, y, z = c @ right, c @ up, c @ fwd
    K = intrinsics
    tx = fov_margin * max(K.cx, K.width - K.cx) / K.fx
    ty = fov_margin * max(K.cy, K.height - K.cy) / K.fy
    nx, ny = math.hypot(1.0, tx), math.hypot(1.0, ty)
    near = float(gl_camera.frustum_near)
    return ((z > near - rad) & ((np.abs(x) - tx * z) / nx < rad) & ((np.abs(y) - ty * z) / ny < rad))

