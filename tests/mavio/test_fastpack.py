"""FramePacker writes the very frames pymavlink's *_send writes (unsigned and signed), and
moves the encoder's sequence number, counters and signing timestamp on the same way."""
import pytest

from mavio.fastpack import FramePacker
from mavio.link import mavlink


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


def _pair(signed: bool):
    ref, fast = mavlink.MAVLink(_Sink(), srcSystem=200, srcComponent=1), mavlink.MAVLink(_Sink(), 200, 1)
    for mav in (ref, fast):
        if signed:
            mav.signing.secret_key = bytes(range(32))
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 3
            mav.signing.timestamp = 123456789
    return ref, fast


@pytest.mark.parametrize("signed", [False, True])
def test_hil_sensor_frames_are_pymavlinks(signed):
    ref, fast = _pair(signed)
    packer = FramePacker(fast, mavlink.MAVLink_hil_sensor_message)
    for k in range(300):   # the sequence number wraps; zeros at the end are truncated
        vals = (k * 4000, 0.1 * k, -0.2, -9.8, 0.01, 0.0, -0.03, 0.2, 0.0, 0.4 if k % 3 else 0.0,
                0.0, 0.0, 0.0, 25.0 if k % 5 else 0.0, 0x1FFF if k % 7 else 0)
        ref.hil_sensor_send(*vals)
        fast.file.write(packer.pack(*vals, 0))
    assert fast.file.frames == ref.file.frames
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent, fast.signing.timestamp) == \
        (ref.seq, ref.total_packets_sent, ref.total_bytes_sent, ref.signing.timestamp)


@pytest.mark.parametrize("signed", [False, True])
def test_actuator_frames_are_pymavlinks_and_decode(signed):
    ref, fast = _pair(signed)
    packer = FramePacker(fast, mavlink.MAVLink_hil_actuator_controls_message)
    controls = [0.5, 0.25, 0.0, 1.0] + [0.0] * 12
    ref.hil_actuator_controls_send(987654321, controls, 129, 1)
    fast.file.write(packer.pack(987654321, 1, *controls, 129))
    assert fast.file.frames == ref.file.frames
    rx = mavlink.MAVLink(None, 1, 1)
    if signed:
        rx.signing.secret_key = bytes(range(32))
    m = rx.decode(bytearray(fast.file.frames[0]))
    assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == 987654321 and m.mode == 129
    assert list(m.controls)[:4] == controls[:4]
