"""Small argument checks shared by the filter modules (shape and finiteness, clear errors)."""
from __future__ import annotations

import numpy as np


def vec(a, n, name):
    a = np.asarray(a, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def mat(a, n, name):
    a = np.asarray(a, dtype=float)
    if a.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {a.shape}")
    return a


def finite_state(x, P):
    x = vec(x, 3, "x")
    P = mat(P, 3, "P")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        raise ValueError("x and P must be finite")
    return x, P
