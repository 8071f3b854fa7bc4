"""quad-autopilot --spin-us (mavio.spin after each command) as a real process with a pymavlink
peer in the simulator's place: the lockstep contract holds with and without the spin, an idle
or abandoned autopilot blocks instead of spinning, and SIGTERM still ends it at once."""
import os
import time

import pytest

from mavio.link import open_link

from .conftest import autopilot_command, cpu_used, free_udp_ports, wait_for_peer

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs Linux /proc for CPU times")
@pytest.mark.parametrize("spin_us", ["0", "500"], ids=["block", "spin"])
def test_lockstep_with_and_without_the_spin_and_no_busy_idle(start_process, spin_us):
    sim_port, gcs_port = free_udp_ports(2)
    proc = start_process(autopilot_command(sim_port, gcs_port, "--spin-us", spin_us), name="quad-autopilot")
    sim = open_link(f"udpin:127.0.0.1:{sim_port}", system=200, component=1, max_clients=1)
    try:
        wait_for_peer(sim, 15.0)      # the autopilot speaks first
        # waiting for a simulator: blocked in select (the spin follows a command only)
        time.sleep(0.2)
        assert cpu_used(proc.pid, 0.6) < 0.12

        # 300 lockstep samples (1.2 s simulated), each answered once with its own time_usec
        t = 4000
        answered = []
        for k in range(300):
            bits = 0x1FF | ((1 << 31) if k < 25 else 0)
            sim.mav.hil_sensor_send(t, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, bits)
            end = time.monotonic() + 2.0
            echo = None
            while echo is None and time.monotonic() < end:
                for m in sim.recv(0.05):
                    if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                        assert m.time_usec == t and m.flags & 1
                        echo = m
            assert echo is not None, f"sample {t} not answered"
            answered.append(echo.time_usec)
            t += 4000
        assert answered == list(range(4000, t, 4000))

        # the simulator stops: after its last bounded spin the autopilot blocks again
        time.sleep(0.2)
        assert cpu_used(proc.pid, 0.6) < 0.12
    finally:
        sim.close()
    t0 = time.monotonic()
    assert proc.terminate_and_wait(2.0) == 0 and time.monotonic() - t0 < 2.0
    err = proc.stderr()
    if spin_us == "0":
        assert "lockstep spin:" not in err
    else:
        line = next(ln for ln in err.splitlines() if "lockstep spin:" in ln)
        stats = dict(part.strip().rsplit(" ", 1) for part in line.split(":", 2)[2].split(";")[0].split(","))
        # every wait after a command was counted once: spun and hit / missed, backed off, timed out,
        # or found the sample between two steps of its work (the telemetry sent in the wait)
        assert sum(int(stats[k]) for k in ("hit", "miss", "block", "timeout", "work")) >= 299


def test_spin_option_is_validated(capsys, monkeypatch):
    from autopilot.app import SPIN_ENV, build_parser

    for bad in ("-1", "20000", "nan", "fast"):
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args(["--spin-us", bad])
        assert exc.value.code == 2 and "--spin-us" in capsys.readouterr().err
    monkeypatch.setenv(SPIN_ENV, "250")
    assert build_parser().parse_args([]).spin_us == 250.0          # the environment's default
    assert build_parser().parse_args(["--spin-us", "0"]).spin_us == 0.0
