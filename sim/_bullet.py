"""PyBullet without its console noise: sim/ imports pybullet and opens its clients only through here.

PyBullet's C extension writes "pybullet build time: ..." when it is imported (to standard error in the
pinned version, to standard output in older ones) and "argv[0]=" when a client connects with an empty
options string (as `BulletClient` does), through C stdio, so `contextlib.redirect_stdout` cannot catch
them. `_quiet()` points file descriptors 1 and 2 at /dev/null around those calls only and flushes
Python's and C's buffers on both sides, so no other output is lost or reordered; what another thread
writes to them during those few milliseconds is dropped too. pybullet is imported on first use, so the
tasks that never build a rope (the point-mass ones) never import it.
"""
from __future__ import annotations

import contextlib
import ctypes
import importlib
import os
import sys

_FDS = (1, 2)  # standard output, standard error


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError):  # no stream, or a closed one
            pass
    try:
        ctypes.CDLL(None).fflush(None)  # fflush(NULL): every C stdio output stream
    except (OSError, AttributeError):  # no C library to ask
        pass


@contextlib.contextmanager
def _quiet():
    """Discard what is written to file descriptors 1 and 2 inside the block (see the module docstring)."""
    _flush()
    saved = {}
    try:
        for fd in _FDS:
            try:
                saved[fd] = os.dup(fd)
            except OSError:  # that descriptor is not open: nothing to silence
                pass
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in saved:
                os.dup2(devnull, fd)
            try:
                yield
            finally:
                _flush()  # what the block left in C's buffers goes to /dev/null, not to the restored fd
                for fd, copy in saved.items():
                    os.dup2(copy, fd)
        finally:
            os.close(devnull)
    finally:
        for copy in saved.values():
            os.close(copy)


def pybullet():
    """The `pybullet` module, imported on the first call without its build-time banner."""
    if "pybullet" not in sys.modules:
        with _quiet():
            importlib.import_module("pybullet")
    return sys.modules["pybullet"]


def direct_client():
    """A new headless PyBullet simulation: `BulletClient(connection_mode=pybullet.DIRECT)`, opened quietly."""
    p = pybullet()
    from pybullet_utils.bullet_client import BulletClient  # imports pybullet, which is loaded by now

    with _quiet():
        return BulletClient(connection_mode=p.DIRECT)
