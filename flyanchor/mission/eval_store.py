"""The runs folder of ``flyanchor eval --runs-dir DIR``: where each run's report lives, which runs are
already done (resume), and the shards ``flyanchor eval-merge`` joins.

Layout: ``DIR/<scene>/seed_<N>/report.json`` (``<scene>`` is the scenario's ``name``, which is also
the report's ``scenario``), with the run's figures and recording beside it. A run that produced no
report (it raised, or its worker process died) leaves ``DIR/<scene>/seed_<N>/error.json`` instead
(an :func:`~flyanchor.mission.evaluate.error_report`). A seed counts as done when its ``report.json``
exists and is not a partial report (``"interrupted": true``); error runs and partial reports are run
again. A report that does not belong to the evaluation — another scene, seed, detector, link, loop or
``versions`` than this install's — is refused with :class:`EvalInputError` naming the file, the field
and both values, before anything runs or is written.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from flyanchor.mission.report import write_json
from flyanchor.mission.versions import version_mismatch

__all__ = ["ERROR_NAME", "REPORT_NAME", "EvalInputError", "check_layout", "collect_shards", "existing_report", "read_json",
           "run_dir", "write_run"]

REPORT_NAME = "report.json"
ERROR_NAME = "error.json"
_SEED_DIR = re.compile(r"seed_(\d+)")


class EvalInputError(ValueError):
    """Bad input to an evaluation or a merge: one line naming the argument or file, the field and the value."""


def run_dir(runs_dir: str | Path, scene: str, seed: int) -> Path:
    """``runs_dir/<scene>/seed_<seed>``: the folder of one run's outputs."""
    return Path(runs_dir) / scene / f"seed_{int(seed)}"


def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``; :class:`EvalInputError` naming the file when it is unreadable or not an object."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EvalInputError(f"{path}: not a readable JSON report ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise EvalInputError(f"{path}: holds a JSON {type(data).__name__}, not a report object")
    return data


def _check_fields(path: Path, report: dict[str, Any], expected: dict[str, Any], versions: dict[str, Any] | None) -> None:
    for field, want in expected.items():
        if report.get(field) != want:
            raise EvalInputError(f"{path}: field {field!r} is {report.get(field)!r}, this evaluation's is {want!r}")
    if versions is not None:
        diff = version_mismatch(report.get("versions"), versions)
        if diff is not None:
            field, have, want = diff
            raise EvalInputError(f"{path}: field {field!r} is {have!r}, this install's is {want!r} "
                                 f"(a runs folder holds the runs of one install; use another --runs-dir)")


def existing_report(runs_dir: str | Path, scene: str, seed: int, expected: dict[str, Any],
                    versions: dict[str, Any] | None) -> dict[str, Any] | None:
    """The finished report of ``scene`` / ``seed`` in ``runs_dir``, or None when it must run (no report,
    or a partial one). ``expected``: report fields it must hold (``scenario``, ``detector``, …) besides
    ``seed``; ``versions``: this install's (None: not compared). :class:`EvalInputError` when it belongs
    to another evaluation."""
    path = run_dir(runs_dir, scene, seed) / REPORT_NAME
    if not path.is_file():
        return None
    report = read_json(path)
    if report.get("interrupted"):
        return None
    _check_fields(path, report, {"scenario": scene, "seed": int(seed), **expected}, versions)
    return report


def write_run(runs_dir: str | Path, scene: str, seed: int, report: dict[str, Any], error: bool) -> Path:
    """Write one run's ``report`` as ``report.json`` (or ``error.json`` when ``error``) in its folder;
    a finished report removes an older ``error.json`` of the seed. Returns the file written."""
    folder = run_dir(runs_dir, scene, seed)
    path = write_json(report, folder / (ERROR_NAME if error else REPORT_NAME))
    if not error:
        (folder / ERROR_NAME).unlink(missing_ok=True)
    return path


def check_layout(runs_dir: str | Path) -> None:
    """:class:`EvalInputError` when ``runs_dir`` holds ``seed_<N>`` folders directly (runs not in a scene folder)."""
    root = Path(runs_dir)
    if root.exists() and not root.is_dir():
        raise EvalInputError(f"--runs-dir {str(root)!r}: is a file, not a folder")
    if root.is_dir():
        for child in sorted(root.iterdir()):
            if _SEED_DIR.fullmatch(child.name) and (child / REPORT_NAME).is_file():
                raise EvalInputError(f"{child / REPORT_NAME}: a run outside a scene folder; runs live in "
                                     f"{root}/<scene>/seed_<N> (move it to {root}/<scene>/{child.name})")


def collect_shards(dirs: Iterable[str | Path]) -> tuple[dict[str, list[dict[str, Any]]], dict[str, Any] | None]:
    """Every run in the runs folders ``dirs``: (scene → its reports in seed order, scenes sorted by
    name; the runs' common ``versions``). ``report.json`` is taken where it exists, else ``error.json``.
    :class:`EvalInputError` for a missing folder, a folder without runs, a seed found in two folders,
    a report whose ``scenario`` / ``seed`` disagree with its folder, or ``versions`` that differ."""
    found: dict[tuple[str, int], tuple[Path, dict[str, Any]]] = {}
    versions: dict[str, Any] | None = None
    first: Path | None = None
    for d in dirs:
        root = Path(d)
        if not root.is_dir():
            raise EvalInputError(f"eval-merge: runs folder {str(root)!r} does not exist")
        check_layout(root)
        n_before = len(found)
        for scene_dir in sorted(p for p in root.iterdir() if p.is_dir()):
            for seed_dir in sorted(p for p in scene_dir.iterdir() if p.is_dir() and _SEED_DIR.fullmatch(p.name)):
                path = seed_dir / REPORT_NAME
                if not path.is_file():
                    path = seed_dir / ERROR_NAME
                if not path.is_file():
                    continue
                report = read_json(path)
                seed = int(_SEED_DIR.fullmatch(seed_dir.name).group(1))  # type: ignore[union-attr]
                scene = scene_dir.name
                _check_fields(path, report, {"seed": seed}, None)
                if path.name == REPORT_NAME:
                    _check_fields(path, report, {"scenario": scene}, None)
                if versions is None:
                    versions, first = report.get("versions"), path
                    if not isinstance(versions, dict):
                        raise EvalInputError(f"{path}: field 'versions' is {versions!r}; merged runs must say what they ran with")
                diff = version_mismatch(report.get("versions"), versions)
                if diff is not None:
                    field, have, want = diff
                    raise EvalInputError(f"{path}: field {field!r} is {have!r}, but {first} has {want!r} "
                                         f"(shards of different installs are not merged)")
                if (scene, seed) in found:
                    raise EvalInputError(f"{path}: scene {scene!r} seed {seed} is also in {found[(scene, seed)][0]}")
                found[(scene, seed)] = (path, report)
        if len(found) == n_before:
            raise EvalInputError(f"eval-merge: runs folder {str(root)!r} holds no <scene>/seed_<N>/report.json")
    by_scene: dict[str, list[dict[str, Any]]] = {}
    for (scene, _seed), (_path, report) in sorted(found.items()):
        by_scene.setdefault(scene, []).append(report)
    return by_scene, versions
