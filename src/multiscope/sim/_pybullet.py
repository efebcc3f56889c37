"""PyBullet, and a DIRECT connection that does not print.

PyBullet's C code prints "pybullet build time: ..." when it first connects,
which would end up inside the command line's output. We import it and make a
first, throw-away DIRECT connection with file descriptors 1 and 2 sent to
/dev/null, flushing C's stdio before restoring them; :func:`connect_direct` does
the same for every later connection. Where that is not possible (no such fds, no
libc) it connects plainly.
"""

from __future__ import annotations

import os
import sys


def _silenced(fn):
    """Run ``fn()`` with fds 1 and 2 on /dev/null, flushing C stdio before restoring them."""
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        sys.stdout.flush()
        sys.stderr.flush()
        saved = (os.dup(1), os.dup(2))
    except (OSError, AttributeError, ValueError):
        return fn()
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        result = fn()
        libc.fflush(None)
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        os.close(devnull)
    return result


def _import_and_warm():
    import pybullet

    # The banner is written (into C's stdout buffer) by the first connection; make
    # that happen here, silenced, and flush it away.
    pybullet.disconnect(pybullet.connect(pybullet.DIRECT))
    return pybullet


p = _silenced(_import_and_warm)


def connect_direct() -> int:
    """A new PyBullet DIRECT client id, connected without the build-time banner on stdout."""
    return _silenced(lambda: p.connect(p.DIRECT))


__all__ = ["p", "connect_direct"]
