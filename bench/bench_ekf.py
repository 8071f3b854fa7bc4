"""EKF cost per call on this machine: predict, each update kind, and a full 250 Hz IMU step
with the typical update mix (flow + range + mag at 50 Hz, camera at 30 Hz), against a bare
numpy F @ P @ F.T + Q of the same size in the same process.  Prints figures; asserts nothing.
"""
from __future__ import annotations

import time

import numpy as np

from autopilot.estimation import Ekf, EkfParams
from autopilot.estimation import ekf_model as m

G = 9.80665


def _setup():
    ekf = Ekf(EkfParams())
    t = 1_000_000
    for k in range(100):
        t += 4000
        ekf.predict(t, (0.0, 0.0, 0.0), (0.0, 0.0, -G))
        if k % 5 == 0:
            ekf.update_mag((0.21, 0.0, 0.42))
    # 1 m up (the camera's measurements need a target in front of it: on the floor every one was
    # refused as invalid after re-initialising the target, which is what update_target measured)
    ekf._kf.x[m.I_P + 2] = -1.0
    return ekf, t


def _time(fn, n):
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    samples.sort()
    return samples


def main() -> None:
    ekf, t = _setup()
    state = {"t": t}
    gyro, accel = (0.001, -0.002, 0.01), (0.1, -0.05, -G)

    def predict():
        state["t"] += 4000
        ekf.predict(state["t"], gyro, accel)

    T = 0.02
    calls = {
        "predict": predict,
        "update_range": lambda: ekf.update_range(1.0),
        "update_flow": lambda: ekf.update_flow(0.001, -0.002, 0.0, 0.0, T, 255, 1.0),
        "update_mag": lambda: ekf.update_mag((0.21, 0.0, 0.42)),
        "update_target": lambda: ekf.update_target(0.05, -0.03, 1.0, (1.0, 0.0, 0.0, 0.0)),
        # a frame captured 16 ms before the latest sample: the model at its capture time
        "update_target@16ms": lambda: ekf.update_target(0.05, -0.03, 1.0, (1.0, 0.0, 0.0, 0.0), t_usec=ekf.t_usec - 16000),
        "output": ekf.output,
    }
    print(f"{'call':<20}{'best us':>10}{'p50 us':>10}{'p99 us':>10}")
    for name, fn in calls.items():
        s = _time(fn, 3000)
        print(f"{name:<20}{s[0] / 1e3:>10.1f}{s[len(s) // 2] / 1e3:>10.1f}{s[int(len(s) * 0.99)] / 1e3:>10.1f}")
    _camera_kernel()

    ekf, t = _setup()
    state = {"t": t, "k": 0}

    def imu_step():
        state["t"] += 4000
        state["k"] += 1
        k = state["k"]
        ekf.predict(state["t"], gyro, accel)
        if k % 5 == 0:
            ekf.update_mag((0.21, 0.0, 0.42))
            ekf.update_range(1.0)
            ekf.update_flow(0.001, -0.002, 0.0, 0.0, T, 255, 1.0)
        if k % 8 == 0:
            ekf.update_target(0.05, -0.03, 1.0, (1.0, 0.0, 0.0, 0.0))
        ekf.output()

    s = _time(imu_step, 250 * 20)
    p50, p99 = s[len(s) // 2] / 1e3, s[int(len(s) * 0.99)] / 1e3
    print(f"full 250 Hz IMU step (predict + mix + output): p50 {p50:.1f} us  p99 {p99:.1f} us  "
          f"max {s[-1] / 1e3:.1f} us  (budget 4000 us)")

    n = m.N_STATES
    F = np.eye(n) + 0.01 * np.random.default_rng(0).standard_normal((n, n))
    P = np.eye(n)
    Q = np.eye(n) * 1e-6
    base = _time(lambda: F @ P @ F.T + Q, 3000)
    pred = _time(predict, 3000)
    b50, pr50 = base[len(base) // 2] / 1e3, pred[len(pred) // 2] / 1e3
    print(f"baseline bare numpy F @ P @ F.T + Q ({n}x{n}): p50 {b50:.1f} us; "
          f"predict / baseline = {pr50 / b50:.1f}x")


def _camera_kernel() -> None:
    """update_target with the EKF's compiled kernels (the sitl profile's), its line of sight
    through ekf_kernels.los against the Python model with the compiled fusion, alternated in
    this process."""
    from autopilot.estimation import ekf_kernels

    compiled = ekf_kernels._compile()
    if compiled is None:
        print("update_target compiled: numba not available")
        return
    without = {k: v for k, v in compiled.items() if k != "los"}
    saved = ekf_kernels.KERNELS
    try:
        rows = {}
        for _ in range(3):
            for name, ks in (("Python model", without), ("ekf_kernels.los", compiled)):
                ekf_kernels.KERNELS = ks
                ekf, _t = _setup()
                for lag in (0, 16000):
                    s = _time(lambda: ekf.update_target(0.05, -0.03, 1.0, (1.0, 0.0, 0.0, 0.0), None, None,
                                                        ekf.t_usec - lag), 2000)
                    rows.setdefault((name, lag), []).append(s[len(s) // 2] / 1e3)
        for (name, lag), p50s in rows.items():
            print(f"update_target compiled kernels, {name:<16} capture {lag / 1000:>4.0f} ms back: p50 "
                  + ", ".join(f"{v:.1f}" for v in p50s) + " us (3 alternated rounds)")
    finally:
        ekf_kernels.KERNELS = saved


if __name__ == "__main__":
    main()
