"""The target's mission server, driven as a ground station would (real pymavlink encoders)."""
import pytest

from mavio.link import mavlink
from sitl.mission import MissionPlan, MissionServer

from tests.helpers import Wire, arrived

GCS = (255, 190)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    wire = Wire()
    clock = Clock()
    accepted: list = []
    texts: list = []
    server = MissionServer(mavlink.MAVLink(wire, srcSystem=201, srcComponent=1), accepted.append,
                           lambda sev, text: texts.append(text), clock=clock)
    return server, wire, clock, accepted, texts


_enc = mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])


def _arrive(msg):
    return arrived(msg, _enc)


def _item(seq, command, frame=mavlink.MAV_FRAME_LOCAL_NED, p1=0.0, p2=0.0, x=0, y=0, target=201):
    return _arrive(_enc.mission_item_int_encode(target, 1, seq, frame, command, 0, 1, p1, p2, 0.0, 0.0, x, y, 0.0, 0))


def mission(speed, waypoints, jump=(1.0, -1.0)):
    items = [_item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, 1.0, speed)]
    for i, (n, e) in enumerate(waypoints):
        items.append(_item(i + 1, mavlink.MAV_CMD_NAV_WAYPOINT, x=int(round(n * 1e4)), y=int(round(e * 1e4))))
    items.append(_item(len(items), mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_FRAME_MISSION, *jump))
    return items


def upload(server, wire, items):
    """The client side of an upload: answers each request; returns the final ACK."""
    server.handle(_arrive(_enc.mission_count_encode(201, 1, len(items), 0)))
    for _ in range(len(items) + 1):
        msgs = wire.messages()
        acks = [m for m in msgs if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1]
        (req,) = [m for m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
        assert req.target_system == GCS[0] and req.get_srcSystem() == 201
        server.handle(items[req.seq])
    acks = [m for m in wire.messages() if m.get_type() == "MISSION_ACK"]
    return acks[-1]


SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


def test_valid_upload_is_accepted_and_announced(rig):
    server, wire, _, accepted, texts = rig
    ack = upload(server, wire, mission(0.5, SQUARE))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.target_system == 255
    assert accepted == [MissionPlan(0.5, tuple(SQUARE))]
    assert texts[-1] == "target: 4 waypoints, 4.00 m loop, 0.5 m/s"


def test_download_returns_what_was_accepted(rig):
    server, wire, _, _, _ = rig
    items = mission(1.0, SQUARE)
    upload(server, wire, items)
    server.handle(_arrive(_enc.mission_request_list_encode(201, 1, 0)))
    (count,) = wire.messages()
    assert count.get_type() == "MISSION_COUNT" and count.count == len(items)
    for seq in range(count.count):
        server.handle(_arrive(_enc.mission_request_int_encode(201, 1, seq, 0)))
        (it,) = wire.messages()
        assert (it.seq, it.command, it.x, it.y, it.param1, it.param2) == (
            items[seq].seq, items[seq].command, items[seq].x, items[seq].y, items[seq].param1, items[seq].param2)


@pytest.mark.parametrize("mutate, result, why", [
    (lambda it: it.__setitem__(0, _item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, 0.0, 1.0)),
     mavlink.MAV_MISSION_INVALID_PARAM1, "ground speed"),
    (lambda it: it.__setitem__(0, _item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, 1.0, 50.0)),
     mavlink.MAV_MISSION_INVALID_PARAM2, "speed"),
    (lambda it: it.__setitem__(0, _item(0, mavlink.MAV_CMD_NAV_WAYPOINT)), mavlink.MAV_MISSION_UNSUPPORTED,
     "DO_CHANGE_SPEED"),
    (lambda it: it.__setitem__(2, _item(2, mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT, x=1, y=1)),
     mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "MAV_FRAME_LOCAL_NED"),
    (lambda it: it.__setitem__(2, _item(2, mavlink.MAV_CMD_NAV_LOITER_UNLIM)), mavlink.MAV_MISSION_UNSUPPORTED,
     "NAV_WAYPOINT"),
    (lambda it: it.__setitem__(2, _item(2, mavlink.MAV_CMD_NAV_WAYPOINT, x=2_000_000_000)),
     mavlink.MAV_MISSION_INVALID_PARAM5_X, "x ="),
    (lambda it: it.__setitem__(5, _item(5, mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_FRAME_MISSION, 1.0, 3.0)),
     mavlink.MAV_MISSION_INVALID_PARAM2, "forever"),
    (lambda it: it.__setitem__(5, _item(5, mavlink.MAV_CMD_NAV_WAYPOINT)), mavlink.MAV_MISSION_UNSUPPORTED,
     "DO_JUMP"),
])
def test_malformed_mission_is_refused_and_the_path_stays(rig, mutate, result, why):
    server, wire, _, accepted, texts = rig
    upload(server, wire, mission(0.5, SQUARE))
    accepted.clear()
    items = mission(0.7, [(2.0, 2.0), (3.0, 2.0), (3.0, 3.0), (2.0, 3.0)])
    mutate(items)
    ack = upload(server, wire, items)
    assert ack.type == result
    assert accepted == []
    assert "refused" in texts[-1] and why in texts[-1]
    # the previous mission is still what a download returns
    server.handle(_arrive(_enc.mission_request_list_encode(201, 1, 0)))
    assert wire.messages()[0].count == 6


def test_too_short_mission_is_refused(rig):
    server, wire, _, accepted, texts = rig
    server.handle(_arrive(_enc.mission_count_encode(201, 1, 2, 0)))
    (ack,) = wire.messages()
    assert ack.type == mavlink.MAV_MISSION_INVALID and accepted == [] and "3 items" in texts[-1]


def test_lost_item_is_requested_again_then_the_upload_times_out(rig):
    server, wire, clock, accepted, texts = rig
    server.handle(_arrive(_enc.mission_count_encode(201, 1, 6, 0)))
    assert [m.seq for m in wire.messages()] == [0]
    server.poll()
    assert wire.messages() == []                 # not yet: retry interval 0.5 s
    repeats = 0
    for _ in range(5):
        clock.t += 0.6
        server.poll()
        msgs = wire.messages()
        assert [(m.get_type(), m.seq) for m in msgs] == [("MISSION_REQUEST_INT", 0)]
        repeats += 1
    clock.t += 0.6
    server.poll()
    (ack,) = wire.messages()
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert repeats == 5 and accepted == [] and "timed out" in texts[-1]
    assert not server.uploading


def test_duplicate_and_out_of_order_items_do_not_break_an_upload(rig):
    server, wire, _, accepted, _ = rig
    items = mission(0.3, SQUARE)
    server.handle(_arrive(_enc.mission_count_encode(201, 1, len(items), 0)))
    wire.messages()
    server.handle(items[0])
    server.handle(items[0])                      # duplicate: ignored
    server.handle(items[3])                      # ahead: ask again for 1
    assert [m.seq for m in wire.messages() if m.get_type() == "MISSION_REQUEST_INT"] == [1, 1]
    for it in items[1:]:
        server.handle(it)
    assert len(accepted) == 1 and accepted[0].waypoints == tuple(SQUARE)
    assert accepted[0].speed == pytest.approx(0.3)


def test_clear_all_stops_the_target(rig):
    server, wire, _, accepted, _ = rig
    upload(server, wire, mission(0.5, SQUARE))
    server.handle(_arrive(_enc.mission_clear_all_encode(201, 1, 0)))
    (ack,) = wire.messages()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and accepted[-1] is None


def test_other_systems_and_mission_types(rig):
    server, wire, _, accepted, _ = rig
    assert not server.handle(_arrive(_enc.mission_count_encode(1, 1, 6, 0)))      # the autopilot's
    assert wire.messages() == []
    assert server.handle(_arrive(_enc.mission_count_encode(201, 1, 3, mavlink.MAV_MISSION_TYPE_FENCE)))
    (ack,) = wire.messages()
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
