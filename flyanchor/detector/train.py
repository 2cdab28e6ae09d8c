"""Training through ultralytics (optional extra ``train``: torch, torchvision, ultralytics, onnx, onnxslim).

Never imported by the main job or the tests. Fully offline: before ultralytics is imported,
:func:`prepare_offline` points ``YOLO_CONFIG_DIR`` at a local folder, sets ``YOLO_OFFLINE=1``, turns
the settings' ``sync`` off and places a local TrueType font there as ``Arial.ttf`` (ultralytics'
dataset check would otherwise download it). The network is built from ``yolo11n.yaml`` (no
pretrained weights); AMP is off (CPU).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable

from pydantic import BaseModel, ConfigDict, Field

#: Fonts tried, in order, for the ``Arial.ttf`` ultralytics wants.
FONT_CANDIDATES: tuple[str, ...] = (
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
)


class TrainConfig(BaseModel):
    """Arguments of one ultralytics training run (see ``flyanchor detector train --help``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data: str = Field(description="YOLO data.yaml")
    epochs: int = Field(15, ge=1, le=1000)
    imgsz: int = Field(320, ge=64, le=1280, description="square training input size [px]")
    batch: int = Field(16, ge=1, le=512)
    workers: int = Field(2, ge=0, le=32, description="data-loader workers")
    model: str = Field("yolo11n.yaml", description="model yaml (from scratch) or checkpoint .pt")
    project: str = Field("runs/detector")
    name: str = Field("yolo11n")
    seed: int = Field(0, ge=0)
    patience: int = Field(100, ge=1)
    resume: bool = Field(False, description="resume PROJECT/NAME/weights/last.pt")
    close_mosaic: int = Field(3, ge=0, description="last epochs without mosaic augmentation")
    cache: bool = Field(True, description="cache decoded images in RAM")
    config_dir: str | None = Field(None, description="ultralytics config dir (default ~/.cache/flyanchor/ultralytics)")


def prepare_offline(config_dir: str | Path | None = None) -> Path:
    """Set up ultralytics for a machine without network; returns the config dir. Call before importing ultralytics."""
    d = Path(config_dir) if config_dir else Path.home() / ".cache" / "flyanchor" / "ultralytics"
    d.mkdir(parents=True, exist_ok=True)
    os.environ["YOLO_CONFIG_DIR"] = str(d)
    os.environ["YOLO_OFFLINE"] = "1"
    font = d / "Arial.ttf"
    if not font.exists():
        src = next((Path(p) for p in FONT_CANDIDATES if Path(p).is_file()), None)
        if src is None:
            try:  # matplotlib ships DejaVuSans.ttf
                import matplotlib

                cand = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
                src = cand if cand.is_file() else None
            except ImportError:
                src = None
        if src is None:
            raise FileNotFoundError(f"no local TrueType font found for {font}; install fonts-dejavu-core or copy any .ttf there")
        shutil.copyfile(src, font)
    from ultralytics import settings  # noqa: PLC0415 (after the environment is set)

    settings.update({"sync": False})
    return d


def train(cfg: TrainConfig, log: Callable[[str], None] = print) -> Path:
    """Train (or resume) and return the path of the best checkpoint ``PROJECT/NAME/weights/best.pt``."""
    prepare_offline(cfg.config_dir)
    from ultralytics import YOLO

    run_dir = Path(cfg.project).resolve() / cfg.name
    if cfg.resume:
        last = run_dir / "weights" / "last.pt"
        if not last.is_file():
            raise FileNotFoundError(f"cannot resume: {last} does not exist")
        log(f"resuming {last}")
        YOLO(str(last)).train(resume=True)
    else:
        model = YOLO(cfg.model)
        # a .pt checkpoint continues from its weights; ultralytics re-initialises them unless
        # ``pretrained`` names the weights file (``pretrained=False`` would train from scratch)
        init = str(Path(cfg.model).resolve()) if cfg.model.endswith(".pt") else False
        model.train(data=cfg.data, epochs=cfg.epochs, imgsz=cfg.imgsz, batch=cfg.batch, workers=cfg.workers, device="cpu",
                    project=str(Path(cfg.project).resolve()), name=cfg.name, exist_ok=True, seed=cfg.seed, deterministic=False,
                    pretrained=init, amp=False, plots=False, patience=cfg.patience, close_mosaic=cfg.close_mosaic,
                    cache="ram" if cfg.cache else False, save_period=1, warmup_epochs=1.0, verbose=True)
    best = run_dir / "weights" / "best.pt"
    return best if best.is_file() else run_dir / "weights" / "last.pt"


def export_onnx(checkpoint: str | Path, out: str | Path, imgsz: int = 320, opset: int = 12, config_dir: str | None = None) -> Path:
    """Export a checkpoint to ONNX (static batch 1, ``imgsz`` square, simplified with onnxslim) at ``out``."""
    prepare_offline(config_dir)
    from ultralytics import YOLO

    produced = Path(YOLO(str(checkpoint)).export(format="onnx", imgsz=imgsz, opset=opset, simplify=True, dynamic=False, device="cpu"))
    out_p = Path(out)
    out_p.parent.mkdir(parents=True, exist_ok=True)
    if produced.resolve() != out_p.resolve():
        shutil.copyfile(produced, out_p)
    return out_p
