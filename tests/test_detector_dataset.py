"""Dataset writer (tiny seeded run through the simulator) and the oracle detector."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from flyanchor.detector import CLASS_NAMES
from flyanchor.detector.dataset import (DatasetConfig, LabelledBox, boxes_from_segmentation, load_image, read_yolo_labels, split_counts,
                                        write_dataset, yolo_lines)
from flyanchor.detector.oracle import OracleConfig, OracleDetector


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("det_ds")
    cfg = DatasetConfig(width_px=320, height_px=180, views_per_scene=3, save_segmentation=True)
    manifest = write_dataset(out, 3, seed=11, config=cfg, workers=1)
    return out, manifest


def test_split_counts() -> None:
    assert split_counts(3, (0.75, 0.125, 0.125)) == {"train": 1, "val": 1, "test": 1}
    c = split_counts(1900, (0.75, 0.125, 0.125))
    assert sum(c.values()) == 1900 and c["val"] == c["test"] == 238


def test_dataset_layout_and_labels_match_segmentation(tiny_dataset: tuple[Path, dict]) -> None:
    out, manifest = tiny_dataset
    doc = yaml.safe_load((out / "data.yaml").read_text())
    assert doc["names"] == {0: "bar", 1: "branch", 2: "anchor"}
    assert {doc["train"], doc["val"], doc["test"]} == {"images/train", "images/val", "images/test"}
    seeds = {s: {tuple(x) for x in manifest["splits"][s]["scene_seeds"]} for s in ("train", "val", "test")}
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"]) and not (seeds["val"] & seeds["test"])
    images = sorted((out / "images").rglob("*.jpg"))
    assert len(images) == 3
    n_boxes = 0
    for img_path in images:
        split = img_path.parent.name
        rgb = load_image(img_path)
        assert rgb.shape == (180, 320, 3)
        label = out / "labels" / split / f"{img_path.stem}.txt"
        assert label.is_file()
        for line in label.read_text().splitlines():
            f = line.split()
            assert len(f) == 5 and int(f[0]) in (0, 1, 2)
            assert all(0.0 <= float(v) <= 1.0 for v in f[1:])
        cls, boxes = read_yolo_labels(label, 320, 180)
        seg_file = np.load(out / "segmentation" / split / f"{img_path.stem}.npz")
        want = boxes_from_segmentation(seg_file["seg"], seg_file["geom_class"], seg_file["geom_instance"], 6.0, 30)
        assert len(want) == len(cls)
        for b, c, w in zip(boxes, cls, want):
            assert c == w.class_id
            np.testing.assert_allclose(b, w.box_xyxy, atol=1e-3 * 320)
            seg = seg_file["seg"]
            x1, y1, x2, y2 = (int(round(v)) for v in w.box_xyxy)
            inside = seg[y1:y2, x1:x2]
            inst = seg_file["geom_instance"][np.maximum(inside, 0)]
            assert np.any(inside >= 0)
            # the box is tight: its border rows/columns contain pixels of some labelled object of that class
            cls_map = np.where(inside >= 0, seg_file["geom_class"][np.maximum(inside, 0)], -1)
            assert np.any(cls_map[0] == c) and np.any(cls_map[-1] == c) and np.any(cls_map[:, 0] == c) and np.any(cls_map[:, -1] == c)
            assert inst.size > 0
        n_boxes += len(cls)
    assert n_boxes == sum(sum(manifest["splits"][s]["boxes"].values()) for s in manifest["splits"])


def test_boxes_from_segmentation_visible_part_and_tiny_drop() -> None:
    seg = np.full((40, 60), -1, dtype=np.int32)
    seg[5:15, 10:50] = 0     # geom 0: bar, 10 x 40 px
    seg[5:15, 20:30] = 3     # an occluder (not labelled) in front of the bar's middle
    seg[30:33, 5:8] = 1      # geom 1: branch, 3 x 3 px → dropped (tiny)
    seg[20:30, 40:52] = 2    # geom 2: drone part A
    seg[30:35, 40:45] = 4    # geom 4: drone part B (same instance)
    geom_class = np.array([0, 1, 2, -1, 2])
    geom_inst = np.array([0, 1, 9, -1, 9])
    boxes = boxes_from_segmentation(seg, geom_class, geom_inst, min_box_px=6, min_visible_px=30)
    got = {b.class_id: b for b in boxes}
    assert set(got) == {0, 2}
    assert got[0].box_xyxy == (10.0, 5.0, 50.0, 15.0) and got[0].visible_px == 300
    assert got[2].box_xyxy == (40.0, 20.0, 52.0, 35.0) and got[2].visible_px == 145
    assert yolo_lines([LabelledBox(0, (10.0, 5.0, 50.0, 15.0), 300)], 60, 40) == ["0 0.500000 0.250000 0.666667 0.250000"]


def test_oracle_detector_perfect_and_degraded() -> None:
    seg = np.full((100, 200), -1, dtype=np.int32)
    seg[10:20, 10:150] = 0
    seg[50:90, 100:140] = 1
    seg[60:70, 20:40] = 2
    gc, gi = np.array([0, 1, 2]), np.array([0, 1, 2])
    perfect = OracleDetector(lambda: seg, gc, gi)
    dets = perfect.detect(np.zeros((100, 200, 3), dtype=np.uint8))
    assert sorted((d.label, d.box_xyxy) for d in dets) == sorted([
        ("bar", (10.0, 10.0, 150.0, 20.0)), ("branch", (100.0, 50.0, 140.0, 90.0)), ("anchor", (20.0, 60.0, 40.0, 70.0))])
    assert set(CLASS_NAMES) == {d.label for d in dets}
    missing = OracleDetector(lambda: seg, gc, gi, OracleConfig(miss_prob=1.0))
    assert missing.detect(np.zeros((100, 200, 3), dtype=np.uint8)) == []
    jitter = OracleDetector(lambda: seg, gc, gi, OracleConfig(jitter_px=2.0, seed=3))
    jd = {d.label: np.array(d.box_xyxy) for d in jitter.detect(np.zeros((100, 200, 3), dtype=np.uint8))}
    assert 0 < np.abs(jd["bar"] - [10, 10, 150, 20]).max() < 12
    with pytest.raises(ValueError, match="differ in size"):
        perfect.detect(np.zeros((50, 50, 3), dtype=np.uint8))


def test_oracle_from_scene_matches_dataset_labels() -> None:
    from flyanchor.detector.dataset import SceneRenderer

    r = SceneRenderer(np.random.SeedSequence([5, 0, 0]), DatasetConfig(width_px=320, height_px=180))
    try:
        r.random_pose()
        rgb, boxes, seg = r.render_view()
        oracle = OracleDetector.from_scene(r.camera, r.data, r.index)
        dets = oracle.detect(rgb)
        assert sorted(d.box_xyxy for d in dets) == sorted(b.box_xyxy for b in boxes)
    finally:
        r.close()


def test_dataset_command(tmp_path: Path) -> None:
    from rich.console import Console

    from flyanchor.cli import build_parser

    args = build_parser().parse_args(["detector", "dataset", "--out", str(tmp_path / "ds"), "--images", "3", "--seed", "2",
                                      "--width", "256", "--height", "144"])
    assert args.func(args, Console(quiet=True)) == 0
    assert (tmp_path / "ds" / "data.yaml").is_file()
    assert len(list((tmp_path / "ds" / "images").rglob("*.jpg"))) == 3
    assert len(list((tmp_path / "ds" / "labels").rglob("*.txt"))) == 3
