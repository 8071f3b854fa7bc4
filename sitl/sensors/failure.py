"""Failure injection and the small pieces of logic every sensor model shares.

Every sensor (IMU, magnetometer, rangefinder, optical flow, camera) carries a
`FailureInjector`: `sensor.failure = Failure.STOP | FREEZE | BIAS | NONE` and
`sensor.fault_bias = ...` (the sensor's own bias shape, see each model).  The sensor always
computes its fresh reading first (so its noise stream and bias walk advance exactly as
without the failure, and a seeded run stays reproducible whatever is injected), then hands
it to `FailureInjector.apply`.
"""
from __future__ import annotations

import enum
import math
from typing import Callable, Generic, TypeVar

import numpy as np

T = TypeVar("T")


class Failure(enum.IntEnum):
    """Failure modes, numbered as the `SIM_*` failure parameters carry them."""

    NONE = 0
    STOP = 1     # no output at all (the sensor returns None)
    FREEZE = 2   # the last output before the freeze, repeated
    BIAS = 3     # the fresh output plus `fault_bias`


def parse_failure(value: int | float | Failure) -> Failure:
    """A failure mode from a parameter value (REAL32 on the wire); a clear error otherwise."""
    if isinstance(value, Failure):
        return value
    if isinstance(value, float) and (math.isnan(value) or value != int(value)):
        raise ValueError(f"failure mode must be an integer 0..3, got {value!r}")
    try:
        return Failure(int(value))
    except ValueError:
        raise ValueError(f"failure mode must be 0 (none), 1 (stop), 2 (freeze) or 3 (bias), got {value!r}") from None


class FailureInjector(Generic[T]):
    """Applies the selected failure to a fresh reading.

    `add_bias(reading, bias)` is the sensor's way of adding its `fault_bias` to a reading.
    """

    __slots__ = ("_failure", "fault_bias", "_last", "_add_bias")

    def __init__(self, add_bias: Callable[[T, object], T], default_bias: object):
        self._failure = Failure.NONE
        self.fault_bias = default_bias
        self._last: T | None = None
        self._add_bias = add_bias

    @property
    def failure(self) -> Failure:
        return self._failure

    @failure.setter
    def failure(self, value: int | Failure) -> None:
        self._failure = parse_failure(value)

    def apply(self, fresh: T | None) -> T | None:
        mode = self._failure
        if mode is Failure.NONE:
            self._last = fresh
            return fresh
        if mode is Failure.STOP:
            return None
        if mode is Failure.FREEZE:
            # Until a first reading existed there is nothing to repeat.
            return self._last
        out = None if fresh is None else self._add_bias(fresh, self.fault_bias)
        self._last = out
        return out


class FailureMixin:
    """Gives a sensor the `failure` / `fault_bias` attributes of the interface."""

    _inject: FailureInjector

    @property
    def failure(self) -> Failure:
        return self._inject.failure

    @failure.setter
    def failure(self, value: int | Failure) -> None:
        self._inject.failure = value

    @property
    def fault_bias(self):
        return self._inject.fault_bias

    @fault_bias.setter
    def fault_bias(self, value) -> None:
        self._inject.fault_bias = value


class NormalStream:
    """Standard normal draws from a seeded `numpy.random.Generator`, one Python float at a time.

    Drawing a batch and handing out floats costs about 0.05 us a draw instead of the
    microsecond of overhead of one `rng.normal()` call, and it is still fully reproducible
    (the same generator state gives the same sequence). The batch is kept as a list (the
    Python models' reads) and as the numpy array it came from (the compiled tick's reads,
    `sitl.tick_kernel`): `reserve(count)` makes the next `count` draws one run of it.
    """

    __slots__ = ("_rng", "_buf", "_arr", "_i", "_batch")

    def __init__(self, rng: np.random.Generator, batch: int = 4096):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._rng = rng
        self._batch = batch
        self._buf: list[float] = []
        self._arr = np.zeros(0)
        self._i = 0

    def _refill(self) -> None:
        """The next batch, after the draws not yet taken (the sequence is the generator's)."""
        fresh = self._rng.standard_normal(self._batch)
        if self._i < len(self._buf):
            fresh = np.concatenate((self._arr[self._i:], fresh))
        self._arr = fresh
        self._buf = fresh.tolist()
        self._i = 0

    def next(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._refill()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def take(self, count: int) -> list[float]:
        """The next ``count`` draws: exactly what ``count`` calls of :meth:`next` return."""
        i = self._i
        j = i + count
        if j <= len(self._buf):
            self._i = j
            return self._buf[i:j]
        nxt = self.next
        return [nxt() for _ in range(count)]

    def reserve(self, count: int):
        """``(array, i)``: the next ``count`` draws are ``array[i:i + count]``; the reader then
        calls ``skip(count)``. Exactly the draws ``take(count)`` would return."""
        if self._i + count > len(self._buf):
            self._refill()
        return self._arr, self._i

    def skip(self, count: int) -> None:
        self._i += count


def check_finite(name: str, *values: float) -> None:
    """Raise a ValueError naming the input when any value is NaN or infinite."""
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {values!r}")


def tuple_add(reading: tuple, bias) -> tuple:
    """Element-wise sum of a tuple reading and a same-length bias."""
    if len(bias) != len(reading):
        raise ValueError(f"fault_bias needs {len(reading)} values, got {len(bias)}")
    return tuple(a + b for a, b in zip(reading, bias))


def validate_ranges(cfg) -> None:
    """Check every field of a config dataclass against its `metadata["range"]`.

    The TOML loader (`sitl.config.load_section`) names the file; this check makes a
    directly constructed config fail just as clearly, naming the class and the field.
    """
    import dataclasses

    for f in dataclasses.fields(cfg):
        rng = f.metadata.get("range")
        if rng is None:
            continue
        value = getattr(cfg, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{type(cfg).__name__}.{f.name}: expected a number, got {value!r}")
        lo, hi = rng
        if not math.isfinite(value) or not lo <= value <= hi:
            raise ValueError(f"{type(cfg).__name__}.{f.name} = {value!r} is outside [{lo}, {hi}]")


def ned_to_body(q: tuple[float, float, float, float], vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """v_body = R(q)^T v_ned, with q = (w, x, y, z) rotating body to NED (Hamilton)."""
    w, x, y, z = q
    r00 = 1.0 - 2.0 * (y * y + z * z); r01 = 2.0 * (x * y - w * z); r02 = 2.0 * (x * z + w * y)
    r10 = 2.0 * (x * y + w * z); r11 = 1.0 - 2.0 * (x * x + z * z); r12 = 2.0 * (y * z - w * x)
    r20 = 2.0 * (x * z - w * y); r21 = 2.0 * (y * z + w * x); r22 = 1.0 - 2.0 * (x * x + y * y)
    return (r00 * vx + r10 * vy + r20 * vz,
            r01 * vx + r11 * vy + r21 * vz,
            r02 * vx + r12 * vy + r22 * vz)


def cos_tilt(q: tuple[float, float, float, float]) -> float:
    """cos of the angle between body z and NED down: R(q)[2][2] = cos(roll) cos(pitch)."""
    _, x, y, _ = q
    return 1.0 - 2.0 * (x * x + y * y)


def check_quaternion(q) -> tuple[float, float, float, float]:
    """A unit quaternion as four floats, or a ValueError (NaN, wrong length, not unit)."""
    if len(q) != 4:
        raise ValueError(f"quaternion must have 4 components (w, x, y, z), got {q!r}")
    w, x, y, z = q
    w, x, y, z = float(w), float(x), float(y), float(z)
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2) or abs(n2 - 1.0) > 1e-3:
        raise ValueError(f"quaternion must be finite and of unit norm, got {q!r}")
    return (w, x, y, z)
