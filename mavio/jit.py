"""numba's ``njit`` where it is installed and wanted: the one switch of every compiled kernel.

The kernels (``sitl.dynamics_kernel``, ``autopilot.estimation.ekf_kernels``,
``autopilot.control.kernels``, ``autopilot.vision.moments_kernel``) each keep a plain Python /
numpy form as the reference; they compile only through this function, so
``QUADTRACK_NO_NUMBA=1`` (or numba missing) turns all of them off in one place. Importing this
module does not import numba: a program that never compiles (the autopilot's hardware
profile) never loads it.
"""
from __future__ import annotations

import os

__all__ = ["njit", "NO_NUMBA_ENV"]

NO_NUMBA_ENV = "QUADTRACK_NO_NUMBA"


def njit(**options):
    """``numba.njit(**options)`` (a decorator), or None without numba or with $QUADTRACK_NO_NUMBA set."""
    if os.environ.get(NO_NUMBA_ENV):
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(**options)
