"""What a result was computed with: the versions of Python, flyanchor and the libraries that shape a run.

:func:`collect_versions` is written into every ``report.json`` and eval JSON as ``versions``:
``python`` (``major.minor.micro``), ``flyanchor`` {``version``, ``commit``} (the git commit of the
checkout the package was imported from; None when git, the repository or its history is absent),
and ``numpy``, ``scipy``, ``mujoco``, ``numba``, ``onnxruntime``, ``djitellopy`` (None when a
package is not installed). It never raises.
"""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["LIBRARIES", "collect_versions", "git_commit", "version_mismatch"]

#: Distributions whose versions a report records, in this order.
LIBRARIES: tuple[str, ...] = ("numpy", "scipy", "mujoco", "numba", "onnxruntime", "djitellopy")


def _dist_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def git_commit(path: str | Path, timeout_s: float = 5.0) -> str | None:
    """The commit checked out in the git work tree holding ``path`` (40 hex digits), or None when git,
    the repository or a commit is absent or git takes longer than ``timeout_s`` [s]."""
    try:
        out = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=timeout_s, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def collect_versions() -> dict[str, Any]:
    """``{"python", "flyanchor": {"version", "commit"}, "numpy", …}`` of this interpreter (see the module docstring)."""
    import flyanchor

    package_dir = Path(flyanchor.__file__).resolve().parent
    versions: dict[str, Any] = {
        "python": platform.python_version(),
        "flyanchor": {"version": _dist_version("flyanchor") or getattr(flyanchor, "__version__", None),
                      "commit": git_commit(package_dir)},
    }
    for name in LIBRARIES:
        versions[name] = _dist_version(name)
    return versions


def version_mismatch(found: Any, expected: dict[str, Any], prefix: str = "versions") -> tuple[str, Any, Any] | None:
    """First difference between a report's ``versions`` (``found``) and ``expected``: (dotted field, found
    value, expected value), or None when they agree. A missing ``versions`` is a difference of ``prefix``."""
    if not isinstance(found, dict):
        return prefix, found, expected
    for key, want in expected.items():
        have = found.get(key)
        if isinstance(want, dict):
            sub = version_mismatch(have, want, f"{prefix}.{key}")
            if sub is not None:
                return sub
        elif have != want:
            return f"{prefix}.{key}", have, want
    return None
