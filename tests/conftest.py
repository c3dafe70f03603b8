"""Test fixtures: Taichi is initialised once per session on the backend given by --arch (CPU default)."""
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
DATA = SHARED / "data"
REFERENCE = SHARED / "reference"


def pytest_addoption(parser):
    parser.addoption("--arch", default="cpu", help="Taichi backend for the test session: cpu, cuda, vulkan, …")


@pytest.fixture(scope="session", autouse=True)
def taichi_runtime(request):
    """The one ti.init of the test session (the library itself never calls it)."""
    import tibki

    arch = request.config.getoption("--arch")
    if not tibki.taichi_initialized():
        tibki.init(arch, threads=2 if arch == "cpu" else 0)
    yield arch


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


def table_as_dict(keys, counts):
    """{voxel key tuple: counts row} for comparing maps regardless of row order."""
    return {tuple(int(v) for v in k): np.asarray(c, dtype=np.float64) for k, c in zip(keys, counts)}


def assert_counts_close(keys_a, counts_a, keys_b, counts_b, rtol=1e-4, atol=1e-6):
    """Counts agree on the union of keys (a missing voxel counts as zero mass)."""
    a, b = table_as_dict(keys_a, counts_a), table_as_dict(keys_b, counts_b)
    width = next(iter(a.values())).shape if a else next(iter(b.values())).shape
    union = sorted(set(a) | set(b))
    A = np.array([a.get(k, np.zeros(width)) for k in union])
    B = np.array([b.get(k, np.zeros(width)) for k in union])
    np.testing.assert_allclose(B, A, rtol=rtol, atol=atol)
    return len(union)
