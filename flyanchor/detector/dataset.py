"""Domain-randomised, auto-labelled detector data from the simulator, written in the YOLO format.

Each *scene* is a random :class:`~flyanchor.sim.scenario.Scenario` (bars and frames on posts of
varied colour, radius and length; trees with branches; walls, boxes, posts, clutter; lighting; CubiX
with its helipads; drones docked on helipads or placed in flight, with thin wires to CubiX) built by
the simulator's own MJCF builder. One model is compiled per scene and rendered from several random
camera poses (distance 0.8–6 m to a focus object) through a free world camera added with
``extra_xml``. Boxes come from the geom segmentation: the visible part of each object, tiny ones
dropped. Classes: ``bar`` (geoms ``target_<j>`` of label bar), ``branch`` (label branch), ``anchor``
(every geom of a drone body).

Layout written by :func:`write_dataset` (the layout ultralytics reads)::

    DIR/images/{train,val,test}/<split>_<scene>_<view>.jpg
    DIR/labels/{train,val,test}/<same stem>.txt     # "cls cx cy w h", normalised to [0, 1]
    DIR/data.yaml                                   # path, train, val, test, names
    DIR/manifest.json                               # config, scene seeds per split, counts

Splits come from disjoint seed streams: scene ``k`` of split ``s`` is seeded with
``SeedSequence([seed, split_index, k])``, so no scene is shared between splits.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from pydantic import BaseModel, ConfigDict, Field  # noqa: E402

from flyanchor.detector import CLASS_NAMES  # noqa: E402

SPLITS: tuple[str, ...] = ("train", "val", "test")
DATASET_CAMERA_NAME = "dataset_cam"


class DatasetConfig(BaseModel):
    """Rendering and labelling settings of :func:`write_dataset` (sizes in pixels of the render)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width_px: int = Field(640, ge=64, le=1280, description="render width [px]")
    height_px: int = Field(360, ge=64, le=720, description="render height [px]")
    hfov_deg: float = Field(87.0, gt=20.0, lt=150.0, description="nominal horizontal field of view [deg] (D455: 87)")
    vfov_deg: float = Field(58.0, gt=10.0, lt=150.0, description="nominal vertical field of view [deg] (D455: 58)")
    fov_jitter_frac: float = Field(0.3, ge=0.0, le=1.0, description="fraction of views with a narrower random FOV (60–87°)")
    views_per_scene: int = Field(6, ge=1, le=50, description="camera poses rendered per compiled scene")
    distance_m: tuple[float, float] = Field((0.8, 6.0), description="camera distance to the focus object [m]")
    anchor_distance_m: tuple[float, float] = Field((0.8, 3.5), description="camera distance when the focus is a drone [m]")
    min_box_px: float = Field(6.0, ge=1.0, description="drop boxes whose shorter side is below this [px]")
    min_visible_px: int = Field(30, ge=1, description="drop objects with fewer visible pixels than this")
    jpeg_quality: int = Field(92, ge=50, le=100, description="JPEG quality of the written images")
    split_fractions: tuple[float, float, float] = Field((0.75, 0.125, 0.125), description="train / val / test share of --images")
    save_segmentation: bool = Field(False, description="also write DIR/segmentation/<split>/<stem>.npz (geom ids, geom→class, geom→instance)")


@dataclass(frozen=True)
class LabelledBox:
    """One ground-truth box: class id, ``box_xyxy`` (4,) [px, pixel-edge], visible pixel count."""

    class_id: int
    box_xyxy: tuple[float, float, float, float]
    visible_px: int


# --- random scenes ---------------------------------------------------------------------------------------


def _rgba(rng: np.random.Generator) -> tuple[float, float, float, float]:
    import colorsys

    h, s, v = rng.random(), rng.uniform(0.0, 0.95), rng.uniform(0.15, 0.98)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def _bark(rng: np.random.Generator) -> tuple[float, float, float, float]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0.02, 0.16), rng.uniform(0.15, 0.8), rng.uniform(0.12, 0.7))
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def random_scenario(rng: np.random.Generator, name: str = "detector_scene") -> Any:
    """A random, unresolved :class:`~flyanchor.sim.scenario.Scenario` around CubiX at the origin.

    0–4 bars (radius 10–60 mm, length 0.3–2.5 m, pitch ±25°, 60 % on posts), 0–2 trees with 2–6
    branches, walls / boxes, free posts, random clutter, 1–3 lights, helipads folded or unfolded and
    0–4 drones. At least one bar or branch exists and is a tie target.
    """
    from flyanchor.sim.scenario import (BarSpec, BoxSpec, BranchSpec, DronesSpec, EnvironmentSpec, GroundSpec, HelipadSpec,
                                        LightingSpec, PostSpec, PostsUnderBarSpec, RandomClutterSpec, RobotSpec, Scenario,
                                        TreeSpec)

    def ring(r0: float, r1: float) -> tuple[float, float]:
        r, phi = rng.uniform(r0, r1), rng.uniform(0, 2 * math.pi)
        return r * math.cos(phi), r * math.sin(phi)

    n_bars = int(rng.choice([0, 1, 1, 2, 2, 3, 4]))
    n_trees = int(rng.choice([0, 0, 1, 1, 2])) if n_bars else int(rng.choice([1, 1, 2]))
    bars = []
    for i in range(n_bars):
        cx, cy = ring(1.0, 5.0)
        length = float(rng.uniform(0.3, 2.5))
        pitch = float(rng.uniform(-25, 25)) if rng.random() < 0.4 else 0.0
        on_posts = rng.random() < 0.6
        z = float(rng.uniform(0.4, 2.6)) if on_posts else float(rng.uniform(0.2, 3.2))
        z = max(z, 0.5 * length * math.sin(math.radians(abs(pitch))) + 0.15)
        bars.append(BarSpec(
            name=f"bar{i}", center_m=(cx, cy, z), yaw_deg=float(rng.uniform(-180, 180)), length_m=length, pitch_deg=pitch,
            radius_m=float(rng.uniform(0.010, 0.060)), target=True,
            posts=PostsUnderBarSpec(radius_m=float(rng.uniform(0.015, 0.06)), rgba=_rgba(rng) if rng.random() < 0.7 else None) if on_posts else None,
            rgba=_rgba(rng) if rng.random() < 0.7 else None,
        ))
    trees = []
    for i in range(n_trees):
        h = float(rng.uniform(2.0, 5.5))
        branches = []
        for k in range(int(rng.integers(2, 7))):
            branches.append(BranchSpec(
                name=f"t{i}b{k}", height_m=float(rng.uniform(0.7, h * 0.95)), azimuth_deg=float(rng.uniform(-180, 180)),
                elevation_deg=float(rng.uniform(-20, 55)), length_m=float(rng.uniform(0.5, 2.5)),
                radius_m=float(rng.uniform(0.015, 0.08)), target=(k == 0 or rng.random() < 0.5),
                rgba=_bark(rng) if rng.random() < 0.8 else _rgba(rng),
            ))
        trees.append(TreeSpec(name=f"tree{i}", base_xy_m=ring(1.8, 5.5), trunk_height_m=h, trunk_radius_m=float(rng.uniform(0.06, 0.25)),
                              rgba=_bark(rng), branches=branches))
    boxes = []
    for i in range(int(rng.choice([0, 0, 1, 2, 3]))):
        cx, cy = ring(3.0, 7.0)
        wall = rng.random() < 0.5
        size = (float(rng.uniform(0.2, 0.8)), float(rng.uniform(1.0, 5.0)), float(rng.uniform(0.8, 3.0))) if wall else \
            tuple(float(v) for v in rng.uniform(0.3, 1.2, 3))
        boxes.append(BoxSpec(name=f"box{i}", kind="wall" if wall else "box", center_m=(cx, cy, 0.5 * size[2]), size_m=size,
                             yaw_deg=float(rng.uniform(-180, 180)), texture=str(rng.choice(["checker", "gradient", "flat"])),
                             texture_tile_m=float(rng.uniform(0.1, 1.0)), rgba=_rgba(rng), rgba2=_rgba(rng)))
    posts = [PostSpec(name=f"post{i}", xy_m=ring(1.0, 6.0), height_m=float(rng.uniform(0.3, 2.5)), radius_m=float(rng.uniform(0.015, 0.08)),
                      rgba=_rgba(rng)) for i in range(int(rng.choice([0, 0, 1, 2, 3])))]
    n_targets = len(bars) + sum(br.target for t in trees for br in t.branches)
    n_drones = int(rng.choice([0, 1, 2, 2, 3, 3, 4, 4]))
    n_drones = min(n_drones, n_targets)
    pads = [int(p) for p in rng.permutation(4)[:n_drones]]
    lighting = LightingSpec(count=int(rng.integers(1, 4)), elevation_deg=float(rng.uniform(15, 85)), diffuse=float(rng.uniform(0.25, 0.8)),
                            ambient=float(rng.uniform(0.1, 0.45)), headlight_diffuse=float(rng.uniform(0.05, 0.35)))
    env = EnvironmentSpec(
        ground=GroundSpec(texture="random", tile_m=float(rng.uniform(0.2, 1.5))), lighting=lighting, bars=bars, trees=trees,
        boxes=boxes, posts=posts, random_clutter=RandomClutterSpec(count=int(rng.integers(0, 16)), ring_m=(0.8, 5.5), size_m=(0.05, 0.45)),
    )
    return Scenario(name=name, robot=RobotSpec(yaw_deg=float(rng.uniform(-180, 180))),
                    helipads=HelipadSpec(initial="unfolded" if rng.random() < 0.5 else "folded"),
                    drones=DronesSpec(pads=pads), environment=env)


def _look_rotation(forward: NDArray[np.float64], roll_rad: float) -> NDArray[np.float64]:
    """MuJoCo camera rotation (3, 3) (columns: x right, y up, z backwards) looking along ``forward``."""
    f = forward / np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-6:
        r = np.array([1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    r, u = c * r + s * u, -s * r + c * u
    return np.stack([r, u, -f], axis=1)


def _camera_xml(width: int, height: int, hfov_deg: float, vfov_deg: float) -> str:
    pitch = 3e-6
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2)
    return (f'<camera name="{DATASET_CAMERA_NAME}" pos="0 0 1" quat="1 0 0 0" resolution="{width} {height}" '
            f'focalpixel="{fx:.6g} {fy:.6g}" principalpixel="0 0" sensorsize="{width * pitch:.6g} {height * pitch:.6g}"/>')


def _drone_flight_poses(rng: np.random.Generator, scn: Any, n: int) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Random in-flight poses (position (3,) [m], quaternion wxyz (4,)) near the scene's bars / branches."""
    from scipy.spatial.transform import Rotation

    from flyanchor.sim.scenario import target_capsules

    caps = target_capsules(scn)
    out = []
    for _ in range(n):
        if caps and rng.random() < 0.7:
            c = caps[int(rng.integers(len(caps)))]
            p = np.asarray(c.p0_world) + rng.random() * (np.asarray(c.p1_world) - np.asarray(c.p0_world))
            p = p + rng.normal(0, 0.5, 3)
        else:
            x, y = rng.uniform(-4, 4, 2)
            p = np.array([x, y, rng.uniform(0.4, 3.0)])
        p[2] = float(np.clip(p[2], 0.15, 4.0))
        q = Rotation.from_euler("zyx", [rng.uniform(-180, 180), rng.uniform(-15, 15), rng.uniform(-15, 15)], degrees=True).as_quat()
        out.append((p, np.array([q[3], q[0], q[1], q[2]])))
    return out


class SceneRenderer:
    """One compiled random scene; renders labelled views from random camera poses.

    ``render_view`` → (rgb (H, W, 3) uint8, list of :class:`LabelledBox`, geom segmentation (H, W) int32).
    """

    def __init__(self, seed_seq: np.random.SeedSequence, config: DatasetConfig) -> None:
        from flyanchor.sim.camera import D455Camera
        from flyanchor.sim.mjcf import build_model, make_data
        from flyanchor.sim.scenario import resolve_scenario

        self.config = config
        self.rng = np.random.default_rng(seed_seq)
        scn = resolve_scenario(random_scenario(self.rng), int(self.rng.integers(2**31 - 1)))
        n_drones = len(scn.drones.pads)
        flying = [bool(self.rng.random() < 0.6) for _ in range(n_drones)]
        poses = _drone_flight_poses(self.rng, scn, n_drones)
        wires = []
        for i in range(n_drones):
            if flying[i] and self.rng.random() < 0.8:  # a thin wire from a CubiX top corner to the drone
                a = np.array([self.rng.choice([-0.17, 0.17]), self.rng.choice([-0.17, 0.17]), 0.37])
                b = poses[i][0]
                wires.append(f'<geom name="wire_{i}" type="capsule" fromto="{" ".join(f"{v:.5g}" for v in (*a, *b))}" size="0.0015" '
                             f'rgba="{self.rng.uniform(0.05, 0.9):.3f} {self.rng.uniform(0.05, 0.9):.3f} {self.rng.uniform(0.05, 0.9):.3f} 1" '
                             f'contype="0" conaffinity="0" group="0"/>')
        cfg = config
        xml = {"worldbody": "\n".join([_camera_xml(cfg.width_px, cfg.height_px, cfg.hfov_deg, cfg.vfov_deg), *wires])}
        self.model, self.index = build_model(scn, extra_xml=xml)
        self.data = make_data(self.model, self.index)
        for i, adr in enumerate(self.index.drone_qpos_adrs):
            if flying[i]:
                self.data.qpos[adr:adr + 3] = poses[i][0]
                self.data.qpos[adr + 3:adr + 7] = poses[i][1]
        import mujoco

        mujoco.mj_kinematics(self.model, self.data)
        self.scenario = scn
        self.cam_id = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, DATASET_CAMERA_NAME))
        self.camera = D455Camera(self.model, DATASET_CAMERA_NAME, cfg.width_px, cfg.height_px, seed=0)
        self.geom_class, self.geom_instance = geom_classes(self.model, self.index)
        self._focus = self._focus_points()

    def _focus_points(self) -> list[tuple[NDArray[np.float64], bool]]:
        """Candidate look-at points (3,) [m] and whether each is a drone."""
        pts: list[tuple[NDArray[np.float64], bool]] = []
        for t in self.index.targets:
            for s in (0.2, 0.5, 0.8):
                pts.append((t.p0_world + s * (t.p1_world - t.p0_world), False))
        for b in self.index.drone_body_ids:  # drones are small: weight them up
            pts += [(np.array(self.data.xpos[b], dtype=np.float64), True)] * 6
        return pts

    def set_camera(self, position: NDArray[np.float64], R_world_mjcam: NDArray[np.float64], hfov_deg: float, vfov_deg: float) -> None:
        """Place the dataset camera at ``position`` (3,) [m] with rotation (3, 3) and the given FOV [deg]."""
        import mujoco
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(R_world_mjcam).as_quat()
        self.model.cam_pos[self.cam_id] = position
        self.model.cam_quat[self.cam_id] = [q[3], q[0], q[1], q[2]]
        w, h = self.config.width_px, self.config.height_px
        fx = 0.5 * w / math.tan(math.radians(hfov_deg) / 2)
        fy = 0.5 * h / math.tan(math.radians(vfov_deg) / 2)
        sensor = self.model.cam_sensorsize[self.cam_id]
        self.model.cam_intrinsic[self.cam_id, :2] = [fx * sensor[0] / w, fy * sensor[1] / h]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def random_pose(self) -> None:
        """Draw a camera pose: a focus point, a distance, a direction, an aim offset, a roll and a FOV."""
        cfg, rng = self.config, self.rng
        focus, is_drone = self._focus[int(rng.integers(len(self._focus)))]
        lo, hi = cfg.anchor_distance_m if is_drone else cfg.distance_m
        d = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        for _ in range(20):
            az, el = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-25, 45))
            back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            pos = focus + d * back
            if 0.12 <= pos[2] <= 6.0:
                break
        pos[2] = float(np.clip(pos[2], 0.12, 6.0))
        hfov, vfov = cfg.hfov_deg, cfg.vfov_deg
        if rng.random() < cfg.fov_jitter_frac:
            hfov = float(rng.uniform(60.0, cfg.hfov_deg))
            vfov = math.degrees(2 * math.atan(math.tan(math.radians(hfov) / 2) * cfg.height_px / cfg.width_px))
        fwd = focus - pos
        R0 = _look_rotation(fwd, 0.0)
        # aim off the focus by up to ~0.4 of the half FOVs so objects are not always centred
        ox = rng.uniform(-0.4, 0.4) * math.radians(hfov) / 2
        oy = rng.uniform(-0.4, 0.4) * math.radians(vfov) / 2
        f = -R0[:, 2] + math.tan(ox) * R0[:, 0] + math.tan(oy) * R0[:, 1]
        self.set_camera(pos, _look_rotation(f, math.radians(rng.normal(0, 6))), hfov, vfov)

    def render_view(self) -> tuple[NDArray[np.uint8], list[LabelledBox], NDArray[np.int32]]:
        """Render RGB and labels at the current camera pose."""
        rgb = self.camera.render_rgb(self.data)
        seg = self.camera.render_segmentation(self.data, "geom")
        boxes = boxes_from_segmentation(seg, self.geom_class, self.geom_instance, self.config.min_box_px, self.config.min_visible_px)
        return rgb, boxes, seg

    def close(self) -> None:
        """Free the GL context."""
        self.camera.close()


def geom_classes(model: Any, index: Any) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per-geom class id (ngeom,) (−1 = not a detector class) and instance id (ngeom,) (−1 = none):
    bars / branches one instance per ``target_<j>`` geom, drones one instance per drone body."""
    cls = np.full(model.ngeom, -1, dtype=np.int64)
    inst = np.full(model.ngeom, -1, dtype=np.int64)
    for t in index.targets:
        cls[t.geom_id] = CLASS_NAMES.index(t.label)
        inst[t.geom_id] = t.geom_id
    drone_bodies = {int(b): k for k, b in enumerate(index.drone_body_ids)}
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b in drone_bodies:
            cls[g] = CLASS_NAMES.index("anchor")
            inst[g] = model.ngeom + drone_bodies[b]
    return cls, inst


def boxes_from_segmentation(seg: NDArray[np.int32], geom_class: NDArray[np.int64], geom_instance: NDArray[np.int64],
                            min_box_px: float, min_visible_px: int) -> list[LabelledBox]:
    """Boxes of the visible part of each labelled instance in a geom segmentation (H, W) int32 (−1 = nothing).

    ``box_xyxy`` in pixel-edge coordinates (covers ``seg[y1:y2, x1:x2]``); instances with fewer than
    ``min_visible_px`` pixels or a box side below ``min_box_px`` [px] are dropped.
    """
    flat = seg.ravel()
    valid = flat >= 0
    gids = np.where(valid, flat, 0)
    inst = np.where(valid, geom_instance[gids], -1)
    out: list[LabelledBox] = []
    present = np.unique(inst)
    present = present[present >= 0]
    if present.size == 0:
        return out
    w = seg.shape[1]
    for i in present:
        idx = np.flatnonzero(inst == i)
        if idx.size < min_visible_px:
            continue
        ys, xs = np.divmod(idx, w)
        x1, x2, y1, y2 = float(xs.min()), float(xs.max() + 1), float(ys.min()), float(ys.max() + 1)
        if min(x2 - x1, y2 - y1) < min_box_px:
            continue
        c = int(geom_class[gids[idx[0]]])
        out.append(LabelledBox(c, (x1, y1, x2, y2), int(idx.size)))
    return out


# --- YOLO files --------------------------------------------------------------------------------------------


def yolo_lines(boxes: Sequence[LabelledBox], width: int, height: int) -> list[str]:
    """YOLO label lines ``"cls cx cy w h"`` (normalised by ``width`` / ``height`` [px])."""
    lines = []
    for b in boxes:
        x1, y1, x2, y2 = b.box_xyxy
        lines.append(f"{b.class_id} {(x1 + x2) / 2 / width:.6f} {(y1 + y2) / 2 / height:.6f} {(x2 - x1) / width:.6f} {(y2 - y1) / height:.6f}")
    return lines


def read_yolo_labels(path: str | Path, width: int, height: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Read a YOLO label file → (class ids (N,), boxes (N, 4) xyxy [px]); a missing file means no objects."""
    p = Path(path)
    if not p.is_file():
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4))
    rows = [ln.split() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4))
    try:
        arr = np.array([[float(v) for v in r[:5]] for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{p}: not a YOLO label file ({exc})") from None
    if arr.shape[1] != 5:
        raise ValueError(f"{p}: every YOLO label line needs 5 numbers 'cls cx cy w h'")
    cx, cy, bw, bh = arr[:, 1] * width, arr[:, 2] * height, arr[:, 3] * width, arr[:, 4] * height
    return arr[:, 0].astype(np.int64), np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)


def save_image(path: Path, rgb: NDArray[np.uint8], quality: int = 92) -> None:
    """Write an RGB image (H, W, 3) uint8 as JPEG or PNG (by suffix), through Pillow."""
    from PIL import Image

    img = Image.fromarray(np.ascontiguousarray(rgb))
    if path.suffix.lower() in (".jpg", ".jpeg"):
        img.save(path, quality=quality)
    else:
        img.save(path)


def load_image(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file → RGB (H, W, 3) uint8 (Pillow)."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def split_counts(n_images: int, fractions: tuple[float, float, float]) -> dict[str, int]:
    """Images per split for a total of ``n_images`` (val and test get at least 1 when ``n_images`` ≥ 3)."""
    total = sum(fractions)
    n_val = int(round(n_images * fractions[1] / total))
    n_test = int(round(n_images * fractions[2] / total))
    if n_images >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    return {"train": max(n_images - n_val - n_test, 0), "val": n_val, "test": n_test}


def _render_split_job(args: tuple[str, int, int, int, str, dict[str, Any]]) -> dict[str, Any]:
    """Worker: render scenes ``[scene_lo, scene_hi)`` of one split into ``out`` (module-level for multiprocessing)."""
    split, seed, scene_lo, n_images_left, out, cfg_dump = args
    cfg = DatasetConfig.model_validate(cfg_dump)
    split_idx = SPLITS.index(split)
    img_dir, lab_dir = Path(out) / "images" / split, Path(out) / "labels" / split
    counts = {c: 0 for c in CLASS_NAMES}
    written, scene, scenes = 0, scene_lo, []
    while written < n_images_left:
        ss = np.random.SeedSequence([seed, split_idx, scene])
        r = SceneRenderer(ss, cfg)
        try:
            n_views = min(cfg.views_per_scene, n_images_left - written)
            done, tries = 0, 0
            while done < n_views and tries < 4 * n_views:
                tries += 1
                r.random_pose()
                rgb, boxes, seg = r.render_view()
                big = np.bincount(np.where(seg.ravel() >= 0, seg.ravel(), r.model.ngeom), minlength=r.model.ngeom + 1)[:-1]
                if big.size and big.max() > 0.6 * seg.size and r.geom_class[int(big.argmax())] < 0 and int(big.argmax()) != 0:
                    continue  # camera inside / pressed against an obstacle
                stem = f"{split}_{seed}_{scene:05d}_{done:02d}"
                save_image(img_dir / f"{stem}.jpg", rgb, cfg.jpeg_quality)
                if cfg.save_segmentation:
                    seg_dir = Path(out) / "segmentation" / split
                    seg_dir.mkdir(parents=True, exist_ok=True)
                    np.savez_compressed(seg_dir / f"{stem}.npz", seg=seg, geom_class=r.geom_class, geom_instance=r.geom_instance)
                (lab_dir / f"{stem}.txt").write_text("\n".join(yolo_lines(boxes, cfg.width_px, cfg.height_px)) + ("\n" if boxes else ""), encoding="utf-8")
                for b in boxes:
                    counts[CLASS_NAMES[b.class_id]] += 1
                done += 1
            written += done
        finally:
            r.close()
        scenes.append(scene)
        scene += 1
    return {"split": split, "images": written, "scenes": scenes, "boxes": counts}


def write_data_yaml(out: Path, names: Sequence[str] = CLASS_NAMES) -> Path:
    """Write ``out/data.yaml`` (ultralytics dataset file: absolute ``path``, split folders, ``names``)."""
    import yaml

    doc = {"path": str(out.resolve()), "train": "images/train", "val": "images/val", "test": "images/test",
           "names": {i: n for i, n in enumerate(names)}}
    p = out / "data.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return p


def write_dataset(out: str | Path, n_images: int, seed: int, config: DatasetConfig | None = None, workers: int = 1,
                  counts: dict[str, int] | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render ``n_images`` labelled images (split by ``config.split_fractions``, or explicit ``counts``
    per split) into ``out`` in the YOLO format; returns the manifest (also written to ``manifest.json``).

    ``workers`` > 1 renders scene blocks in parallel processes (one GL context each).
    """
    cfg = config or DatasetConfig()
    out_p = Path(out)
    per_split = counts if counts is not None else split_counts(n_images, cfg.split_fractions)
    for s in SPLITS:
        (out_p / "images" / s).mkdir(parents=True, exist_ok=True)
        (out_p / "labels" / s).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = []
    block = 40  # images per job; scene ranges per job are disjoint
    for s in SPLITS:
        n = per_split.get(s, 0)
        for j, lo in enumerate(range(0, n, block)):
            jobs.append((s, seed, j * 1000, min(block, n - lo), str(out_p), cfg.model_dump()))
    results = []
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for r in pool.imap_unordered(_render_split_job, jobs):
                results.append(r)
                if progress:
                    progress(f"{r['split']}: +{r['images']} images")
    else:
        for job in jobs:
            r = _render_split_job(job)
            results.append(r)
            if progress:
                progress(f"{r['split']}: +{r['images']} images")
    manifest: dict[str, Any] = {"seed": seed, "config": cfg.model_dump(), "names": list(CLASS_NAMES), "splits": {}}
    for s in SPLITS:
        rs = [r for r in results if r["split"] == s]
        manifest["splits"][s] = {
            "images": sum(r["images"] for r in rs),
            "scene_seeds": sorted([seed, SPLITS.index(s), sc] for r in rs for sc in r["scenes"]),
            "boxes": {c: sum(r["boxes"][c] for r in rs) for c in CLASS_NAMES},
        }
    manifest["wall_time_s"] = round(time.perf_counter() - t0, 1)
    write_data_yaml(out_p)
    (out_p / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest
