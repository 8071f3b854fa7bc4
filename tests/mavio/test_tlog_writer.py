"""mavio.tlog.TlogWriter shared by several threads (quad-gcs log records two links into one file)."""
from __future__ import annotations

import struct
import sys
import threading

from mavio.tlog import TlogWriter


def _stamps(path):
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        out.append(struct.unpack(">Q", data[i:i + 8])[0])
        n = data[i + 9]                       # MAVLink 2: payload length after the 0xFD magic
        i += 8 + 12 + n
    return out


def test_stamps_never_go_backwards_with_two_writing_threads(tmp_path):
    # switch threads as often as the interpreter allows, so a switch between taking the stamp
    # and writing the frame (the old race) is all but certain within the run (the writer
    # without its lock: ~1300 of 40000 stamps out of order)
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    frame = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(9) + b"\x00\x00"   # a 9-byte HEARTBEAT-sized frame
    path = tmp_path / "two.tlog"
    w = TlogWriter(str(path))
    try:
        def writer():
            for _ in range(20000):
                w.write(frame)

        threads = [threading.Thread(target=writer) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
        w.close()
    stamps = _stamps(path)
    assert len(stamps) == 40000 == w.frames
    backwards = sum(1 for a, b in zip(stamps, stamps[1:]) if b < a)
    assert backwards == 0, f"{backwards} stamps earlier than the frame before them"
