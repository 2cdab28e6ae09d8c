"""The stack's configuration: one pydantic model per room, one YAML file for all of them.

``flyanchor/data/stack.yaml`` is the shipped default; it is generated from these models by
``flyanchor config-dump`` (every field carries its unit and meaning as a comment) and a test keeps the
two identical. :func:`load_stack_config` validates a user's file; an error names file, field and value.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field

from flyanchor.anchor_control.ekf import AnchorEkfConfig
from flyanchor.anchor_control.pid import PidConfig
from flyanchor.config_loader import load_model
from flyanchor.planner.tail_wind import TailWindConfig
from flyanchor.planner.tying import TyingPlanConfig
from flyanchor.recognition.pipeline import RecognitionConfig
from flyanchor.sensors import CameraIntrinsics
from flyanchor.targets.manager import TargetsConfig
from flyanchor.targets.obstacle_map import ObstacleMapConfig
from flyanchor.targets.poles import PolesConfig
from flyanchor.targets.relocalise import RelocaliseConfig
from flyanchor.wire_drive.drive import DriveConfig
from flyanchor.wire_drive.statics import WireDriveConfig


class CameraConfig(BaseModel):
    """The RGB-D camera's depth stream (D455 defaults)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width_px: int = Field(848, gt=0, description="depth image width [px]")
    height_px: int = Field(480, gt=0, description="depth image height [px]")
    hfov_deg: float = Field(87.0, gt=0.0, lt=180.0, description="horizontal field of view [deg]")
    vfov_deg: float = Field(58.0, gt=0.0, lt=180.0, description="vertical field of view [deg]")
    rate_hz: float = Field(10.0, gt=0.0, le=90.0, description="frames used by the stack per second [Hz]")

    def intrinsics(self) -> CameraIntrinsics:
        """Pinhole intrinsics of this stream."""
        return CameraIntrinsics.from_fov(self.width_px, self.height_px, self.hfov_deg, self.vfov_deg)


class SequencerConfig(BaseModel):
    """When the waypoint sequencer advances to the next waypoint."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reach_radius_m: float = Field(0.06, gt=0.0, description="distance to the waypoint that counts as reached [m]")
    max_reach_speed_mps: float | None = Field(0.15, gt=0.0, description="also require a fused speed below this [m/s]; null = no speed condition")


class StackConfig(BaseModel):
    """Every parameter of the autonomy stack, by room."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    camera: CameraConfig = Field(default_factory=CameraConfig, description="RGB-D camera stream")
    recognition: RecognitionConfig = Field(default_factory=RecognitionConfig, description="environment and anchor recognition")
    targets: TargetsConfig = Field(default_factory=TargetsConfig, description="targets manager (Kalman filter per target)")
    relocalise: RelocaliseConfig = Field(default_factory=RelocaliseConfig, description="CubiX's V-SLAM drift estimated from the mapped targets seen again after the scan")
    obstacles: ObstacleMapConfig = Field(default_factory=ObstacleMapConfig, description="the scan's depth obstacle map (surfaces the detector may have missed), kept clear by the tying paths")
    poles: PolesConfig = Field(default_factory=PolesConfig, description="the obstacle map's vertical poles (a frame's posts), landmarks of the relocalisation across them")
    planner: TyingPlanConfig = Field(default_factory=TyingPlanConfig, description="tying trajectory planner")
    sequencer: SequencerConfig = Field(default_factory=SequencerConfig, description="waypoint sequencer")
    tail_wind: TailWindConfig = Field(default_factory=TailWindConfig, description="winding the wire's tail onto the target after the tying path")
    anchor_ekf: AnchorEkfConfig = Field(default_factory=AnchorEkfConfig, description="anchor EKF and gating")
    pid: PidConfig = Field(default_factory=PidConfig, description="anchor PID controller and rc conversion")
    wire_drive: WireDriveConfig = Field(default_factory=WireDriveConfig, description="winches and wire statics")
    drive: DriveConfig = Field(default_factory=DriveConfig, description="driving CubiX on its tied wires (after the anchors lock)")


def default_stack_config_path() -> Path:
    """Path of the shipped default ``stack.yaml``."""
    return Path(str(resources.files("flyanchor") / "data" / "stack.yaml"))


def load_stack_config(path: str | Path | None = None) -> StackConfig:
    """Load and validate a stack config (YAML). ``None`` loads the shipped default.

    Raises :class:`flyanchor.config_loader.ConfigError` (a ``ValueError``) naming file, field and value.
    """
    return load_model(default_stack_config_path() if path is None else path, StackConfig)


def _yaml_scalar(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, sort_keys=False, allow_unicode=True).strip()
    return text[:-4].strip() if text.endswith("\n...") else text.removesuffix("...").strip()


def _dump_model(model: BaseModel, indent: int, lines: list[str]) -> None:
    pad = "  " * indent
    for name, field in type(model).model_fields.items():
        value = getattr(model, name)
        desc = (field.description or "").replace("\n", " ").strip()
        if isinstance(value, BaseModel):
            lines.append(f"{pad}# {desc}" if desc else f"{pad}#")
            lines.append(f"{pad}{name}:")
            _dump_model(value, indent + 1, lines)
            continue
        plain = value.model_dump() if isinstance(value, BaseModel) else value
        if isinstance(plain, tuple):
            plain = list(plain)
        if isinstance(plain, dict):
            plain = {k: list(v) if isinstance(v, tuple) else v for k, v in plain.items()}
            if desc:
                lines.append(f"{pad}# {desc}")
            lines.append(f"{pad}{name}:")
            for k, v in plain.items():
                lines.append(f"{pad}  {k}: {_yaml_scalar(v)}")
            continue
        comment = f"  # {desc}" if desc else ""
        lines.append(f"{pad}{name}: {_yaml_scalar(plain)}{comment}")


def dump_documented_yaml(model: BaseModel, header: str = "") -> str:
    """YAML text of ``model`` with each field's description as a comment."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _dump_model(model, 0, lines)
    return "\n".join(lines) + "\n"


STACK_YAML_HEADER = """flyanchor stack configuration (defaults). Generated by `flyanchor config-dump`; edit a copy and
pass it with --config. Units are in the field names and comments; SI throughout.
Quaternions are scipy's (x, y, z, w)."""
