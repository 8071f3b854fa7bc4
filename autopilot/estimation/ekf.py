"""The autopilot's state estimator: a 17-state error-state EKF on filterpy.

Attitude is a nominal quaternion (body -> NED) with a 3-state rotation error in NED axes
held in the filter and folded back after every accepted update (multiplicative EKF); every
other state is additive and is the filter's own `x`.  Layout (see ekf_model.py and
docs/estimation.md): d_theta(3) v_ned(3) p_ned(3) gyro_bias(3) accel_bias_z(1)
target_rel_ne(2) target_vel_ne(2).

The nominal state is integrated with plain floats; filterpy does the covariance algebra
(F P F^T + Q in `predict`, the Joseph-form update in `update`).  Gating is done on
filterpy's own innovation `y` and its covariance `S`: a rejected update is undone.
"""
from __future__ import annotations

import math
from bisect import bisect_left
from typing import TYPE_CHECKING

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from . import ekf_model as m
from . import ekf_kernels, fuse_kernel
from .ekf_model import I_BAZ, I_BG, I_P, I_R, I_TH, I_V, I_VT, N_STATES
from .types import EkfParams, FlightEstimate, NavEstimate, TestRatios

if TYPE_CHECKING:  # the vision module is optional at run time: only .f, .width, .height are read
    from autopilot.vision.pinhole import CameraIntrinsics

KINDS = ("range", "flow", "mag", "target", "target_heading", "fake_vel", "ground_height")
_ACCEPTED = {kind: f"{kind}_accepted" for kind in KINDS}      # _fused's counter names, built once
_REJECTED = {kind: f"{kind}_rejected" for kind in KINDS}
# an unseen target's position variance is bounded at this many times its initial one (10 x std)
_TARGET_VAR_CAP = 100.0
# the attitude history is trimmed to target_delay_max_s once it holds this many samples (4 s at 250 Hz)
_HISTORY_TRIM = 1024


class _Filter(ExtendedKalmanFilter):
    """filterpy's EKF with the state prediction done outside (plain-float strapdown)."""

    def predict_x(self, u=0):  # noqa: ARG002 - x was already propagated by Ekf.predict
        pass


def _finite(*values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def _wrapped_residual(a, b):
    r = a - b
    r[0] = m.wrap_pi(float(r[0]))
    return r


class Ekf:
    """EKF fusing IMU (prediction), optical flow + range, magnetometer and camera."""

    def __init__(self, params: EkfParams, *, camera: CameraIntrinsics | None = None,
                 target_length_m: float = 0.2):
        if not isinstance(params, EkfParams):
            raise TypeError(f"params must be EkfParams, not {type(params).__name__}")
        params.validate()
        if not (math.isfinite(target_length_m) and target_length_m > 0.0):
            raise ValueError(f"target_length_m: {target_length_m!r} must be a positive length")
        self.params = params
        self.camera = camera
        self.target_length_m = float(target_length_m)
        self._F = np.eye(N_STATES)
        self._Q = np.zeros((N_STATES, N_STATES))
        self._H = {k: np.zeros((k, N_STATES)) for k in (1, 2, 3)}
        # the magnetic heading's Jacobian is constant: a left-multiplied rotation about NED down
        # adds to the Z-Y-X yaw exactly
        self._H_mag = np.zeros((1, N_STATES))
        self._H_mag[0, I_TH + 2] = 1.0
        self._Rm = {k: np.zeros((k, k)) for k in (1, 2, 3)}
        self.counters: dict[str, int] = {}
        # the vehicle rests on the ground (disarmed or landed: the commander's judgement, set by
        # the app every sample, as PX4's EKF2 is told its in-air status): the height is held at
        # the ground while the rangefinder has no valid reading
        self.landed = False
        self._flight = FlightEstimate()     # reused by flight_estimate() every sample
        ekf_kernels.warm()  # the compiled kernels (when enabled), loaded now rather than at the first sample
        if ekf_kernels.KERNELS is not None:
            fuse_kernel.warm()
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Reinitialise everything (start-up, SITL restart): the next samples re-align."""
        p = self.params
        kf = _Filter(dim_x=N_STATES, dim_z=1)
        kf.x = np.zeros(N_STATES)
        kf.F = self._F
        kf.Q = self._Q
        self._kf = kf
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._last_t: int | None = None
        self._cov_owed = None     # (r, f_ned, dt, t_usec) of a predict_state whose covariance step is due
        self._t_usec = 0
        self._aligned = False
        self._t_aligned = 0
        self._align_sum = [0.0, 0.0, 0.0]
        self._align_n = 0
        self._align_time = 0.0
        self._align_first_t: int | None = None
        self._last_mag: tuple[float, float, float] | None = None
        self._last_range: float | None = None
        self._rates = (0.0, 0.0, 0.0)
        self._acc_ned = (0.0, 0.0, 0.0)
        self._t_flow_ok: int | None = None
        self._t_fake = 0
        self._t_range_ok: int | None = None
        self._t_ground = 0
        self._target_init = False
        self._t_target: int | None = None
        self._target_rel_heading: float | None = None
        # the attitude after each propagated sample, by its time stamp: a camera measurement is
        # fused with the attitude at its capture time (update_target's t_usec)
        self._hist_t: list[int] = []
        self._hist_q: list[tuple[float, float, float, float]] = []
        self._hist_trim_at = _HISTORY_TRIM
        self._reject_since: dict[str, int | None] = {k: None for k in KINDS}
        self._ratios = {"vel_ratio": 0.0, "pos_horiz_ratio": 0.0, "pos_vert_ratio": 0.0,
                        "mag_ratio": 0.0, "hagl_ratio": 0.0, "tas_ratio": 0.0}
        self._F[:] = np.eye(N_STATES)
        self._Q.fill(0.0)
        diag = [p.init_tilt_std ** 2] * 2 + [p.init_yaw_std ** 2] \
            + [p.init_vel_std ** 2] * 3 + [p.init_pos_std ** 2] * 2 + [p.init_height_std ** 2] \
            + [p.init_gyro_bias_std ** 2] * 3 + [p.init_accel_bias_std ** 2] \
            + [p.init_target_pos_std ** 2] * 2 + [p.init_target_vel_std ** 2] * 2
        kf.P = np.diag(diag)
        counters = {"predict": 0, "nan_refused": 0, "dt_rejected": 0, "resets": 0,
                    "target_late": 0, "target_future": 0, "target_delayed": 0}
        self.target_delay_sum_s = 0.0   # over the accepted camera measurements fused at an earlier
        self.target_delay_max_s = 0.0   # capture time (target_delayed): their delays (diagnostics)
        for k in KINDS:
            counters.update({f"{k}_accepted": 0, f"{k}_rejected": 0, f"{k}_invalid": 0, f"{k}_reset": 0})
        counters["resets"] = self.counters.get("resets", -1) + 1
        self.counters.clear()
        self.counters.update(counters)

    @property
    def aligned(self) -> bool:
        return self._aligned

    @property
    def t_usec(self) -> int:
        """The latest propagated sample's time (the IMU's clock): what a measurement's stamp is on."""
        return self._t_usec

    @property
    def attitude_rates(self) -> tuple:
        """The latest sample's attitude quaternion and bias-corrected body rates (``q``, ``rates``
        of `flight_estimate`): what the inner control loops read before the send, without the
        record's other fields."""
        return self._q, self._rates

    @property
    def P(self) -> np.ndarray:
        """The error-state covariance (read-only view for diagnostics and tests)."""
        if self._cov_owed is not None:
            self.predict_covariance()
        return self._kf.P

    # ------------------------------------------------------------------ alignment
    def _try_align(self, force_yaw: bool) -> None:
        p = self.params
        n = self._align_n
        ax, ay, az = (s / n for s in self._align_sum)
        if math.sqrt(ax * ax + ay * ay + az * az) < 0.5 * p.gravity:
            return  # free fall or garbage: no gravity direction to align on
        roll, pitch = m.tilt_from_accel(ax, ay, az)
        if self._last_mag is not None:
            yaw = m.mag_heading(*self._last_mag, roll, pitch, p.mag_declination)
            yaw_var = p.init_yaw_std ** 2
        elif force_yaw:
            yaw, yaw_var = 0.0, math.pi ** 2  # no magnetometer: heading unknown
        else:
            return
        self._q = m.quat_normalize(m.quat_from_euler(roll, pitch, yaw))
        kf = self._kf
        kf.P[I_TH + 2, I_TH + 2] = yaw_var
        if self._last_range is not None:
            r = m.quat_to_dcm(self._q)
            kf.x[I_P + 2] = -self._last_range * r[2][2]
            kf.P[I_P + 2, I_P + 2] = p.range_noise ** 2 + 1e-4
        self._aligned = True
        self._t_aligned = self._t_usec

    # ------------------------------------------------------------------ prediction
    def predict(self, t_usec: int, gyro, accel) -> None:
        """Propagate with one IMU sample (gyro rad/s, accel = specific force m/s^2, body FRD)."""
        if self.predict_state(t_usec, gyro, accel):
            self.predict_covariance()

    def predict_state(self, t_usec: int, gyro, accel) -> bool:
        """The first half of `predict`: the nominal state (attitude, velocity, position) only.

        True when the covariance step of this sample is owed: `predict_covariance` does it
        (and the zero-velocity fusion that follows it). Lockstep calls it after sending the
        command, which needs only the propagated state; every update, `output` and `P` pay
        an owed step first, so the filter's arithmetic and its order are those of `predict`.
        """
        if self._cov_owed is not None:
            self.predict_covariance()
        gx, gy, gz = gyro
        ax, ay, az = accel
        if not _finite(gx, gy, gz, ax, ay, az):
            self.counters["nan_refused"] += 1
            return False
        t_usec = int(t_usec)
        last = self._last_t
        self._last_t = t_usec
        if last is None:
            self._t_usec = t_usec
            return False
        dt = (t_usec - last) * 1e-6
        if not 0.0 < dt <= 0.1:
            # a repeated, out-of-order or long-gap sample: restart the propagation step
            # from this sample rather than integrating over a wrong dt
            self.counters["dt_rejected"] += 1
            if dt <= 0.0:
                self._last_t = max(last, t_usec) if dt == 0.0 else t_usec
            return False
        self._t_usec = t_usec
        p = self.params
        if not self._aligned:
            self._align_sum[0] += ax
            self._align_sum[1] += ay
            self._align_sum[2] += az
            self._align_n += 1
            self._align_time += dt
            if self._align_time >= p.align_time_s:
                self._try_align(force_yaw=self._align_time >= p.align_time_s + 1.0)
            return False
        kf = self._kf
        kernels = ekf_kernels.KERNELS
        step = kernels.get("nominal") if kernels is not None else None
        if step is not None:
            # the strapdown in one compiled call (ekf_kernels.nominal), x updated in place
            qw, qx, qy, qz = self._q
            out = step(kf.x, qw, qx, qy, qz, gx, gy, gz, ax, ay, az, dt, p.gravity)
            if not out[0]:
                raise ValueError(f"quaternion {out[1:5]!r} has no direction")
            self._q = q = out[1:5]
            self._remember(t_usec, q)
            self._rates = out[5:8]
            acc = out[8:11]
            self._acc_ned = acc
            r = (out[11:14], out[14:17], out[17:20])
            self._cov_owed = (r, (acc[0], acc[1], acc[2] - p.gravity), dt, t_usec)
            return True
        x = kf.x.tolist()
        bgx, bgy, bgz = x[I_BG], x[I_BG + 1], x[I_BG + 2]
        gyro_c = (gx - bgx, gy - bgy, gz - bgz)
        accel_c = (ax, ay, az - x[I_BAZ])
        q, vel, pos, rel, acc, r = m.integrate_nominal(
            self._q, (x[I_V], x[I_V + 1], x[I_V + 2]), (x[I_P], x[I_P + 1], x[I_P + 2]),
            (x[I_R], x[I_R + 1]), (x[I_VT], x[I_VT + 1]), gyro_c, accel_c, dt, p.gravity)
        self._q = q
        self._remember(t_usec, q)
        self._rates = gyro_c
        self._acc_ned = acc
        kf.x[I_V:I_R + 2] = (*vel, *pos, bgx, bgy, bgz, x[I_BAZ], *rel)
        self._cov_owed = (r, (acc[0], acc[1], acc[2] - p.gravity), dt, t_usec)
        return True

    def _remember(self, t_usec: int, q) -> None:
        """The attitude history: this sample's propagated attitude (stamps only increase:
        predict_state integrates only dt > 0), trimmed to ``target_delay_max_s`` now and then."""
        times = self._hist_t
        times.append(t_usec)
        self._hist_q.append(q)
        if len(times) >= self._hist_trim_at:
            k = bisect_left(times, t_usec - int(self.params.target_delay_max_s * 1e6) - 1)
            del times[:k]
            del self._hist_q[:k]
            self._hist_trim_at = max(_HISTORY_TRIM, 2 * len(times))

    def _attitude_at(self, t_usec: int):
        """(attitude, its sample's time) of the propagated sample nearest ``t_usec``, or None
        (counted) when the stamp is in the future, older than ``target_delay_max_s`` or older
        than the history (before the alignment, after a reset)."""
        now = self._t_usec
        if t_usec > now:
            self.counters["target_future"] += 1
            return None
        times = self._hist_t
        if not times or now - t_usec > self.params.target_delay_max_s * 1e6 or t_usec < times[0]:
            self.counters["target_late"] += 1
            return None
        i = bisect_left(times, t_usec)
        if i == len(times) or (i > 0 and t_usec - times[i - 1] < times[i] - t_usec):
            i -= 1
        return self._hist_q[i], times[i]

    def predict_covariance(self) -> None:
        """The second half of `predict` (a no-op unless `predict_state` left it owed):
        P = F P F^T + Q, then the zero-velocity fusion when no flow aids the filter."""
        owed = self._cov_owed
        if owed is None:
            return
        self._cov_owed = None
        r, f_ned, dt, t_usec = owed
        p = self.params
        kf = self._kf
        # filterpy's predict is P = F P F^T + Q (plus copies of the prior nobody reads)
        kernels = ekf_kernels.KERNELS
        if kernels is not None:
            kf.P = kernels["propagate"](kf.P, r, f_ned[0], f_ned[1], f_ned[2], dt, p.gyro_noise ** 2,
                                        p.accel_noise ** 2, p.gyro_bias_rw ** 2, p.accel_bias_rw ** 2,
                                        p.target_accel_noise ** 2)
        else:
            m.fill_transition(self._F, r, f_ned, dt)
            m.fill_process_noise(self._Q, dt, p.gyro_noise, p.accel_noise, p.gyro_bias_rw,
                                 p.accel_bias_rw, p.target_accel_noise)
            P = self._F @ kf.P
            P = P @ self._F.T
            P += self._Q
            kf.P = P
        self.counters["predict"] += 1
        # no velocity aiding (no flow over the floor, on the ground): hold the velocity at
        # zero loosely, as PX4 does without aiding, so tilt and accel bias stay observable
        # (this is also what converges tilt and biases at rest, before take-off)
        t_ok = self._t_flow_ok if self._t_flow_ok is not None else self._t_aligned
        if (t_usec - t_ok) * 1e-6 > p.no_aid_timeout_s \
                and (t_usec - self._t_fake) * 1e-6 >= p.fake_vel_interval_s:
            self._t_fake = t_usec
            self._fuse_fake_velocity()
        # on the ground the rangefinder is below its minimum range: hold the height at the ground
        # (PX4's EKF2 takes its minimum range there), or the height's variance grows without
        # bound while the vehicle waits (unhealthy after ~8 minutes at rest: pre-arm refused)
        if self.landed:
            t_rng = self._t_range_ok if self._t_range_ok is not None else self._t_aligned
            if (t_usec - t_rng) * 1e-6 > p.no_aid_timeout_s \
                    and (t_usec - self._t_ground) * 1e-6 >= p.fake_vel_interval_s:
                self._t_ground = t_usec
                self._fuse_ground_height()
        # a target never seen, or unseen past re-initialisation: its block is re-initialised at the next
        # detection, so it is bounded meanwhile (it never feeds the vehicle's states: the
        # transition couples them one way); unbounded, it reached 1e4 m std in 8 minutes,
        # beside variances of 1e-7: roundoff against the small ones
        if kf.P[I_R, I_R] > _TARGET_VAR_CAP * p.init_target_pos_std ** 2 and self._target_stale(t_usec):
            self._reset_target_covariance()

    # ------------------------------------------------------------------ update machinery
    def _fuse(self, kind: str, z, hx, H, R, gate: float, ratio_key: str | None,
              residual=None) -> bool:
        """One EKF update with filterpy's equations (S = H P H^T + R, K = P H^T S^-1,
        x += K y, P = (I - K H) P (I - K H)^T + K R K^T, which for this optimal K is
        P - K S K^T = P - K (P H^T)^T), evaluated here without filterpy's per-call overhead
        (scipy's inverse of a 1x1 to 3x3 S, deep copies of z, x and P; a scalar update is
        plain float arithmetic around three vector operations), and gated *before* it is
        applied: a rejected update leaves x and P untouched, as restoring them did.  ``kf.y``
        and ``kf.S`` are set as filterpy sets them.  ``residual(z, hx)`` wraps angles."""
        kf = self._kf
        P = kf.P
        n = len(z)
        g2 = gate * gate
        if n == 1:
            h = H[0]
            if residual is None:
                y0 = float(z[0]) - float(hx[0])
            elif residual is _wrapped_residual:
                y0 = m.wrap_pi(float(z[0]) - float(hx[0]))    # the same, without two arrays a sample
            else:
                y0 = float(residual(np.array(z, dtype=float), np.array(hx, dtype=float))[0])
            kernels = ekf_kernels.KERNELS
            if kernels is not None:
                # gate and (if accepted) apply in one compiled call, in place
                ratio, s = kernels["fuse_scalar"](P, kf.x, h, float(R[0, 0]), y0, g2)
                kf.y = np.array((y0,))
                kf.S = np.array(((s,),))
                return self._fused(kind, ratio_key, ratio)
            pht = P @ h
            s = float(h @ pht) + float(R[0, 0])
            kf.y = np.array((y0,))
            kf.S = np.array(((s,),))
            ratio = y0 * y0 / (g2 * s)
        else:
            if residual is None:
                y = np.array([z[i] - hx[i] for i in range(n)])
            else:
                y = residual(np.array(z, dtype=float), np.array(hx, dtype=float))
            kf.y = y
            vector = fuse_kernel.compiled() if ekf_kernels.KERNELS is not None else None
            if vector is not None:
                # gate and (if accepted) apply in one compiled call, in place (fuse_kernel)
                ratio, kf.S = vector(P, kf.x, H, R, y, g2)
                return self._fused(kind, ratio_key, ratio)
            PHT = P @ H.T
            S = H @ PHT
            S += R
            kf.S = S
            ratio = 0.0
            yl = y.tolist()
            for i in range(n):
                ratio = max(ratio, yl[i] ** 2 / (g2 * float(S[i, i])))
        if not ratio <= 1.0:  # also catches NaN
            return self._fused(kind, ratio_key, ratio)
        x = kf.x
        if n == 1:
            x += pht * (y0 / s)
            M = np.outer(pht, pht)        # K S K^T = pht pht^T / s, exactly symmetric
            M *= 1.0 / s
            P = P - M
        else:
            K = PHT @ np.linalg.inv(S)
            x += K @ y
            P = P - K @ PHT.T
        # symmetrised as before (the prediction's F P F^T leaves round-off asymmetry)
        P += P.T
        P *= 0.5
        kf.P = P
        return self._fused(kind, ratio_key, ratio)

    def _gate_books(self, kind: str, ratio_key: str | None, ratio: float) -> bool:
        """The gate's books of an update (``_fused``, ``_fused_folded``): the ratio, the accepted
        or rejected counter, the rejection timer; True if accepted (ratio <= 1)."""
        if ratio_key is not None:
            self._ratios[ratio_key] = ratio
        if not ratio <= 1.0:  # also catches NaN
            self.counters[_REJECTED[kind]] += 1
            if self._reject_since[kind] is None:
                self._reject_since[kind] = self._t_usec
            return False
        self._reject_since[kind] = None
        self.counters[_ACCEPTED[kind]] += 1
        return True

    def _fused(self, kind: str, ratio_key: str | None, ratio: float) -> bool:
        """The bookkeeping of an update gated (and applied to x and P, if accepted): the
        ratio, the counters, the rejection timer, and the attitude error folded into the
        quaternion (left-multiplied: NED axes) and zeroed."""
        if not self._gate_books(kind, ratio_key, ratio):
            return False
        x = self._kf.x
        kernels = ekf_kernels.KERNELS
        if kernels is not None:
            # the fold in one compiled call (ekf_kernels.fold), the same arithmetic
            code, qw, qx, qy, qz = kernels["fold"](x, *self._q)
            if code == 2:
                raise ValueError(f"quaternion {(qw, qx, qy, qz)!r} has no direction")
            if code:
                self._q = (qw, qx, qy, qz)
            return True
        dth = x[I_TH:I_TH + 3].tolist()
        if dth[0] != 0.0 or dth[1] != 0.0 or dth[2] != 0.0:
            self._q = m.quat_normalize(m.quat_mul(m.quat_from_rotvec(*dth), self._q))
            x[I_TH:I_TH + 3] = 0.0
        return True

    def _fused_folded(self, kind: str, ratio_key: str | None, ratio: float, code: int, q) -> bool:
        """``_fused``'s bookkeeping for a kernel that folded the attitude error itself (``code``
        and ``q`` as ``ekf_kernels.fold`` returns them): the ratio, the counters, the rejection
        timer and the folded attitude, statement for statement as ``_fused``."""
        if not self._gate_books(kind, ratio_key, ratio):
            return False
        if code == 2:
            raise ValueError(f"quaternion {q!r} has no direction")
        if code:
            self._q = q
        return True

    def _target_stale(self, t_usec: int) -> bool:
        """Never seen, or unseen past ``target_reinit_s``: re-initialised at the next detection."""
        return self._t_target is None or (t_usec - self._t_target) * 1e-6 > self.params.target_reinit_s

    def _reset_target_covariance(self) -> None:
        p = self.params
        self._reset_block((I_R, I_R + 1, I_VT, I_VT + 1),
                          (p.init_target_pos_std ** 2,) * 2 + (p.init_target_vel_std ** 2,) * 2)

    def _rejected_for(self, kind: str) -> float:
        t0 = self._reject_since[kind]
        return 0.0 if t0 is None else (self._t_usec - t0) * 1e-6

    def _reset_block(self, idx, variances) -> None:
        P = self._kf.P
        for i in idx:
            P[i, :] = 0.0
            P[:, i] = 0.0
        for i, var in zip(idx, variances):
            P[i, i] = var

    def _fuse_ground_height(self) -> None:
        H = self._H[1]
        H.fill(0.0)
        H[0, I_P + 2] = -1.0                    # height = -p_d
        R = self._Rm[1]
        R[0, 0] = self.params.ground_height_noise ** 2
        self._fuse("ground_height", (0.0,), (-float(self._kf.x[I_P + 2]),), H, R, gate=1e3, ratio_key=None)

    def _fuse_fake_velocity(self) -> None:
        H = self._H[3]
        m.velocity_ned_model(H)
        R = self._Rm[3]
        R.fill(0.0)
        var = self.params.fake_vel_noise ** 2
        R[0, 0] = R[1, 1] = R[2, 2] = var
        x = self._kf.x
        self._fuse("fake_vel", (0.0, 0.0, 0.0), (x[I_V], x[I_V + 1], x[I_V + 2]), H, R,
                   gate=1e3, ratio_key=None)

    # ------------------------------------------------------------------ measurements
    def update_range(self, distance: float) -> bool:
        """Rangefinder distance along body +z [m]; None / out of range is ignored."""
        if self._cov_owed is not None:
            self.predict_covariance()
        if distance is None:
            return False
        if not _finite(distance):
            self.counters["nan_refused"] += 1
            return False
        p = self.params
        if not p.range_min <= distance <= p.range_max:
            self.counters["range_invalid"] += 1
            return False
        self._last_range = float(distance)
        self._t_range_ok = self._t_usec
        if not self._aligned:
            return False
        kernels = ekf_kernels.KERNELS
        step = kernels.get("range_update") if kernels is not None else None
        if step is not None:
            # the model, its row, the innovation and the fusion in one compiled call
            # (ekf_kernels.range_update, with the attitude fold), the bookkeeping in _fused_folded
            kf = self._kf
            r_var = p.range_noise ** 2
            qw, qx, qy, qz = self._q
            front, ratio, s, y0, code, qw, qx, qy, qz = step(kf.P, kf.x, self._H[1][0], qw, qx, qy, qz,
                                                             float(distance), float(r_var), p.range_gate * p.range_gate)
            if not front:
                self.counters["range_invalid"] += 1
                return False
            self._Rm[1][0, 0] = r_var
            kf.y = np.array((y0,))
            kf.S = np.array(((s,),))
            ok = self._fused_folded("range", "hagl_ratio", ratio, code, (qw, qx, qy, qz))
            r = None            # R(q) for the reset below (a rejected update leaves the attitude as it was)
        else:
            r = m.quat_to_dcm(self._q)
            H = self._H[1]
            pred = m.range_model(H, r, float(self._kf.x[I_P + 2]))
            if pred is None:
                self.counters["range_invalid"] += 1
                return False
            R = self._Rm[1]
            R[0, 0] = p.range_noise ** 2
            ok = self._fuse("range", (distance,), (pred,), H, R, p.range_gate, "hagl_ratio")
        if not ok and self._rejected_for("range") > p.reset_after_reject_s:
            if r is None:
                r = m.quat_to_dcm(self._q)
            # persistently inconsistent: trust the sensor, reset the height to it
            self._kf.x[I_P + 2] = -distance * r[2][2]
            self._reset_block((I_P + 2,), (p.range_noise ** 2,))
            self._reject_since["range"] = None
            self.counters["range_reset"] += 1
        return ok

    def update_flow(self, integrated_x, integrated_y, integrated_xgyro, integrated_ygyro,
                    integration_time_s, quality, distance) -> bool:
        """HIL_OPTICAL_FLOW: gyro-compensated flow times the distance -> body velocity."""
        if self._cov_owed is not None:
            self.predict_covariance()
        if distance is None:
            distance = -1.0
        if not _finite(integrated_x, integrated_y, integrated_xgyro, integrated_ygyro,
                       integration_time_s, quality, distance):
            self.counters["nan_refused"] += 1
            return False
        p = self.params
        if quality <= 0 or quality < p.flow_min_quality or not 0.0 < integration_time_s <= 0.5:
            self.counters["flow_invalid"] += 1
            return False
        if not self._aligned:
            return False
        kernels = ekf_kernels.KERNELS
        step = kernels.get("flow_update") if kernels is not None else None
        r = None if step is not None else m.quat_to_dcm(self._q)    # the kernel builds its own R(q)
        if p.range_min <= distance <= p.range_max:
            d = distance
        else:
            if r is None:
                r = m.quat_to_dcm(self._q)
            h = -float(self._kf.x[I_P + 2])
            d = h / r[2][2] if r[2][2] > 0.1 else -1.0
            if not p.range_min <= d <= p.range_max:
                self.counters["flow_invalid"] += 1
                return False
        # integrated_x = (p - v_y/d) T, integrated_y = (q + v_x/d) T (docs/internal-interfaces.md)
        wx = (integrated_x - integrated_xgyro) / integration_time_s
        wy = (integrated_y - integrated_ygyro) / integration_time_s
        vbx, vby = wy * d, -wx * d
        H = self._H[2]
        x = self._kf.x
        R = self._Rm[2]
        sigma = max(p.flow_noise * d, p.flow_vel_noise_min)
        if step is not None:
            # R(q), the model, its rows, R, the innovation and the fusion in one compiled call
            # (ekf_kernels.flow_update, with the attitude fold), the bookkeeping in _fused_folded
            kf = self._kf
            y = np.empty(2)
            qw, qx, qy, qz = self._q
            ratio, S, code, qw, qx, qy, qz = step(kf.P, x, H, R, y, qw, qx, qy, qz, float(vbx), float(vby),
                                                  float(sigma * sigma), p.flow_gate * p.flow_gate)
            kf.y = y
            kf.S = S
            ok = self._fused_folded("flow", "vel_ratio", ratio, code, (qw, qx, qy, qz))
        else:
            pred = m.body_velocity_model(H, r, (float(x[I_V]), float(x[I_V + 1]), float(x[I_V + 2])))
            R.fill(0.0)
            R[0, 0] = R[1, 1] = sigma * sigma
            ok = self._fuse("flow", (vbx, vby), pred, H, R, p.flow_gate, "vel_ratio")
        if ok:
            self._t_flow_ok = self._t_usec
        elif self._rejected_for("flow") > p.reset_after_reject_s:
            if r is None:
                r = m.quat_to_dcm(self._q)      # (rejected: the attitude is as it was)
            # the horizontal velocity is inconsistent with the flow for a long time: reset it
            vn, ve, _ = m.rotate(r, vbx, vby, float(m.rotate_t(r, *x[I_V:I_V + 3].tolist())[2]))
            x[I_V] = vn
            x[I_V + 1] = ve
            self._reset_block((I_V, I_V + 1), (sigma * sigma, sigma * sigma))
            self._reject_since["flow"] = None
            self.counters["flow_reset"] += 1
        return ok

    def update_mag(self, mag) -> bool:
        """Magnetometer (gauss, body): fused as a tilt-compensated heading."""
        if self._cov_owed is not None:
            self.predict_covariance()
        mx, my, mz = mag
        if not _finite(mx, my, mz):
            self.counters["nan_refused"] += 1
            return False
        if mx * mx + my * my + mz * mz < 1e-8:
            self.counters["mag_invalid"] += 1
            return False
        self._last_mag = (float(mx), float(my), float(mz))
        if not self._aligned:
            return False
        p = self.params
        kernels = ekf_kernels.KERNELS
        mag_kernel = kernels.get("mag") if kernels is not None else None
        if mag_kernel is not None:
            # the whole update in one compiled call (ekf_kernels.mag), the bookkeeping here
            kf = self._kf
            qw, qx, qy, qz = self._q
            code, ratio, s, y0, r_var, meas, yaw, qw, qx, qy, qz = mag_kernel(
                kf.P, kf.x, self._H_mag[0], qw, qx, qy, qz, float(mx), float(my), float(mz), p.mag_declination,
                p.mag_heading_noise ** 2, p.mag_gate * p.mag_gate)
            self._Rm[1][0, 0] = r_var
            kf.y = np.array((y0,))
            kf.S = np.array(((s,),))
            # the kernel's code: 0 gated out (ratio > 1), 1 fused and folded, 2 no direction
            if self._fused_folded("mag", "mag_ratio", ratio, code, (qw, qx, qy, qz)):
                return True
            ok = False
        else:
            ok, meas, yaw = self._update_mag_numpy(mx, my, mz)
        if not ok and self._rejected_for("mag") > p.reset_after_reject_s:
            dyaw = m.wrap_pi(meas - yaw)
            self._q = m.quat_normalize(m.quat_mul(m.quat_from_rotvec(0.0, 0.0, dyaw), self._q))
            self._reset_block((I_TH + 2,), (p.mag_heading_noise ** 2,))
            self._reject_since["mag"] = None
            self.counters["mag_reset"] += 1
        return ok

    def _update_mag_numpy(self, mx, my, mz):
        """update_mag's fusion in the numpy form (the reference of ekf_kernels.mag)."""
        p = self.params
        roll, pitch, yaw = m.dcm_to_euler(m.quat_to_dcm(self._q))
        meas = m.mag_heading(mx, my, mz, roll, pitch, p.mag_declination)
        H = self._H_mag
        # the levelling uses the estimated tilt: a tilt error e moves the heading by up to
        # tan(inclination) e, so that much of the tilt variance is added to the noise
        b_h2 = mx * mx + my * my + mz * mz
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        b_down = -sp * mx + cp * (sr * my + cr * mz)
        b_h2 = max(b_h2 - b_down * b_down, 1e-12)
        P = self._kf.P
        tilt_var = float(P[I_TH, I_TH]) + float(P[I_TH + 1, I_TH + 1])
        R = self._Rm[1]
        R[0, 0] = p.mag_heading_noise ** 2 + tilt_var * b_down * b_down / b_h2
        ok = self._fuse("mag", (meas,), (yaw,), H, R, p.mag_gate, "mag_ratio",
                        residual=_wrapped_residual)
        return ok, meas, yaw

    def _init_target(self, r, los, depth, tau: float = 0.0) -> bool:
        """The target states from the ray (r: the attitude at the capture, tau seconds ago)."""
        x = self._kf.x
        h = -float(x[I_P + 2])
        if tau:
            h += float(x[I_V + 2]) * tau           # the height at the capture
        if depth is not None:
            tn, te, _ = m.rotate(r, los[0] * depth, los[1] * depth, depth)
            rel = (tn, te)
        else:
            rel = m.ground_intersection(r, los, h)
            if rel is None:
                return False
        if tau:
            # seen tau ago; the target is taken at rest (v_t = 0): now rel - v_ne tau
            rel = (rel[0] - float(x[I_V]) * tau, rel[1] - float(x[I_V + 1]) * tau)
        kf = self._kf
        kf.x[I_R:I_R + 2] = rel
        kf.x[I_VT:I_VT + 2] = 0.0
        self._reset_target_covariance()
        self._target_init = True
        self.counters["target_reset"] += 1
        return True

    def update_target(self, angle_x, angle_y, distance, heading_q=None, size_x=None, size_y=None,
                      t_usec: int | None = None) -> bool:
        """LANDING_TARGET from the camera (body FRD, not attitude-compensated).

        Fuses the exact line of sight (eq. 7, pinhole) and, when a distance is given (or the
        box size allows one), the depth along the optical axis (eq. 14 corrected); the arrow
        heading is exposed and, while the target moves, fused as its course.

        ``t_usec``: the frame's capture time on the IMU samples' clock (None: now, the latest
        sample). The measurement model is evaluated at that time: the attitude of the nearest
        propagated sample (the history) and the relative position and height moved back by
        the estimated motion since, rel - (v_t - v_ne) tau and p_d - v_d tau, with their
        Jacobians on the velocities (docs/estimation.md). A stamp in the future or older than
        ``target_delay_max_s`` (or than the history) is refused and counted (``target_future``,
        ``target_late``).
        """
        if self._cov_owed is not None:
            self.predict_covariance()
        # the values given (None: not given) finite: one expression, no list built a camera sample
        isfinite = math.isfinite
        if not (isfinite(angle_x) and isfinite(angle_y) and (distance is None or isfinite(distance))
                and (size_x is None or isfinite(size_x)) and (size_y is None or isfinite(size_y))
                and (heading_q is None or _finite(*heading_q))):
            self.counters["nan_refused"] += 1
            return False
        p = self.params
        u1, u2 = math.tan(angle_x), math.tan(angle_y)
        if abs(angle_x) >= 1.4 or abs(angle_y) >= 1.4:
            self.counters["target_invalid"] += 1
            return False
        cam = self.camera
        if cam is not None:
            fx = 1.05 * (cam.width / 2) / cam.f
            fy = 1.05 * (cam.height / 2) / cam.f
            if abs(u1) > fx or abs(u2) > fy:
                self.counters["target_invalid"] += 1
                return False
        q = self._q
        tau = 0.0
        if t_usec is not None and t_usec != self._t_usec and self._aligned:
            seen = self._attitude_at(int(t_usec))
            if seen is None:
                return False
            q, t_seen = seen
            tau = (self._t_usec - t_seen) * 1e-6
        if heading_q is not None:
            self._target_rel_heading = m.heading_from_quat_z(heading_q)
        if not self._aligned:
            return False
        los_norm = math.sqrt(1.0 + u1 * u1 + u2 * u2)
        depth = None
        if distance is not None and distance > 0.0:
            depth = distance / los_norm
        elif size_x is not None and size_y is not None and size_x > 0.0 and size_y > 0.0:
            # a thin arrow spans its bounding box's diagonal: eps ~ that, Z = L / eps
            eps = math.hypot(2.0 * math.tan(0.5 * size_x), 2.0 * math.tan(0.5 * size_y))
            depth = self.target_length_m / eps
        r = None        # R(q), for the Python forms and a (re-)initialisation only: the kernel builds its own
        los_dir = (-u2, u1, 1.0)
        stale = self._target_stale(self._t_usec)
        if not self._target_init or stale:
            r = m.quat_to_dcm(q)
            if not self._init_target(r, los_dir, depth, tau):
                self.counters["target_invalid"] += 1
                return False
        kf = self._kf
        x = kf.x
        n = 3 if depth is not None else 2
        H = self._H[n]
        kernels = ekf_kernels.KERNELS
        if kernels is not None and "target_update" in kernels:
            return self._update_target_compiled(kernels, q, tau, u1, u2, depth, n, H, r, los_dir)
        los = kernels.get("los") if kernels is not None else None
        if los is not None:
            # the model, its H and the fusion in one compiled call (ekf_kernels.los), the
            # bookkeeping (the attitude fold among it) in _fused, as _fuse would
            R = self._Rm[n]
            y = np.empty(n)
            depth_var = (p.target_depth_rel_noise * depth) ** 2 if depth is not None else 0.0
            front, ratio, S = los(kf.P, x, H, R, y, q[0], q[1], q[2], q[3], tau, u1, u2,
                                  depth if depth is not None else 0.0, p.target_angle_noise ** 2, depth_var,
                                  p.target_gate * p.target_gate)
            if not front:
                self.counters["target_invalid"] += 1
                return False
            kf.y = y
            kf.S = S
            ok = self._fused("target", "pos_horiz_ratio", ratio)
        else:
            ok = self._fuse_line_of_sight(H, m.quat_to_dcm(q) if r is None else r, tau, u1, u2, depth, n)
            if ok is None:
                return False
        if depth is not None and ok:
            y, S = kf.y, kf.S
            self._ratios["pos_vert_ratio"] = float(y[2]) ** 2 / (p.target_gate ** 2 * float(S[2, 2]))
        if ok:
            self._t_target = self._t_usec
            if tau:
                self.counters["target_delayed"] += 1
                self.target_delay_sum_s += tau
                self.target_delay_max_s = max(self.target_delay_max_s, tau)
            if self._target_rel_heading is not None:
                self._fuse_target_course(self._target_rel_heading, q)
        elif self._rejected_for("target") > p.reset_after_reject_s:
            self._reject_since["target"] = None
            self._init_target(m.quat_to_dcm(q) if r is None else r, los_dir, depth, tau)
        return ok

    def _update_target_compiled(self, kernels, q, tau: float, u1: float, u2: float, depth, n: int, H, r,
                                los_dir) -> bool:
        """update_target after its checks with ``ekf_kernels.target_update``: the line of sight,
        its fold and the arrow's course in one compiled call (the numerics of the ``los`` /
        ``_fused`` / ``_fuse_target_course`` calls, in their order), then their bookkeeping here,
        statement for statement as those do it (tests/autopilot/test_target_kernel.py)."""
        p = self.params
        kf = self._kf
        R = self._Rm[n]
        y = np.empty(n)
        depth_var = (p.target_depth_rel_noise * depth) ** 2 if depth is not None else 0.0
        rel_heading = self._target_rel_heading
        head_var = p.target_heading_noise ** 2
        g2 = p.target_gate * p.target_gate
        qw, qx, qy, qz = self._q
        out = kernels["target_update"](kf.P, kf.x, H, R, y, self._H[1][0], q[0], q[1], q[2], q[3], qw, qx, qy, qz,
                                       tau, u1, u2, depth if depth is not None else 0.0, p.target_angle_noise ** 2,
                                       depth_var, g2, rel_heading is not None,
                                       0.0 if rel_heading is None else rel_heading, p.target_heading_min_speed,
                                       head_var)
        front, ratio, S, code = out[0], out[1], out[2], out[3]
        if not front:
            self.counters["target_invalid"] += 1
            return False
        kf.y = y
        kf.S = S
        if not self._fused_folded("target", "pos_horiz_ratio", ratio, code, out[4:8]):
            if self._rejected_for("target") > p.reset_after_reject_s:
                self._reject_since["target"] = None
                self._init_target(m.quat_to_dcm(q) if r is None else r, los_dir, depth, tau)
            return False
        if depth is not None:
            self._ratios["pos_vert_ratio"] = float(y[2]) ** 2 / (p.target_gate ** 2 * float(S[2, 2]))
        self._t_target = self._t_usec
        if tau:
            self.counters["target_delayed"] += 1
            self.target_delay_sum_s += tau
            self.target_delay_max_s = max(self.target_delay_max_s, tau)
        c_code = out[8]
        if c_code == -2:
            self._fuse_target_course(rel_heading, q)   # at the speed threshold: Python's hypot decides
        elif c_code >= 0:
            # _fuse_target_course's bookkeeping
            self._Rm[1][0, 0] = head_var
            kf.y = np.array((out[11],))
            kf.S = np.array(((out[10],),))
            if c_code:
                self._reject_since["target_heading"] = None
                self.counters["target_heading_accepted"] += 1
                if c_code == 2:
                    raise ValueError(f"quaternion {out[12:16]!r} has no direction")
                self._q = out[12:16]
            else:
                self.counters["target_heading_rejected"] += 1
                if self._reject_since["target_heading"] is None:
                    self._reject_since["target_heading"] = self._t_usec
        return True

    def _fuse_line_of_sight(self, H, r, tau: float, u1: float, u2: float, depth, n: int):
        """update_target's model and fusion in the numpy form (the reference of ekf_kernels.los):
        True / False (accepted / rejected by the gate), None when the target is not in front."""
        p = self.params
        kf = self._kf
        x = kf.x
        if tau:
            pred = self._line_of_sight_at(H, r, tau, depth is not None)
        else:
            pred = m.line_of_sight_model(H, r, float(x[I_R]), float(x[I_R + 1]), float(x[I_P + 2]),
                                         with_depth=depth is not None)
        if pred is None:
            self.counters["target_invalid"] += 1
            return None
        R = self._Rm[n]
        R.fill(0.0)
        R[0, 0] = R[1, 1] = p.target_angle_noise ** 2
        z = (u1, u2)
        if depth is not None:
            R[2, 2] = (p.target_depth_rel_noise * depth) ** 2
            z = (u1, u2, depth)
        return self._fuse("target", z, pred, H, R, p.target_gate, "pos_horiz_ratio")

    def _line_of_sight_at(self, H, r, tau: float, with_depth: bool):
        """The line-of-sight model of a frame captured tau seconds ago (r: the attitude then):
        the target's offset and the vehicle's height moved back by the estimated motion,
        rel_c = rel - (v_t - v_ne) tau, p_d,c = p_d - v_d tau (the filter's constant-velocity
        target; the vehicle's acceleration over tau, a tau^2 / 2, is neglected: 1 mm at 2 m/s^2
        over 33 ms), and H's velocity columns by the chain rule on those two lines."""
        x = self._kf.x.tolist()
        vn, ve, vd = x[I_V], x[I_V + 1], x[I_V + 2]
        pred = m.line_of_sight_model(H, r, x[I_R] - (x[I_VT] - vn) * tau, x[I_R + 1] - (x[I_VT + 1] - ve) * tau,
                                     x[I_P + 2] - vd * tau, with_depth=with_depth)
        if pred is not None:
            for row in range(len(pred)):        # element by element: cheaper than slices here
                hn, he, hd = H[row, I_R], H[row, I_R + 1], H[row, I_P + 2]
                H[row, I_VT] = hn * -tau
                H[row, I_VT + 1] = he * -tau
                H[row, I_V] = hn * tau
                H[row, I_V + 1] = he * tau
                H[row, I_V + 2] = hd * -tau
        return pred

    def _fuse_target_course(self, rel_heading: float, q=None) -> None:
        """The arrow points along the target's direction of travel: its heading relative to
        the nose plus the yaw is the course of the target's velocity (a weak measurement)."""
        p = self.params
        x = self._kf.x
        vtn, vte = float(x[I_VT]), float(x[I_VT + 1])
        if math.hypot(vtn, vte) < p.target_heading_min_speed:
            return
        kernels = ekf_kernels.KERNELS
        course = kernels.get("course") if kernels is not None else None
        if course is not None:
            # the model, its row, the innovation, the fusion and the attitude fold in one compiled
            # call (ekf_kernels.course), the bookkeeping of _fused here: the same arithmetic
            kf = self._kf
            c = self._q if q is None else q
            qw, qx, qy, qz = self._q
            R = self._Rm[1]
            R[0, 0] = r_var = p.target_heading_noise ** 2
            code, ratio, s, y0, qw, qx, qy, qz = course(kf.P, kf.x, self._H[1][0], c[0], c[1], c[2], c[3],
                                                        qw, qx, qy, qz, float(rel_heading), float(r_var),
                                                        p.target_gate * p.target_gate)
            kf.y = np.array((y0,))
            kf.S = np.array(((s,),))
            self._fused_folded("target_heading", None, ratio, code, (qw, qx, qy, qz))
            return
        yaw = m.yaw_of_quat(self._q if q is None else q)   # q: the attitude at the frame's capture
        H = self._H[1]
        pred = m.target_course_model(H, vtn, vte, yaw)
        R = self._Rm[1]
        R[0, 0] = p.target_heading_noise ** 2
        self._fuse("target_heading", (rel_heading,), (pred,), H, R, p.target_gate, None,
                   residual=_wrapped_residual)

    # ------------------------------------------------------------------ output
    def _health(self):
        """The attitude's Euler angles and the covariance's verdicts as `output` gives them:
        (roll, pitch, yaw, tilt / yaw / velocity / height / target / gyro-bias stds, healthy,
        target age, target valid), from P as it is."""
        p = self.params
        P = self._kf.P
        q = self._q
        kernels = ekf_kernels.KERNELS
        health = kernels.get("health") if kernels is not None else None
        if health is not None:
            roll, pitch, yaw, std_tilt, std_yaw, std_vel, std_h, std_t, std_bg, healthy = health(
                P, q[0], q[1], q[2], q[3], self._aligned, p.health_tilt_std, p.health_vel_std, p.health_height_std)
        else:
            roll, pitch, yaw = m.dcm_to_euler(m.quat_to_dcm(q))
            if kernels is not None:
                diag, finite, asym = kernels["stats"](P)
                d = diag.tolist()
            else:
                d = P.diagonal().tolist()
                finite = math.isfinite(float(P.sum()))
                asym = float(np.abs(P - P.T).max())
            std_tilt = math.sqrt(max(d[0] + d[1], 0.0))
            std_yaw = math.sqrt(max(d[2], 0.0))
            std_vel = math.sqrt(max(d[3] + d[4] + d[5], 0.0))
            std_h = math.sqrt(max(d[8], 0.0))
            std_t = math.sqrt(max(d[I_R] + d[I_R + 1], 0.0))
            std_bg = math.sqrt(max(d[I_BG], d[I_BG + 1], d[I_BG + 2], 0.0))
            healthy = bool(self._aligned and finite and min(d) > 0.0
                           and asym <= 1e-9 * max(d)
                           and std_tilt < p.health_tilt_std and std_vel < p.health_vel_std
                           and std_h < p.health_height_std)
        age = math.inf if self._t_target is None else (self._t_usec - self._t_target) * 1e-6
        target_valid = (self._target_init and age <= p.target_timeout_s and std_t < p.target_std_limit)
        return roll, pitch, yaw, std_tilt, std_yaw, std_vel, std_h, std_t, std_bg, healthy, age, target_valid

    def flight_estimate(self) -> FlightEstimate:
        """What the command needs of `output`, the same values, without the telemetry-only
        fields: the filter's reused `FlightEstimate` (valid until the next sample).

        Unlike `output` it does not pay an owed covariance step: lockstep calls it between
        `predict_state` and `predict_covariance`, so ``healthy`` and ``target_valid`` are then
        judged on the covariance as the previous sample left it (one sample, 4 ms, earlier).
        """
        x = self._kf.x.tolist()
        q = self._q
        roll, pitch, yaw, _st, _sy, _sv, _sh, _stt, _sbg, healthy, age, target_valid = self._health()
        e = self._flight
        e.t_usec = self._t_usec
        e.q = q
        e.roll = roll
        e.pitch = pitch
        e.yaw = yaw
        e.rates = self._rates
        e.vel_ned = (x[I_V], x[I_V + 1], x[I_V + 2])
        e.acc_ned = self._acc_ned
        e.pos_ned = (x[I_P], x[I_P + 1], x[I_P + 2])
        e.height = -x[I_P + 2]
        e.target_rel_ne = (x[I_R], x[I_R + 1])
        e.target_vel_ne = (x[I_VT], x[I_VT + 1])
        e.target_valid = target_valid
        e.target_rel_heading = self._target_rel_heading
        e.target_age_s = age
        e.healthy = healthy
        e.aligned = self._aligned
        return e

    def output(self) -> NavEstimate:
        if self._cov_owed is not None:
            self.predict_covariance()
        p = self.params
        x = self._kf.x.tolist()
        q = self._q
        (roll, pitch, yaw, std_tilt, std_yaw, std_vel, std_h, std_t, std_bg, healthy, age,
         target_valid) = self._health()
        converged = (healthy and (self._t_usec - self._t_aligned) * 1e-6 >= p.conv_min_time_s
                     and std_tilt < p.conv_tilt_std and std_yaw < p.conv_yaw_std
                     and std_bg < p.conv_gyro_bias_std)
        r = self._ratios
        # positional, in the fields' order (t_usec, q, roll, pitch, yaw, rates, vel_ned, acc_ned, pos_ned,
        # height, target_rel_ne, target_vel_ne, target_valid, target_rel_heading, target_age_s, gyro_bias,
        # accel_bias, std_attitude, std_yaw, std_vel, std_height, std_target, test_ratios, healthy,
        # converged, aligned): 26 keywords matched cost ~0.7 us a call (telemetry reads it at its rates)
        return NavEstimate(
            self._t_usec, q, roll, pitch, yaw, self._rates,
            (x[I_V], x[I_V + 1], x[I_V + 2]), self._acc_ned,
            (x[I_P], x[I_P + 1], x[I_P + 2]), -x[I_P + 2],
            (x[I_R], x[I_R + 1]), (x[I_VT], x[I_VT + 1]),
            target_valid, self._target_rel_heading,
            age, (x[I_BG], x[I_BG + 1], x[I_BG + 2]),
            (0.0, 0.0, x[I_BAZ]), std_tilt, std_yaw,
            std_vel, std_h, std_t,
            TestRatios(r["vel_ratio"], r["pos_horiz_ratio"], r["pos_vert_ratio"], r["mag_ratio"], r["hagl_ratio"],
                       r["tas_ratio"]),
            healthy, converged, self._aligned)
