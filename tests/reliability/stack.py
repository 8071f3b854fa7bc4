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
from tests.integration.flight_helpers import AP, SIM, TARGET, TRACK, FlyingStack, Station

__all__ = ["ProxyProcess", "Stack", "faults_arg", "loss_between"]


def faults_arg(f: Faults) -> str:
    return ",".join(f"{k}={getattr(f, k)}" for k in Faults.__slots__)


def loss_between(before: dict, after: dict) -> dict[str, float]:
    """The fraction of datagrams a proxy dropped in each direction between two of its stats()."""
    return {d: (after[d]["dropped"] - before[d]["dropped"]) / max(1, after[d]["received"] - before[d]["received"])
            for d in ("up", "down")}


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


class Stack(FlyingStack):
    """quad-sitl + quad-autopilot (+ proxies), a ground station on each link; waiting, modes and
    commands are the integration rig's (:class:`FlyingStack`)."""
    # a lossy link may drop the command and its ACK many times: resent every 0.5 s for 8 s,
    # and the ACK's delay is no verdict here
    command_timeout = 8.0
    take_off_ack_within = None
    take_off_timeout = 40.0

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

    def horizontal_errors(self, since: float) -> list[float]:
        """Vehicle - target horizontal distance of every 50 Hz truth sample since ``since`` (wall)."""
        errors, target = [], None
        for m in self.sim.messages("LOCAL_POSITION_NED", None, since):
            if m.get_srcSystem() == TARGET:
                target = m
            elif m.get_srcSystem() == SIM and target is not None:
                errors.append(math.hypot(m.x - target.x, m.y - target.y))
        return errors

    def follow_target(self, waypoints_ne: list[tuple[float, float]], speed: float) -> None:
        """The target on ``waypoints_ne`` at ``speed``; once its estimate is in, DO_FOLLOW
        (accepted), TRACK, and 1 s of simulated time to settle in."""
        self.upload_target_path(waypoints_ne, speed)
        self.wait(lambda: self.gcs.msg(AP, "LANDING_TARGET") is not None, 5.0, "the target estimate")
        assert self.command(mavlink.MAV_CMD_DO_FOLLOW, float(TARGET)) == mavlink.MAV_RESULT_ACCEPTED
        self.wait(lambda: self.mode() == TRACK, 3.0, "TRACK")
        self.wait_sim(1.0, 10.0)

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
