"""Cut a square YOLO11 detection ONNX down to a rectangular input (the letterbox padding dropped).

The shipped detector (``models/flyanchor_yolo11n_320.onnx``) takes a 320 × 320 input, of which a
848 × 480 D455 image fills 320 × 181 px; the rest is grey padding that the network convolves too.
This writes the same network (the same weights) for a ``--height`` × ``--width`` input (multiples of
the largest stride, 32): its input and output shapes, the head's anchor points and strides and the
reshapes of its attention block and distribution-focal-loss decoder follow the new feature-map grids.
The image keeps the scale of the square model (the longer side of 320 px), so a 848 × 480 frame
lands in a 320 × 192 input at exactly the pixels it has in the square one.

Needs the ``onnx`` package (``pip install onnx``; it is in the ``train`` extra), not at run time:

    python scripts/rect_model.py --height 192 --width 320 \
        --out models/flyanchor_yolo11n_320x192.onnx
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

STRIDES = (8, 16, 32)
#: The shipped model's head (ultralytics' Detect of YOLO11n at opset 12, exported with simplify=True).
ANCHOR_POINTS = ("/model.23/Constant_12_output_0", "/model.23/Constant_13_output_0")
ANCHOR_STRIDES = "/model.23/Constant_15_output_0"
ATTENTION_TOKENS = "/model.10/m/m.0/attn/Constant_output_0"  # [1, heads, channels, h·w] at stride 32
ATTENTION_MAP = "/model.10/m/m.0/attn/Constant_3_output_0"  # [1, channels, h, w] at stride 32
DFL_BINS = "/model.23/dfl/Constant_output_0"  # [1, 4, bins, N]
DFL_OUT = "/model.23/dfl/Constant_1_output_0"  # [1, 4, N]


def anchor_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Anchor points (2, N) [input px / stride, cell centres] and strides (N,) [px] of a height × width
    input, level by level (strides 8, 16, 32), rows first: ultralytics' ``make_anchors``."""
    points, strides = [], []
    for s in STRIDES:
        h, w = height // s, width // s
        yy, xx = np.meshgrid(np.arange(h, dtype=np.float32) + 0.5, np.arange(w, dtype=np.float32) + 0.5, indexing="ij")
        points.append(np.stack([xx, yy], -1).reshape(-1, 2))
        strides.append(np.full(h * w, s, dtype=np.float32))
    return np.concatenate(points).T, np.concatenate(strides)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/flyanchor_yolo11n_320.onnx", help="the square model")
    ap.add_argument("--height", type=int, required=True, help="input height [px], a multiple of 32")
    ap.add_argument("--width", type=int, required=True, help="input width [px], a multiple of 32")
    ap.add_argument("--out", required=True, help="the rectangular model to write")
    args = ap.parse_args(argv)
    try:
        import onnx
        from onnx import numpy_helper
    except ImportError:
        print("rect_model: needs the onnx package (pip install onnx)", file=sys.stderr)
        return 2
    model = onnx.load(args.model)
    g = model.graph
    dims = g.input[0].type.tensor_type.shape.dim
    side = dims[2].dim_value
    if side != dims[3].dim_value or side % STRIDES[-1]:
        print(f"rect_model: {args.model}: input {[d.dim_value for d in dims]} is not a square multiple of 32", file=sys.stderr)
        return 2
    for name, v in (("--height", args.height), ("--width", args.width)):
        if v < STRIDES[-1] or v % STRIDES[-1] or v > side:
            print(f"rect_model: {name} = {v}: must be a multiple of {STRIDES[-1]} in [{STRIDES[-1]}, {side}]", file=sys.stderr)
            return 2
    inits = {i.name: i for i in g.initializer}
    consts = {n.output[0]: n for n in g.node if n.op_type == "Constant"}

    def get(name: str) -> np.ndarray:
        if name in inits:
            return numpy_helper.to_array(inits[name])
        return numpy_helper.to_array(next(a.t for a in consts[name].attribute if a.name == "value"))

    def put(name: str, value: np.ndarray) -> None:
        old = get(name)
        t = numpy_helper.from_array(value.astype(old.dtype), name)
        if name in inits:
            inits[name].CopyFrom(t)
        else:
            next(a for a in consts[name].attribute if a.name == "value").t.CopyFrom(t)

    # the head's constants must be those of the square grid: the graph is the one this script knows
    points_sq, strides_sq = anchor_grid(side, side)
    try:
        known = (all(np.array_equal(get(n)[0], points_sq) for n in ANCHOR_POINTS)
                 and np.array_equal(get(ANCHOR_STRIDES)[0], strides_sq)
                 and get(ATTENTION_MAP).tolist()[2:] == [side // 32, side // 32])
    except (KeyError, StopIteration):
        known = False
    if not known:
        print(f"rect_model: {args.model}: not the YOLO11 head this script rewrites (anchor or attention constants differ)",
              file=sys.stderr)
        return 2
    h, w = args.height, args.width
    points, strides = anchor_grid(h, w)
    n = points.shape[1]
    for name in ANCHOR_POINTS:
        put(name, points[None])
    put(ANCHOR_STRIDES, strides[None])
    tokens, fmap, bins = get(ATTENTION_TOKENS), get(ATTENTION_MAP), get(DFL_BINS)
    put(ATTENTION_TOKENS, np.array([*tokens[:3], (h // 32) * (w // 32)]))
    put(ATTENTION_MAP, np.array([*fmap[:2], h // 32, w // 32]))
    put(DFL_BINS, np.array([*bins[:3], n]))
    put(DFL_OUT, np.array([*get(DFL_OUT)[:2], n]))
    dims[2].dim_value, dims[3].dim_value = h, w
    g.output[0].type.tensor_type.shape.dim[2].dim_value = n
    del g.value_info[:]
    for prop in model.metadata_props:
        if prop.key == "imgsz":
            prop.value = f"[{h}, {w}]"
    onnx.checker.check_model(model)
    out = Path(args.out)
    onnx.save(model, out)
    print(f"{out}: input 1x3x{h}x{w}, {n} anchors, sha256 {hashlib.sha256(out.read_bytes()).hexdigest()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
