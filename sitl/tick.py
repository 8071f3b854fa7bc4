"""The simulator's tick through its compiled kernels (``sitl.tick_kernel``), or not at all.

:class:`CompiledTick` holds the kernels' arrays for one :class:`~sitl.simulation.Simulation`.
``advance`` runs an IMU period's physics, motor current and battery in one call; ``sense``
the IMU's and the magnetometer's readings of a sample in another. Each returns False / None
when the tick needs the Python models instead (a failure or fault bias injected on the IMU or
the magnetometer, a held IMU temperature, an input the models refuse with an error): the
caller then runs them, and the same state moves the same way (the models' objects stay the
owners of their state: the dynamics and the battery are written back after each call, the
IMU's bias walk and both sensors' last readings are brought back on the models' next read).
"""
from __future__ import annotations

import numpy as np

from mavio.jit import entry_point
from sitl import tick_kernel as tk
from sitl.sensors.failure import Failure

__all__ = ["CompiledTick"]

_NONE = Failure.NONE


class CompiledTick:
    def __init__(self, sim, kernels):
        dyn = sim.dynamics
        self.n = n = len(sim.vehicle.airframe.rotors)
        self._kernels = kernels
        self._period = kernels["period"]
        self._sense = kernels["sense"]
        self._period_fast = self._sense_fast = False
        dyn.kernel_arrays()                    # creates the physics arrays and constants
        self._kc, self._arms = dyn._kc
        self._raw = np.zeros(n)
        self._cmd = np.zeros(n)
        self._scales = np.ones(n)
        self._scales_seen = None
        self.substeps = int(sim.substeps)
        self.physics_dt = float(sim.physics_dt)
        self.imu_dt = float(sim.imu_dt)
        bat = sim.battery
        self._B = np.zeros(tk.N_BATTERY)
        self._BC = tk.battery_constants(bat.cfg, sim.vehicle.airframe, self.imu_dt)
        self._ocv = np.array(bat.cfg.ocv_curve, dtype=float)
        self._battery_seen = None
        imu, mag = sim.imu, sim.mag
        imu.kernel_state = np.zeros(tk.N_IMU)
        imu.in_kernel = False
        mag.kernel_state = np.zeros(3)
        mag.in_kernel = False
        self._IC = tk.imu_constants(imu.cfg)
        self._MV = np.zeros(tk.N_MAG_IN)
        self._mag_seen = None
        self._O = np.zeros(tk.N_OUT)

    # ------------------------------------------------------------------ the period
    def advance(self, sim, commands, armed: bool, wind) -> bool:
        """Simulation.advance's physics and battery of one IMU period (not the target); False:
        nothing was done, the Python models must run (they raise on what the kernel refused)."""
        n = self.n
        if armed:
            if len(commands) < n:
                return False
            self._raw[:] = commands[:n]
        scale = sim.thrust_scale
        if scale != self._scales_seen:
            self._scales[:] = scale
            self._scales_seen = list(scale)
        bat = sim.battery
        b = (bat._consumed_as, bat._v_pol, bat._current, bat._voltage, bat._soc0)
        B = self._B
        if b != self._battery_seen:
            B[:] = b
        dyn = sim.dynamics
        st, w = (dyn._ks, dyn._kw) if dyn._kfresh else dyn.kernel_arrays()
        wn, we, wd = wind
        status = (self._period_fast or self._period)(
            st, w, self._raw, n, bool(armed), self._cmd, self._scales, self._kc, self._arms, self.substeps,
            self.physics_dt, float(wn), float(we), float(wd), B, self._BC, self._ocv, self.imu_dt)
        if self._period_fast is False:
            self._period_fast = entry_point(self._period)
        if status != tk.OK:
            return False
        dyn.kernel_unpack()
        b = B.tolist()
        bat._consumed_as, bat._v_pol, bat._current, bat._voltage, _ = b
        self._battery_seen = tuple(b)
        return True

    # ------------------------------------------------------------------ the sample
    def sense(self, sim):
        """Imu.sample and Magnetometer.sample of this tick: (ax, ay, az, gx, gy, gz, mx, my, mz,
        temperature), or None: the Python models must sample (a failure mode or a held
        temperature, or an input they refuse)."""
        imu, mag = sim.imu, sim.mag
        if imu._inject._failure is not _NONE or mag._inject._failure is not _NONE or imu.temperature_c is not None:
            return None
        key = (imu.noise_scale, mag.noise_scale, mag.disturbance_ned, mag.disturbance_body, sim.field_ned)
        if key != self._mag_seen:
            self._fill_mag_inputs(mag, *key)
            self._mag_seen = key
        dyn = sim.dynamics
        st = dyn._ks if dyn._kfresh else dyn.kernel_arrays()[0]
        # (the usual case inline: the arrays already the kernel's, the draws in the batch)
        I = imu.kernel_state if imu.in_kernel else imu.kernel_load()
        M = mag.kernel_state if mag.in_kernel else mag.kernel_load()
        ni, nm = imu._n, mag._n
        ii, mi = ni._i, nm._i
        ibuf = ni._arr if ii + 12 <= len(ni._buf) else None
        mbuf = nm._arr if mi + 3 <= len(nm._buf) else None
        if ibuf is None:
            ibuf, ii = ni.reserve(12)
        if mbuf is None:
            mbuf, mi = nm.reserve(3)
        status = (self._sense_fast or self._sense)(st, self.imu_dt, I, self._IC, ibuf, ii, self._MV, M, mbuf, mi,
                                                   self._O)
        if self._sense_fast is False:
            self._sense_fast = entry_point(self._sense)
        if status != tk.OK:
            imu._sync()
            mag._sync()
            return None
        ni._i = ii + 12
        nm._i = mi + 3
        return self._O.tolist()

    def _fill_mag_inputs(self, mag, imu_ns, mag_ns, dist_ned, dist_body, field_ned) -> None:
        c = mag.cfg
        MV = self._MV
        MV[tk.MV_IMU_NS] = imu_ns
        MV[tk.MV_MAG_NS] = mag_ns
        MV[tk.MV_HARD:tk.MV_HARD + 3] = (c.hard_iron_x, c.hard_iron_y, c.hard_iron_z)
        MV[tk.MV_STD] = c.noise_std
        MV[tk.MV_RANGE] = c.field_range
        MV[tk.MV_DIST_NED:tk.MV_DIST_NED + 3] = dist_ned
        MV[tk.MV_DIST_BODY:tk.MV_DIST_BODY + 3] = dist_body
        MV[tk.MV_FIELD:tk.MV_FIELD + 3] = field_ned
