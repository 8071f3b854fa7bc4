"""A flying stack for the reliability tests: quad-sitl and quad-autopilot as processes on free
loopback ports, optionally with a ``quad-proxy`` process on the simulator link and on the
ground-station link, optionally signed, and a pymavlink ground station on each link
(``tests.integration.flight_helpers.Station``).

Every process is started through the ``start_process`` fixture or, for the proxies (which
need a stdin for live fault changes), by :class:`ProxyProcess`, and ended by PID.
"""
from __future__ import annotations

import json
import math
import select
import signal
import subprocess
import time
from pathlib import Path

from mavio.link import mavlink
from mavio.proxy import Faults
from mavio.signing import enable_signing, load_key

from tests.integration.conftest import console_command, free_udp_ports
from tests.integration.flight_helpers import AP, HOLD, SIM, TARGET, Station

__all__ = ["ProxyProcess", "Stack", "faults_arg"]

M = mavlink


def faults_arg(f: Faults) -> str:
    return ",".join(f"{k}={getattr(f, k)}" for k in Faults.__slots__)


class ProxyProcess:
    """``quad-proxy`` with a pipe on its stdin (``set``) and stdout (``stats``)."""

    def __init__(self, listen_port: int, upstream_port: int, faults, *, seed: int = 0, log_dir: Path):
        """``faults``: one Faults for both directions, or (up, down)."""
        up, down = faults if isinstance(faults, tuple) else (faults, faults)
        self.listen_port = listen_port
        self.stderr_path = log_dir / f"quad-proxy-{listen_port}.stderr"
        self._err = open(self.stderr_path, "wb")
        self.popen = subprocess.Popen(console_command("quad-proxy", "mavio.proxy")
                                      + ["--listen", f"127.0.0.1:{listen_port}", "--upstream",
                                         f"127.0.0.1:{upstream_port}", "--up", faults_arg(up),
                                         "--down", faults_arg(down),
                                         "--seed", str(seed), "--mavlink"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err, text=True)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and self.popen.poll() is None:
            if b"quad-proxy:" in self.stderr_path.read_bytes():
                return
            time.sleep(0.02)
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(3)
        raise AssertionError(f"quad-proxy did not start: {self.stderr_path.read_text(errors='replace')}")

    @property
    def pid(self) -> int:
        return self.popen.pid

    def _ask(self, line: str, timeout: float = 5.0) -> dict:
        self.popen.stdin.write(line + "\n")
        self.popen.stdin.flush()
        r, _, _ = select.select([self.popen.stdout], [], [], timeout)
        if not r:
            raise AssertionError(f"quad-proxy did not answer {line!r}")
        return json.loads(self.popen.stdout.readline())

    def set(self, direction: str, faults: Faults) -> None:
        answer = self._ask(f"set {direction} {faults_arg(faults)}")
        assert answer.get("ok"), answer

    def stats(self) -> dict:
        return self._ask("stats")

    def stop(self) -> dict | None:
        """SIGTERM; the final stats (None if it had to be killed)."""
        if self.popen.poll() is not None:
            self._err.close()
            return None
        self.popen.send_signal(signal.SIGTERM)
        try:
            out, _ = self.popen.communicate(timeout=3)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(3)
            return None
        finally:
            self._err.close()
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else None


class Stack:
    """quad-sitl + quad-autopilot (+ proxies), a ground station on each link."""

    def __init__(self, start_process, tmp_path: Path, *, speed: float | None = None, sim_faults: Faults | None = None,
                 gcs_faults: Faults | None = None, key_path: Path | None = None, ap_params: dict | None = None,
                 gcs_key_path: Path | None = None, proxy_seed: int = 1):
        self.start_process = start_process
        self.tmp_path = tmp_path
        self.speed = speed
        self.key_path = key_path
        self.proxies: list[ProxyProcess] = []
        (self.sim_port, self.ctl_port, self.gcs_port, self.sim_proxy_port,
         self.gcs_proxy_port) = free_udp_ports(5)
        self.params_file = tmp_path / "ap.parm"
        self.params_file.write_text("".join(f"{k} {v}\n" for k, v in (ap_params or {}).items()))
        self.sim_proxy = None
        self.gcs_proxy = None
        self.sitl = None
        self.ap = None
        self.gcs = self.sim = None
        try:
            if sim_faults is not None:
                self.sim_proxy = self._proxy(self.sim_proxy_port, self.sim_port, sim_faults, proxy_seed)
            if gcs_faults is not None:
                self.gcs_proxy = self._proxy(self.gcs_proxy_port, self.gcs_port, gcs_faults, proxy_seed + 1)
            self.start_sitl()
            self.start_autopilot()
            gcs_target = self.gcs_proxy_port if self.gcs_proxy is not None else self.gcs_port
            self.gcs = Station(f"udpout:127.0.0.1:{gcs_target}")
            self.sim = Station(f"udpout:127.0.0.1:{self.ctl_port}")
            key = gcs_key_path or key_path
            if key is not None:
                k = load_key(str(key))
                enable_signing(self.gcs.link, k, 7)
                enable_signing(self.sim.link, k, 8)
        except BaseException:
            self.close()       # the proxies are ours to end (the programs: start_process's)
            raise

    def _proxy(self, listen, upstream, faults, seed) -> ProxyProcess:
        p = ProxyProcess(listen, upstream, faults, seed=seed, log_dir=self.tmp_path)
        self.proxies.append(p)
        return p

    def _signing_args(self) -> list[str]:
        return ["--signing-key", str(self.key_path)] if self.key_path is not None else []

    def start_sitl(self):
        args = ["--autopilot", f"udpin:127.0.0.1:{self.sim_port}", "--control", f"udpin:127.0.0.1:{self.ctl_port}"]
        if self.speed is not None:
            args += ["--speed", str(self.speed)]
        self.sitl = self.start_process(console_command("quad-sitl", "sitl.app") + args + self._signing_args(),
                                       name="quad-sitl")
        return self.sitl

    def start_autopilot(self):
        sim_target = self.sim_proxy_port if self.sim_proxy is not None else self.sim_port
        self.ap = self.start_process(console_command("quad-autopilot", "autopilot.app")
                                     + ["--sim", f"udpout:127.0.0.1:{sim_target}", "--gcs",
                                        f"udpin:127.0.0.1:{self.gcs_port}", "--params", str(self.params_file)]
                                     + self._signing_args(), name="quad-autopilot")
        return self.ap

    # --- waiting ---------------------------------------------------------------------------------
    def pump(self, duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.gcs.pump(0.01)
            self.sim.pump(0.0)

    def wait(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.gcs.pump(0.01)
            self.sim.pump(0.0)
            value = predicate()
            if value:
                return value
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; autopilot said: "
                             f"{[t for _, _, t in self.gcs.texts[-10:]]}; simulator said: "
                             f"{[t for _, _, t in self.sim.texts[-5:]]}")

    def mode(self):
        hb = self.gcs.msg(AP, "HEARTBEAT")
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        hb = self.gcs.msg(AP, "HEARTBEAT")
        return bool(hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def prearm_ok(self) -> bool:
        st = self.gcs.msg(AP, "SYS_STATUS")
        return bool(st is not None and st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)

    def sim_time(self) -> float:
        m = self.sim.msg(SIM, "LOCAL_POSITION_NED")
        return -1.0 if m is None else m.time_boot_ms * 1e-3

    def wait_sim(self, seconds: float, timeout: float) -> None:
        self.wait(lambda: self.sim_time() >= 0, timeout, "SITL truth stream")
        t_end = self.sim_time() + seconds
        self.wait(lambda: self.sim_time() >= t_end, timeout, f"{seconds} s of simulated time")

    def command(self, command: int, *params: float, timeout: float = 2.0, retries: int = 3) -> int:
        """COMMAND_LONG, retried on a lost ACK (lossy links); returns the result."""
        for _ in range(retries + 1):
            try:
                result, _ = self.gcs.command(command, *params, timeout=timeout)
                return result
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK for {command} after {retries + 1} tries")

    def arm_and_take_off(self, timeout: float = 40.0) -> None:
        self.wait(self.prearm_ok, timeout, "pre-arm checks to pass")
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_ACCEPTED
        self.wait(lambda: self.mode() == HOLD, timeout, "take-off complete (HOLD)")

    def truth(self):
        return self.sim.msg(SIM, "LOCAL_POSITION_NED")

    def target_truth(self):
        return self.sim.msg(TARGET, "LOCAL_POSITION_NED")

    def horizontal_errors(self, since: float) -> list[float]:
        """Vehicle - target horizontal distance of every 50 Hz truth sample since ``since`` (wall)."""
        errors, target = [], None
        for m in self.sim.messages("LOCAL_POSITION_NED", None, since):
            if m.get_srcSystem() == TARGET:
                target = m
            elif m.get_srcSystem() == SIM and target is not None:
                errors.append(math.hypot(m.x - target.x, m.y - target.y))
        return errors

    def in_view(self, since: float) -> tuple[int, int]:
        frames = self.sim.messages("CAMERA_IMAGE_CAPTURED", SIM, since)
        seen = self.sim.messages("LANDING_TARGET", SIM, since)
        return len(seen), len(frames)

    def close(self) -> None:
        for p in self.proxies:
            p.stop()
        for st in (self.gcs, self.sim):
            if st is not None:
                st.close()
