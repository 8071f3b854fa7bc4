"""quad-sitl + quad-autopilot as processes over UDP, a pymavlink client as the ground station.

The hold accuracy and the in-view figures are measured from the SITL's truth stream and its
copies of LANDING_TARGET on the simulation-control link, never from the autopilot's own
estimate.
"""
import math
import time

import pytest

from mavio.link import mavlink

from .flight_helpers import AP, HOLD, LAND, SIM, STANDBY, TARGET, TRACK, Rig, circle_through_origin

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

M = mavlink


@pytest.fixture
def rig_factory(start_process, tmp_path):
    rigs = []

    def make(**params):
        gcs_udpout = params.pop("gcs_udpout", False)
        rig = Rig(start_process, tmp_path, ap_params=params, gcs_udpout=gcs_udpout)
        rigs.append(rig)
        return rig

    yield make
    for r in rigs:
        r.close()


def test_prearm_arm_takeoff_hold_track_land(rig_factory):
    # convergence takes 6 s of simulated time more than usual: pre-arm must refuse meanwhile
    rig = rig_factory(EKF_C_MIN_T=6.0)
    g = rig.gcs
    rig.wait(lambda: g.msg(AP, "HEARTBEAT") is not None and g.msg(AP, "ATTITUDE") is not None, 20.0,
             "autopilot telemetry with the simulator")
    hb = g.msg(AP, "HEARTBEAT")
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == STANDBY
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    # 1. pre-arm refuses while the estimator has not converged, then allows arming; the
    # reason is said unasked first (ArduPilot's "PreArm:"), once it has held for 2 s
    assert not rig.prearm_ok()
    rig.wait(lambda: any(t.startswith("pre-arm: ") and "estimator not converged" in t
                         for _, s, t in g.texts if s == AP), 10.0, "the unasked pre-arm STATUSTEXT")
    result, dt = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert result == M.MAV_RESULT_DENIED and dt < 0.5
    rig.wait(lambda: g.text_seen("arming refused: pre-arm: estimator not converged", AP), 2.0,
             "the refusal's STATUSTEXT")
    assert not rig.armed()
    # take-off while disarmed is refused too
    result, dt = g.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    assert result == M.MAV_RESULT_DENIED and dt < 0.5

    # 2. arm, take off to 1 m (NaN altitude = MIS_TAKEOFF_ALT = 1 m)
    assert g.param_get("MIS_TAKEOFF_ALT").param_value == pytest.approx(1.0)
    rig.arm_and_take_off(timeout=40.0)
    assert rig.armed()
    # the unchanged failure was said once in the 4 s before convergence, not at every health update
    assert len([t for _, s, t in g.texts if s == AP and t.startswith("pre-arm: ")]) == 1
    rig.wait(lambda: g.msg(AP, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR, 3.0, "in air")

    # 3. hold 10 s within 5 cm over the static target, from the SITL truth
    rig.wait_sim(2.0, 20.0)                     # settle after the switch to HOLD
    since = time.monotonic()
    rig.wait_sim(10.0, 30.0)
    errors, heights = [], []
    target = rig.target_truth()
    for m in rig.sim.messages("LOCAL_POSITION_NED", None, since):
        if m.get_srcSystem() == TARGET:
            target = m
        elif m.get_srcSystem() == SIM and target is not None:
            errors.append(math.hypot(m.x - target.x, m.y - target.y))
            heights.append(-m.z)
    assert len(errors) > 400          # 50 Hz truth over 10 s
    print(f"hold: {len(errors)} truth samples, max {max(errors) * 100:.1f} cm, "
          f"rms {math.sqrt(sum(e * e for e in errors) / len(errors)) * 100:.1f} cm, mean height {sum(heights) / len(heights):.3f} m")
    assert max(errors) <= 0.05, f"hold error max {max(errors):.3f} m"
    assert abs(sum(heights) / len(heights) - 1.0) < 0.1

    # 4. track a target moving at 1 m/s on a circle, keeping it in view
    rig.upload_target_path(circle_through_origin(1.0), 1.0)
    rig.wait(lambda: g.msg(AP, "LANDING_TARGET") is not None, 5.0, "the autopilot's target estimate")
    result, dt = g.command(M.MAV_CMD_DO_FOLLOW, float(TARGET))
    assert result == M.MAV_RESULT_ACCEPTED and dt < 0.5
    rig.wait(lambda: rig.mode() == TRACK, 2.0, "TRACK")
    rig.wait_sim(3.0, 30.0)                     # the target accelerates; let the tracker settle
    since = time.monotonic()
    rig.wait_sim(15.0, 60.0)
    frames = rig.sim.messages("CAMERA_IMAGE_CAPTURED", SIM, since)
    detections = rig.sim.messages("LANDING_TARGET", SIM, since)
    assert len(frames) > 100
    in_view = len(detections) / len(frames)
    rel = [math.hypot(m.x, m.y) for m in detections if m.frame == M.MAV_FRAME_BODY_FRD]
    print(f"track: {len(frames)} frames, target in view {100 * in_view:.1f}%, "
          f"horizontal offset in the camera rms {math.sqrt(sum(r * r for r in rel) / max(1, len(rel))) * 100:.1f} cm")
    assert in_view >= 0.95, f"target in view in {100 * in_view:.1f}% of the frames"
    assert rig.mode() == TRACK
    est = g.messages("LANDING_TARGET", AP, since)
    assert est and all(m.frame == M.MAV_FRAME_LOCAL_OFFSET_NED and m.position_valid == 1 for m in est)

    # 5. land and disarm
    result, dt = g.command(M.MAV_CMD_NAV_LAND)
    assert result == M.MAV_RESULT_ACCEPTED and dt < 0.5
    rig.wait(lambda: rig.mode() == LAND, 2.0, "LAND")
    rig.wait(lambda: not rig.armed() and rig.mode() == STANDBY, 60.0, "touchdown and disarm")
    assert g.text_seen("touchdown", AP)
    v = rig.vehicle_truth()
    assert -v.z < 0.1


def test_target_lost_failsafe_holds_then_lands(rig_factory):
    rig = rig_factory(FS_TGT_TMO=1.0, FS_TGT_LAND_T=3.0)
    g = rig.gcs
    rig.arm_and_take_off(timeout=40.0)
    rig.wait(lambda: g.msg(AP, "LANDING_TARGET") is not None, 5.0, "the target estimate")
    result, _ = g.command(M.MAV_CMD_DO_FOLLOW, float(TARGET))
    assert result == M.MAV_RESULT_ACCEPTED
    rig.wait(lambda: rig.mode() == TRACK, 2.0, "TRACK")
    reply = rig.sim.param_set("SIM_CAM_FAIL", 1.0, target=SIM)
    assert reply.param_value == 1.0
    rig.wait(lambda: rig.mode() == HOLD, 20.0, "HOLD after the target was lost")
    assert g.text_seen("target lost", AP)
    rig.wait(lambda: rig.mode() == LAND, 30.0, "LAND after T2")
    assert g.text_seen("still lost", AP)
    rig.wait(lambda: not rig.armed(), 60.0, "touchdown")


def test_gcs_link_lost_failsafe(rig_factory):
    rig = rig_factory(FS_GCS_ENABLE=1, FS_GCS_TMO=1.0, FS_GCS_LAND_T=2.0, gcs_udpout=True)
    g = rig.gcs
    rig.arm_and_take_off(timeout=40.0)
    g.send_heartbeats(False)
    silent_since = g.last_heartbeat_sent
    rig.wait(lambda: g.text_seen("ground-station link lost", AP), 10.0, "link-lost STATUSTEXT")
    assert time.monotonic() - silent_since >= 0.95      # FS_GCS_TMO = 1 s, judged on the wall clock
    assert rig.mode() == HOLD
    rig.wait(lambda: rig.mode() == LAND, 30.0, "LAND after FS_GCS_LAND_T")
    rig.wait(lambda: not rig.armed(), 60.0, "touchdown")


def test_sitl_restart_mid_flight_is_detected_and_handled(rig_factory):
    rig = rig_factory()
    g = rig.gcs
    rig.arm_and_take_off(timeout=40.0)
    assert rig.sitl.terminate_and_wait(5.0) is not None
    rig.wait(lambda: g.text_seen("flight termination", AP), 5.0, "IMU-lost flight termination")
    rig.wait(lambda: not rig.armed() and rig.mode() == STANDBY, 3.0, "disarmed after termination")
    assert g.msg(AP, "HEARTBEAT") is not None
    # the ground station keeps its heartbeat while no simulator runs (wall-clock fallback)
    hb_count = len(g.messages("HEARTBEAT", AP))
    rig.pump(2.2)
    assert len(g.messages("HEARTBEAT", AP)) >= hb_count + 2
    # a new SITL on the same port: the autopilot re-initialises and can fly again
    mark = time.monotonic()
    rig.sim.close()
    rig.start_sitl()
    from .flight_helpers import Station
    rig.sim = Station(f"udpout:127.0.0.1:{rig.ctl_port}")
    rig.wait(lambda: g.text_seen("simulator restarted", AP, since=mark), 20.0, "estimator re-initialisation")
    assert g.text_seen("samples resumed", AP, since=mark)
    rig.arm_and_take_off(timeout=40.0)
    rig.wait_sim(2.0, 20.0)
    v = rig.vehicle_truth()
    assert abs(-v.z - 1.0) < 0.15
