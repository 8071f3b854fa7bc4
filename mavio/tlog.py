"""Telemetry logs (.tlog): each MAVLink frame prefixed by an 8-byte big-endian Unix time in us.

pymavlink's own logfile option writes nothing on UDP links (BRIEF), so we write them here;
``mavlogdump.py`` and ``mavutil.mavlink_connection(path)`` read the result.

Nothing is lost: the writer flushes to the OS at least every ``flush_interval`` seconds (and
on ``flush()`` / ``close()``), so after SIGKILL the file is complete up to the last flush;
a frame is always written whole (header and frame in one ``write``). One writer may serve
several links read by several threads (``quad-gcs log`` records the vehicle's and the
simulator's links into one file): the stamp is taken and the frame written under one lock,
so the file's stamps never go backwards (taken outside it, a thread switch between the two
steps wrote a later stamp first, ~0.1 ms out of order, now and then).
"""

from __future__ import annotations

import os
import struct
import threading
import time

_HEADER = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str, flush_interval: float = 0.5, clock=time.time):
        directory = os.path.dirname(os.path.abspath(path))
        os.makedirs(directory, exist_ok=True)
        self.path = path
        self._file = open(path, "ab", buffering=1 << 16)
        self._clock = clock
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, frame: bytes, t_unix: float | None = None) -> None:
        with self._lock:
            f = self._file
            if f is None:
                return
            stamp = int((self._clock() if t_unix is None else t_unix) * 1e6)
            f.write(_HEADER.pack(stamp) + bytes(frame))
            self.frames += 1
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                f.flush()
                self._last_flush = now

    def flush(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                try:
                    os.fsync(self._file.fileno())
                except OSError:
                    pass
                self._file.close()
                self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_tlog(path: str):
    """Yield ``(t_unix, message)`` for every parseable frame of a tlog (pymavlink decoder)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(path, dialect="common", robust_parsing=True)
    try:
        while True:
            msg = conn.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            yield getattr(msg, "_timestamp", 0.0), msg
    finally:
        conn.close()
