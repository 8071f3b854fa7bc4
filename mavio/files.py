"""Writing a small file so that nothing is lost: the old file or the new one, never half."""
from __future__ import annotations

import os
import tempfile

__all__ = ["write_text_atomic"]


def write_text_atomic(path: str, text: str, *, prefix: str = ".tmp-", mode: int | None = None,
                      encoding: str = "utf-8") -> str:
    """Write ``text`` to ``path`` atomically: a temporary file in the same folder (created
    0600 by mkstemp; ``mode`` sets its permissions before it takes the name), fsync, then
    os.replace, then fsync of the folder so the rename itself is durable. Returns the
    absolute path. An error leaves the old file in place and no temporary file behind."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding=encoding) as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path
