"""Test fixtures: Taichi is initialised once per session on the backend given by --arch (CPU default)."""
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
# Where `python -c` children run: not the repository root, whose tibki/ folder (without kernels/, which
# installs as tibki.kernels) would shadow the installed package.
CHILD_CWD = Path(__file__).resolve().parent
DATA = SHARED / "data"
REFERENCE = SHARED / "reference"


def pytest_addoption(parser):
    parser.addoption("--arch", default="cpu", help="Taichi backend for the test session: cpu, cuda, vulkan, opengl, "
                                                   "metal (maps take the backend's layout, hashed where pointer "
                                                   "SNodes are missing)")
    parser.addoption("--taichi-debug", action="store_true",
                     help="start Taichi with debug=True: every field and ndarray index is bounds-checked")


@pytest.fixture(scope="session", autouse=True)
def taichi_runtime(request):
    """The one ti.init of the test session (the library itself never calls it)."""
    import tibki

    arch = request.config.getoption("--arch")
    if not tibki.taichi_initialized():
        debug = {"debug": True} if request.config.getoption("--taichi-debug") else {}
        tibki.init(arch, threads=2 if arch == "cpu" else 0, **debug)
    yield arch


@pytest.fixture(autouse=True)
def cell_table_downsampling(monkeypatch):
    """Scans are down-sampled by the cell table however few or sparse their points, so that the engine tests
    exercise its kernels (tibki down-samples small or sparse point sets in numpy, its twin:
    HOST_DOWNSAMPLING_POINTS, cell_table.POOL_CELLS_PER_POINT; tests/test_training.py checks those rules)."""
    from tibki.core import training
    from tibki.kernels import cell_table

    monkeypatch.setattr(training, "HOST_DOWNSAMPLING_POINTS", 0)
    monkeypatch.setattr(cell_table, "POOL_CELLS_PER_POINT", float("inf"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def make_map():
    """Factory of maps that are destroyed after the test."""
    import tibki

    maps = []

    def factory(config=None, **overrides):
        m = tibki.BKIMap(config or tibki.MapConfig(), **overrides)
        maps.append(m)
        return m

    yield factory
    for m in maps:
        m.destroy()


def load_script(folder: str, name: str):
    """Import benchmarks/NAME.py or examples/NAME.py as a module (they are scripts, not a package)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / folder / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def require_data(*parts):
    """Path under ../shared/data, or skip the test when the shared data is absent."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data {path} not present")
    return path


def require_reference(*parts):
    """Path under ../shared/reference, or skip the test when it is absent."""
    path = REFERENCE.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared reference {path} not present")
    return path


def assert_counts_close(keys_a, counts_a, keys_b, counts_b, rtol=1e-4, atol=1e-6):
    """Counts agree on the union of keys (a voxel missing from one table counts as zero mass)."""
    keys_a, keys_b = np.asarray(keys_a, np.int64), np.asarray(keys_b, np.int64)
    union, inverse = np.unique(np.concatenate([keys_a, keys_b]), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    a = np.zeros((len(union), np.shape(counts_a)[1]))
    b = np.zeros_like(a)
    a[inverse[:len(keys_a)]] = counts_a
    b[inverse[len(keys_a):]] = counts_b
    np.testing.assert_allclose(b, a, rtol=rtol, atol=atol)
    return len(union)


def pytest_terminal_summary(terminalreporter):
    try:
        from tibki.kernels.grid import _arenas, trees_built
    except ImportError:  # in the repository's root the source folder tibki/ (without kernels/) shadows the package
        return

    kinds = ", ".join(f"{a.layout} {a.dim}-D×{a.channels} {a.dtype} {a.slot_shape}" for a in _arenas)
    terminalreporter.write_line(f"tibki pointer trees built in this session: {trees_built()}; arenas alive: {kinds}")
