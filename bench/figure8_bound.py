"""An upper bound on what any TRACK controller can do at the figure-8's crossing.

Not a benchmark of our code: a linear programme that asks whether *any* horizontal
acceleration history could keep the target in the body-fixed camera's view through the
crossing of a figure-8 of two touching circles (radius R, speed v), for a point-mass vehicle
that is more capable than ours in every respect:

* it flies exactly on the target until the crossing and reacts ``--delay`` seconds after it
  (0: at once), and from then on it knows the target's whole future path;
* its horizontal acceleration is bounded by g tan(tilt max) (the tilt limit, 30 deg) through
  a 16-sided polygon drawn *around* that circle (a little more than the limit), with no drag,
  no wind and no hover-thrust cost of the tilt;
* its acceleration vector changes at most 2 a_max / ``--swing`` per second per direction
  (``--swing``: the time a full bank reversal takes; ours measured ~0.25 s for 54 deg);
* the camera test is relaxed: a body-fixed camera at height h looks along the thrust axis
  (tilted by atan(|a| / g) away from the acceleration a), and the target at p (relative,
  horizontal) is counted in view when u . p / h + 1.25 u . a / g <= 1 for every direction u:
  the 45 degree half-view across the image in every direction (along the image it is only
  36.9 deg), and on the bank side the chord of the exact limit tan(atan(p/h) + tilt) <= 1
  between 0 and 31 deg of tilt (exact at 0 and 30 deg: p <= h at no tilt, p <= 0.27 h at 30
  deg; looser in between).

It minimises the largest view index max_t (u . p / h + 1.25 u . a / g) over the first ``--horizon``
seconds after the crossing (polygon norm); a value above 1 means that even this vehicle
loses the target at every crossing.  Run:

    .venv/bin/python bench/figure8_bound.py               # the table of docs/results.md
    .venv/bin/python bench/figure8_bound.py --speed 2 --delay 0 --swing 0.25
"""
from __future__ import annotations

import argparse
import math

import numpy as np
from scipy.optimize import linprog

G = 9.80665
# the camera test u.p / h + TILT_WEIGHT u.a / g <= 1: the chord of the exact bank-side limit
# (1 + p/h)(1 + a/g) <= 2 (tan(atan(p/h) + tilt) <= tan 45 deg) between 0 and 31 deg of
# tilt, so it is never stricter than the truth there (exact at 0 and at 30 deg)
TILT_WEIGHT = 1.25


def target(t, v, r):
    """Position, velocity, acceleration of the target; crossing at the origin at t = 0, moving
    north; before it the circle centred east (0, r), after it the one centred west (0, -r)."""
    w = v / r
    if t < 0.0:   # on the east lobe, turning right (clockwise seen from above: north -> east)
        th = w * t
        p = (r * math.sin(th), r - r * math.cos(th))
        vel = (v * math.cos(th), v * math.sin(th))
        acc = (-v * w * math.sin(th), v * w * math.cos(th))
    else:         # on the west lobe, turning left
        th = w * t
        p = (r * math.sin(th), -(r - r * math.cos(th)))
        vel = (v * math.cos(th), -v * math.sin(th))
        acc = (-v * w * math.sin(th), -v * w * math.cos(th))
    return np.array(p), np.array(vel), np.array(acc)


def view_bound(speed, radius=0.8, height=1.0, tilt_max_deg=30.0, delay=0.0, swing=0.25,
               horizon=1.5, dt=0.01, sides=16):
    """The smallest achievable max view index after the crossing (see the module doc)."""
    a_max = G * math.tan(math.radians(tilt_max_deg))
    # the vehicle followed the east lobe until `delay` after the crossing
    p0, v0, a0 = target(-1e-9, speed, radius)          # state at the crossing, on lobe A
    w = speed / radius
    th = w * delay                                     # continue on circle A for `delay`
    c = np.array((0.0, radius))
    p_d = c + radius * np.array((math.sin(th), -math.cos(th)))
    v_d = speed * np.array((math.cos(th), math.sin(th)))
    a_d = speed * w * np.array((-math.sin(th), math.cos(th)))
    n = int(round(horizon / dt))
    times = delay + dt * np.arange(1, n + 1)
    # unknowns: a_k (k = 0..n-1, applied over [t_k, t_k + dt)), x = (ax_0, ay_0, ..., s)
    nv = 2 * n + 1
    dirs = [(math.cos(2 * math.pi * i / sides), math.sin(2 * math.pi * i / sides)) for i in range(sides)]
    circ = 1.0 / math.cos(math.pi / sides)             # polygon around the circle: optimistic
    rows, rhs = [], []

    def row():
        return np.zeros(nv)
    for k in range(n):
        for (ux, uy) in dirs:                           # |a_k| <= a_max (outer polygon)
            r_ = row(); r_[2 * k], r_[2 * k + 1] = ux, uy
            rows.append(r_); rhs.append(a_max * circ)
            r_ = row()                                  # slew from the previous acceleration
            lim = 2.0 * a_max / swing * dt * circ
            r_[2 * k], r_[2 * k + 1] = ux, uy
            if k == 0:
                rows.append(r_); rhs.append(lim + ux * a_d[0] + uy * a_d[1])
                r2 = -r_; rows.append(r2); rhs.append(lim - ux * a_d[0] - uy * a_d[1])
            else:
                r_[2 * k - 2], r_[2 * k - 1] = -ux, -uy
                rows.append(r_); rhs.append(lim)
                rows.append(-r_); rhs.append(lim)
    # position after step k: p_d + v_d t + sum_j a_j dt (t - t_j - dt/2)  (exact for piecewise constant a)
    for k in range(n):
        t = times[k] - delay
        pt, _, _ = target(times[k], speed, radius)
        base = p_d + v_d * t - pt                      # vehicle minus target, without the a_j terms
        coef = np.array([dt * (t - (j * dt) - dt / 2) for j in range(k + 1)])
        for (ux, uy) in dirs:
            # view index: u . (p_rel / h + a / g) <= s, with p_rel = target - vehicle
            r_ = row()
            for j in range(k + 1):
                r_[2 * j] -= ux * coef[j] / height
                r_[2 * j + 1] -= uy * coef[j] / height
            kk = min(k + 1, n - 1)                     # the acceleration at that time
            r_[2 * kk] += TILT_WEIGHT * ux / G
            r_[2 * kk + 1] += TILT_WEIGHT * uy / G
            r_[-1] = -1.0
            rows.append(r_); rhs.append(ux * base[0] / height + uy * base[1] / height)
    cost = np.zeros(nv); cost[-1] = 1.0
    res = linprog(cost, A_ub=np.array(rows), b_ub=np.array(rhs),
                  bounds=[(None, None)] * (2 * n) + [(0.0, None)], method="highs")
    if not res.success:
        raise RuntimeError(res.message)
    return res.x[-1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speed", type=float, default=None)
    ap.add_argument("--radius", type=float, default=0.8)
    ap.add_argument("--height", type=float, default=1.0)
    ap.add_argument("--tilt", type=float, default=30.0, help="tilt limit [deg]")
    ap.add_argument("--delay", type=float, default=None, help="reaction delay after the crossing [s]")
    ap.add_argument("--swing", type=float, default=None, help="time of a full bank reversal [s]")
    ap.add_argument("--horizon", type=float, default=1.5)
    a = ap.parse_args(argv)
    speeds = [a.speed] if a.speed else [1.0, 1.5, 1.75, 2.0]
    delays = [a.delay] if a.delay is not None else [0.0, 0.05, 0.1]
    swings = [a.swing] if a.swing else [0.1, 0.2, 0.3]
    print(f"figure-8 of touching circles, R = {a.radius} m, h = {a.height} m, tilt <= {a.tilt} deg: "
          f"smallest achievable max view index after the crossing (> 1: out of view)")
    print("| speed [m/s] | " + " | ".join(f"delay {d:g} s, swing {s:g} s" for d in delays for s in swings) + " |")
    print("|---|" + "---|" * (len(delays) * len(swings)))
    for v in speeds:
        vals = [view_bound(v, a.radius, a.height, a.tilt, d, s, a.horizon) for d in delays for s in swings]
        print(f"| {v:g} | " + " | ".join(f"{x:.2f}" for x in vals) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
