"""``flyanchor detector dataset|train|eval`` — registered by :func:`flyanchor.cli.build_parser`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.console import Console


def cmd_dataset(args: argparse.Namespace, console: Console) -> int:
    """Render a labelled YOLO dataset."""
    from flyanchor.detector.dataset import DatasetConfig, write_dataset

    cfg = DatasetConfig(width_px=args.width, height_px=args.height, views_per_scene=args.views_per_scene)
    console.print(f"[bold]flyanchor detector dataset[/bold]: {args.images} images, seed {args.seed}, {cfg.width_px}x{cfg.height_px} → {args.out}")
    manifest = write_dataset(args.out, args.images, args.seed, cfg, workers=args.workers, progress=lambda m: console.print(f"  {m}"))
    for split, info in manifest["splits"].items():
        console.print(f"  {split}: {info['images']} images, {len(info['scene_seeds'])} scenes, boxes {info['boxes']}")
    console.print(f"wall {manifest['wall_time_s']:.1f} s → {Path(args.out) / 'data.yaml'}")
    return 0


def cmd_train(args: argparse.Namespace, console: Console) -> int:
    """Train YOLO11n through ultralytics (needs the ``train`` extra) and optionally export ONNX."""
    from flyanchor.detector.train import TrainConfig, export_onnx, train

    import importlib.util

    if importlib.util.find_spec("ultralytics") is None:  # do not import it yet: prepare_offline must run first
        console.print("[red]training needs the optional extra 'train' (torch, torchvision, ultralytics, onnx, onnxslim); "
                      "see flyanchor/detector/README.md[/red]")
        return 2
    cfg = TrainConfig(data=args.data, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, workers=args.workers,
                      project=args.project, name=args.name, model=args.model, resume=args.resume, seed=args.seed,
                      patience=args.patience, config_dir=args.config_dir)
    best = train(cfg, log=console.print)
    console.print(f"best checkpoint: {best}")
    if args.export:
        onnx_path = export_onnx(best, args.export, imgsz=args.imgsz, config_dir=args.config_dir)
        console.print(f"exported → {onnx_path}")
    return 0


def cmd_eval(args: argparse.Namespace, console: Console) -> int:
    """Evaluate an ONNX model with :class:`YoloOnnxDetector` on a YOLO split → JSON."""
    from flyanchor.detector.evaluate import evaluate_model

    result = evaluate_model(args.model, args.data, split=args.split, score_threshold=args.score_threshold,
                            iou_threshold=args.iou_threshold, latency_repeats=args.latency_repeats, max_images=args.max_images)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    m50 = " ".join(f"{k} {v:.3f}" for k, v in result["map50"].items())
    m95 = " ".join(f"{k} {v:.3f}" for k, v in result["map50_95"].items())
    console.print(f"{result['n_images']} images; mAP50: {m50}; mAP50-95: {m95}; latency median "
                  f"{result['latency_ms_median']:.1f} ms → {out}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``detector`` with sub-commands ``dataset``, ``train``, ``eval`` to the ``flyanchor`` parser."""
    p = subparsers.add_parser("detector", help="object detector: synthetic dataset, training, evaluation")
    sub = p.add_subparsers(dest="detector_command", required=True)

    d = sub.add_parser("dataset", help="render domain-randomised, auto-labelled images in the YOLO format")
    d.add_argument("--out", required=True, help="output folder (images/, labels/, data.yaml, manifest.json)")
    d.add_argument("--images", type=int, required=True, help="total images (split 75/12.5/12.5 into train/val/test)")
    d.add_argument("--seed", type=int, default=0, help="dataset seed (splits use disjoint seed streams)")
    d.add_argument("--width", type=int, default=640, help="render width [px]")
    d.add_argument("--height", type=int, default=360, help="render height [px]")
    d.add_argument("--views-per-scene", type=int, default=6, help="camera poses per compiled scene")
    d.add_argument("--workers", type=int, default=1, help="parallel render processes")
    d.set_defaults(func=cmd_dataset)

    t = sub.add_parser("train", help="train YOLO11n with ultralytics (optional extra 'train'; offline)")
    t.add_argument("--data", required=True, help="YOLO data.yaml (this tool's dataset or a CVAT YOLO export)")
    t.add_argument("--epochs", type=int, default=15)
    t.add_argument("--imgsz", type=int, default=320)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--workers", type=int, default=2, help="data-loader workers")
    t.add_argument("--model", default="yolo11n.yaml", help="model yaml (from scratch) or a .pt checkpoint")
    t.add_argument("--project", default="runs/detector", help="ultralytics project folder")
    t.add_argument("--name", default="yolo11n", help="run name")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--patience", type=int, default=100)
    t.add_argument("--resume", action="store_true", help="resume PROJECT/NAME/weights/last.pt")
    t.add_argument("--config-dir", default=None, help="ultralytics config dir (default: ~/.cache/flyanchor/ultralytics)")
    t.add_argument("--export", default=None, help="also export the best checkpoint to this ONNX path")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="AP50 / AP50-95 per class and latency of an ONNX model (onnxruntime)")
    e.add_argument("--model", required=True, help="ONNX model (ultralytics YOLO detection export)")
    e.add_argument("--data", required=True, help="data.yaml or a dataset folder (images/<split>, labels/<split>)")
    e.add_argument("--split", default="test")
    e.add_argument("--out", required=True, help="JSON file to write")
    e.add_argument("--score-threshold", type=float, default=0.001, help="score threshold for the AP computation")
    e.add_argument("--iou-threshold", type=float, default=0.6, help="NMS IoU threshold")
    e.add_argument("--latency-repeats", type=int, default=50)
    e.add_argument("--max-images", type=int, default=None)
    e.set_defaults(func=cmd_eval)
