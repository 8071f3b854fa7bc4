"""quad-camera, the camera node, on frames the SITL recorded with ``--save-frames``.

A real flight (quad-sitl + quad-autopilot, take-off, hold, a short TRACK behind a moving
target, so the frames include tilted views) records ``frame_*.png`` and ``frames.csv``; the
SITL's copies of the LANDING_TARGET it sent for each frame come over the simulation-control
link.  quad-camera then reads the folder, and a lossless (FFV1) video made from it, and must
find the same features: the same frames detected, the same features as the SITL's frames.csv,
and the same LANDING_TARGET fields as the SITL sent for those frames.
"""
from __future__ import annotations

import csv
import math
import subprocess
import time

import cv2
import pytest

from autopilot.control import quat_from_euler
from autopilot.vision import CameraIntrinsics, extract_target, landing_target_fields
from autopilot.vision.camera_node import CameraNode, Frame
from autopilot.vision.pinhole import down_in_body
from mavio.link import mavlink, open_link
from tests.integration.conftest import autopilot_command, console_command, free_udp_ports, sitl_command, wait_for_peer
from sitl.camera import CameraRenderer
from sitl.world import load_world
from tests.integration.flight_helpers import AP, HOLD, SIM, TRACK, Station, circle_through_origin, upload_target_path

pytestmark = pytest.mark.integration

CAMERA = console_command("quad-camera", "autopilot.vision.camera_node")
FIELDS = ("angle_x", "angle_y", "distance", "size_x", "size_y", "x", "y", "z")
FEATURE_COLUMNS = ("index", "time_s", "detected", "u_px", "v_px", "length_px", "heading_rad", "bbox_w_px",
                   "bbox_h_px", "area_px")


def _wait(stations, predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in stations:
            s.pump(0.005)
        if predicate():
            return
    raise AssertionError(f"timed out after {timeout} s waiting for {what}; "
                         f"{[t for _, _, t in stations[0].texts[-6:]]}")


def _record(start_process, tmp_path):
    """Fly and record; returns (frames dir, {time_usec: LANDING_TARGET copy from the SITL})."""
    frames = tmp_path / "frames"
    sim_port, ctl_port, gcs_port = free_udp_ports(3)
    sitl = start_process(sitl_command(sim_port, ctl_port, "--save-frames", str(frames)), name="quad-sitl")
    start_process(autopilot_command(sim_port, gcs_port), name="quad-autopilot")
    gcs = Station(f"udpout:127.0.0.1:{gcs_port}")
    sim = Station(f"udpout:127.0.0.1:{ctl_port}")
    both = (gcs, sim)
    try:
        def prearm():
            st = gcs.msg(AP, "SYS_STATUS")
            return st is not None and st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        _wait(both, prearm, 30.0, "pre-arm")
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)[0] == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))[0] == mavlink.MAV_RESULT_ACCEPTED
        _wait(both, lambda: (gcs.msg(AP, "HEARTBEAT") or 0) and gcs.msg(AP, "HEARTBEAT").custom_mode == HOLD,
              30.0, "HOLD")
        upload_target_path(sim, circle_through_origin(0.6), 0.6, drain=(gcs,))
        assert gcs.command(mavlink.MAV_CMD_DO_FOLLOW, 201.0, timeout=5.0)[0] == mavlink.MAV_RESULT_ACCEPTED
        _wait(both, lambda: gcs.msg(AP, "HEARTBEAT").custom_mode == TRACK, 10.0, "TRACK")
        t_end = sim.msg(SIM, "LOCAL_POSITION_NED").time_boot_ms + 1500
        _wait(both, lambda: sim.msg(SIM, "LOCAL_POSITION_NED").time_boot_ms >= t_end, 30.0, "1.5 s of TRACK")
        assert sitl.terminate_and_wait(5.0) == 0      # frames.csv closed
        sim.pump(0.2)
    finally:
        gcs.close()
        sim.close()
    copies = {m.time_usec: m for m in sim.messages("LANDING_TARGET", SIM)}
    return frames, copies


def _run_camera(args, port_timeout=60.0):
    """quad-camera ARGS --out to a listener here; returns its LANDING_TARGETs {time_usec: msg}."""
    port = free_udp_ports(1)[0]
    rx = open_link(f"udpin:127.0.0.1:{port}", system=255, component=190)
    got = {}
    try:
        proc = subprocess.Popen([str(c) for c in CAMERA + args + ["--out", f"udpout:127.0.0.1:{port}", "--speed", "0"]],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + port_timeout
            while time.monotonic() < deadline:
                for m in rx.recv(0.02):
                    if m.get_type() == "LANDING_TARGET":
                        assert m.get_srcSystem() == 1 and m.get_srcComponent() == 100   # the vehicle's camera
                        got[m.time_usec] = m
                if proc.poll() is not None:
                    for m in rx.recv(0.2):
                        if m.get_type() == "LANDING_TARGET":
                            got[m.time_usec] = m
                    break
            out = proc.stdout.read().decode(errors="replace")
            assert proc.wait(5.0) == 0, out
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5.0)
    finally:
        rx.close()
    return got, out


def _features(path):
    with open(path, newline="") as f:
        return [tuple(row[c] for c in FEATURE_COLUMNS) for row in csv.DictReader(f)]


def _assert_same_landing_targets(ours: dict, sitl: dict, detected: int):
    # UDP to our pymavlink client may lose a copy or two; the node's own must all be there
    assert len(ours) == detected
    common = set(ours) & set(sitl)
    assert len(common) >= 0.9 * detected and set(sitl) <= set(ours)
    for t in common:
        a, b = ours[t], sitl[t]
        for name in FIELDS:
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-6, abs=1e-7), (t, name)
        assert list(a.q) == pytest.approx(list(b.q), abs=1e-6)
        assert (a.frame, a.type, a.position_valid) == (b.frame, b.type, b.position_valid)


def test_quad_camera_finds_the_sitl_features_in_its_frames_and_in_a_video(start_process, tmp_path):
    frames, sitl_copies = _record(start_process, tmp_path)
    recorded = _features(frames / "frames.csv")
    detected = sum(r[2] == "1" for r in recorded)
    assert len(recorded) >= 60 and detected >= 30, (len(recorded), detected)
    with open(frames / "frames.csv", newline="") as f:
        tilts = [math.degrees(2 * math.asin(min(1.0, math.hypot(float(r["qx"]), float(r["qy"])))))
                 for r in csv.DictReader(f)]
    assert max(tilts) > 2.0, "TRACK should tilt some views (the floor-plane moments matter then)"

    # the frames folder: every frame at its recorded time and attitude
    got, out = _run_camera(["--source", str(frames), "--csv", str(tmp_path / "dir.csv")])
    assert _features(tmp_path / "dir.csv") == recorded, out
    _assert_same_landing_targets(got, sitl_copies, detected)

    # a lossless video of the same frames (as ffmpeg -c:v ffv1 would make), with frames.csv for times
    video = tmp_path / "flight.avi"
    first = cv2.imread(str(frames / "frame_000000.png"))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (first.shape[1], first.shape[0]))
    assert writer.isOpened()
    for i in range(len(recorded)):
        writer.write(cv2.imread(str(frames / f"frame_{i:06d}.png")))
    writer.release()
    got, out = _run_camera(["--source", str(video), "--frames-csv", str(frames / "frames.csv"),
                            "--csv", str(tmp_path / "video.csv")])
    assert _features(tmp_path / "video.csv") == recorded, out
    _assert_same_landing_targets(got, sitl_copies, detected)


def test_camera_node_takes_the_floor_normal_from_the_autopilots_attitude(tmp_path):
    """Live frames carry no attitude: the ATTITUDE that the autopilot streams back on the link
    is used (a frame with a recorded attitude keeps its own)."""
    port = free_udp_ports(1)[0]
    autopilot = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
    node_link = open_link(f"udpout:127.0.0.1:{port}", system=1, component=100)
    node = CameraNode(node_link, hfov=math.radians(90.0), target_length=0.2)
    try:
        node.service()                                   # its HEARTBEAT makes it a client
        wait_for_peer(autopilot, 2.0, poll=0.05)
        assert [m.get_type() for m in autopilot.recv(0.2)] in ([], ["HEARTBEAT"])
        autopilot.mav.attitude_send(1000, 0.2, -0.1, 1.0, 0.0, 0.0, 0.0)
        deadline = time.monotonic() + 2.0
        while node.attitude is None and time.monotonic() < deadline:
            node_link.wait(0.05)
            node.service()
        assert node.attitude == pytest.approx((0.2, -0.1), abs=1e-6)
        # a tilted view rendered by the SITL's camera: the node's features are the onboard
        # extractor's with that attitude's floor normal, not the level-camera ones
        q = quat_from_euler(0.2, -0.1, 0.0)
        intr = CameraIntrinsics(320, 240, math.radians(90.0))
        image = CameraRenderer(intr, load_world()).render((0.0, 0.0, -1.0), q, (0.15, 0.25, 0.0), 0.4)
        fields = node.process(Frame(0, 1234, image))
        q32 = quat_from_euler(node.attitude[0], node.attitude[1], 0.0)   # ATTITUDE carries float32
        expected = landing_target_fields(extract_target(image, intr=intr, down_body=down_in_body(q32)), intr, 0.2)
        level = landing_target_fields(extract_target(image, intr=intr), intr, 0.2)
        assert fields == expected
        assert abs(level["angle_x"] - expected["angle_x"]) + abs(level["angle_y"] - expected["angle_y"]) > 1e-4
        got = [m for m in autopilot.recv(0.5) if m.get_type() == "LANDING_TARGET"]
        assert len(got) == 1 and got[0].time_usec == 1234 and got[0].angle_x == pytest.approx(expected["angle_x"])
    finally:
        node.close()
        node_link.close()
        autopilot.close()
