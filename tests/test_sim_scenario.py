"""Scenario schema: the three scenes load and are what the paper describes; seeds perturb within the
documented ranges; bad files name file, field and value."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flyanchor.config_loader import ConfigError
from flyanchor.sim.scenario import (
    MAX_LIFTABLE_MASS_KG,
    Scenario,
    available_scenarios,
    load_scenario,
    resolve_scenario,
    scenario_dir,
    target_capsules,
)

SCENES = ("cliff", "tree", "four_frames")


def _segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, n: int = 200) -> float:
    s = np.linspace(0.0, 1.0, n)[:, None]
    pa, pb = a0 + s * (a1 - a0), b0 + s * (b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def test_shipped_scenes_listed() -> None:
    assert scenario_dir().is_dir()
    assert set(SCENES) <= set(available_scenarios())


@pytest.mark.parametrize("name", SCENES)
def test_scene_loads_for_seeds(name: str) -> None:
    for seed in (None, 0, 1, 2, 3, 4):
        scn = load_scenario(name, seed)
        assert scn.resolved and scn.seed == seed
        assert scn.robot.mass_kg < MAX_LIFTABLE_MASS_KG
        assert all(c.rgba is not None for c in scn.environment.clutter)
        assert scn.environment.lighting.lights


def test_cliff_is_a_wall_with_a_bar_on_its_top_edge() -> None:
    scn = load_scenario("cliff", None)
    (wall,) = [b for b in scn.environment.boxes if b.kind == "wall"]
    top = wall.center_m[2] + 0.5 * wall.size_m[2]
    assert 1.5 <= top <= 2.0
    (bar,) = target_capsules(scn)
    assert bar.label == "bar" and bar.is_target
    face_x = wall.center_m[0] - 0.5 * wall.size_m[0]
    for p in (bar.p0_world, bar.p1_world):
        assert p[2] > top and face_x < p[0] < face_x + 0.5  # above the top, near the front edge
    assert len(scn.drones.pads) == 1


def test_tree_has_a_horizontal_target_branch_with_close_neighbours() -> None:
    scn = load_scenario("tree", None)
    caps = target_capsules(scn)
    targets = [c for c in caps if c.is_target]
    assert len(targets) == 1 and targets[0].label == "branch"
    (branch,) = [b for t in scn.environment.trees for b in t.branches if b.target]
    assert abs(branch.elevation_deg) <= 15.0
    t = targets[0]
    others = [c for c in caps if not c.is_target]
    assert len(others) >= 3
    d = min(_segment_distance(np.array(t.p0_world), np.array(t.p1_world), np.array(o.p0_world), np.array(o.p1_world)) for o in others)
    # Obstacles close enough that a wrap of ~0.3 m radius around the target would touch them (the
    # roots at the trunk are excluded by measuring from the target's outer half).
    mid = 0.5 * (np.array(t.p0_world) + np.array(t.p1_world))
    d_outer = min(_segment_distance(mid, np.array(t.p1_world), np.array(o.p0_world), np.array(o.p1_world)) for o in others)
    assert d < 0.5 and d_outer < 0.8


def test_four_frames_two_in_front_two_behind() -> None:
    scn = load_scenario("four_frames", None)
    bars = [c for c in target_capsules(scn) if c.is_target]
    assert len(bars) == 4 and len(scn.drones.pads) == 4
    xs = [0.5 * (c.p0_world[0] + c.p1_world[0]) - scn.robot.xy_m[0] for c in bars]
    assert sum(x > 1.0 for x in xs) == 2 and sum(x < -1.0 for x in xs) == 2
    assert all(b.posts is not None for b in scn.environment.bars)


def test_seed_perturbs_within_ranges_and_is_deterministic() -> None:
    nominal = load_scenario("four_frames", None)
    rz = nominal.randomization
    a, b, c = load_scenario("four_frames", 3), load_scenario("four_frames", 3), load_scenario("four_frames", 4)
    assert a == b and a != c
    for scn in (a, c):
        dx, dy = np.subtract(scn.robot.xy_m, nominal.robot.xy_m)
        assert abs(dx) <= rz.robot_xy_m and abs(dy) <= rz.robot_xy_m and (dx, dy) != (0.0, 0.0)
        assert abs(scn.robot.yaw_deg - nominal.robot.yaw_deg) <= rz.robot_yaw_deg
        for bn, bs in zip(target_capsules(nominal), target_capsules(scn)):
            cn = 0.5 * (np.array(bn.p0_world) + np.array(bn.p1_world))
            cs = 0.5 * (np.array(bs.p0_world) + np.array(bs.p1_world))
            assert np.all(np.abs(cs - cn) <= rz.target_xyz_m + 1e-9)
            assert math.isclose(np.linalg.norm(np.subtract(bs.p1_world, bs.p0_world)), np.linalg.norm(np.subtract(bn.p1_world, bn.p0_world)), rel_tol=1e-9)


def test_clutter_shares_the_bar_colours() -> None:
    for seed in range(5):
        scn = load_scenario("four_frames", seed)
        bar_colors = {b.rgba for b in scn.environment.bars}
        clutter_colors = {c.rgba for c in scn.environment.clutter}
        assert bar_colors <= clutter_colors, "every bar colour must also appear on clutter"


def test_resolve_is_idempotent_and_user_path_works(tmp_path: Path) -> None:
    scn = load_scenario("cliff", 2)
    assert resolve_scenario(scn, 7) is scn
    user = tmp_path / "my_cliff.yaml"
    user.write_text((scenario_dir() / "cliff.yaml").read_text(encoding="utf-8"), encoding="utf-8")
    assert load_scenario(user, 2) == scn
    assert load_scenario(str(user), 2) == scn


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scene.yaml"
    p.write_text(text, encoding="utf-8")
    return p


BASE = "name: t\nenvironment:\n  bars:\n    - {name: b, p0_m: [1, 0, 1], p1_m: [1, 1, 1]}\n"


@pytest.mark.parametrize(
    ("extra", "field", "value"),
    [
        ("robot:\n  mass_kg: 25\n", "robot.mass_kg", "25"),
        ("robot:\n  size_mm: 0.4\n", "robot.size_mm", "0.4"),
        ("drones:\n  pads: [0, 0]\n", "drones.pads", "[0, 0]"),
        ("drones:\n  pads: [5]\n", "drones.pads[0]", "5"),
        ("sensors:\n  camera:\n    depth:\n      subpixel_px: -0.1\n", "sensors.camera.depth.subpixel_px", "-0.1"),
        ("helipads:\n  initial: half\n", "helipads.initial", "half"),
        ("robot:\n  camera_mount:\n    tilt_init_deg: 120\n", "robot.camera_mount", "120"),
    ],
)
def test_bad_values_name_file_field_value(tmp_path: Path, extra: str, field: str, value: str) -> None:
    p = _write(tmp_path, BASE + extra)
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert str(p) in msg and field in msg and value in msg, msg


def test_bar_forms_and_targets_validated(tmp_path: Path) -> None:
    both = "name: t\nenvironment:\n  bars:\n    - {name: b, p0_m: [1, 0, 1], p1_m: [1, 1, 1], center_m: [1, 0.5, 1]}\n"
    with pytest.raises(ConfigError, match=r"environment\.bars\[0\].*either p0_m and p1_m"):
        load_scenario(_write(tmp_path, both))
    none = "name: t\nenvironment:\n  bars:\n    - {name: b, p0_m: [1, 0, 1], p1_m: [1, 1, 1], target: false}\n"
    with pytest.raises(ConfigError, match="at least one tie target"):
        load_scenario(_write(tmp_path, none))
    dup = BASE + "  posts:\n    - {name: b, xy_m: [0, 3], height_m: 1}\n"
    with pytest.raises(ConfigError, match="'b' appears twice"):
        load_scenario(_write(tmp_path, dup))


def test_unknown_scene_and_missing_file() -> None:
    with pytest.raises(ConfigError, match="available: .*cliff"):
        load_scenario("no_such_scene")
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario("/nonexistent/dir/scene.yaml")


def test_defaults_documented() -> None:
    def walk(cls: type, prefix: str = "") -> None:
        for name, f in cls.model_fields.items():
            assert f.description, f"{prefix}{name} has no description"
            ann = f.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                walk(ann, f"{prefix}{name}.")

    walk(Scenario)
