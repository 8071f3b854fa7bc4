"""numba's ``njit`` where it is installed and wanted: the one switch of every compiled kernel.

The kernels (``sitl.dynamics_kernel``, ``autopilot.estimation.ekf_kernels``,
``autopilot.control.kernels``, ``autopilot.vision.moments_kernel``) each keep a plain Python /
numpy form as the reference; they compile only through this function, so
``QUADTRACK_NO_NUMBA=1`` (or numba missing) turns all of them off in one place. Importing this
module does not import numba: a program that never compiles (the autopilot's hardware
profile) never loads it. ``KernelSet`` is the compile / ``enable()`` / ``warm()`` of a module whose
kernels are switched on at run time (the EKF's, the cascade's).
"""
from __future__ import annotations

import os

__all__ = ["njit", "NO_NUMBA_ENV", "KernelSet", "entry_point"]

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


class KernelSet:
    """A kernel module's compiled functions, off until ``enable()``: the module's ``KERNELS``
    (None, or a dict name -> dispatcher) is what its callers read, and what tests swap.

    ``helpers`` are compiled first and bound into the module's globals under their own names:
    the entry points call them through those globals, so numba sees compiled functions. Both are
    compiled from the Python functions taken here, at import, so a second ``compile()`` never
    wraps a dispatcher. ``sample(kernels)`` calls each kernel once with small arguments of the
    flight's types, so that ``warm()`` loads (or compiles) them now, not at the first sample.
    ``entry_points=True``: after ``enable()`` the module's ``KERNELS`` holds each kernel's
    compiled entry point (``entry_point``: no type resolution a call), for kernels whose callers
    pass the one signature ``sample`` compiles (their own buffers): another type is not compiled
    then but converted or misread, so a test or a caller with other types holds ``compile()``'s.
    """

    def __init__(self, module_globals: dict, helpers, entries, sample, entry_points: bool = False, **options):
        self._globals = module_globals
        self._helpers = tuple(helpers)
        self._entries = tuple(entries)
        self._python = {name: module_globals[name] for name in self._helpers + self._entries}
        self._sample = sample
        self._entry_points = entry_points
        self._options = options

    def compile(self):
        """A fresh dict of the entry points (helpers among them are the bound ones), or None
        without numba (or with $QUADTRACK_NO_NUMBA set). Does not switch the module's KERNELS."""
        jit = njit(**self._options)
        if jit is None:
            return None
        for name in self._helpers:
            self._globals[name] = jit(self._python[name])
        return {name: self._globals[name] if name in self._helpers else jit(self._python[name])
                for name in self._entries}

    def enable(self) -> bool:
        """Use the compiled kernels from now on (compiled, or loaded from the cache, now).
        False when numba is not there (or QUADTRACK_NO_NUMBA is set): the Python forms stay."""
        if self._globals["KERNELS"] is None:
            self._globals["KERNELS"] = self.compile()
        if not self.warm():
            return False
        if self._entry_points:
            self._globals["KERNELS"] = {name: entry_point(d) for name, d in self._globals["KERNELS"].items()}
        return True

    def warm(self) -> bool:
        """Load the enabled kernels now (at start-up, not at the first sample); False when off."""
        kernels = self._globals["KERNELS"]
        if kernels is None:
            return False
        self._sample(kernels)
        return True


def entry_point(dispatcher):
    """numba's compiled entry point of a dispatcher that has exactly one signature (a call then
    skips the dispatcher's type resolution of its arguments: ~0.2-1 us on the lockstep's hot
    calls), else the dispatcher itself (several signatures, none yet, or a plain function
    without numba). Call it after the first call has compiled the signature."""
    overloads = getattr(dispatcher, "overloads", None)
    if overloads is not None and len(overloads) == 1:
        return next(iter(overloads.values())).entry_point
    return dispatcher
