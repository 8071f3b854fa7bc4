"""MAVLink 2 message signing for mavio links: key files, timestamps, rejection counters.

Key file format (``--signing-key FILE`` of quad-sitl, quad-autopilot and quad-gcs; written by
``quad-gcs signing setup``)::

    # quadtrack MAVLink 2 signing key: keep it secret (mode 0600)
    # fingerprint 3f9a0c1d
    3f1e...64 hex digits in all...9c

* exactly one line holding the 32-byte secret key as 64 hexadecimal digits (either case);
* any number of comment lines starting with ``#`` and blank lines;
* nothing else (a second key line, a short key, a non-hex character is an error naming the
  file and the line);
* the file must be readable by its owner only: a file that group or others can read or
  write is refused (:class:`KeyFileError`), since anyone who reads it can fly the vehicle.
  ``QUADTRACK_SIGNING_INSECURE_OK=1`` in the environment turns that refusal into a warning
  (for file systems without Unix modes).

A key can also come from a passphrase: the key is SHA-256 of its UTF-8 bytes, as MAVProxy's
``signing setup PASSPHRASE`` makes it, so both ends can be set up by typing the same text.

What :func:`enable_signing` does to a :class:`mavio.link.Link`: every frame it sends is signed
(link id, timestamp, 6-byte SHA-256 signature), and every frame it receives must carry a
valid signature with a timestamp newer than the last one of its stream (link id, system,
component). Refused frames never reach the program (the parser turns them into BAD_DATA, so
an unsigned sender is never served as a udpin client either) and are counted in
``link.mav.signing.rejected``:

* ``unsigned``       no signature (MAVLink 1 frames included, since they cannot be signed);
* ``bad_signature``  signed with another key, or altered on the way;
* ``replayed``       a valid signature with a timestamp not newer than the last one of its
  stream (a replay, or a duplicated datagram), or a new stream more than one minute older
  than our clock (an old recording played back after a restart).

Two deliberate differences from pymavlink's own check: the signature is verified *before*
the stream's timestamp is updated (pymavlink records the timestamp of a frame whose
signature then fails, so a single forged frame with a huge timestamp would make every
genuine frame of that stream look like a replay), and our clock does not jump to the
timestamps peers send (we have a real-time clock; a peer whose clock runs ahead must not
push ours).

Timestamps (MAVLink signing spec): units of 10 microseconds since 2015-01-01 00:00:00 UTC.
Ours is ``max(last + 1, wall clock)`` for every frame: strictly increasing while we run, and
monotonic across restarts because a restarted program starts from the wall clock, which is
ahead of every timestamp the previous run used unless it sent more than 100,000 frames a
second (none of ours comes near). A wall clock that steps backwards by more than a minute
makes peers refuse us as a stale stream until they restart too; that is the protocol's rule.
"""
from __future__ import annotations

import hashlib
import os
import secrets
import stat
import sys
import time
import types
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavio.files import write_text_atomic  # noqa: E402

__all__ = ["KeyFileError", "SigningKey", "load_key", "write_key", "key_from_passphrase", "new_key",
           "enable_signing", "rejections", "signing_timestamp", "SIGNING_EPOCH", "REJECTION_NAMES",
           "Signing"]

SIGNING_EPOCH = 1420070400          # 2015-01-01T00:00:00Z in Unix seconds
STREAM_MAX_AGE = 6000 * 1000        # one minute in 10 us units (MAVLink spec, pymavlink)
REJECTION_NAMES = ("unsigned", "bad_signature", "replayed")
_INSECURE_ENV = "QUADTRACK_SIGNING_INSECURE_OK"


class KeyFileError(ValueError):
    """A key file that cannot be used; the message names the file (and the line)."""


@dataclass(frozen=True, slots=True)
class SigningKey:
    secret: bytes                   # 32 bytes
    path: str | None = None

    def __post_init__(self):
        if not isinstance(self.secret, (bytes, bytearray)) or len(self.secret) != 32:
            raise KeyFileError("a signing key is 32 bytes")

    @property
    def fingerprint(self) -> str:
        """8 hex digits that identify the key without revealing it (SHA-256 of the key)."""
        return hashlib.sha256(bytes(self.secret)).hexdigest()[:8]

    def __repr__(self) -> str:      # never print the secret
        return f"SigningKey(fingerprint={self.fingerprint}, path={self.path!r})"


def signing_timestamp(unix_time: float | None = None) -> int:
    """The MAVLink signing timestamp of a Unix time (10 us units since 2015-01-01 UTC)."""
    t = time.time() if unix_time is None else unix_time
    return int((t - SIGNING_EPOCH) * 100_000)


def key_from_passphrase(passphrase: str) -> SigningKey:
    """SHA-256 of the passphrase, as MAVProxy's ``signing setup`` makes the key."""
    if not passphrase:
        raise KeyFileError("empty passphrase")
    return SigningKey(hashlib.sha256(passphrase.encode("utf-8")).digest())


def new_key() -> SigningKey:
    return SigningKey(secrets.token_bytes(32))


# --- key files ---------------------------------------------------------------------------------
def load_key(path: str, *, warn=None) -> SigningKey:
    """Read a key file (format in the module doc); KeyFileError with the reason otherwise."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise KeyFileError(f"signing key {path}: cannot read it: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"signing key {path}: not a regular file")
    if os.name == "posix" and st.st_mode & 0o077:
        text = (f"signing key {path}: mode {stat.S_IMODE(st.st_mode):04o} lets others read or change it; "
                f"chmod 600 {path}")
        if os.environ.get(_INSECURE_ENV) != "1":
            raise KeyFileError(text + f" (or set {_INSECURE_ENV}=1)")
        (warn or (lambda t: print(f"warning: {t}", file=sys.stderr)))(text)
    if st.st_size > 64 * 1024:
        raise KeyFileError(f"signing key {path}: {st.st_size} bytes is not a key file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise KeyFileError(f"signing key {path}: cannot read it: {exc.strerror or exc}") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"signing key {path}: not a text key file (non-ASCII bytes)") from None
    key = None
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if key is not None:
            raise KeyFileError(f"signing key {path}:{lineno}: a second key line (one key per file)")
        if len(line) != 64:
            raise KeyFileError(f"signing key {path}:{lineno}: expected 64 hex digits (32 bytes), "
                               f"got {len(line)} characters")
        try:
            key = bytes.fromhex(line)
        except ValueError:
            raise KeyFileError(f"signing key {path}:{lineno}: not hexadecimal") from None
    if key is None:
        raise KeyFileError(f"signing key {path}: no key line (64 hex digits)")
    if key == bytes(32):
        raise KeyFileError(f"signing key {path}: an all-zero key means 'signing off' in MAVLink; use a real key")
    return SigningKey(key, path)


def write_key(path: str, key: SigningKey, *, overwrite: bool = False, comment: str = "") -> str:
    """Write ``key`` to ``path`` with mode 0600, atomically (old file or new, never half)."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    if os.path.exists(path) and not overwrite:
        raise KeyFileError(f"signing key {path}: exists already (use --force to replace it)")
    os.makedirs(folder, mode=0o700, exist_ok=True)
    lines = ["# quadtrack MAVLink 2 signing key: keep it secret (mode 0600)",
             f"# fingerprint {key.fingerprint}"]
    if comment:
        lines.append("# " + comment.replace("\n", " "))
    lines.append(bytes(key.secret).hex())
    return write_text_atomic(path, "\n".join(lines) + "\n", prefix=".key-", mode=0o600, encoding="ascii")


# --- signing state on a link ---------------------------------------------------------------------
class Signing(mavlink.MAVLinkSigning):
    """pymavlink's signing state with a wall-clock timestamp and rejection counters."""

    def __init__(self, clock=time.time):
        self._clock = clock
        self._stamp = 0
        self._checked_signed = False   # the frame the parser is deciding on carried a signature
        self.rejected = {name: 0 for name in REJECTION_NAMES}
        self.allowed_unsigned: frozenset[int] = frozenset()
        super().__init__()

    # pymavlink reads ``timestamp`` when it signs a frame and then adds one to it
    @property
    def timestamp(self) -> int:
        now = int((self._clock() - SIGNING_EPOCH) * 100_000)
        return now if now > self._stamp else self._stamp

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._stamp = int(value)


def _check_signature(mav, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """Replaces ``MAVLink.check_signature`` (see the module doc for why)."""
    s = mav.signing
    # one hash call over key + frame (a frame of bytes or bytearray: both compare by content)
    if hashlib.sha256(s.secret_key + msgbuf[:-6]).digest()[:6] != msgbuf[-6:]:
        return _refused(s, "bad_signature")
    tlow, thigh = mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    stamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = s.stream_timestamps.get(stream)
    if last is not None:
        if stamp <= last:
            return _refused(s, "replayed")
    elif stamp + STREAM_MAX_AGE < s.timestamp:
        return _refused(s, "replayed")   # a new stream from more than a minute ago: a recording
    s.stream_timestamps[stream] = stamp
    return True


def _refused(s: Signing, why: str) -> bool:
    s.rejected[why] += 1
    s._checked_signed = True         # pymavlink asks _allow_unsigned next: do not count it twice
    return False


def _allow_unsigned(mav, msg_id: int) -> bool:
    s = mav.signing
    if s._checked_signed:            # a signed frame that failed: counted by _check_signature
        s._checked_signed = False
        return False
    if msg_id in s.allowed_unsigned:
        return True
    s.rejected["unsigned"] += 1
    return False


def enable_signing(link, key: SigningKey | bytes, link_id: int, *, allow_unsigned=(), clock=time.time,
                   extra_encoders=()) -> Signing:
    """Sign everything ``link`` sends and refuse what it receives unless validly signed.

    ``link`` is a :class:`mavio.link.Link` (or anything with a pymavlink ``mav``);
    ``link_id`` (0-255) tells this program's links apart in the receivers' replay tables;
    ``allow_unsigned`` lists message ids accepted without a signature (none by default);
    ``extra_encoders``: other pymavlink MAVLink objects writing into the same link (the
    SITL's ground-target encoder, system 201) that must sign too: they share the state.
    Returns the signing state (``.rejected`` holds the counters).
    """
    secret = key.secret if isinstance(key, SigningKey) else bytes(key)
    if len(secret) != 32:
        raise KeyFileError("a signing key is 32 bytes")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"link id {link_id} outside 0..255")
    s = Signing(clock)
    s.secret_key = bytes(secret)
    s.link_id = int(link_id)
    s.sign_outgoing = True
    s.allowed_unsigned = frozenset(int(m) for m in allow_unsigned)
    s.allow_unsigned_callback = _allow_unsigned
    mav = link.mav
    mav.signing = s
    # an instance attribute shadows the class's method; pymavlink's decode calls self.check_signature
    mav.check_signature = types.MethodType(_check_signature, mav)
    for other in extra_encoders:
        other.signing = s
    return s


def rejections(link) -> dict[str, int]:
    """The signing rejection counters of a link (all zero when it does not sign)."""
    s = getattr(getattr(link, "mav", None), "signing", None)
    if isinstance(s, Signing):
        return dict(s.rejected)
    return {name: 0 for name in REJECTION_NAMES}
