"""Fixtures of the ground-station integration tests: a running quad-sitl + quad-autopilot
pair on free ports (module-scoped, so the command tests share one start-up), and a runner
for quad-gcs itself as a process."""
from __future__ import annotations

import json
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from .conftest import Proc, console_command, free_udp_ports

__all__ = ["Stack", "start_stack", "gcs", "GcsRun"]


@dataclass
class Stack:
    sitl: Proc
    autopilot: Proc
    vehicle_url: str
    sim_url: str

    def stop(self) -> None:
        self.autopilot.kill()
        self.sitl.kill()

    def logs(self) -> str:
        return (f"----- quad-sitl\n{self.sitl.output()[-3000:]}\n"
                f"----- quad-autopilot\n{self.autopilot.output()[-3000:]}")


def _start(cmd, name, log_dir: Path) -> Proc:
    out_path, err_path = log_dir / f"{name}.stdout", log_dir / f"{name}.stderr"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        popen = subprocess.Popen([str(c) for c in cmd], stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env)
    return Proc(name, cmd, popen, out_path, err_path)


def start_stack(log_dir: Path) -> Stack:
    sim_ap, control, gcs_port = free_udp_ports(3)
    sitl = _start(console_command("quad-sitl", "sitl.app")
                  + ["--autopilot", f"udpin:127.0.0.1:{sim_ap}", "--control", f"udpin:127.0.0.1:{control}"],
                  "quad-sitl", log_dir)
    ap = _start(console_command("quad-autopilot", "autopilot.app")
                + ["--sim", f"udpout:127.0.0.1:{sim_ap}", "--gcs", f"udpin:127.0.0.1:{gcs_port}"],
                "quad-autopilot", log_dir)
    return Stack(sitl, ap, f"udpout:127.0.0.1:{gcs_port}", f"udpout:127.0.0.1:{control}")


def gcs(stack: Stack | None, *args, timeout: float = 60.0, json_out: bool = True, urls=None):
    """Run ``quad-gcs`` as a process; returns (exit code, parsed JSON or stdout, stderr)."""
    cmd = [*console_command("quad-gcs", "groundstation.cli")]
    if stack is not None:
        cmd += ["--vehicle-url", stack.vehicle_url, "--sim-url", stack.sim_url]
    if urls:
        cmd += urls
    if json_out:
        cmd.append("--json")
    cmd += [str(a) for a in args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    out = proc.stdout
    if json_out:
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        out = json.loads(lines[-1]) if lines else {"raw": proc.stdout}
    return proc.returncode, out, proc.stderr


def wait_prearm(stack: Stack, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    last = {}
    while time.monotonic() < deadline:
        code, last, _ = gcs(stack, "status")
        if code == 0 and last.get("prearm_ok"):
            return last
        time.sleep(0.5)
    raise AssertionError(f"pre-arm never passed: {last}\n{stack.logs()}")


class GcsRun:
    """``quad-gcs run`` as a process (for the interrupt test)."""

    def __init__(self, args, log_dir: Path):
        self.out_path = log_dir / "gcs-run.out"
        self._out = open(self.out_path, "wb")
        self.popen = subprocess.Popen([*console_command("quad-gcs", "groundstation.cli"), "run", *map(str, args)],
                                      stdout=self._out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def output(self) -> str:
        return self.out_path.read_text(errors="replace")

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(5)
        self._out.close()


def pid_alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
