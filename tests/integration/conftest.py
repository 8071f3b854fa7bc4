"""Shared fixtures for integration tests that start real processes talking MAVLink on 127.0.0.1.

* ``free_udp_port()`` / ``free_udp_ports(n)``: loopback UDP ports nobody holds right now.
* ``start_process`` (fixture): a factory ``start_process(cmd, name=..., env=..., cwd=...)``
  that starts a process with its stdout and stderr captured to files under the test's
  ``tmp_path``, records it, and in teardown always ends it (SIGTERM, then SIGKILL after
  3 s). The returned :class:`Proc` has ``.output()`` (stdout + stderr so far),
  ``.wait_for_output(text, timeout)``, ``.terminate_and_wait(timeout)`` and ``.popen``.
* ``console_command(script, module)``: the installed console script (``.venv/bin/quad-sitl``)
  or, when it is missing, ``python -m module``.
* ``autopilot_command(sim_port, gcs_port, *extra)``: quad-autopilot's command line on two
  loopback ports (it sends to a simulator's udpin ``sim_port``, listens on ``gcs_port``);
  ``sitl_command(ap_port, ctl_port, *extra)``: quad-sitl's, listening on both.
* ``wait_for_peer(link, timeout)``: read a udpin link until its peer has spoken (asserted).
* ``cpu_used(pid, seconds)``: the CPU time a process spends over ``seconds`` of wall time (a
  process that should block, not spin).

Logs of every process a failed test started are printed in the test report.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from mavio.ports import free_udp_port, free_udp_ports   # re-exported: the tests and bench/ take them from here

__all__ = ["free_udp_port", "free_udp_ports", "console_command", "autopilot_command", "sitl_command", "wait_for_peer", "cpu_seconds", "cpu_used", "Proc"]


def console_command(script: str, module: str) -> list[str]:
    """The console script next to this interpreter, else ``python -m module``."""
    exe = Path(sys.executable).parent / script
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", module]


def autopilot_command(sim_port: int, gcs_port: int, *extra) -> list[str]:
    """quad-autopilot sending to a simulator (or board) at udpin ``sim_port`` and listening for
    ground stations on udpin ``gcs_port``, both on 127.0.0.1; ``extra`` arguments after."""
    return console_command("quad-autopilot", "autopilot.app") + [
        "--sim", f"udpout:127.0.0.1:{sim_port}", "--gcs", f"udpin:127.0.0.1:{gcs_port}", *extra]


def sitl_command(ap_port: int, ctl_port: int, *extra) -> list[str]:
    """quad-sitl listening for its autopilot on udpin ``ap_port`` and for ground stations on udpin
    ``ctl_port``, both on 127.0.0.1; ``extra`` arguments after."""
    return console_command("quad-sitl", "sitl.app") + [
        "--autopilot", f"udpin:127.0.0.1:{ap_port}", "--control", f"udpin:127.0.0.1:{ctl_port}", *extra]


def wait_for_peer(link, timeout: float, poll: float = 0.1) -> None:
    """Read ``link`` (a udpin link, whose peer is whoever speaks first) until it has a peer;
    what arrives meanwhile is dropped. Asserts the peer spoke within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not link.has_peer and time.monotonic() < deadline:
        link.recv(poll)
    assert link.has_peer, f"no peer spoke on the link within {timeout} s"


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def cpu_used(pid: int, seconds: float) -> float:
    """The CPU seconds ``pid`` uses over the next ``seconds`` of wall time."""
    c0 = cpu_seconds(pid)
    time.sleep(seconds)
    return cpu_seconds(pid) - c0


@dataclass
class Proc:
    name: str
    cmd: list[str]
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    started: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        text = ""
        for p in (self.stdout_path, self.stderr_path):
            try:
                text += p.read_text(errors="replace")
            except OSError:
                pass
        return text

    def stderr(self) -> str:
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_output(self, text: str, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.popen.poll() is not None:
                return text in self.output()
            time.sleep(0.02)
        return False

    def terminate_and_wait(self, timeout: float = 3.0) -> int | None:
        """SIGTERM, wait up to ``timeout`` s; returns the exit code (None if still running)."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> None:
        """SIGTERM, then SIGKILL after 3 s."""
        if self.popen.poll() is not None:
            return
        try:
            self.popen.send_signal(signal.SIGTERM)
            self.popen.wait(3.0)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(3.0)
        except ProcessLookupError:
            pass


@pytest.fixture
def start_process(tmp_path, request):
    procs: list[Proc] = []

    def start(cmd, *, name: str | None = None, env: dict | None = None, cwd=None) -> Proc:
        cmd = [str(c) for c in cmd]
        label = name or Path(cmd[0]).name
        idx = len(procs)
        out_path = tmp_path / f"{label}.{idx}.stdout"
        err_path = tmp_path / f"{label}.{idx}.stderr"
        full_env = dict(os.environ)
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        if env:
            full_env.update(env)
        with open(out_path, "wb") as out, open(err_path, "wb") as err:
            popen = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=full_env,
                                     cwd=cwd)
        proc = Proc(label, cmd, popen, out_path, err_path)
        procs.append(proc)
        return proc

    yield start

    for proc in procs:
        proc.kill()
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        for proc in procs:
            sys.stderr.write(f"\n----- {proc.name} (pid {proc.pid}, exit {proc.popen.returncode}): "
                             f"{' '.join(proc.cmd)}\n{proc.output()[-4000:]}\n")


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
