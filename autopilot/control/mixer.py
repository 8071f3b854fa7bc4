"""Control allocation: normalised roll / pitch / yaw torque and collective thrust -> motor commands.

Modelled on ArduPilot's AP_MotorsMatrix and PX4's control allocator: the mix is a table
built once from the geometry, not a formula per frame.

Physics of the table (body FRD, rotor i at (x_i, y_i, 0), thrust T_i along -z):
    torque = r x F = (x, y, 0) x (0, 0, -T) = (-y T, x T, 0)
so a rotor's roll effectiveness is -y (a LEFT rotor, y < 0, rolls the body right) and
its pitch effectiveness is +x (a FRONT rotor pitches the nose up).
Yaw: "clockwise seen from above" (spin = +1) is, with z down, a rotor angular velocity
along +z.  Air drag on the blades opposes that spin; the motor holds the rotor against
it and so the rotor pushes back on the body with -Q along z: a clockwise rotor yaws the
body counter-clockwise seen from above (negative NED yaw).  With Q = (k_Q/k_T) T the
yaw effectiveness is -spin * yaw_moment_ratio.  A positive yaw command (nose to the
right, clockwise seen from above) therefore raises the counter-clockwise rotors, as
in PX4's mixers (CCW motors have yaw factor +1).

Normalisation (as PX4's allocator): the table is the pseudo-inverse of the
effectiveness matrix, each torque column scaled so that its largest entry is 1; a unit
roll command moves the most effective motor by the full command range.  The thrust
column is 1 for every motor: ``thrust`` is the collective command, 0..1, and
T_i = cmd_i * T_max.

Saturation (PX4 "airmode" roll/pitch/yaw order): roll and pitch first, then yaw, the
collective thrust gives way to both:
 1. roll+pitch alone: if their spread exceeds the command range they are scaled down
    (yaw dropped); otherwise the collective is shifted (up or down) until they fit.
 2. yaw is added and, if the spread no longer fits, reduced by the largest factor in
    [0, 1] that fits (computed exactly over motor pairs); the collective is shifted again.
 3. a final clip to [0, 1] only removes rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["Mixer", "MixerStatus", "frame_rotors"]

Rotor = tuple[float, float, int]


def frame_rotors(frame: str, arm_m: float) -> tuple[Rotor, ...]:
    """The airframe description used by the autopilot: (x, y, spin) per motor, motor 1 first.

    plus: 1 back, 2 right, 3 front, 4 left; 1 and 3 clockwise (+1), 2 and 4 counter-clockwise (-1)
          (the paper's Fig. 2, spun as PX4's quad plus).
    x:    PX4 numbering: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    """
    if not (isinstance(arm_m, (int, float)) and math.isfinite(arm_m) and arm_m > 0.0):
        raise ValueError(f"frame_rotors: arm_m must be a positive finite length in metres, got {arm_m!r}")
    a = float(arm_m)
    if frame == "plus":
        return ((-a, 0.0, +1), (0.0, a, -1), (a, 0.0, +1), (0.0, -a, -1))
    if frame == "x":
        d = a / math.sqrt(2.0)
        return ((d, d, -1), (-d, -d, -1), (d, -d, +1), (-d, d, +1))
    raise ValueError(f"frame_rotors: frame must be 'plus' or 'x', got {frame!r}")


@dataclass(frozen=True, slots=True)
class MixerStatus:
    """What the last mix had to give up (for logging and for the rate loop's anti-windup)."""
    saturated: bool
    rp_scale: float        # 1 = roll/pitch delivered in full
    yaw_scale: float       # 1 = yaw delivered in full
    thrust_used: float     # collective after shifting


class Mixer:
    """Allocation table; ``mix`` runs on the hot path with plain floats."""

    __slots__ = ("n", "roll_factors", "pitch_factors", "yaw_factors", "last_status", "_yaw_pairs")

    def __init__(self, roll_factors: Sequence[float], pitch_factors: Sequence[float],
                 yaw_factors: Sequence[float]) -> None:
        n = len(roll_factors)
        if not (len(pitch_factors) == n and len(yaw_factors) == n and n >= 1):
            raise ValueError("Mixer: roll, pitch and yaw factor lists must have the same non-zero length")
        self.n = n
        self.roll_factors = tuple(float(v) for v in roll_factors)
        self.pitch_factors = tuple(float(v) for v in pitch_factors)
        self.yaw_factors = tuple(float(v) for v in yaw_factors)
        yf = self.yaw_factors
        # the rotor pairs whose yaw difference can be non-zero (equal factors give exactly 0)
        self._yaw_pairs = tuple((i, j) for i in range(n) for j in range(n) if yf[i] != yf[j])
        self.last_status = MixerStatus(False, 1.0, 1.0, 0.0)

    @classmethod
    def from_geometry(cls, rotors: Sequence[tuple[float, float, int]], yaw_moment_ratio: float = 0.01) -> "Mixer":
        """Build the table from rotor positions (body FRD, m) and spins (+1 CW seen from above).

        ``yaw_moment_ratio`` = k_Q / k_T [m]: reaction torque per newton of thrust.
        """
        if len(rotors) < 4:
            raise ValueError(f"Mixer.from_geometry: need at least 4 rotors, got {len(rotors)}")
        if not (math.isfinite(yaw_moment_ratio) and yaw_moment_ratio > 0.0):
            raise ValueError(f"Mixer.from_geometry: yaw_moment_ratio must be > 0, got {yaw_moment_ratio!r}")
        rows = []
        for i, rotor in enumerate(rotors):
            x, y, spin = rotor
            if not (math.isfinite(x) and math.isfinite(y)) or spin not in (-1, 1):
                raise ValueError(f"Mixer.from_geometry: rotor {i + 1} must be (x, y, spin=+-1), got {rotor!r}")
            rows.append((-y, x, -spin * yaw_moment_ratio, 1.0))
        effectiveness = np.array(rows, dtype=float).T        # 4 x n: roll, pitch, yaw, thrust
        if np.linalg.matrix_rank(effectiveness) < 4:
            raise ValueError("Mixer.from_geometry: the rotor geometry cannot produce independent roll, pitch, yaw and thrust")
        table = np.linalg.pinv(effectiveness)                  # n x 4
        columns = []
        for axis in range(3):
            col = table[:, axis]
            scale = float(np.max(np.abs(col)))
            # round away the pseudo-inverse's last-bit noise so symmetric frames give exact factors
            col = np.round(col / scale, 9) + 0.0
            columns.append(col.tolist())
        return cls(columns[0], columns[1], columns[2])

    def mix(self, roll: float, pitch: float, yaw: float, thrust: float) -> tuple[float, ...]:
        """Motor commands 0..1 (motor i+1 at index i) for normalised torques and collective 0..1."""
        if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw) and math.isfinite(thrust)):
            # a NaN must never reach the motors: keep the collective, drop the torques
            roll = pitch = yaw = 0.0
            thrust = thrust if math.isfinite(thrust) else 0.0
        thrust = min(1.0, max(0.0, thrust))
        n = self.n
        rf, pf, yf = self.roll_factors, self.pitch_factors, self.yaw_factors
        rp = [roll * rf[i] + pitch * pf[i] for i in range(n)]
        yw = [yaw * yf[i] for i in range(n)]

        # 1. roll + pitch first
        rp_max = max(rp)
        rp_min = min(rp)
        spread = rp_max - rp_min
        rp_scale = 1.0
        yaw_scale = 1.0
        if spread > 1.0:
            rp_scale = 1.0 / spread
            rp = [v * rp_scale for v in rp]
            rp_max *= rp_scale
            rp_min *= rp_scale
            yaw_scale = 0.0
            yw = [0.0] * n
        else:
            # 2. add yaw, as much as still fits beside roll/pitch
            k = 1.0
            for i, j in self._yaw_pairs:
                dy = yw[i] - yw[j]
                if dy > 1e-12:
                    # (rp_i + k yw_i) - (rp_j + k yw_j) <= 1
                    limit = (1.0 - (rp[i] - rp[j])) / dy
                    if limit < k:
                        k = limit
            if k < 1.0:
                yaw_scale = max(0.0, k)
                yw = [v * yaw_scale for v in yw]
        u = [rp[i] + yw[i] for i in range(n)]
        u_max = max(u)
        u_min = min(u)
        # shift the collective so that everything fits (it yields to the torques)
        shifted = thrust
        if thrust + u_max > 1.0:
            shifted = 1.0 - u_max
        if shifted + u_min < 0.0:
            shifted = -u_min
        out = tuple([min(1.0, max(0.0, shifted + v)) for v in u])
        self.last_status = MixerStatus(rp_scale < 1.0 or yaw_scale < 1.0 or shifted != thrust,
                                       rp_scale, yaw_scale, shifted)
        return out
