"""The compact sparse kernel of Melkumyan & Ramos as Taichi functions.

k(d) = σ0·[(2+cos(2πd/ℓ))/3·(1−d/ℓ) + sin(2πd/ℓ)/(2π)] for d < ℓ, else 0.

Written in s = 1 − d/ℓ the kernel is s⁵·g(s²) with g smooth (its Taylor series
in u = 2πs starts at u⁵/180), so a degree-7 polynomial in s² evaluated in f32
keeps a relative error near 1e-6 all the way to d = ℓ, where the closed form
cancels catastrophically in f32 and can even turn negative.
"""
from math import factorial

import numpy as np
import taichi as ti


def _g_reference(s: np.ndarray) -> np.ndarray:
    """g(s) = k(s)/(σ0·s⁵) in float64 from the kernel's Taylor series in u = 2πs."""
    u = 2.0 * np.pi * np.asarray(s, dtype=np.float64)
    total = np.zeros_like(u)
    for n in range(2, 40):
        coeff = (-1) ** n * (1.0 / (3 * factorial(2 * n)) - 1.0 / factorial(2 * n + 1))
        total += coeff * u ** (2 * n - 4)
    return total * (2.0 * np.pi) ** 4


def _fit_coefficients(degree: int = 7) -> tuple:
    nodes = np.cos(np.pi * (np.arange(256) + 0.5) / 256) ** 2  # Chebyshev nodes for s² in [0, 1]
    coeffs = np.polynomial.polynomial.polyfit(nodes, _g_reference(np.sqrt(nodes)), degree)
    return tuple(float(c) for c in coeffs)


# Coefficients of g as a polynomial in t = s², lowest order first.
SPARSE_KERNEL_COEFFS = _fit_coefficients()


@ti.func
def sparse_kernel_unit(s):
    """Sparse kernel with σ0 = 1 as a function of s = 1 − d/ℓ (s in (0, 1]).

    Args:
        s: f32, one minus the distance in units of ℓ.
    Returns:
        f32 kernel value; 1 at s = 1 (d = 0), vanishing like s⁵ at s = 0 (d = ℓ).
    """
    t = s * s
    g = ti.cast(0.0, ti.f32)
    for i in ti.static(range(len(SPARSE_KERNEL_COEFFS) - 1, -1, -1)):
        g = g * t + SPARSE_KERNEL_COEFFS[i]
    return t * t * s * g


@ti.func
def sparse_kernel(d, ell, sf2):
    """Sparse kernel k(d) of Melkumyan & Ramos, callable from any Taichi kernel.

    Args:
        d: distance between test and training point (same unit as ell).
        ell: kernel length scale ℓ; the kernel is 0 for d ≥ ℓ.
        sf2: signal variance σ0, the kernel's value at d = 0.
    Returns:
        f32 kernel value, never negative.

    Example::

        @ti.kernel
        def weight(d: ti.f32) -> ti.f32:
            return tibki.kernels.sparse_kernel.sparse_kernel(d, 0.2, 1.0)
    """
    s = 1.0 - d / ell
    value = ti.cast(0.0, ti.f32)
    if s > 0.0:
        value = sf2 * sparse_kernel_unit(ti.min(s, 1.0))
    return value
