"""The package's layers: the device adapters (``flyanchor.hardware``) import neither the simulator nor
the mission, the hardware path loads no MuJoCo, and the mission runner loads no simulator module.

Runtime checks import the modules in a fresh interpreter and look at ``sys.modules``; static checks
parse every ``import`` of the source files (lazy ones inside functions included).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "flyanchor"
HARDWARE = PACKAGE / "hardware"

#: Modules that run the mission on the real robot (``flyanchor run --hardware``).
HARDWARE_RUN_MODULES = ("flyanchor.mission.hardware_run", "flyanchor.mission.hardware_rig")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """Every module an ``import`` / ``from ... import`` in ``path`` names (line, absolute name), at any depth."""
    name = _module_name(path)
    return _imports_in(path.read_text(encoding="utf-8"), name if path.name == "__init__.py" else name.rpartition(".")[0])


def _imports_in(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source``, a module of ``package``."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            # ``from flyanchor import sim`` imports the subpackage
            found.extend((node.lineno, f"{module}.{alias.name}") for alias in node.names if module == "flyanchor")
    return found


def _is_under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _loaded_after_import(modules: list[str], prelude: str = "") -> list[str]:
    """Names in ``sys.modules`` of a fresh interpreter after importing ``modules`` (and running ``prelude``)."""
    code = "\n".join([
        "import importlib, json, sys",
        prelude,
        f"for name in {modules!r}:",
        "    importlib.import_module(name)",
        "print(json.dumps(sorted(sys.modules)))",
    ])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def _forbidden(loaded: list[str], *packages: str) -> list[str]:
    return [m for m in loaded if any(_is_under(m, p) for p in packages)]


def _hardware_modules() -> list[str]:
    return sorted(_module_name(p) for p in HARDWARE.rglob("*.py"))


# ---------------------------------------------------------------------------------- static checks
def test_hardware_sources_import_neither_sim_nor_mission() -> None:
    problems = [f"{p.relative_to(ROOT)}:{line}: imports {m}" for p in sorted(HARDWARE.rglob("*.py"))
                for line, m in _imported_modules(p)
                if _is_under(m, "flyanchor.sim") or _is_under(m, "flyanchor.mission")]
    assert problems == []


def test_sensor_types_import_only_validation() -> None:
    path = PACKAGE / "sensors.py"
    own = sorted({m for _, m in _imported_modules(path) if _is_under(m, "flyanchor")})
    assert own == ["flyanchor.validate"]


def test_static_check_sees_lazy_and_relative_imports() -> None:
    """The scanner itself: an import inside a function, a relative one and ``from flyanchor import`` are reported."""
    source = "def f():\n    from ..sim import world\n    import flyanchor.mission.runner\n    from flyanchor import sim\n"
    found = _imports_in(source, "flyanchor.hardware")
    assert sorted(found) == [(2, "flyanchor.sim"), (3, "flyanchor.mission.runner"), (4, "flyanchor"), (4, "flyanchor.sim")]


# ---------------------------------------------------------------------------------- runtime checks
def test_hardware_package_loads_no_mujoco_nor_simulator() -> None:
    loaded = _loaded_after_import(["flyanchor.hardware", *_hardware_modules()])
    assert "flyanchor.hardware.tello" in loaded and "flyanchor.hardware.realsense" in loaded
    assert _forbidden(loaded, "mujoco", "numba", "flyanchor.sim", "flyanchor.mission") == []


def test_hardware_cli_path_loads_no_mujoco() -> None:
    """``flyanchor check-hardware --help`` and every module ``run --hardware`` imports, lazily or not."""
    lazy = sorted({m for mod in HARDWARE_RUN_MODULES
                   for _, m in _imported_modules(ROOT / (mod.replace(".", "/") + ".py")) if _is_under(m, "flyanchor")})
    assert "flyanchor.mission.runner" in lazy and "flyanchor.mission.hardware_rig" in lazy
    prelude = (
        "import contextlib, io\n"
        "from flyanchor.cli import main\n"
        "for argv in (['check-hardware', '--help'], ['run', '--help']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "        main(argv)\n"
    )
    loaded = _loaded_after_import([*HARDWARE_RUN_MODULES, *lazy], prelude=prelude)
    assert "flyanchor.mission.runner" in loaded
    assert _forbidden(loaded, "mujoco", "flyanchor.sim") == []


def test_mission_runner_loads_no_simulator() -> None:
    loaded = _loaded_after_import(["flyanchor.mission.runner", "flyanchor.mission.rig", "flyanchor.mission.errors"])
    assert _forbidden(loaded, "mujoco", "flyanchor.sim") == []


@pytest.mark.parametrize("module", ["flyanchor.mission.sim_rig", "flyanchor.sim.devices"])
def test_runtime_check_sees_the_simulator(module: str) -> None:
    """The runtime check itself: a module that does use the simulator is caught."""
    assert "mujoco" in _loaded_after_import([module])
