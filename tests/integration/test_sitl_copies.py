"""quad-sitl's ground-station copies in lockstep go out from the wait for the echo
(ControlLink.defer_tick, docs/sitl.md "The control link"): a real quad-sitl process, a test
autopilot echoing every sample and a ground station that also asks for parameters. Nothing is
lost or reordered: each system's frames arrive with contiguous sequence numbers, the truth every
20 ms of simulated time, a copy of every LANDING_TARGET, the parameter answers; and the exit
summary shows the copies were sent from the wait."""
from __future__ import annotations

import re
import signal

import pytest

from tests.integration.test_sitl_process import CLIMB, Peer, lockstep, start_sitl


@pytest.mark.parametrize("wait", [("--spin-us", "0"), ("--spin-us", "500"), ("--copies-batch", "4"), ("--copies-sync",)],
                         ids=["block", "spin", "batch4", "sync"])
def test_copies_from_the_wait_are_complete_and_in_order(start_process, wait):
    proc, ap_port, ctl_port = start_sitl(start_process, *wait)
    ap, gcs = Peer(ap_port, 1, 1), Peer(ctl_port, 255, 190)
    try:
        gcs.heartbeat(gcs=True)
        assert gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0) is not None
        gcs.inbox.clear()
        ap.heartbeat()
        lockstep(ap, 200, CLIMB, True, gcs)
        # a parameter read between ticks: its answer takes its place in the stream
        gcs.mav.param_request_read_send(200, 1, b"SIM_WIND_N", -1)
        lockstep(ap, 200, CLIMB, True, gcs)
        gcs.settle()
    finally:
        ap.close()
    proc.popen.send_signal(signal.SIGINT)
    assert proc.popen.wait(5.0) == 0
    gcs.settle(quiet=0.1, limit=1.0)
    gcs.close()

    by_system: dict[int, list] = {}
    for m in gcs.inbox:
        by_system.setdefault(m.get_srcSystem(), []).append(m)
    assert set(by_system) == {200, 201}
    for system, msgs in by_system.items():
        gaps = [(a.get_type(), b.get_type()) for a, b in zip(msgs, msgs[1:])
                if (b.get_seq() - a.get_seq()) % 256 != 1]
        assert not gaps, (system, gaps[:5])
    truth = [m.time_boot_ms for m in by_system[200] if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(truth) >= 78 and all(b - a == 20 for a, b in zip(truth, truth[1:]))
    target = [m.time_boot_ms for m in by_system[201] if m.get_type() == "LOCAL_POSITION_NED"]
    assert target == truth
    # every LANDING_TARGET the autopilot got has its copy, CAMERA_IMAGE_CAPTURED for each frame
    to_ap = [m.time_usec for m in ap.inbox if m.get_type() == "LANDING_TARGET"]
    copies = [m.time_usec for m in by_system[200] if m.get_type() == "LANDING_TARGET"]
    assert to_ap and copies == to_ap
    captured = [m for m in by_system[200] if m.get_type() == "CAMERA_IMAGE_CAPTURED"]
    frames = [m.image_index for m in captured]
    assert frames == list(range(len(frames))) and len(frames) >= 40
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_WIND_N" for m in by_system[200])
    assert any(m.get_type() == "STATUSTEXT" and "stopping" in m.text for m in by_system[200])
    # every tick with copies (truth or a frame; the camera's latency is 0 here: a frame goes at its
    # capture tick) was deferred and sent once: from the wait, or later when the echo came first
    # (how many of each depends on the scheduler: a peer woken on this CPU can answer first)
    summary = re.search(r"ground-station copies: (\d+) ticks sent from the wait for the echo, (\d+) later",
                        proc.output())
    if "--copies-sync" in wait:          # each tick's copies at once: none deferred
        assert summary is None, proc.output()[-2000:]
        return
    assert summary, proc.output()[-2000:]
    in_wait, late = int(summary[1]), int(summary[2])
    assert in_wait + late == len(set(truth) | {m.time_boot_ms for m in captured})
