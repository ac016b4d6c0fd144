"""Child processes die with their parent.

A training worker or a SITL process whose parent was killed must not live on:
it would hold its ports, keep a real-time priority and write artifacts for a
job that is gone. On Linux each child asks the kernel for SIGKILL when its
parent exits (``prctl(PR_SET_PDEATHSIG)``); elsewhere a watcher thread polls
the parent. Either way a child whose parent is already gone exits at once.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits; False where there is no prctl."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def parent_alive(parent_pid: int) -> bool:
    """True while ``parent_pid`` is still this process's parent (an orphan is adopted by another process)."""
    return os.getppid() == parent_pid


def _watch(parent_pid: int, poll_s: float) -> None:
    while parent_alive(parent_pid):
        time.sleep(poll_s)
    os._exit(1)


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> str:
    """Call first thing in a child process started by ``parent_pid``; returns the mechanism used.

    ``"pdeathsig"``: the kernel kills this process when the parent exits. ``"watcher"``: a daemon
    thread checks the parent every ``poll_s`` and ends the process when it has gone.
    """
    mechanism = "pdeathsig" if _set_parent_death_signal(signal.SIGKILL) else "watcher"
    if not parent_alive(parent_pid):  # the parent died before the signal was armed
        os._exit(1)
    if mechanism == "watcher":
        threading.Thread(target=_watch, args=(parent_pid, poll_s), name="ndp-parent-watch", daemon=True).start()
    return mechanism
