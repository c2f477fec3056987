"""Small-matrix linear algebra that rounds the same on every machine.

The pipeline's estimate path (match covariances, the compass's line fits, the radar-odometry
fusion) works on 2×2 and 3×3 matrices. numpy sends ``@``, ``np.linalg`` and ``np.polyfit`` to
BLAS / LAPACK, and numpy's OpenBLAS picks its kernels at run time from the CPU
(``DYNAMIC_ARCH``: Nehalem, Haswell, SkylakeX, Zen, …). Those kernels sum in different orders
and some fuse multiply-adds, so the last bits of a 3×3 product depend on the machine. The
causal filter is chaotic in those bits (a match accepted or gated, a frame made one revolution
earlier): on one machine, park seed 1's causal ATE was 0.716, 1.541 or 1.381 m under
``OPENBLAS_CORETYPE=Nehalem``, ``Haswell`` or ``SkylakeX`` (docs/pipeline.md, "Session 12").

Everything here is built from numpy's element-wise ``*``, ``+``, ``-``, ``/`` and ``sqrt``,
each correctly rounded (IEEE 754) whatever the instruction set, in an order fixed by the code.
So the results are the same bit for bit on every machine with the same numpy semantics.
``tests/test_reproducibility.py`` checks this on the whole pipeline, and checks each function
against numpy's own.

Conventions: ``matmul`` sums ``Σ_k a[..., k] b[k, ...]`` left to right (k = 0, 1, …). The
functions are for the small matrices of the estimate path. They are not for large arrays (they
loop over the inner dimension in Python) nor for ill-conditioned systems (no pivoting beyond
partial pivoting, no refinement).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["matmul", "sandwich", "solve", "inv2", "eigh2", "line_fit"]


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for 1-D or 2-D operands (numpy's shape rules for those), summed over the inner
    index in a fixed order (left to right), each product and sum rounded once."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim not in (1, 2) or b.ndim not in (1, 2):
        raise ValueError(f"matmul: operands must be 1-D or 2-D, got shapes {a.shape} and {b.shape}")
    a2 = a[None, :] if a.ndim == 1 else a
    b2 = b[:, None] if b.ndim == 1 else b
    n = a2.shape[1]
    if b2.shape[0] != n:
        raise ValueError(f"matmul: inner dimensions differ: {a.shape} @ {b.shape}")
    if n == 0:
        out = np.zeros((a2.shape[0], b2.shape[1]))
    else:
        out = a2[:, 0:1] * b2[0:1, :]
        for k in range(1, n):
            out = out + a2[:, k : k + 1] * b2[k : k + 1, :]
    if a.ndim == 1:
        out = out[0]
    if b.ndim == 1:
        out = out[..., 0]
    return out


def sandwich(j: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``j @ m @ jᵀ`` (a covariance carried through a linear map), as ``(j m) jᵀ``."""
    j = np.asarray(j, dtype=np.float64)
    return matmul(matmul(j, m), j.T)


def solve(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``m⁻¹ v`` for a small square ``m`` by Gaussian elimination with partial pivoting.
    Raises ``numpy.linalg.LinAlgError`` ("singular") for a zero or non-finite pivot."""
    m = np.array(m, dtype=np.float64)
    x = np.array(v, dtype=np.float64)
    n = m.shape[0]
    if m.shape != (n, n) or x.shape[0] != n:
        raise ValueError(f"solve: need a square matrix and a matching right side, got {m.shape} and {x.shape}")
    for c in range(n):
        p = c + int(np.argmax(np.abs(m[c:, c])))
        if not (math.isfinite(m[p, c]) and m[p, c] != 0.0):
            raise np.linalg.LinAlgError(f"solve: singular matrix (pivot {c} is {m[p, c]})")
        if p != c:
            m[[c, p]] = m[[p, c]]
            x[[c, p]] = x[[p, c]]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            m[r, c:] = m[r, c:] - f * m[c, c:]
            x[r] = x[r] - f * x[c]
    for c in range(n - 1, -1, -1):
        acc = x[c]
        for k in range(c + 1, n):
            acc = acc - m[c, k] * x[k]
        x[c] = acc / m[c, c]
    return x


def inv2(m: np.ndarray) -> np.ndarray:
    """The inverse of a 2×2 matrix (its adjugate over its determinant). Raises
    ``numpy.linalg.LinAlgError`` ("singular") when the determinant is zero or not finite."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (2, 2):
        raise ValueError(f"inv2: need a 2×2 matrix, got shape {m.shape}")
    a, b, c, d = float(m[0, 0]), float(m[0, 1]), float(m[1, 0]), float(m[1, 1])
    det = a * d - b * c
    if not (math.isfinite(det) and det != 0.0):
        raise np.linalg.LinAlgError(f"inv2: singular matrix (determinant {det})")
    return np.array([[d / det, -b / det], [-c / det, a / det]])


def eigh2(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and unit eigenvectors (the columns) of a symmetric 2×2 matrix,
    in closed form. The lower triangle is ignored (``t[1, 0]`` is taken as ``t[0, 1]``)."""
    t = np.asarray(t, dtype=np.float64)
    if t.shape != (2, 2):
        raise ValueError(f"eigh2: need a 2×2 matrix, got shape {t.shape}")
    a, b, d = float(t[0, 0]), float(t[0, 1]), float(t[1, 1])
    mean = 0.5 * (a + d)
    half = 0.5 * (a - d)
    r = math.hypot(half, b)
    w = np.array([mean - r, mean + r])
    if b == 0.0:
        v = np.eye(2) if a <= d else np.array([[0.0, 1.0], [1.0, 0.0]])
        return w, v
    # The larger eigenvalue's direction at angle θ with tan 2θ = 2b / (a − d).
    theta = 0.5 * math.atan2(b, half)
    c, s = math.cos(theta), math.sin(theta)
    return w, np.array([[-s, c], [c, s]])


def line_fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares line ``y ≈ a + b·t``: ``(a, b, rss)``, rss the sum of squared residuals.
    Centred sums in a fixed order (``np.polyfit`` goes through LAPACK)."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError(f"line_fit: t and y must be 1-D of one length, got {t.shape} and {y.shape}")
    n = t.shape[0]
    if n < 2:
        raise ValueError(f"line_fit: need at least 2 points, got {n}")
    tm = _sum(t) / n
    ym = _sum(y) / n
    dt = t - tm
    stt = _sum(dt * dt)
    if not stt > 0.0:
        raise ValueError("line_fit: every point at the same time: the slope is undefined")
    b = _sum(dt * (y - ym)) / stt
    a = ym - b * tm
    res = y - (a + b * t)
    return a, b, _sum(res * res)


def _sum(x: np.ndarray) -> float:
    """The sum of a short 1-D array, left to right in Python floats: one order everywhere."""
    acc = 0.0
    for v in x.tolist():
        acc += v
    return acc
