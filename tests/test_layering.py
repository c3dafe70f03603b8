"""The layers import one way: the Taichi compute layer (kernels/, installed as tibki.kernels) knows
nothing of tibki's maps, files, config or CLI, and its states and keys do not start Taichi."""
import ast
import subprocess
import sys
from pathlib import Path

from conftest import CHILD_CWD

KERNELS = Path(__file__).resolve().parents[1] / "kernels"


def test_kernels_import_nothing_from_tibki():
    offenders = []
    for path in sorted(KERNELS.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                name = node.module or ""
                if node.level >= 2 or name == "tibki" or name.startswith("tibki."):
                    offenders.append(f"{path.name}: from {'.' * node.level}{name}")
            elif isinstance(node, ast.Import):
                offenders += [f"{path.name}: import {a.name}" for a in node.names if a.name.split(".")[0] == "tibki"]
            elif (isinstance(node, ast.Name) and node.id in ("environ", "getenv")) or \
                    (isinstance(node, ast.Attribute) and node.attr in ("environ", "getenv")):
                offenders.append(f"{path.name}: reads the environment")
    assert offenders == []


def test_states_keys_and_config_do_not_import_taichi():
    code = ("import sys, tibki; from tibki.kernels import states, keys; from tibki import FREE, MapConfig; "
            "MapConfig(num_class=4).state_rule_vector(); sys.exit('taichi' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=CHILD_CWD).returncode == 0


def test_every_subpackage_is_installed():
    """pyproject lists the packages: a folder of tibki/ with an __init__.py that it leaves out would be
    missing from a non-editable install (as CI makes)."""
    import tomllib

    root = KERNELS.parent
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"tibki." + ".".join(p.parent.relative_to(root / "tibki").parts) if p.parent != root / "tibki" else "tibki"
             for p in (root / "tibki").rglob("__init__.py")}
    assert found | {"tibki.kernels"} == listed


def test_the_former_module_paths_still_import():
    """Scripts written against the flat layout (../shared's cpu_limit tool imports tibki.synthetic) keep
    working: a former path is the module now at its place; tibki.pipeline holds its three parts' names."""
    code = ("import tibki.synthetic, tibki.sim.synthetic, tibki.map, tibki.core.map, tibki.mapfile, tibki.io.mapfile\n"
            "from tibki.pipeline import warm_up, RunSource, OutdirLock\n"
            "from tibki.run import loop, checkpoints, outputs\n"
            "from tibki.cli import app\n"
            "assert tibki.synthetic is tibki.sim.synthetic and tibki.map is tibki.core.map\n"
            "assert tibki.mapfile is tibki.io.mapfile\n"
            "assert (warm_up, RunSource, OutdirLock) == (loop.warm_up, checkpoints.RunSource, outputs.OutdirLock)\n"
            "import tibki\nassert set(tibki.FORMER_MODULES) >= {'synthetic', 'map', 'training', 'pipeline', 'cli'}")
    result = subprocess.run([sys.executable, "-c", code], cwd=CHILD_CWD, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
