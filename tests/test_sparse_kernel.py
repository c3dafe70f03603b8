import numpy as np
import pytest
import taichi as ti

from tibki.kernels.sparse_kernel import sparse_kernel
from tibki.core.oracle import sparse_kernel_np


@ti.kernel
def _evaluate(d: ti.types.ndarray(dtype=ti.f32, ndim=1), ell: ti.f32, sf2: ti.f32,
              out: ti.types.ndarray(dtype=ti.f32, ndim=1)):
    for i in range(d.shape[0]):
        out[i] = sparse_kernel(d[i], ell, sf2)


def evaluate(d, ell, sf2):
    d = np.asarray(d, np.float32)
    out = np.empty_like(d)
    _evaluate(d, ell, sf2, out)
    return out


@pytest.mark.parametrize("ell, sf2", [(0.2, 1.0), (1.3, 10.0)])
def test_matches_the_closed_form_in_float64(ell, sf2):
    d = np.linspace(0.0, ell * 0.999, 5001, dtype=np.float32)
    expected = sparse_kernel_np(d.astype(np.float64), ell, sf2)
    np.testing.assert_allclose(evaluate(d, ell, sf2), expected, rtol=2e-5, atol=1e-7 * sf2)


def test_hand_values():
    ell = 0.2
    values = evaluate([0.0, 0.1, 0.2, 0.25, 5.0], ell, 2.0)
    assert values[0] == pytest.approx(2.0, rel=1e-6)  # σ0 at d = 0
    assert values[1] == pytest.approx(2.0 / 6.0, rel=1e-6)  # (2 + cos π)/3 · ½ = 1/6
    assert list(values[2:]) == [0.0, 0.0, 0.0]


def test_never_negative_near_ell():
    d = np.linspace(0.19, 0.2, 20001, dtype=np.float32)
    assert np.all(evaluate(d, 0.2, 1.0) >= 0.0)
