"""Silencing what C and C++ libraries print on the process's own stdout/stderr."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

__all__ = ["c_output_silenced"]


def _flush_c_stdio() -> None:
    """Flush libc's buffers, so text a library printf'ed lands while it is redirected."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):   # no libc symbols (not Linux/macOS)
        pass


@contextlib.contextmanager
def c_output_silenced(fds=(2,)):
    """Send file descriptors ``fds`` (1 = stdout, 2 = stderr) to /dev/null inside the block.

    Python's own ``sys.stdout``/``sys.stderr`` are flushed first, so nothing of
    topto's is lost. PyBullet prints its build time and ``argv[0]=`` on stdout,
    which would corrupt ``topto plan --json``; urdfdom logs parse errors on stderr.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    try:
        for fd in fds:
            saved.append((fd, os.dup(fd)))
    except OSError:      # no such descriptor (embedded interpreter): nothing to silence
        for _, copy in saved:
            os.close(copy)
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            for fd, _ in saved:
                os.dup2(null.fileno(), fd)
            yield
    finally:
        _flush_c_stdio()     # even when the block raised: buffered C output goes to /dev/null
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
