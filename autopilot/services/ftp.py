"""MAVFTP: every request is answered with a NAK.

MAVProxy asks for parameters over MAVFTP first; a NAK makes it fall back to
PARAM_REQUEST_LIST at once (without one it waits about 8 s: BRIEF).  The payload layout is
MAVFTP's header: seq (u16), session (u8), opcode (u8), size (u8), req_opcode (u8),
burst_complete (u8), padding (u8), offset (u32), then data.
"""
from __future__ import annotations

import struct

__all__ = ["nak_payload", "OP_NAK", "ERR_FAIL", "ERR_UNKNOWN_COMMAND", "ERR_FILE_NOT_FOUND"]

OP_NAK = 129
ERR_FAIL = 1
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10
OP_OPEN_FILE_RO = 4
OP_LIST_DIRECTORY = 3
OP_RESET_SESSIONS = 2
_PAYLOAD_LEN = 251


def nak_payload(request: bytes | list[int]) -> list[int]:
    """The NAK answering a MAVFTP request payload (a file that is not there / not supported)."""
    req = bytes(request)
    if len(req) < 12:
        req = req + bytes(12 - len(req))
    seq, session, opcode = struct.unpack_from("<HBB", req, 0)
    error = ERR_FILE_NOT_FOUND if opcode in (OP_OPEN_FILE_RO, OP_LIST_DIRECTORY) else ERR_UNKNOWN_COMMAND
    header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, OP_NAK, 1, opcode, 0, 0, 0)
    body = header + bytes([error])
    return list(body + bytes(_PAYLOAD_LEN - len(body)))
