"""Pick sample renders from the held-out test split for the shipped-model test (documented in the model card)."""
import shutil
import sys
from pathlib import Path
import numpy as np
from flyanchor.detector.dataset import load_image, read_yolo_labels
from flyanchor.detector.onnx_detector import YoloOnnxDetector, box_iou

model, data, out = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
MIN_SIDE = 12.0
det = YoloOnnxDetector(model, score_threshold=0.25, iou_threshold=0.45)
imgs = sorted((data / "images" / "test").glob("*.jpg"))
picked, have = [], set()
stats = {"checked": 0, "all_found": 0}
for p in imgs:
    rgb = load_image(p)
    h, w = rgb.shape[:2]
    cls, gt = read_yolo_labels(data / "labels" / "test" / f"{p.stem}.txt", w, h)
    req = [(int(c), b) for c, b in zip(cls, gt) if min(b[2] - b[0], b[3] - b[1]) >= MIN_SIDE]
    if not req:
        continue
    stats["checked"] += 1
    dets = det.detect(rgb)
    ok = True
    for c, b in req:
        same = [d.box_xyxy for d in dets if d.label == det.names[c]]
        if not same or box_iou(np.array([b]), np.array(same)).max() < 0.5:
            ok = False
    if ok:
        stats["all_found"] += 1
    classes = {c for c, _ in req}
    if ok and len(picked) < 4 and (len(classes) >= 2 or not classes <= have):
        picked.append(p)
        have |= classes
print(stats, [p.name for p in picked], have)
(out / "images" / "test").mkdir(parents=True, exist_ok=True)
(out / "labels" / "test").mkdir(parents=True, exist_ok=True)
for p in picked:
    shutil.copyfile(p, out / "images" / "test" / p.name)
    shutil.copyfile(data / "labels" / "test" / f"{p.stem}.txt", out / "labels" / "test" / f"{p.stem}.txt")
