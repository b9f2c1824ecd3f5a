"""A child of `uavmec up` ends with its launcher, even one killed with SIGKILL (Linux).

The launcher names itself in the child's environment (`PARENT_ENV`); `follow_parent()`, called first
thing in the child, asks the kernel for SIGTERM when the parent dies (prctl PR_SET_PDEATHSIG, from
the child itself: a `preexec_fn` is unsafe in the launcher, whose Zenoh threads are running) and
starts a watchdog thread that sees the parent gone even where that signal is lost or its handler
cannot run, sends SIGTERM itself, and ends the process outright after a grace period. It also takes SIGINT
back where the launcher ignored it (a background job): SIGINT is how the launcher asks its children to stop.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time

log = logging.getLogger("uavmec.lifeline")
PARENT_ENV = "UAVMEC_PARENT_PID"
"""the launcher's PID, set in each child's environment."""
PR_SET_PDEATHSIG = 1
WATCH_S = 0.5
"""how often the watchdog looks at the parent."""
GRACE_S = 10.0
"""after the parent died: how long the child may take to end cleanly before it is ended."""


def parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """prctl(PR_SET_PDEATHSIG, sig) for this process; False where there is no such call (not Linux)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def follow_parent(grace_s: float = GRACE_S) -> int | None:
    """End this process when the launcher named in `PARENT_ENV` dies; returns its PID (None: not set)."""
    value = os.environ.pop(PARENT_ENV, None)  # not inherited: this process's own children follow it, not `up`
    if not value:
        return None
    parent = int(value)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN and threading.current_thread() is threading.main_thread():
        # `up` started as a background job ignores SIGINT and its children inherit that, but SIGINT is how `up`
        # asks them to stop (SIGTERM only after a grace period)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    direct = os.getppid() == parent  # else started through a wrapper (a shell): watch the PID itself
    if direct:
        parent_death_signal()
    if not _alive(parent, direct):  # it died before the prctl: the signal would never come
        os._exit(1)

    def watch() -> None:
        while _alive(parent, direct):
            time.sleep(WATCH_S)
        log.warning("the launcher (PID %d) is gone: stopping", parent)
        with contextlib.suppress(OSError):
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()
    return parent


def _alive(pid: int, direct: bool) -> bool:
    if direct:
        return os.getppid() == pid
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
