"""Load YAML files into pydantic models, with errors that name the file, the field and the value."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

ModelT = TypeVar("ModelT", bound=BaseModel)


class ConfigError(ValueError):
    """A configuration file is unreadable or invalid. The message names file, field and value."""


def _format_loc(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "<root>"


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line per problem: ``source: field 'a.b' = value: message``."""
    lines = []
    for e in err.errors():
        loc = _format_loc(tuple(e.get("loc", ())))
        value = e.get("input")
        value_text = repr(value)
        if len(value_text) > 120:
            value_text = value_text[:117] + "..."
        lines.append(f"{source}: field '{loc}' = {value_text}: {e.get('msg')}")
    return "\n".join(lines)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file; :class:`ConfigError` names the file on any read or syntax problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.object[exc.start:exc.start + 1]!r} at offset {exc.start})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ConfigError(f"{p}{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None


def validate_mapping(source: str, data: Any, model: type[ModelT]) -> ModelT:
    """Validate a parsed mapping against ``model``; errors are prefixed with ``source``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping, got {type(data).__name__}: {data!r}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None


def load_model(path: str | Path, model: type[ModelT]) -> ModelT:
    """Read ``path`` (YAML) and validate it as ``model``."""
    return validate_mapping(str(path), read_yaml(path), model)
