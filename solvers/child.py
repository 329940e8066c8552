"""Run an uninterruptible back-end in a forked child process stopped at the time limit.

Some back-ends (pgmpy's Mplp, toulbar2's C++ search with its whole-second CPU timer) cannot be
told to stop at a wall-clock deadline from Python. :func:`call_in_child` forks, runs the
function in the child and returns its (pickled) value if it arrives before the deadline;
otherwise the child is killed (SIGKILL) and :class:`ChildTimeout` is raised. The child also
dies with its parent (``PR_SET_PDEATHSIG`` on Linux), so nothing is orphaned.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import struct
import sys
import time

__all__ = ["ChildFailed", "ChildTimeout", "call_in_child", "die_with_parent"]


class ChildTimeout(Exception):
    """The child did not answer before the deadline (it has been killed)."""


class ChildFailed(RuntimeError):
    """The child died without an answer (crash, out of memory)."""


def die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no libc: nothing to do
        pass


def call_in_child(fn, args: tuple = (), *, timeout: float | None, interrupt=None):
    """``fn(*args)`` computed in a forked child; its exception is re-raised here.

    Parameters
    ----------
    fn : callable
        Runs in the child (after ``fork``: it sees this process's memory).
    timeout : float or None
        Seconds to wait for the answer (None: no limit).
    interrupt : (signal, seconds), optional
        Send this signal to the child after so many seconds (before the kill at ``timeout``):
        a back-end that stops gracefully on it (toulbar2 on ``SIGVTALRM``) then answers with
        its best so far.

    Raises
    ------
    ChildTimeout
        No answer in time; the child is killed.
    ChildFailed
        The child exited without an answer.
    """
    if not hasattr(os, "fork"):  # pragma: no cover - Windows: run here, unbounded
        return fn(*args)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, write one length-prefixed pickle, exit at once
        code = 0
        try:
            os.close(r)
            die_with_parent()
            try:
                payload = ("ok", fn(*args))
            except BaseException as exc:  # noqa: BLE001 - sent to the parent to re-raise
                payload = ("error", exc)
            try:
                data = pickle.dumps(payload)
            except Exception as exc:  # noqa: BLE001
                data = pickle.dumps(("error", RuntimeError(f"unpicklable child result: {exc}")))
            data = struct.pack("<Q", len(data)) + data
            view = memoryview(data)
            while view:
                k = os.write(w, view)
                view = view[k:]
        except BaseException:  # noqa: BLE001
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    start = time.perf_counter()
    deadline = None if timeout is None else start + max(0.0, timeout)
    poke = None if interrupt is None else start + max(0.0, float(interrupt[1]))
    buf = bytearray()
    done = False
    try:
        while True:
            now = time.perf_counter()
            if poke is not None and now >= poke:
                try:
                    os.kill(pid, interrupt[0])
                except ProcessLookupError:
                    pass
                poke = None
            ends = [t for t in (deadline, poke) if t is not None]
            wait = None if not ends else min(ends) - now
            if deadline is not None and deadline - now <= 0:
                break
            ready, _, _ = select.select([r], [], [], None if wait is None else max(0.0, wait))
            if not ready:
                continue
            chunk = os.read(r, 1 << 20)
            if not chunk:
                done = True
                break
            buf += chunk
    finally:
        os.close(r)
        if not done:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        _, status = os.waitpid(pid, 0)
    if len(buf) >= 8:
        (size,) = struct.unpack("<Q", bytes(buf[:8]))
        if len(buf) - 8 >= size:
            kind, value = pickle.loads(bytes(buf[8 : 8 + size]))
            if kind == "error":
                raise value
            return value
    if not done:
        raise ChildTimeout(f"no answer within {timeout:.3g} s")
    raise ChildFailed(f"child exited without an answer (wait status {status})")
