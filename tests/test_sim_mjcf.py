"""MJCF builder: every scene compiles for several seeds, names and masses are right, the robot rests,
helipads and the camera head follow their servos, docked drones ride along."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: its GL backend is fixed at import

import mujoco  # noqa: E402
import numpy as np
import pytest

from flyanchor.sim.mjcf import (
    CONTACT_DRONE,
    CONTACT_ENV,
    CONTACT_ROBOT,
    GROUP_HELPER,
    WINCH_EXIT_NAMES,
    T_world_body,
    T_world_camera_optical,
    T_world_site,
    build_mjcf,
    build_model,
    make_data,
    set_helipads,
    set_pan_tilt,
)
from flyanchor.sim.scenario import load_scenario

SCENES = ("cliff", "tree", "four_frames")


def _collide(a: tuple[int, int], b: tuple[int, int]) -> bool:
    return bool((a[0] & b[1]) or (b[0] & a[1]))


@pytest.mark.parametrize("name", SCENES)
def test_scene_compiles_for_seeds(name: str) -> None:
    for seed in range(5):
        scn = load_scenario(name, seed)
        model, index = build_model(scn)
        assert model.opt.timestep == pytest.approx(0.002)
        assert model.body_subtreemass[index.cubix_body_id] == pytest.approx(scn.robot.mass_kg)
        for b in index.drone_body_ids:
            assert model.body_subtreemass[b] == pytest.approx(scn.drones.mass_kg)
        assert len(index.drone_body_ids) == len(scn.drones.pads) == len(index.anchor_site_ids)
        assert [t.geom_name for t in index.targets] == [f"target_{j}" for j in range(len(index.targets))]
        for t in index.targets:
            assert model.geom_type[t.geom_id] == mujoco.mjtGeom.mjGEOM_CAPSULE
            assert model.geom_size[t.geom_id][0] == pytest.approx(t.radius_m)
            assert index.geom_label(t.geom_id) == t.label
        assert list(index.winch_exit_site_ids) == list(WINCH_EXIT_NAMES)
        assert all(model.site_group[s] == GROUP_HELPER for s in index.winch_exit_site_ids.values())


def test_model_is_stable_robot_rests_drones_stay_docked() -> None:
    scn = load_scenario("four_frames", 1)
    model, index = build_model(scn)
    data = make_data(model, index)
    p_drone0 = np.array([data.xpos[b] for b in index.drone_body_ids])
    for _ in range(500):  # 1 s
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    T = T_world_body(data, index.cubix_body_id)
    assert T[2, 3] == pytest.approx(0.5 * scn.robot.size_m, abs=0.01)
    assert np.linalg.norm(T[:2, 3] - scn.robot.xy_m) < 0.01
    p_drone = np.array([data.xpos[b] for b in index.drone_body_ids])
    assert np.max(np.linalg.norm(p_drone - p_drone0, axis=1)) < 0.01


def test_winch_exits_at_the_corners() -> None:
    scn = load_scenario("cliff", None)
    model, index = build_model(scn)
    data = make_data(model, index)
    T_world_cubix = T_world_body(data, index.cubix_body_id)
    a = 0.5 * scn.robot.size_m - scn.robot.winch_inset_m
    for name, sid in index.winch_exit_site_ids.items():
        p = np.linalg.inv(T_world_cubix) @ np.append(data.site_xpos[sid], 1.0)
        _, v, fr, lr = name.split("_")
        expect = [a if fr == "front" else -a, a if lr == "left" else -a, a if v == "top" else -a]
        np.testing.assert_allclose(p[:3], expect, atol=1e-9)


def test_helipads_unfold_and_camera_head_follows() -> None:
    scn = load_scenario("four_frames", None)
    model, index = build_model(scn)
    data = make_data(model, index)
    assert scn.helipads.initial == "folded"
    for j in index.helipad_joint_ids:
        assert data.qpos[model.jnt_qposadr[j]] == pytest.approx(0.5 * math.pi)
    dock_z = T_world_site(data, index.helipad_dock_site_ids[0])[:3, 2]
    assert abs(dock_z[2]) < 1e-6  # folded: the pad normal is horizontal
    set_helipads(data, index, unfolded=True)
    set_pan_tilt(data, index, math.radians(90), math.radians(-20))
    for _ in range(1000):  # 2 s
        mujoco.mj_step(model, data)
    for j in index.helipad_joint_ids:
        assert abs(data.qpos[model.jnt_qposadr[j]]) < 0.03
    for i, pad in enumerate(index.drone_pads):
        T_dock = T_world_site(data, index.helipad_dock_site_ids[pad])
        assert T_dock[2, 2] > 0.999  # unfolded: normal up
        T_drone = T_world_body(data, index.drone_body_ids[i])
        assert np.linalg.norm(T_drone[:3, 3] - T_dock[:3, 3]) < 0.03  # still docked on its pad
        assert T_drone[2, 3] > T_dock[2, 3]
    assert data.qpos[model.jnt_qposadr[index.pan_joint_id]] == pytest.approx(math.radians(90), abs=0.01)
    assert data.qpos[model.jnt_qposadr[index.tilt_joint_id]] == pytest.approx(math.radians(-20), abs=0.02)


def test_optical_frame_convention() -> None:
    scn = load_scenario("cliff", None)
    model, index = build_model(scn)
    data = make_data(model, index)
    data.qpos[model.jnt_qposadr[index.pan_joint_id]] = 0.0
    data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = 0.0
    mujoco.mj_forward(model, data)
    T = T_world_camera_optical(model, data)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    R_world_cubix = T_world_body(data, index.cubix_body_id)[:3, :3]
    np.testing.assert_allclose(T[:3, 2], R_world_cubix[:, 0], atol=1e-9)  # z forward = CubiX +x
    np.testing.assert_allclose(T[:3, 1], -R_world_cubix[:, 2], atol=1e-9)  # y down
    np.testing.assert_allclose(T[:3, 0], -R_world_cubix[:, 1], atol=1e-9)  # x right
    data.qpos[model.jnt_qposadr[index.tilt_joint_id]] = math.radians(30)
    mujoco.mj_forward(model, data)
    assert T_world_camera_optical(model, data)[2, 2] == pytest.approx(math.sin(math.radians(30)), abs=1e-9)  # tilt up


def test_contact_bits() -> None:
    model, index = build_model(load_scenario("cliff", None))
    env = (int(model.geom_contype[index.targets[0].geom_id]), int(model.geom_conaffinity[index.targets[0].geom_id]))
    assert env == CONTACT_ENV
    drone = (int(model.geom_contype[model.body_geomadr[index.drone_body_ids[0]]]), int(model.geom_conaffinity[model.body_geomadr[index.drone_body_ids[0]]]))
    assert drone == CONTACT_DRONE
    assert _collide(CONTACT_DRONE, CONTACT_ENV) and _collide(CONTACT_ROBOT, CONTACT_ENV) and _collide(CONTACT_DRONE, CONTACT_ROBOT)
    assert not _collide(CONTACT_ENV, CONTACT_ENV) and not _collide(CONTACT_ROBOT, CONTACT_ROBOT)


def test_extra_xml_sections() -> None:
    scn = load_scenario("cliff", None)
    xml = build_mjcf(scn, {"worldbody": '<body name="probe" pos="0 3 1"><geom type="sphere" size="0.05"/></body>',
                           "sensor": '<framepos name="cubix_pos" objtype="body" objname="cubix"/>'})
    model = mujoco.MjModel.from_xml_string(xml)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "probe") >= 0 and model.nsensor == 1
    with pytest.raises(ValueError, match="extra_xml keys"):
        build_mjcf(scn, {"bodies": ""})
