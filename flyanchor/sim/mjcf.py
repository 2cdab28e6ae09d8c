"""MJCF builder: a :class:`~flyanchor.sim.scenario.Scenario` → MuJoCo XML → ``mujoco.MjModel`` + :class:`SceneIndex`.

What the model contains (names are stable; other simulator modules look them up):

* ``cubix`` — the cube body on the free joint ``cubix_free``; box geom ``cubix_box`` (mass so that
  the whole robot weighs ``robot.mass_kg``), sliding on the ground with ``robot.friction``.
* 8 winch exit sites ``exit_<top|bottom>_<front|rear>_<left|right>`` at the cube's corners, each
  inset ``robot.winch_inset_m`` along every axis (front = CubiX +x, left = +y, top = +z).
* 4 helipads ``helipad_<k>`` (bodies, children of ``cubix``) on hinges ``helipad_<k>_hinge`` at the
  top edge of the ±y faces, axis along CubiX x; joint angle 0 = unfolded (horizontal plate sticking
  out sideways), π/2 = folded (plate flat against the side face); each driven by its own position
  servo ``helipad_<k>_servo`` (ctrl = target angle [rad]). The paper folds the pads with 4 of the 8
  wires; a servo per hinge is the documented simplification. Site ``helipad_<k>_dock``: the pad's
  top-face centre, z = pad normal (the drone's "init frame" at take-off).
* Pan-tilt head: body ``cam_pan`` (hinge ``cam_pan``, axis CubiX z) → ``cam_tilt`` (hinge
  ``cam_tilt``, positive = optical axis up), servos ``cam_pan_servo`` / ``cam_tilt_servo`` (ctrl
  [rad]); camera ``d455`` whose intrinsics are set with ``focalpixel``/``resolution``/``sensorsize``
  so that MuJoCo renders exactly ``CameraIntrinsics.from_fov(width, height, hfov, vfov)``.
  MuJoCo cameras look along their −z with +y up; :func:`T_world_camera_optical` converts to the
  optical frame (x right, y down, z forward): ``R_world_optical = R_world_mjcam · diag(1, −1, −1)``.
* Drones ``drone_<i>`` (free joints ``drone_<i>_free``): a box body and 4 rotor cylinders (≈ 0.10 ×
  0.10 × 0.04 m, ``drones.mass_kg`` in all), anchor site ``anchor_<i>`` on top where the wire
  attaches. Each starts docked: the weld equality ``dock_<i>`` holds it on its helipad (turn it off
  with ``data.eq_active[index.dock_eq_ids[i]] = 0`` at take-off).
* Environment: bars and branches as capsules ``target_<j>`` (label and truth in
  :attr:`SceneIndex.targets`), posts ``post_*``, trunks ``trunk_*``, walls/boxes ``box_*``, clutter
  ``clutter_*``, the ground ``ground``.

Geom groups: 0 environment, 1 CubiX, 2 drones, 3 invisible helpers (never rendered by the D455;
see :data:`CAMERA_GEOM_GROUPS`). Contact bits: environment ``contype=1, conaffinity=6``, CubiX
``2/5``, drones ``4/7``: CubiX and drones touch the environment, drones touch CubiX and each other,
static geoms never test each other. Bit 8 is left free for wires.

Rendering defaults (for speed on a CPU renderer): no shadows, no multisampling (``offsamples=0``);
``statistic extent`` is fixed at 10 m so ``znear`` = 0.02 m and ``zfar`` = 100 m exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from flyanchor.frames import make_transform
from flyanchor.sensors import CameraIntrinsics
from flyanchor.sim.scenario import HELIPAD_LAYOUT, CameraSpec, Scenario, resolve_scenario, target_capsules

#: Geom groups.
GROUP_ENV, GROUP_ROBOT, GROUP_DRONE, GROUP_HELPER = 0, 1, 2, 3
#: Groups the D455 renders (everything but helpers).
CAMERA_GEOM_GROUPS: tuple[int, ...] = (GROUP_ENV, GROUP_ROBOT, GROUP_DRONE)
#: (contype, conaffinity) per kind.
CONTACT_ENV, CONTACT_ROBOT, CONTACT_DRONE = (1, 6), (2, 5), (4, 7)
#: Name of the D455 camera in the model.
D455_CAMERA_NAME = "d455"
#: Winch exit names, in the order of :attr:`SceneIndex.winch_exit_site_ids`.
WINCH_EXIT_NAMES: tuple[str, ...] = tuple(
    f"exit_{v}_{fr}_{lr}" for v in ("top", "bottom") for fr in ("front", "rear") for lr in ("left", "right")
)
#: Folded / unfolded helipad hinge angles [rad].
HELIPAD_UNFOLDED_RAD, HELIPAD_FOLDED_RAD = 0.0, 0.5 * math.pi
#: Pixel pitch used to express the D455 intrinsics as a physical sensor size [m] (3 µm, OV9782-like).
_PIXEL_PITCH_M = 3e-6
#: Extent used for MuJoCo's relative znear/zfar [m], and those clip distances [m].
_EXTENT_M, ZNEAR_M, ZFAR_M = 10.0, 0.02, 100.0
#: Drone geometry [m] (half sizes) and the camera head masses [kg].
_DRONE_BODY_HALF = (0.035, 0.030, 0.015)
_DRONE_ROTOR_R, _DRONE_ROTOR_HALF_H, _DRONE_ROTOR_XY = 0.022, 0.005, (0.028, 0.026)
_DRONE_ANCHOR_R, _DRONE_ANCHOR_HALF_H = 0.008, 0.006
_DRONE_HALF_HEIGHT = 0.0155  # below the drone frame origin to the body bottom
_HEAD_BASE_MASS, _HEAD_CAMERA_MASS = 0.10, 0.39
_D455_HALF = (0.013, 0.062, 0.0145)  # housing half sizes along x (depth), y (width), z [m]


def _f(*values: float) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _q_wxyz(rot: Rotation) -> str:
    x, y, z, w = rot.as_quat()
    return _f(w, x, y, z)


def _rgba(c: tuple[float, ...] | None, default: tuple[float, ...] = (0.6, 0.6, 0.6, 1.0)) -> str:
    return _f(*(c if c is not None else default))


def d455_intrinsics(camera: CameraSpec) -> CameraIntrinsics:
    """Intrinsics the scenario asks for: ``CameraIntrinsics.from_fov`` at the configured size and FOV."""
    return CameraIntrinsics.from_fov(camera.width_px, camera.height_px, camera.hfov_deg, camera.vfov_deg)


def _camera_xml(camera: CameraSpec, pos_x: float) -> str:
    K = d455_intrinsics(camera)
    w, h = camera.width_px, camera.height_px
    # MuJoCo: focal [length] = focalpixel · sensorsize / resolution; principalpixel is the offset from
    # the image centre, which is (w - 1)/2 in pixel-centre coordinates, the same as from_fov's cx.
    return (
        f'<camera name="{D455_CAMERA_NAME}" pos="{_f(pos_x, 0, 0)}" xyaxes="0 -1 0 0 0 1" '
        f'resolution="{w} {h}" focalpixel="{_f(K.fx, K.fy)}" principalpixel="0 0" '
        f'sensorsize="{_f(w * _PIXEL_PITCH_M, h * _PIXEL_PITCH_M)}"/>'
    )


def _helipad_transform(scn: Scenario, k: int, angle_rad: float) -> tuple[NDArray[np.float64], Rotation]:
    """Helipad ``k`` body frame in the CubiX frame at hinge angle ``angle_rad``: (origin (3,) [m], rotation)."""
    s = scn.robot.size_m
    sy, sx = HELIPAD_LAYOUT[k]
    origin = np.array([sx * scn.helipads.offset_x_m, sy * 0.5 * s, 0.5 * s])
    return origin, Rotation.from_rotvec(angle_rad * np.array([-float(sy), 0.0, 0.0]))


def _dock_in_pad(scn: Scenario, k: int) -> NDArray[np.float64]:
    """Dock site position (3,) [m; helipad body frame]: centre of the plate's top face."""
    sy, _ = HELIPAD_LAYOUT[k]
    return np.array([0.0, sy * 0.5 * scn.helipads.size_m, scn.helipads.thickness_m])


def _initial_helipad_angle(scn: Scenario) -> float:
    return HELIPAD_FOLDED_RAD if scn.helipads.initial == "folded" else HELIPAD_UNFOLDED_RAD


def cubix_initial_transform(scn: Scenario) -> NDArray[np.float64]:
    """``T_world_cubix`` (4, 4) at t = 0: resting on the ground at ``robot.xy_m`` with ``robot.yaw_deg``."""
    r = scn.robot
    return make_transform(Rotation.from_euler("z", r.yaw_deg, degrees=True), [r.xy_m[0], r.xy_m[1], 0.5 * r.size_m])


def drone_initial_transform(scn: Scenario, pad: int) -> NDArray[np.float64]:
    """``T_world_drone`` (4, 4) of a drone docked on helipad ``pad`` at t = 0 (its body frame: x
    forward = CubiX x, z up out of the pad)."""
    T_world_cubix = cubix_initial_transform(scn)
    o, R = _helipad_transform(scn, pad, _initial_helipad_angle(scn))
    T_cubix_pad = make_transform(R, o)
    T_pad_drone = make_transform(np.eye(3), _dock_in_pad(scn, pad) + np.array([0.0, 0.0, _DRONE_HALF_HEIGHT + 0.001]))
    return T_world_cubix @ T_cubix_pad @ T_pad_drone


class _Xml:
    """Accumulates MJCF sections."""

    def __init__(self) -> None:
        self.asset: list[str] = []
        self.world: list[str] = []
        self.equality: list[str] = []
        self.actuator: list[str] = []
        self.contact: list[str] = []
        self._n_mat = 0

    def material(self, rgba: tuple[float, ...] | None, *, texture: str | None = None, texrepeat: tuple[float, float] = (1, 1),
                 texuniform: bool = True, specular: float = 0.2, shininess: float = 0.3, reflectance: float = 0.0) -> str:
        name = f"mat_{self._n_mat}"
        self._n_mat += 1
        tex = f' texture="{texture}" texrepeat="{_f(*texrepeat)}" texuniform="{str(texuniform).lower()}"' if texture else ""
        self.asset.append(
            f'<material name="{name}" rgba="{_rgba(rgba if texture is None else (1, 1, 1, 1))}"{tex} '
            f'specular="{_f(specular)}" shininess="{_f(shininess)}" reflectance="{_f(reflectance)}"/>'
        )
        return name

    def texture(self, name: str, kind: str, builtin: str, rgb1: tuple[float, ...], rgb2: tuple[float, ...], size: int = 256) -> str:
        mark = ' mark="random" random="0.03" markrgb="' + _f(*(0.5 * (np.asarray(rgb1[:3]) + np.asarray(rgb2[:3])))) + '"'
        self.asset.append(
            f'<texture name="{name}" type="{kind}" builtin="{builtin}" rgb1="{_f(*rgb1[:3])}" rgb2="{_f(*rgb2[:3])}" '
            f'width="{size}" height="{size}"{mark}/>'
        )
        return name


def _contact(kind: tuple[int, int]) -> str:
    return f'contype="{kind[0]}" conaffinity="{kind[1]}"'


def _env_geom(name: str, body: str, material: str, group: int = GROUP_ENV, friction: float | None = None) -> str:
    fr = f' friction="{_f(friction, 0.005, 0.0001)}"' if friction is not None else ""
    return f'<geom name="{name}" {body} material="{material}" group="{group}" {_contact(CONTACT_ENV)}{fr}/>'


def _build_environment(x: _Xml, scn: Scenario) -> None:
    env = scn.environment
    g = env.ground
    rgb1, rgb2 = g.rgb1 or (0.45, 0.45, 0.42), g.rgb2 or (0.35, 0.36, 0.33)
    kind = g.texture if g.texture != "random" else "checker"
    x.texture("tex_ground", "2d", kind, rgb1, rgb2, size=512)
    mat = x.material(None, texture="tex_ground", texrepeat=(1.0 / g.tile_m, 1.0 / g.tile_m), specular=0.05, shininess=0.05)
    x.world.append(_env_geom("ground", f'type="plane" size="{_f(g.half_size_m, g.half_size_m, 0.1)}"', mat, friction=g.friction))

    for j, t in enumerate(target_capsules(scn)):
        mat = x.material(t.rgba, specular=0.35, shininess=0.5)
        x.world.append(_env_geom(f"target_{j}", f'type="capsule" fromto="{_f(*t.p0_world, *t.p1_world)}" size="{_f(t.radius_m)}"', mat))
    for b in env.bars:
        if b.posts is None:
            continue
        p0, p1 = b.endpoints()
        mat = x.material(b.posts.rgba, specular=0.3, shininess=0.4)
        for k, p in enumerate((p0, p1)):
            if p[2] <= b.posts.base_z_m + 0.02:
                continue
            x.world.append(_env_geom(
                f"post_{b.name}_{k}", f'type="cylinder" fromto="{_f(p[0], p[1], b.posts.base_z_m, p[0], p[1], p[2])}" size="{_f(b.posts.radius_m)}"', mat))
    for t in env.trees:
        mat = x.material(t.rgba, specular=0.05, shininess=0.1)
        bx, by = t.base_xy_m
        x.world.append(_env_geom(f"trunk_{t.name}", f'type="capsule" fromto="{_f(bx, by, 0.0, bx, by, t.trunk_height_m)}" size="{_f(t.trunk_radius_m)}"', mat))
    for b in env.boxes:
        tex = x.texture(f"tex_box_{b.name}", "2d", b.texture, b.rgba or (0.55, 0.5, 0.45, 1), b.rgba2 or (0.4, 0.38, 0.35, 1))
        mat = x.material(None, texture=tex, texrepeat=(1.0 / b.texture_tile_m, 1.0 / b.texture_tile_m), specular=0.1, shininess=0.1)
        q = Rotation.from_euler("z", b.yaw_deg, degrees=True)
        half = 0.5 * np.asarray(b.size_m)
        x.world.append(_env_geom(f"box_{b.name}", f'type="box" pos="{_f(*b.center_m)}" quat="{_q_wxyz(q)}" size="{_f(*half)}"', mat))
    for p in env.posts:
        mat = x.material(p.rgba, specular=0.3, shininess=0.4)
        x.world.append(_env_geom(
            f"post_{p.name}", f'type="cylinder" fromto="{_f(p.xy_m[0], p.xy_m[1], p.base_z_m, p.xy_m[0], p.xy_m[1], p.base_z_m + p.height_m)}" size="{_f(p.radius_m)}"', mat))
    for c in env.clutter:
        mat = x.material(c.rgba, specular=0.3, shininess=0.4)
        q = Rotation.from_euler("z", c.yaw_deg, degrees=True)
        sx, sy, sz = c.size_m
        if c.shape == "box":
            body = f'type="box" size="{_f(sx / 2, sy / 2, sz / 2)}"'
        elif c.shape == "sphere":
            body = f'type="sphere" size="{_f(sx / 2)}"'
        elif c.shape == "cylinder":
            body = f'type="cylinder" size="{_f(sx / 2, sz / 2)}"'
        else:  # capsule lying on the ground along its yawed x axis: z is its total length
            q = q * Rotation.from_euler("y", 90, degrees=True)
            body = f'type="capsule" size="{_f(sx / 2, max(sz / 2 - sx / 2, 1e-3))}"'
        x.world.append(_env_geom(f"clutter_{c.name}", f'{body} pos="{_f(*c.center_m)}" quat="{_q_wxyz(q)}"', mat))

    lg = env.lighting
    lights = lg.lights or []
    for k, li in enumerate(lights):
        az, el = math.radians(li.azimuth_deg), math.radians(li.elevation_deg)
        to_src = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        x.world.append(
            f'<light name="sun_{k}" directional="true" castshadow="false" pos="{_f(*(6 * to_src))}" dir="{_f(*(-to_src))}" '
            f'diffuse="{_f(li.diffuse, li.diffuse, li.diffuse)}" specular="0.15 0.15 0.15"/>'
        )


def _build_robot(x: _Xml, scn: Scenario) -> None:
    r, hp, cm = scn.robot, scn.helipads, scn.robot.camera_mount
    s = r.size_m
    T = cubix_initial_transform(scn)
    box_mass = r.mass_kg - 4 * hp.mass_kg - _HEAD_BASE_MASS - _HEAD_CAMERA_MASS
    if box_mass <= 0.1:
        raise ValueError(f"robot.mass_kg must exceed the helipads and camera head ({r.mass_kg - box_mass + 0.1:.3f} kg), got {r.mass_kg}")
    tex = x.texture("tex_cubix", "cube", "gradient", (r.rgba or (0.6, 0.6, 0.62, 1))[:3], tuple(0.6 * np.asarray((r.rgba or (0.6, 0.6, 0.62, 1))[:3])))
    mat_body = x.material(None, texture=tex, specular=0.4, shininess=0.5)
    mat_pad = x.material((0.15, 0.15, 0.17, 1.0), specular=0.2)
    mat_head = x.material((0.12, 0.12, 0.13, 1.0), specular=0.4, shininess=0.6)
    mat_site = x.material((1.0, 0.2, 0.2, 0.6))
    L = [f'<body name="cubix" pos="{_f(*T[:3, 3])}" quat="{_q_wxyz(Rotation.from_matrix(T[:3, :3]))}">',
         '<freejoint name="cubix_free"/>',
         f'<geom name="cubix_box" type="box" size="{_f(s / 2, s / 2, s / 2)}" mass="{_f(box_mass)}" material="{mat_body}" '
         f'group="{GROUP_ROBOT}" {_contact(CONTACT_ROBOT)} friction="{_f(r.friction, 0.005, 0.0001)}"/>']
    a = 0.5 * s - r.winch_inset_m
    for name in WINCH_EXIT_NAMES:
        _, v, fr, lr = name.split("_")
        p = (a if fr == "front" else -a, a if lr == "left" else -a, a if v == "top" else -a)
        L.append(f'<site name="{name}" pos="{_f(*p)}" size="0.012" material="{mat_site}" group="{GROUP_HELPER}"/>')
    q0 = _initial_helipad_angle(scn)
    for k in range(4):
        o, R = _helipad_transform(scn, k, q0)
        sy, _ = HELIPAD_LAYOUT[k]
        L += [
            f'<body name="helipad_{k}" pos="{_f(*o)}" quat="{_q_wxyz(R)}">',
            f'<joint name="helipad_{k}_hinge" type="hinge" axis="{_f(-sy, 0, 0)}" ref="{_f(q0)}" range="{_f(HELIPAD_UNFOLDED_RAD, HELIPAD_FOLDED_RAD)}" '
            f'armature="0.01" damping="0.05"/>',
            f'<geom name="helipad_{k}_plate" type="box" pos="{_f(0, sy * hp.size_m / 2, hp.thickness_m / 2)}" '
            f'size="{_f(hp.size_m / 2, hp.size_m / 2, hp.thickness_m / 2)}" mass="{_f(hp.mass_kg)}" material="{mat_pad}" '
            f'group="{GROUP_ROBOT}" {_contact(CONTACT_ROBOT)}/>',
            f'<site name="helipad_{k}_dock" pos="{_f(*_dock_in_pad(scn, k))}" size="0.01" material="{mat_site}" group="{GROUP_HELPER}"/>',
            "</body>",
        ]
        kv = 2.0 * math.sqrt(hp.kp_nm_per_rad * 0.012)
        x.actuator.append(f'<position name="helipad_{k}_servo" joint="helipad_{k}_hinge" kp="{_f(hp.kp_nm_per_rad)}" kv="{_f(kv)}" '
                          f'ctrlrange="{_f(HELIPAD_UNFOLDED_RAD, HELIPAD_FOLDED_RAD)}"/>')
    pan_lo, pan_hi = (math.radians(v) for v in cm.pan_limits_deg)
    tilt_lo, tilt_hi = (math.radians(v) for v in cm.tilt_limits_deg)
    kv_head = 2.0 * math.sqrt(cm.kp_nm_per_rad * 0.011)
    L += [
        f'<body name="cam_pan" pos="{_f(cm.forward_m, 0, s / 2)}">',
        f'<joint name="cam_pan" type="hinge" axis="0 0 1" range="{_f(pan_lo, pan_hi)}" armature="0.01" damping="0.01"/>',
        f'<geom name="cam_pan_base" type="cylinder" pos="{_f(0, 0, cm.height_m / 2)}" size="{_f(0.025, cm.height_m / 2)}" '
        f'mass="{_f(_HEAD_BASE_MASS)}" material="{mat_head}" group="{GROUP_ROBOT}" contype="0" conaffinity="0"/>',
        f'<body name="cam_tilt" pos="{_f(0, 0, cm.height_m)}">',
        f'<joint name="cam_tilt" type="hinge" axis="0 -1 0" range="{_f(tilt_lo, tilt_hi)}" armature="0.01" damping="0.01"/>',
        f'<geom name="d455_housing" type="box" size="{_f(*_D455_HALF)}" mass="{_f(_HEAD_CAMERA_MASS)}" material="{mat_head}" '
        f'group="{GROUP_ROBOT}" contype="0" conaffinity="0"/>',
        _camera_xml(scn.sensors.camera, _D455_HALF[0] + 0.001),
        "</body>", "</body>", "</body>",
    ]
    x.actuator.append(f'<position name="cam_pan_servo" joint="cam_pan" kp="{_f(cm.kp_nm_per_rad)}" kv="{_f(kv_head)}" ctrlrange="{_f(pan_lo, pan_hi)}"/>')
    x.actuator.append(f'<position name="cam_tilt_servo" joint="cam_tilt" kp="{_f(cm.kp_nm_per_rad)}" kv="{_f(kv_head)}" ctrlrange="{_f(tilt_lo, tilt_hi)}"/>')
    x.world.extend(L)


def _build_drones(x: _Xml, scn: Scenario) -> None:
    d = scn.drones
    mat_body = x.material((0.92, 0.92, 0.9, 1.0), specular=0.5, shininess=0.6)
    mat_rotor = x.material((0.08, 0.08, 0.09, 1.0), specular=0.3)
    mat_anchor = x.material((0.95, 0.55, 0.1, 1.0), specular=0.3)
    m_rotor, m_anchor = 0.002, 0.005
    m_body = d.mass_kg - 4 * m_rotor - m_anchor
    c = _contact(CONTACT_DRONE)
    for i, pad in enumerate(d.pads):
        T = drone_initial_transform(scn, pad)
        L = [f'<body name="drone_{i}" pos="{_f(*T[:3, 3])}" quat="{_q_wxyz(Rotation.from_matrix(T[:3, :3]))}">',
             f'<freejoint name="drone_{i}_free"/>',
             f'<geom name="drone_{i}_body" type="box" size="{_f(*_DRONE_BODY_HALF)}" mass="{_f(m_body)}" material="{mat_body}" group="{GROUP_DRONE}" {c}/>']
        rx, ry = _DRONE_ROTOR_XY
        for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            L.append(f'<geom name="drone_{i}_rotor_{k}" type="cylinder" pos="{_f(sx * rx, sy * ry, 0.012)}" '
                     f'size="{_f(_DRONE_ROTOR_R, _DRONE_ROTOR_HALF_H)}" mass="{_f(m_rotor)}" material="{mat_rotor}" group="{GROUP_DRONE}" {c}/>')
        top = _DRONE_BODY_HALF[2] + _DRONE_ANCHOR_HALF_H
        L += [f'<geom name="drone_{i}_anchor" type="cylinder" pos="{_f(0, 0, top)}" size="{_f(_DRONE_ANCHOR_R, _DRONE_ANCHOR_HALF_H)}" '
              f'mass="{_f(m_anchor)}" material="{mat_anchor}" group="{GROUP_DRONE}" {c}/>',
              f'<site name="anchor_{i}" pos="{_f(0, 0, top + _DRONE_ANCHOR_HALF_H)}" size="0.006" group="{GROUP_HELPER}"/>',
              "</body>"]
        x.world.extend(L)
        x.equality.append(f'<weld name="dock_{i}" body1="drone_{i}" body2="helipad_{pad}"/>')
        x.contact.append(f'<exclude body1="drone_{i}" body2="helipad_{pad}"/>')
        x.contact.append(f'<exclude body1="drone_{i}" body2="cubix"/>')


#: Sections ``extra_xml`` may add to (the ``cubix`` key inserts into the CubiX body).
EXTRA_SECTIONS: tuple[str, ...] = ("asset", "default", "worldbody", "cubix", "equality", "tendon", "actuator", "sensor", "contact")


def build_mjcf(scenario: Scenario, extra_xml: Mapping[str, str] | None = None) -> str:
    """MJCF text of ``scenario`` (resolved first with ``seed=None`` if the loader has not done so).

    ``extra_xml``: fragments other simulator modules append to a section (keys in
    :data:`EXTRA_SECTIONS`), e.g. wire bodies into ``worldbody`` or sensors into ``sensor``.
    """
    scn = resolve_scenario(scenario, None)
    extra = dict(extra_xml or {})
    bad = sorted(set(extra) - set(EXTRA_SECTIONS))
    if bad:
        raise ValueError(f"extra_xml keys must be among {EXTRA_SECTIONS}, got {bad}")
    x = _Xml()
    _build_environment(x, scn)
    _build_robot(x, scn)
    if extra.get("cubix"):
        i = x.world.index('<freejoint name="cubix_free"/>')
        x.world.insert(i + 1, extra["cubix"])
    _build_drones(x, scn)
    cam, lg, ph = scn.sensors.camera, scn.environment.lighting, scn.physics
    sky = (0.55, 0.65, 0.8) if scn.seed is None else tuple(np.clip(np.array([0.55, 0.65, 0.8]) + np.random.default_rng(scn.seed).uniform(-0.1, 0.1, 3), 0, 1))
    head = [
        f"<mujoco model={quoteattr(scn.name)}>",
        '<compiler angle="radian" autolimits="true"/>',
        f'<option timestep="{_f(ph.timestep_s)}" gravity="{_f(0, 0, -ph.gravity_mps2)}" integrator="implicitfast"/>',
        f'<statistic extent="{_f(_EXTENT_M)}" center="0 0 1"/>',
        "<visual>",
        f'<global offwidth="{max(cam.width_px, 1280)}" offheight="{max(cam.height_px, 720)}"/>',
        '<quality shadowsize="0" offsamples="0"/>',
        f'<map znear="{_f(ZNEAR_M / _EXTENT_M)}" zfar="{_f(ZFAR_M / _EXTENT_M)}"/>',
        f'<headlight ambient="{_f(lg.ambient, lg.ambient, lg.ambient)}" diffuse="{_f(*(lg.headlight_diffuse,) * 3)}" specular="0 0 0"/>',
        "</visual>",
    ]
    sections = [
        ("default", []),
        ("asset", [f'<texture name="tex_sky" type="skybox" builtin="gradient" rgb1="{_f(*sky)}" rgb2="0.2 0.22 0.25" width="256" height="256"/>'] + x.asset),
        ("worldbody", x.world),
        ("contact", x.contact),
        ("equality", x.equality),
        ("tendon", []),
        ("actuator", x.actuator),
        ("sensor", []),
    ]
    out = head
    for name, items in sections:
        items = list(items) + ([extra[name]] if extra.get(name) else [])
        if items:
            out += [f"<{name}>", *items, f"</{name}>"]
    out.append("</mujoco>")
    return "\n".join(out) + "\n"


# --- index ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TargetInfo:
    """Ground truth of one ``target_<j>`` capsule (for the simulator, the tie judge, tests and the
    oracle detector; never for the stack)."""

    geom_name: str
    geom_id: int
    name: str  # scenario object name
    label: str  # 'bar' or 'branch'
    p0_world: NDArray[np.float64]  # (3,) [m]
    p1_world: NDArray[np.float64]  # (3,) [m]
    radius_m: float
    is_target: bool


@dataclass(frozen=True)
class SceneIndex:
    """Names and ids of everything the simulator modules address. Ids index ``model``'s arrays."""

    scenario: Scenario
    cubix_body_id: int
    cubix_geom_id: int
    cubix_joint_id: int
    cubix_qpos_adr: int  # qpos[adr:adr+7] = position (3) [m; world], quaternion (w, x, y, z) MuJoCo order
    winch_exit_site_ids: dict[str, int]  # WINCH_EXIT_NAMES order
    helipad_body_ids: tuple[int, ...]
    helipad_joint_ids: tuple[int, ...]
    helipad_actuator_ids: tuple[int, ...]
    helipad_dock_site_ids: tuple[int, ...]
    pan_joint_id: int
    tilt_joint_id: int
    pan_actuator_id: int
    tilt_actuator_id: int
    camera_id: int
    camera_name: str
    drone_body_ids: tuple[int, ...]
    drone_joint_ids: tuple[int, ...]
    drone_qpos_adrs: tuple[int, ...]
    drone_pads: tuple[int, ...]
    anchor_site_ids: tuple[int, ...]
    dock_eq_ids: tuple[int, ...]
    targets: tuple[TargetInfo, ...]
    object_geoms: dict[str, tuple[int, str]] = field(default_factory=dict)  # geom name → (geom id, label)

    def geom_label(self, geom_id: int) -> str:
        """Label of a geom id: 'bar', 'branch', 'trunk', 'post', 'wall', 'box', 'clutter', 'ground',
        'cubix', 'drone_<i>', or 'other'."""
        for name, (gid, label) in self.object_geoms.items():
            if gid == geom_id:
                return label
        return "other"


def _id(model: mujoco.MjModel, kind: int, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ValueError(f"model has no {mujoco.mjtObj(kind).name} named {name!r}")
    return int(i)


def scene_index(model: mujoco.MjModel, scenario: Scenario) -> SceneIndex:
    """Look up every name :func:`build_mjcf` wrote in a compiled ``model`` (of the resolved ``scenario``)."""
    O = mujoco.mjtObj
    scn = resolve_scenario(scenario, None)
    g = lambda n: _id(model, O.mjOBJ_GEOM, n)  # noqa: E731
    targets = []
    for j, t in enumerate(target_capsules(scn)):
        targets.append(TargetInfo(f"target_{j}", g(f"target_{j}"), t.name, t.label, np.asarray(t.p0_world), np.asarray(t.p1_world), t.radius_m, t.is_target))
    objects: dict[str, tuple[int, str]] = {}
    for gid in range(model.ngeom):
        name = mujoco.mj_id2name(model, O.mjOBJ_GEOM, gid) or ""
        if name.startswith("target_"):
            label = targets[int(name.split("_")[1])].label
        elif name.startswith("box_"):
            label = next(b.kind for b in scn.environment.boxes if f"box_{b.name}" == name)
        elif name.startswith(("cubix", "helipad_", "cam_", "d455")):
            label = "cubix"
        elif name.startswith("drone_"):
            label = "drone_" + name.split("_")[1]
        else:
            label = next((p for p in ("trunk", "post", "clutter", "ground") if name.startswith(p)), "other")
        if name:
            objects[name] = (gid, label)
    joint = lambda n: _id(model, O.mjOBJ_JOINT, n)  # noqa: E731
    act = lambda n: _id(model, O.mjOBJ_ACTUATOR, n)  # noqa: E731
    site = lambda n: _id(model, O.mjOBJ_SITE, n)  # noqa: E731
    n_drones = len(scn.drones.pads)
    drone_joints = tuple(joint(f"drone_{i}_free") for i in range(n_drones))
    cubix_joint = joint("cubix_free")
    return SceneIndex(
        scenario=scn,
        cubix_body_id=_id(model, O.mjOBJ_BODY, "cubix"),
        cubix_geom_id=g("cubix_box"),
        cubix_joint_id=cubix_joint,
        cubix_qpos_adr=int(model.jnt_qposadr[cubix_joint]),
        winch_exit_site_ids={n: site(n) for n in WINCH_EXIT_NAMES},
        helipad_body_ids=tuple(_id(model, O.mjOBJ_BODY, f"helipad_{k}") for k in range(4)),
        helipad_joint_ids=tuple(joint(f"helipad_{k}_hinge") for k in range(4)),
        helipad_actuator_ids=tuple(act(f"helipad_{k}_servo") for k in range(4)),
        helipad_dock_site_ids=tuple(site(f"helipad_{k}_dock") for k in range(4)),
        pan_joint_id=joint("cam_pan"),
        tilt_joint_id=joint("cam_tilt"),
        pan_actuator_id=act("cam_pan_servo"),
        tilt_actuator_id=act("cam_tilt_servo"),
        camera_id=_id(model, O.mjOBJ_CAMERA, D455_CAMERA_NAME),
        camera_name=D455_CAMERA_NAME,
        drone_body_ids=tuple(_id(model, O.mjOBJ_BODY, f"drone_{i}") for i in range(n_drones)),
        drone_joint_ids=drone_joints,
        drone_qpos_adrs=tuple(int(model.jnt_qposadr[j]) for j in drone_joints),
        drone_pads=tuple(scn.drones.pads),
        anchor_site_ids=tuple(site(f"anchor_{i}") for i in range(n_drones)),
        dock_eq_ids=tuple(_id(model, O.mjOBJ_EQUALITY, f"dock_{i}") for i in range(n_drones)),
        targets=tuple(targets),
        object_geoms=objects,
    )


def build_model(scenario: Scenario, extra_xml: Mapping[str, str] | None = None) -> tuple[mujoco.MjModel, SceneIndex]:
    """Compile ``scenario`` → (``mujoco.MjModel``, :class:`SceneIndex`). See :func:`build_mjcf`."""
    scn = resolve_scenario(scenario, None)
    model = mujoco.MjModel.from_xml_string(build_mjcf(scn, extra_xml))
    return model, scene_index(model, scn)


def make_data(model: mujoco.MjModel, index: SceneIndex) -> mujoco.MjData:
    """``mujoco.MjData`` at t = 0: helipads at their initial angle, the camera head at its initial
    pan/tilt, every servo's ctrl holding that state, drones docked; kinematics computed."""
    data = mujoco.MjData(model)
    cm = index.scenario.robot.camera_mount
    pan, tilt = math.radians(cm.pan_init_deg), math.radians(cm.tilt_init_deg)
    data.qpos[model.jnt_qposadr[index.pan_joint_id]] = pan
    data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = tilt
    data.ctrl[index.pan_actuator_id] = pan
    data.ctrl[index.tilt_actuator_id] = tilt
    q0 = _initial_helipad_angle(index.scenario)
    for a in index.helipad_actuator_ids:
        data.ctrl[a] = q0
    mujoco.mj_forward(model, data)
    return data


def set_pan_tilt(data: mujoco.MjData, index: SceneIndex, pan_rad: float, tilt_rad: float) -> None:
    """Command the camera head: servo targets pan / tilt [rad] (tilt positive = looking up)."""
    data.ctrl[index.pan_actuator_id] = float(pan_rad)
    data.ctrl[index.tilt_actuator_id] = float(tilt_rad)


def set_helipads(data: mujoco.MjData, index: SceneIndex, unfolded: bool, pads: tuple[int, ...] = (0, 1, 2, 3)) -> None:
    """Command helipads to unfold (True) or fold (False)."""
    for k in pads:
        data.ctrl[index.helipad_actuator_ids[k]] = HELIPAD_UNFOLDED_RAD if unfolded else HELIPAD_FOLDED_RAD


#: Rotation from the optical frame (x right, y down, z forward) to MuJoCo's camera frame (x right, y up, −z forward).
R_MJCAM_OPTICAL: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])


def T_world_camera_optical(model: mujoco.MjModel, data: mujoco.MjData, camera: str | int = D455_CAMERA_NAME) -> NDArray[np.float64]:
    """``T_world_camera`` (4, 4) of ``camera`` in the optical convention (x right, y down, z forward),
    from ``data.cam_xpos`` / ``cam_xmat`` (valid after ``mj_forward`` / ``mj_kinematics``)."""
    cid = camera if isinstance(camera, int) else _id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    R_world_mjcam = np.asarray(data.cam_xmat[cid], dtype=np.float64).reshape(3, 3)
    return make_transform(R_world_mjcam @ R_MJCAM_OPTICAL, np.asarray(data.cam_xpos[cid], dtype=np.float64))


def T_world_site(data: mujoco.MjData, site_id: int) -> NDArray[np.float64]:
    """``T_world_site`` (4, 4) of a site (e.g. a helipad dock: the drone's init frame)."""
    R = np.asarray(data.site_xmat[site_id], dtype=np.float64).reshape(3, 3)
    return make_transform(R, np.asarray(data.site_xpos[site_id], dtype=np.float64))


def T_world_body(data: mujoco.MjData, body_id: int) -> NDArray[np.float64]:
    """``T_world_body`` (4, 4) of a body (e.g. CubiX or a drone) — simulator truth."""
    R = np.asarray(data.xmat[body_id], dtype=np.float64).reshape(3, 3)
    return make_transform(R, np.asarray(data.xpos[body_id], dtype=np.float64))
