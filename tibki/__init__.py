"""tibki: continuous occupancy and semantic mapping by Bayesian kernel inference on Taichi.

Names are imported on first use, so `import tibki` (and `tibki --help`) does not start
Taichi's import until a map, kernel or reader is needed.
"""
import importlib
import importlib.abc
import importlib.util
import sys
import types

__version__ = "0.1.0"

_EXPORTS = {
    "MapConfig": "core.config", "PRESETS": "core.config", "preset": "core.config",
    "ConfigError": "core.errors", "ExtentError": "core.errors", "MapFileError": "core.errors",
    "ScanError": "core.errors", "TibkiError": "core.errors", "InputWarning": "core.errors",
    "FREE": "kernels.states", "OCCUPIED": "kernels.states", "STATE_NAMES": "kernels.states",
    "UNKNOWN": "kernels.states",
    "BKIMap": "core.map", "init": "core.runtime", "taichi_initialized": "core.runtime",
    "ScanStats": "core.training", "TrainingSet": "core.training", "Posterior": "core.voxels",
    "VoxelTable": "core.voxels",
}

# tibki.sim etc. without importing them first. The architecture, a folder each (README, "Where things go"):
# core (the map and its inference), models (what runs around each scan), kernels (the Taichi layer),
# readers (datasets), io (map files, exports, the originals' config files), run (the fusion loop, its
# outputs and checkpoints, the CLI, the demos), sim, evaluation, distributed.
_SUBPACKAGES = ("core", "models", "readers", "io", "run", "sim", "evaluation", "distributed")

__all__ = sorted(_EXPORTS)


# Where the modules of the flat layout (before 2026-12-18) are now: `import tibki.synthetic` and the like keep
# working (scripts, ../shared's tools), as the same module objects; tibki.pipeline is its three parts in one.
FORMER_MODULES = {
    "map": "core.map", "training": "core.training", "config": "core.config", "voxels": "core.voxels",
    "extent": "core.extent", "scan_input": "core.scan_input", "runtime": "core.runtime", "errors": "core.errors",
    "view": "core.view", "oracle": "core.oracle", "mapfile": "io.mapfile", "exports": "io.exports",
    "ply": "io.ply", "fileio": "io.fileio", "open3d_support": "io.open3d_support", "readable": "io.readable",
    "config_files": "io.config_files", "cli": "run.cli", "cli_options": "run.cli_options", "fusion": "run.fusion",
    "demo": "run.demo", "demo_dynamic": "run.demo_dynamic", "synthetic": "sim.synthetic",
    "pipeline": ("run.loop", "run.outputs", "run.checkpoints"),
}


class _FormerModulePaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports tibki.<former name> as the module now at its place (FORMER_MODULES)."""

    def find_spec(self, fullname, path=None, target=None):
        """A spec for a former module path of tibki, else None (the other finders' turn)."""
        package, _, name = fullname.partition(".")
        if package == __name__ and name in FORMER_MODULES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        """The module now at the former path (its parts' names in one new module, for a split one)."""
        places = FORMER_MODULES[spec.name.partition(".")[2]]
        if isinstance(places, str):
            return importlib.import_module(f"{__name__}.{places}")
        merged = types.ModuleType(spec.name, f"tibki's former module, now {', '.join(places)}")
        for place in places:
            module = importlib.import_module(f"{__name__}.{place}")
            merged.__dict__.update({k: v for k, v in vars(module).items() if not k.startswith("__")})
        return merged

    def exec_module(self, module):
        """Nothing to run: the module was imported at its new place."""


sys.meta_path.append(_FormerModulePaths())


def import_lazily(package: str, names: dict, name: str, into: dict):
    """A package's module __getattr__ for names imported on first use: names[name] is the module
    (relative to package) that defines it; the value is kept in the package's globals `into`."""
    if name not in names:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{package}.{names[name]}"), name)
    into[name] = value
    return value


def __getattr__(name):
    if name in _EXPORTS:
        return import_lazily(__name__, _EXPORTS, name, globals())
    if name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_SUBPACKAGES))
