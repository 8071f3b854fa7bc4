"""LiPo battery: coulomb counting, open-circuit voltage curve, ohmic and polarisation sag.

Model (a first-order Thevenin equivalent circuit, the usual one for LiPo packs)::

    consumed charge  Q(t) = Q0 + integral I dt                  [A s]
    state of charge  soc  = soc0 - Q / C                        (clamped to [0, 1])
    polarisation     dV_p/dt = (I R_p - V_p) / tau_p            (exact over a step)
    terminal voltage V = cells (OCV(soc) - I R_0 - V_p)

``OCV(soc)`` is the per-cell open-circuit voltage, tabulated at evenly spaced states of
charge (0 %, ..., 100 %) and interpolated linearly. Under load the voltage drops at once by
``I R_0`` and then by a further ``I R_p`` with the time constant ``tau_p``; when the load
goes away it recovers the same way. An empty battery (soc = 0) keeps reporting the empty
OCV minus the sag; the dynamics see that through the voltage ratio.

BATTERY_STATUS values: :meth:`Battery.status` (voltage mV, current cA, consumed mAh,
remaining %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["BatteryConfig", "BatteryStatus", "Battery"]


@dataclass(frozen=True, slots=True)
class BatteryConfig:
    """The ``[battery]`` section of a vehicle file."""
    capacity_mah: float = field(metadata={"range": (10.0, 100000.0),
                                          "doc": "rated capacity [mAh]"})
    cells: int = field(metadata={"range": (1, 12), "doc": "cells in series"})
    ocv_curve: tuple[float, ...] = field(metadata={
        "range": (2.5, 4.5), "length": (2, 101),
        "doc": "per-cell open-circuit voltage [V] at evenly spaced SoC from 0 % to 100 %"})
    r_internal: float = field(metadata={"range": (0.0, 2.0),
                                        "doc": "ohmic resistance per cell [ohm]"})
    r_polarization: float = field(metadata={"range": (0.0, 2.0),
                                            "doc": "polarisation resistance per cell [ohm]"})
    tau_polarization: float = field(metadata={"range": (0.01, 1000.0),
                                              "doc": "polarisation time constant [s]"})
    initial_soc: float = field(default=1.0, metadata={"range": (0.0, 1.0),
                                                      "doc": "state of charge at start"})

    def __post_init__(self) -> None:
        if any(b < a for a, b in zip(self.ocv_curve, self.ocv_curve[1:])):
            raise ValueError("field 'ocv_curve' must not decrease with the state of charge")


@dataclass(frozen=True, slots=True)
class BatteryStatus:
    """What BATTERY_STATUS carries (plus the voltage in volts)."""
    voltage: float          # [V] terminal voltage of the pack
    voltage_mv: int         # BATTERY_STATUS.voltages[0]: the pack's total (cells not measured) [mV]
    current_ca: int         # BATTERY_STATUS.current_battery [cA]
    consumed_mah: int       # BATTERY_STATUS.current_consumed [mAh]
    remaining_pct: int      # BATTERY_STATUS.battery_remaining [0..100]


class Battery:
    """A battery pack under a load current; step it with the vehicle's current draw."""

    def __init__(self, cfg: BatteryConfig) -> None:
        self.cfg = cfg
        self._capacity_as = cfg.capacity_mah * 3.6          # [A s]
        self.reset()

    def reset(self, soc: float | None = None) -> None:
        soc0 = self.cfg.initial_soc if soc is None else soc
        if not 0.0 <= soc0 <= 1.0:
            raise ValueError(f"state of charge must be in [0, 1], got {soc0!r}")
        self._soc0 = soc0
        self._consumed_as = 0.0
        self._v_pol = 0.0
        self._current = 0.0
        self._voltage = self.cfg.cells * self.ocv(soc0)

    def ocv(self, soc: float) -> float:
        """Per-cell open-circuit voltage at state of charge ``soc`` (0..1) [V]."""
        curve = self.cfg.ocv_curve
        x = (len(curve) - 1) * min(max(soc, 0.0), 1.0)
        i = min(int(x), len(curve) - 2)
        return curve[i] + (curve[i + 1] - curve[i]) * (x - i)

    def step(self, dt: float, current_a: float) -> None:
        """Draw ``current_a`` amperes (negative = charging) for ``dt`` seconds."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite non-negative number, got {dt!r}")
        if not math.isfinite(current_a):
            raise ValueError(f"current must be finite, got {current_a!r}")
        cfg = self.cfg
        self._current = current_a
        self._consumed_as += current_a * dt
        target = current_a * cfg.r_polarization
        self._v_pol = target + (self._v_pol - target) * math.exp(-dt / cfg.tau_polarization)
        cell = self.ocv(self.soc) - current_a * cfg.r_internal - self._v_pol
        self._voltage = cfg.cells * max(cell, 0.0)

    @property
    def soc(self) -> float:
        """State of charge, 0..1."""
        return min(max(self._soc0 - self._consumed_as / self._capacity_as, 0.0), 1.0)

    @property
    def voltage(self) -> float:
        """Terminal voltage of the pack under the last load [V]."""
        return self._voltage

    @property
    def current(self) -> float:
        return self._current

    @property
    def consumed_mah(self) -> float:
        return self._consumed_as / 3.6

    @property
    def remaining_pct(self) -> float:
        return 100.0 * self.soc

    def status(self) -> BatteryStatus:
        return BatteryStatus(
            voltage=self._voltage,
            voltage_mv=int(round(self._voltage * 1000.0)),
            current_ca=int(round(self._current * 100.0)),
            consumed_mah=int(round(self.consumed_mah)),
            remaining_pct=int(round(self.remaining_pct)),
        )
