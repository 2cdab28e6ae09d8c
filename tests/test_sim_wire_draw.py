"""The wires in the D455 image (flyanchor.sim.wire_draw): runs of nodes drawn as one capsule stay
within the configured distance of the wire, and the image differs from the one with every segment
drawn only on and beside the wire's own pixels."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from flyanchor.sim.wire_draw import chord_nodes


def _hausdorff_m(a_world: np.ndarray, b_world: np.ndarray, step_m: float = 5e-4) -> float:
    """Hausdorff distance [m] between two polylines (N, 3), (M, 3): points every ≤ ``step_m`` along each,
    their exact distances from the other polyline's segments."""
    def samples(x: np.ndarray) -> np.ndarray:
        out = [x[-1:]]
        for p, q in zip(x[:-1], x[1:]):
            t = np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(q - p) / step_m) + 1), endpoint=False)[:, None]
            out.append(p + t * (q - p))
        return np.concatenate(out)

    def gap(points: np.ndarray, x: np.ndarray) -> np.ndarray:
        a, d = x[:-1], x[1:] - x[:-1]
        ll = np.maximum((d * d).sum(axis=1), 1e-300)
        e = points[:, None, :] - a[None]
        t = np.clip((e * d[None]).sum(axis=2) / ll, 0.0, 1.0)
        return np.linalg.norm(e - t[..., None] * d[None], axis=2).min(axis=1)

    return float(max(gap(samples(a_world), b_world).max(), gap(samples(b_world), a_world).max()))


@pytest.mark.parametrize("merge_m", [2.5e-5, 1e-4, 1e-3])
def test_the_chords_stay_within_the_merge_distance_of_the_wire(merge_m: float) -> None:
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 1.0, 120)
    # A sagging span, a wrap of 2 cm radius and a jittered hanging tail, 2-cm segments
    span = np.c_[2.0 * s, 0.0 * s, 1.0 - 0.15 * 4.0 * s * (1.0 - s)]
    th = np.arange(0.0, 4.0 * np.pi, 0.8)
    wrap = span[-1] + np.c_[0.02 * np.sin(th), 0.01 * th / np.pi, 0.02 * (np.cos(th) - 1.0)]
    tail = wrap[-1] + np.c_[np.zeros(50), np.zeros(50), -0.02 * np.arange(1, 51)] + rng.normal(0.0, 2e-5, (50, 3))
    nodes = np.concatenate([span, wrap, tail])
    keep = chord_nodes(nodes, merge_m)
    assert keep[0] == 0 and keep[-1] == len(nodes) - 1 and np.all(np.diff(keep) > 0)
    assert len(keep) < (len(nodes) / 2 if merge_m >= 1e-4 else len(nodes))
    assert _hausdorff_m(nodes, nodes[keep]) <= merge_m * 1.001


def test_merge_zero_keeps_every_node_and_bad_distances_are_refused() -> None:
    nodes = np.c_[np.linspace(0.0, 1.0, 30), np.zeros(30), np.zeros(30)]
    np.testing.assert_array_equal(chord_nodes(nodes, 0.0), np.arange(30))
    np.testing.assert_array_equal(chord_nodes(nodes, 1e-4), [0, 29])
    np.testing.assert_array_equal(chord_nodes(nodes[:1], 1e-4), [0])
    for bad in (-1e-4, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="merge_m"):
            chord_nodes(nodes, bad)


def _wires_over_the_bars(w) -> list[np.ndarray]:
    """Four wires of 2-cm segments [m; world] in front of the four_frames D455: from CubiX's top, sagging
    15 cm, to each bar, twice round it, and 1 m straight down."""
    import mujoco

    def geom(name: str) -> int:
        return mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, name)

    top = w.data.geom_xpos[geom("cubix_box")] + np.array([0.0, 0.0, 0.2])
    wires = []
    for k in range(4):
        g = geom(f"target_{k}")
        c, ax = w.data.geom_xpos[g], w.data.geom_xmat[g].reshape(3, 3)[:, 2]
        e = top + np.array([0.15 * (-1) ** k, 0.15 * (-1) ** (k // 2), 0.0])
        s = np.linspace(0.0, 1.0, int(np.linalg.norm(c - e) / 0.02))[:, None]
        span = e + (c - e) * s - 0.6 * s * (1.0 - s) * np.array([0.0, 0.0, 1.0])
        u = np.cross(ax, [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        v = np.cross(ax, u)
        th = np.arange(0.0, 4.0 * np.pi, 0.02 / 0.024)[:, None]
        wrap = c + 0.024 * (np.cos(th) * u + np.sin(th) * v) + th / (4.0 * np.pi) * 0.05 * ax
        tail = wrap[-1] - np.linspace(0.0, 1.0, 50)[:, None] * np.array([0.0, 0.0, 1.0])
        wires.append(np.concatenate([span, wrap, tail]))
    return wires


def test_merged_wires_change_the_image_only_on_the_wire() -> None:
    """The four_frames D455 frame with four wires drawn as chords of 0.1 mm (the default) against every
    segment drawn: fewer capsules, the same pixels everywhere off the wire (bit for bit), and the
    wire's pixels the same to a few per cent of them."""
    from flyanchor.sim.scenario import DepthNoiseSpec
    from flyanchor.sim.wire_draw import draw_wires
    from flyanchor.sim.world import SimWorld, SimWorldConfig

    assert SimWorldConfig().wire_render_merge_m == 1e-4
    w = SimWorld("four_frames", seed=0)
    try:
        cam = w.camera
        cam.noise = DepthNoiseSpec(enabled=False, min_range_m=0.0, max_range_m=50.0)
        wires = _wires_over_the_bars(w)
        frames, n_geoms = {}, {}
        for merge_m in (None, 0.0, 1e-4):
            cam.scene_hook = None if merge_m is None else (
                lambda scene, m=merge_m: draw_wires(scene, wires, 0.002, cam.intrinsics, m))
            frames[merge_m] = cam.render(w.data)
            n_geoms[merge_m] = cam._scene.ngeom
    finally:
        w.close()
    bare, every, merged = frames[None], frames[0.0], frames[1e-4]

    def on_wire(f) -> np.ndarray:
        same_depth = (f.depth_m == bare.depth_m) | (np.isnan(f.depth_m) & np.isnan(bare.depth_m))
        return (f.rgb != bare.rgb).any(axis=-1) | ~same_depth

    wire_every, wire_merged = on_wire(every), on_wire(merged)
    assert wire_every.sum() > 2000  # the wires are in the image
    assert n_geoms[1e-4] - n_geoms[None] < 0.6 * (n_geoms[0.0] - n_geoms[None])
    near = ndimage.binary_dilation(wire_every | wire_merged, iterations=2)
    np.testing.assert_array_equal(merged.rgb[~near], every.rgb[~near])
    np.testing.assert_array_equal(merged.depth_m[~near], every.depth_m[~near])
    assert (wire_every ^ wire_merged).sum() <= 0.05 * wire_every.sum()
