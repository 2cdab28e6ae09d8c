"""Simulated RealSense D455: aligned RGB + z-depth rendered by MuJoCo, with D455-like stereo noise.

Rendering is headless through EGL: this module sets ``MUJOCO_GL=egl`` unless the caller chose a
backend (software Mesa on a CPU machine; the Debian packages ``libegl1`` and ``libgl1-mesa-dri``
must be installed — OSMesa is not used). Shadows, reflections, fog and multisampling are off for speed.

One RGB-D frame is one scene render: :meth:`D455Camera.render` draws the scene once
(``mjv_updateScene`` → ``mjr_render``) and reads the colour and depth buffers of that same pass with
one ``mjr_readPixels``, into buffers reused across frames (the returned images are fresh copies).
The depth buffer (reversed Z, ``mjDEPTH_ZEROFAR``) is turned into metric z-depth with the formula of
``mujoco.Renderer`` (float64, znear/zfar = ``vis.map.znear/zfar · stat.extent``, rows flipped), so
``rgb`` equals ``mujoco.Renderer``'s RGB render and ``depth_m`` its depth render where something is
seen. Two things of the RGB pass differ from the Renderer's separate depth pass (drawn in
segmentation mode): the skybox writes depth — it is a prism ≈ 0.7·zfar from the camera, so a pixel
whose ray reaches it (:data:`SKYBOX_RADIUS_FRACTION`, :data:`SKY_MARGIN`; ≈ 0.6955·zfar = 69.6 m in
the built scenes, beyond the range gate of ≤ 50 m) counts as seeing nothing, and geometry behind it
is hidden by the sky in the RGB image anyway — and transparent geoms (alpha < 1; none in the built
scenes) do not write depth, so depth sees through them. :meth:`D455Camera.render_depth_true` (labels,
tests) still renders depth in segmentation mode, as ``mujoco.Renderer`` does.

Frames and units: images are (H, W) row-major, pixel (v, u) = (row, column), OpenCV pixel-centre
convention (see :mod:`flyanchor.sensors`). ``depth_m`` is z-depth along the optical
axis [m], float32, 0 = invalid. MuJoCo's depth render is already z-depth (distance to the image
plane, not ray length) — verified by the tests against a plane at a known distance.
``T_world_camera`` is the optical frame (x right, y down, z forward) in the world.

Intrinsics: read back from the compiled model's camera (``focalpixel``/``sensorsize`` when set,
else ``fovy`` with square pixels, where MuJoCo derives the horizontal FOV from the aspect ratio:
848×480 at fovy 58° would give ≈ 88.5°), expressed with ``CameraIntrinsics.from_fov``. The builder
sets ``focalpixel`` so that the render matches ``from_fov(848, 480, 87, 58)`` exactly
(fx ≈ 446.9 px, fy ≈ 433.0 px).

Noise (the D455 datasheet model reused from :func:`flyanchor.synthetic.raycast.d455_depth_sigma`):
``σ_z = z² · σ_sub / (fx · B)``; pixels whose noisy depth lies outside [min_range_m, max_range_m],
that see nothing, or that lie on a depth edge (dropped with ``edge_dropout_prob``) are 0.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from flyanchor.sensors import CameraIntrinsics, RgbdFrame  # noqa: E402
from flyanchor.sim.mjcf import CAMERA_GEOM_GROUPS, D455_CAMERA_NAME, SceneIndex, T_world_camera_optical  # noqa: E402
from flyanchor.sim.scenario import DepthNoiseSpec  # noqa: E402
from flyanchor.synthetic.raycast import d455_depth_sigma  # noqa: E402
from flyanchor.validate import check_int_at_least, check_positive  # noqa: E402

#: MuJoCo draws the skybox (after the opaque geoms, depth writes on) as its built-in cylinder — a
#: prism of ``vis.quality.numslices`` sides — of radius and half-height this fraction of zfar around
#: the camera: its nearest point is ``0.7 · cos(π / numslices) · zfar`` away.
SKYBOX_RADIUS_FRACTION = 0.7
#: Relative margin below the skybox's nearest distance under which a pixel of the single-pass
#: render sees geometry (float rounding of the ray length is ~1e-6).
SKY_MARGIN = 1e-4
#: Pixels whose z-depth [m] is at least this fraction of zfar see nothing (the depth buffer's clear
#: value maps to zfar).
FAR_FRACTION = 0.999
#: Maximum number of geoms of the camera's scene (model geoms + the ``scene_hook``'s extra geoms).
MAX_SCENE_GEOMS = 10000


@dataclass(frozen=True)
class RawRgbd:
    """A D455 render before its noise (:meth:`D455Camera.render_raw`), for :meth:`D455Camera.finish`.

    ``rgb`` (H, W, 3) uint8; ``z_m`` (H, W) float32 true z-depth [m]; ``hit`` (H, W) the pixels that
    see something; ``edge`` (E,) flat indices of the depth-edge pixels (with edge dropout); ``n_hit``,
    ``n_edge`` how many random draws the noise takes; ``timestamp_s`` [s]; ``T_world_camera`` (4, 4)
    the true optical camera frame → world."""

    rgb: NDArray[np.uint8]
    z_m: NDArray[np.float32]
    hit: NDArray[np.bool_]
    edge: NDArray[np.int64]
    n_hit: int
    n_edge: int
    timestamp_s: float
    T_world_camera: NDArray[np.float64]


def model_camera_intrinsics(model: mujoco.MjModel, camera_id: int, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics [px] of what MuJoCo renders for camera ``camera_id`` into a ``width`` × ``height`` image."""
    w = check_int_at_least("width", width, 1)
    h = check_int_at_least("height", height, 1)
    sensor = np.asarray(model.cam_sensorsize[camera_id], dtype=np.float64)
    if sensor[0] > 0 and sensor[1] > 0:
        f_x, f_y, p_x, p_y = (float(v) for v in model.cam_intrinsic[camera_id])
        if abs(p_x) > 1e-12 or abs(p_y) > 1e-12:
            raise ValueError(f"camera {camera_id} has an off-centre principal point {(p_x, p_y)}; only centred cameras are supported")
        fx, fy = f_x / sensor[0] * w, f_y / sensor[1] * h
    else:
        fy = 0.5 * h / math.tan(math.radians(float(model.cam_fovy[camera_id])) / 2.0)
        fx = fy  # MuJoCo: square pixels, horizontal FOV from the aspect ratio
    hfov = math.degrees(2.0 * math.atan(0.5 * w / fx))
    vfov = math.degrees(2.0 * math.atan(0.5 * h / fy))
    return CameraIntrinsics.from_fov(w, h, hfov, vfov)


def depth_edge_mask(depth_true_m: NDArray[np.floating], hit: NDArray[np.bool_], jump_m: float) -> NDArray[np.bool_]:
    """Pixels (H, W) next to a depth discontinuity: a 4-neighbour differs by more than ``jump_m`` [m],
    or one of the pair sees nothing."""
    z = np.where(hit, depth_true_m, np.float32(1e6))
    dx = np.abs(z[:, 1:] - z[:, :-1]) > jump_m
    dy = np.abs(z[1:, :] - z[:-1, :]) > jump_m
    edge = np.zeros(z.shape, dtype=bool)
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge


@njit(cache=True, nogil=True)
def _depth_hit_edges(raw: NDArray[np.float32], flip: bool, c: float, d: float, sky_z: NDArray[np.float32],
                     jump_m: np.float32, want_edges: bool) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_], int, int]:
    """The single-pass depth buffer ``raw`` (H, W) float32 (rows bottom-up when ``flip``) → z-depth
    z = float32(d / (raw + c)) (H, W) [m] (float64 arithmetic, as :meth:`D455Camera._metric_depth`),
    ``hit`` = z < ``sky_z`` (H, W), and (``want_edges``) :func:`depth_edge_mask` of (z, hit,
    ``jump_m``); returns (z, hit, edge, number of hit pixels, number of edge pixels)."""
    H, W = raw.shape
    z = np.empty((H, W), dtype=np.float32)
    hit = np.empty((H, W), dtype=np.bool_)
    for r in range(H):
        rr = H - 1 - r if flip else r
        for q in range(W):  # a plain loop: vectorised
            z[r, q] = np.float32(d / (np.float64(raw[rr, q]) + c))
    n_hit = 0
    for r in range(H):
        for q in range(W):
            h = z[r, q] < sky_z[r, q]
            hit[r, q] = h
            n_hit += h
    edge = np.zeros((H, W), dtype=np.bool_)
    n_edge = 0
    if want_edges:
        far = np.float32(1e6)
        for r in range(H):
            for q in range(W):
                h0 = hit[r, q]
                zq = z[r, q] if h0 else far
                # two pixels that both see nothing are never an edge (both hold 1e6)
                if q + 1 < W and (h0 or hit[r, q + 1]):
                    zn = z[r, q + 1] if hit[r, q + 1] else far
                    if abs(zn - zq) > jump_m:
                        edge[r, q] = True
                        edge[r, q + 1] = True
                if r + 1 < H and (h0 or hit[r + 1, q]):
                    zn = z[r + 1, q] if hit[r + 1, q] else far
                    if abs(zn - zq) > jump_m:
                        edge[r, q] = True
                        edge[r + 1, q] = True
        for r in range(H):
            for q in range(W):
                if edge[r, q]:
                    n_edge += 1
    return z, hit, edge, n_hit, n_edge


@njit(cache=True, nogil=True)
def _noisy_depth(z: NDArray[np.float32], hit: NDArray[np.bool_], noise: NDArray[np.float32], sigma_at_1m: np.float32,
                 min_range: np.float32, max_range: np.float32, edge: NDArray[np.bool_], edge_u: NDArray[np.float64],
                 edge_dropout_prob: float) -> NDArray[np.float32]:
    """:meth:`D455Camera.add_depth_noise` after its random draws: ``noise`` (n_hit,) standard normal
    float32 for the hit pixels in raster order, ``edge_u`` (n_edge,) uniform draws for the ``edge``
    pixels in raster order (a pixel is dropped when its draw is < ``edge_dropout_prob``; empty: no
    dropout). Same float32 arithmetic: z + n · (z² σ(1 m)); out of [min_range, max_range] → 0."""
    H, W = z.shape
    out = np.zeros((H, W), dtype=np.float32)
    k = 0
    e = 0
    use_edges = edge_u.shape[0] > 0
    for r in range(H):
        for q in range(W):
            ok = False
            if hit[r, q]:
                zv = z[r, q]
                v = noise[k] * (zv * zv * sigma_at_1m)
                v += zv
                k += 1
                ok = v >= min_range and v <= max_range
                if ok:
                    out[r, q] = v
            if use_edges and edge[r, q]:
                if edge_u[e] < edge_dropout_prob:
                    out[r, q] = 0.0
                e += 1
            elif not ok:
                out[r, q] = 0.0
    return out


def _owned_gl_context_class() -> type | None:
    """The GL context class of the MUJOCO_GL backend, with its ``__del__`` disabled: the camera frees
    its ``MjrContext`` (with the context current) and then the context itself, in that order, even
    when the garbage collector finalises both in one cycle. None when rendering is disabled."""
    base = getattr(mujoco, "GLContext", None)
    if not isinstance(base, type):
        return None
    return type(f"_D455{base.__name__}", (base,), {"__del__": lambda self: None})


_GL_CONTEXT_CLASS = _owned_gl_context_class()


class D455Camera:
    """Renders RGB-D frames from a MuJoCo camera (default ``d455``) at ``rate_hz``.

    ``noise``: :class:`~flyanchor.sim.scenario.DepthNoiseSpec` (σ_sub, baseline, range, edge dropout);
    ``seed``: seeds the depth-noise stream. ``geom_groups``: geom groups drawn (helpers excluded).
    Call :meth:`close` (or use as a context manager) to free the GL context.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_name: str = D455_CAMERA_NAME,
        width: int = 848,
        height: int = 480,
        rate_hz: float = 30.0,
        noise: DepthNoiseSpec | None = None,
        seed: int | None = 0,
        geom_groups: tuple[int, ...] = CAMERA_GEOM_GROUPS,
    ) -> None:
        self.model = model
        self.camera_id = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name))
        if self.camera_id < 0:
            raise ValueError(f"camera_name {camera_name!r} is not a camera of the model")
        self.camera_name = camera_name
        self.width = check_int_at_least("width", width, 1)
        self.height = check_int_at_least("height", height, 1)
        if self.width > model.vis.global_.offwidth or self.height > model.vis.global_.offheight:
            raise ValueError(
                f"width x height {self.width}x{self.height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.rate_hz = check_positive("rate_hz", rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.noise = noise if noise is not None else DepthNoiseSpec()
        self.intrinsics = model_camera_intrinsics(model, self.camera_id, self.width, self.height)
        projection = getattr(model, "cam_projection", getattr(model, "cam_orthographic", None))
        if projection is not None and int(projection[self.camera_id]) != 0:
            raise ValueError(f"camera {camera_name!r} is orthographic; the D455 model needs a perspective camera")
        self._geom_groups = tuple(geom_groups)
        self._rng = np.random.default_rng(seed)
        self._next_s = 0.0
        #: Optional callback that adds geoms to the scene after ``mjv_updateScene`` (e.g. the simulated
        #: wires, which are not MuJoCo bodies). Called with the camera's ``MjvScene``.
        self.scene_hook: Callable[[mujoco.MjvScene], None] | None = None

        # GL context + MuJoCo render context, set up as mujoco.Renderer does (offscreen buffer,
        # reversed-Z depth read-back), so that the images match its renders.
        self._gl_context = _GL_CONTEXT_CLASS(self.width, self.height) if _GL_CONTEXT_CLASS is not None else None
        self._mjr_context: mujoco.MjrContext | None = None
        self._make_current()
        self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        self._scene = mujoco.MjvScene(model, maxgeom=MAX_SCENE_GEOMS)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_FOG):
            self._scene.flags[flag] = 0
        self._mjv_camera = mujoco.MjvCamera()
        self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_camera.fixedcamid = self.camera_id
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [1 if g in geom_groups else 0 for g in range(len(self._option.geomgroup))]
        self._option.sitegroup[:] = 0
        # Read-back buffers, reused by every frame; rows bottom-up (OpenGL) when a GL context is ours.
        self._rgb_gl = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth_gl = np.empty((self.height, self.width), dtype=np.float32)
        self._depth_f64 = np.empty((self.height, self.width), dtype=np.float64)

        # Depth-buffer value → metric z-depth, exactly as mujoco.Renderer: its float32 glFrustum
        # coefficients, transformed for reversed Z, applied in float64: z = d / (buffer + c).
        self._znear_m = float(model.vis.map.znear * model.stat.extent)
        self._zfar_m = float(model.vis.map.zfar * model.stat.extent)
        zfar, znear = np.float32(self._zfar_m), np.float32(self._znear_m)
        c_coef = np.float32(-0.5) * (-(zfar + znear) / (zfar - znear)) - np.float32(0.5)
        d_coef = np.float32(-0.5) * (-(np.float32(2) * zfar * znear) / (zfar - znear))
        self._depth_c = np.float64(c_coef)
        self._depth_d = np.float64(d_coef)
        # Per-pixel z-depth [m] (H, W) float32 from which on a pixel of the single-pass render sees
        # the skybox: its ray has reached the skybox's nearest point, less SKY_MARGIN.
        numslices = max(3, int(model.vis.quality.numslices))
        sky_ray_m = SKYBOX_RADIUS_FRACTION * math.cos(math.pi / numslices) * (1.0 - SKY_MARGIN) * self._zfar_m
        K = self.intrinsics
        x2 = ((np.arange(self.width) - K.cx) / K.fx) ** 2
        y2 = ((np.arange(self.height) - K.cy) / K.fy) ** 2
        ray_per_z = np.sqrt(1.0 + x2[None, :] + y2[:, None])
        self._sky_z_m: NDArray[np.float32] = (sky_ray_m / ray_per_z).astype(np.float32)

    @classmethod
    def from_scenario(cls, model: mujoco.MjModel, index: SceneIndex, seed: int | None = None) -> "D455Camera":
        """The D455 of a built scene (``index``: :class:`~flyanchor.sim.mjcf.SceneIndex`) with the
        scenario's size, rate and noise; ``seed`` defaults to the scenario's seed."""
        cam = index.scenario.sensors.camera
        s = seed if seed is not None else (index.scenario.seed or 0)
        return cls(model, index.camera_name, cam.width_px, cam.height_px, cam.rate_hz, cam.depth, seed=s)

    def twin(self) -> "D455Camera":
        """Another camera of the same model, size, rate, noise and geom groups, with its own GL and
        render contexts (current in the calling thread: make it there, render with it only there);
        its :meth:`render_raw` equals this one's. Its own noise stream is not seeded for use."""
        return D455Camera(self.model, self.camera_name, self.width, self.height, self.rate_hz, self.noise, seed=None,
                          geom_groups=self._geom_groups)

    # -- rate ------------------------------------------------------------------------------------------

    def due(self, t_s: float) -> bool:
        """True when a frame is due at simulation time ``t_s`` [s] (frames on a ``1/rate_hz`` grid)."""
        return t_s >= self._next_s - 1e-9

    def maybe_render(self, data: mujoco.MjData) -> RgbdFrame | None:
        """:meth:`render` if a frame is due at ``data.time``, else None."""
        return self.render(data) if self.due(float(data.time)) else None

    # -- rendering -------------------------------------------------------------------------------------

    def _make_current(self) -> None:
        if self._gl_context is not None:
            self._gl_context.make_current()

    def _draw(self, data: mujoco.MjData, *, extra_geoms: bool = True, segment: bool = False) -> None:
        """Update the scene from ``data`` (plus the ``scene_hook``'s geoms when ``extra_geoms``) and
        render it into the offscreen buffer; ``segment`` draws flat id colours (segmentation mode, as
        mujoco.Renderer uses for its depth and segmentation renders)."""
        if self._mjr_context is None:
            raise RuntimeError("the camera is closed")
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._mjv_camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        if extra_geoms and self.scene_hook is not None:
            n_model = self._scene.ngeom
            self.scene_hook(self._scene)
            if segment:
                # Segmentation mode draws only geoms with segid >= 0, and mjv_initGeom leaves segid as
                # it was (uninitialised scene memory): number the hook's geoms as mjv_updateScene does.
                for i in range(n_model, self._scene.ngeom):
                    self._scene.geoms[i].segid = i
        self._make_current()
        flags = self._scene.flags
        saved = flags.copy()
        if segment:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(self._viewport, self._scene, self._mjr_context)
        finally:
            np.copyto(flags, saved)

    def _upright(self, image_gl: NDArray) -> NDArray:
        """A fresh top-down copy of a read-back buffer ((H, W) or (H, W, 3), rows bottom-up when the
        GL context is ours, as mujoco.Renderer flips them)."""
        return (image_gl[::-1] if self._gl_context is not None else image_gl).copy()

    def _metric_depth(self) -> NDArray[np.float32]:
        """The read-back depth buffer → z-depth (H, W) float32 [m], rows top-down; nothing seen ≈ zfar."""
        raw = self._depth_gl[::-1] if self._gl_context is not None else self._depth_gl
        z64 = self._depth_f64
        np.add(raw, self._depth_c, out=z64)
        np.divide(self._depth_d, z64, out=z64)
        return z64.astype(np.float32)

    def render_rgb(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """RGB image (H, W, 3) uint8 only."""
        self._draw(data)
        mujoco.mjr_readPixels(self._rgb_gl, None, self._viewport, self._mjr_context)
        return self._upright(self._rgb_gl)

    def render_depth_true(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Noise-free z-depth (H, W) [m] of everything the camera sees (0 = nothing), no range gate.
        Simulator truth, for tests and labels only (a segmentation-mode pass, as mujoco.Renderer's
        depth render: no skybox, transparent geoms write depth; the ``scene_hook``'s geoms included)."""
        self._draw(data, segment=True)
        mujoco.mjr_readPixels(None, self._depth_gl, self._viewport, self._mjr_context)
        z = self._metric_depth()
        z[z >= FAR_FRACTION * self._zfar_m] = 0.0
        return z

    def add_depth_noise(self, depth_true_m: NDArray[np.float32], hit: NDArray[np.bool_] | None = None) -> NDArray[np.float32]:
        """Apply the D455 model to a true z-depth image (H, W) [m] → measured depth (H, W) float32 [m], 0 = invalid.

        ``hit`` (H, W) bool: the pixels that see something (default: ``depth_true_m > 0``); the
        values of ``depth_true_m`` outside it are ignored."""
        n = self.noise
        z = np.asarray(depth_true_m, dtype=np.float32)
        hit = z > 0 if hit is None else hit
        if n.enabled:
            # σ(z) = z² · σ(1 m): evaluate the shared model once, then scale in float32; noise is drawn
            # only for pixels that see something (the sky costs nothing).
            sigma_at_1m = np.float32(d455_depth_sigma(1.0, self.intrinsics.fx, subpixel_px=n.subpixel_px, baseline_m=n.baseline_m))
            idx = np.flatnonzero(hit)
            zv = z.ravel()[idx]
            noisy = self._rng.standard_normal(idx.size, dtype=np.float32)
            noisy *= zv * zv * sigma_at_1m
            noisy += zv
            out = np.zeros(z.shape, dtype=np.float32)
            out.ravel()[idx] = noisy
        else:
            out = z.copy()
        valid = hit & (out >= n.min_range_m) & (out <= n.max_range_m)
        if n.enabled and n.edge_dropout_prob > 0.0:
            edge = np.flatnonzero(depth_edge_mask(z, hit, n.edge_jump_m))
            drop = edge[self._rng.random(edge.size) < n.edge_dropout_prob]
            valid.ravel()[drop] = False
        out[~valid] = 0.0
        return out

    def render(self, data: mujoco.MjData) -> RgbdFrame:
        """Render one aligned RGB-D frame at ``data.time`` (kinematics in ``data`` must be current):
        one scene render, both buffers read back at once (see the module docstring); as
        :meth:`finish` of :meth:`render_raw`."""
        return self.finish(self.render_raw(data))

    def render_raw(self, data: mujoco.MjData) -> RawRgbd:
        """The deterministic part of :meth:`render` (the scene render, its read-back and the depth
        buffer's conversion; no random draw, no change of this camera's state): what :meth:`finish`
        — on this camera or on another one of the same model and settings — turns into the frame."""
        self._draw(data)
        mujoco.mjr_readPixels(self._rgb_gl, self._depth_gl, self._viewport, self._mjr_context)
        rgb = self._upright(self._rgb_gl)
        n = self.noise
        if n.enabled:
            edges = n.edge_dropout_prob > 0.0
            z, hit, edge, n_hit, n_edge = _depth_hit_edges(self._depth_gl, self._gl_context is not None,
                                                           float(self._depth_c), float(self._depth_d), self._sky_z_m,
                                                           np.float32(n.edge_jump_m), edges)
        else:
            z = self._metric_depth()  # sky pixels hold the skybox's depth: masked out by ``hit``
            hit, edge, n_hit, n_edge = z < self._sky_z_m, np.zeros(0, dtype=np.int64), 0, 0
        return RawRgbd(rgb=rgb, z_m=z, hit=hit, edge=edge, n_hit=int(n_hit), n_edge=int(n_edge), timestamp_s=float(data.time),
                       T_world_camera=T_world_camera_optical(self.model, data, self.camera_id))

    def finish(self, raw: RawRgbd) -> RgbdFrame:
        """The frame of a :meth:`render_raw` result: the D455 noise drawn from this camera's stream
        (in the same order as :meth:`render`), and the next frame due one period after it."""
        n = self.noise
        if n.enabled:
            noise = self._rng.standard_normal(raw.n_hit, dtype=np.float32)
            edge_u = self._rng.random(raw.n_edge) if n.edge_dropout_prob > 0.0 else np.zeros(0)
            depth = _noisy_depth(raw.z_m, raw.hit, noise, self._sigma_at_1m(), np.float32(n.min_range_m),
                                 np.float32(n.max_range_m), raw.edge, edge_u, float(n.edge_dropout_prob))
        else:
            depth = self.add_depth_noise(raw.z_m, raw.hit)
        t = raw.timestamp_s
        self._next_s = (math.floor(t / self.period_s + 1e-9) + 1.0) * self.period_s
        return RgbdFrame(rgb=raw.rgb, depth_m=depth, timestamp_s=t, T_world_camera=raw.T_world_camera,
                         intrinsics=self.intrinsics)

    def _depth_from_buffer_reference(self) -> NDArray[np.float32]:
        """Numpy reference of the depth of :meth:`render` (the read-back buffer → :func:`_depth_hit_edges`,
        :func:`_noisy_depth`): metric depth, the sky mask, :meth:`add_depth_noise`."""
        z = self._metric_depth()  # sky pixels hold the skybox's depth: masked out by ``hit``
        return self.add_depth_noise(z, z < self._sky_z_m)

    def _sigma_at_1m(self) -> np.float32:
        """σ_z at 1 m [m] of the D455 model (float32): σ(z) = z² · σ(1 m)."""
        n = self.noise
        key = (self.intrinsics.fx, n.subpixel_px, n.baseline_m)
        if getattr(self, "_sigma_key", None) != key:
            self._sigma_key = key
            self._sigma_1m = np.float32(d455_depth_sigma(1.0, self.intrinsics.fx, subpixel_px=n.subpixel_px, baseline_m=n.baseline_m))
        return self._sigma_1m

    def render_segmentation(self, data: mujoco.MjData, level: str = "geom") -> NDArray[np.int32]:
        """LABELS / ORACLE ONLY — never an input of the stack. Per-pixel ids (H, W) int32, −1 = nothing:
        ``level='geom'`` geom ids, ``'body'`` body ids (``model.geom_bodyid``)."""
        if level not in ("geom", "body"):
            raise ValueError(f"level must be 'geom' or 'body', got {level!r}")
        # Only model geoms: the hook's extra geoms (wires) have no model id to segment by.
        self._draw(data, extra_geoms=False, segment=True)
        mujoco.mjr_readPixels(self._rgb_gl, None, self._viewport, self._mjr_context)
        # IDCOLOR pixels encode segid + 1 (0 = background) as r + 256·g + 65536·b, like mujoco.Renderer.
        rgb = self._upright(self._rgb_gl).astype(np.int32)
        segimage = rgb[..., 0] | (rgb[..., 1] << 8) | (rgb[..., 2] << 16)
        lut = np.full(self._scene.ngeom + 1, -1, dtype=np.int32)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for g in self._scene.geoms[: self._scene.ngeom]:
            if g.segid >= 0 and g.objtype == geom_type:
                lut[g.segid + 1] = g.objid
        ids = lut[segimage]
        if level == "body":
            ids = np.where(ids >= 0, self.model.geom_bodyid[np.maximum(ids, 0)], -1).astype(np.int32)
        return ids

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent)."""
        gl, mjr = getattr(self, "_gl_context", None), getattr(self, "_mjr_context", None)
        self._mjr_context = None
        self._gl_context = None
        if mjr is not None:
            if gl is not None and hasattr(gl, "as_current"):
                with gl.as_current():  # restores whichever context was current
                    mjr.free()
            else:
                if gl is not None:
                    gl.make_current()
                mjr.free()
        if gl is not None:
            gl.free()

    def __del__(self) -> None:
        self.close()

    def __enter__(self) -> "D455Camera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def measure_render_ms(scenario: str = "four_frames", seed: int = 0, width: int = 848, height: int = 480, frames: int = 30) -> dict[str, float]:
    """Median wall time [ms] per frame of RGB, depth, both (one RGB-D frame incl. noise) and
    segmentation renders from the D455 of a built scene; for ``flyanchor bench`` (no asserts)."""
    from flyanchor.sim.mjcf import build_model, make_data
    from flyanchor.sim.scenario import load_scenario

    model, index = build_model(load_scenario(scenario, seed))
    data = make_data(model, index)
    out: dict[str, float] = {}
    with D455Camera(model, index.camera_name, width, height, seed=seed) as cam:
        cam.render(data)  # warm up (context, textures)
        jobs = {
            "rgb_ms": lambda: cam.render_rgb(data),
            "depth_ms": lambda: cam.render_depth_true(data),
            "rgbd_ms": lambda: cam.render(data),
            "segmentation_ms": lambda: cam.render_segmentation(data),
        }
        for key, job in jobs.items():
            times = []
            for _ in range(max(1, frames)):
                t0 = time.perf_counter()
                job()
                times.append(1e3 * (time.perf_counter() - t0))
            out[key] = statistics.median(times)
    return out
