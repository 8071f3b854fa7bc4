"""``quad-gcs signing ...``: create and install MAVLink 2 signing keys (docs/reliability.md).

    quad-gcs signing setup [FILE] [--passphrase TEXT | --hex HEX] [--force] [--install DIR ...]
    quad-gcs signing show FILE

``setup`` writes a key file (mode 0600; a random 32-byte key, or SHA-256 of a passphrase as
MAVProxy's ``signing setup`` makes it, or a given key) to FILE (default
``$XDG_CONFIG_HOME/quadtrack/signing.key``, ``~/.config/quadtrack/signing.key``), and with
``--install DIR`` (repeatable) also into each DIR as ``signing.key``: the places the vehicle's
and the simulator's start-up scripts pass to ``--signing-key``. An existing key is replaced
only with ``--force``. The key is never printed; its fingerprint (8 hex digits of its
SHA-256) is, so two ends can be compared. ``show`` prints the fingerprint of a key file.

Then: ``quad-sitl --signing-key FILE``, ``quad-autopilot --signing-key FILE`` and
``quad-gcs --signing-key FILE COMMAND``. ``quad-gcs run`` signs the links of the processes it
starts with a fresh key of its own unless given one (``--signing-key``) or ``--no-signing``.
"""
from __future__ import annotations

import os

from mavio.signing import KeyFileError, SigningKey, key_from_passphrase, load_key, new_key, write_key

from .client import GcsError
from .commands import Result

__all__ = ["cmd_signing", "default_key_path", "add_parser"]


def default_key_path() -> str:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return os.path.join(base, "quadtrack", "signing.key")


def add_parser(sub) -> None:
    sg = sub.add_parser("signing", help="MAVLink 2 signing keys: setup (create and install), show")
    ssub = sg.add_subparsers(dest="action", required=True, metavar="ACTION")
    st = ssub.add_parser("setup", help="write a new key file (mode 0600) and install copies")
    st.add_argument("file", nargs="?", default=None, metavar="FILE",
                    help=f"key file to write (default {default_key_path()})")
    how = st.add_mutually_exclusive_group()
    how.add_argument("--passphrase", metavar="TEXT", help="key = SHA-256 of TEXT (as MAVProxy's signing setup)")
    how.add_argument("--hex", metavar="HEX", help="this key, 64 hex digits")
    st.add_argument("--force", action="store_true", help="replace existing key files")
    st.add_argument("--install", action="append", default=[], metavar="DIR",
                    help="also write DIR/signing.key (repeatable)")
    sh = ssub.add_parser("show", help="the fingerprint of a key file")
    sh.add_argument("file", metavar="FILE")


def cmd_signing(args) -> Result:
    try:
        if args.action == "show":
            key = load_key(args.file)
            return Result(True, f"{args.file}: key fingerprint {key.fingerprint}",
                          {"file": args.file, "fingerprint": key.fingerprint})
        key = _new(args)
        path = args.file or default_key_path()
        targets = [path] + [os.path.join(d, "signing.key") for d in args.install]
        for t in targets:   # check all before writing any: no half-installed key
            if os.path.exists(t) and not args.force:
                raise KeyFileError(f"signing key {t}: exists already (use --force to replace it)")
        written = [write_key(t, key, overwrite=args.force, comment="made by quad-gcs signing setup") for t in targets]
    except KeyFileError as exc:
        raise GcsError(str(exc)) from None
    except OSError as exc:
        raise GcsError(f"cannot write the key: {exc.strerror or exc}") from None
    flags = f"--signing-key {written[0]}"
    text = (f"key {key.fingerprint} written to " + ", ".join(written)
            + f"\nuse it on every program: quad-sitl {flags} ...; quad-autopilot {flags} ...; quad-gcs {flags} COMMAND")
    return Result(True, text, {"files": written, "fingerprint": key.fingerprint})


def _new(args) -> SigningKey:
    if args.passphrase is not None:
        return key_from_passphrase(args.passphrase)
    if args.hex is not None:
        text = args.hex.strip()
        if len(text) != 64:
            raise KeyFileError(f"--hex: expected 64 hex digits, got {len(text)} characters")
        try:
            raw = bytes.fromhex(text)
        except ValueError:
            raise KeyFileError("--hex: not hexadecimal") from None
        if raw == bytes(32):
            raise KeyFileError("--hex: an all-zero key means 'signing off' in MAVLink")
        return SigningKey(raw)
    return new_key()
