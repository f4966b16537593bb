"""Ctrl-C (SIGINT) and SIGTERM stop a training process within seconds, its last checkpoint intact.

Python runs a signal handler only when the main thread is between bytecodes, and a
training process spends minutes inside single XLA calls (a compile, an epoch of jitted
training steps, an evaluation): a KeyboardInterrupt raised after the call returns left a
process that lived on for a minute or more. Here the signal is taken by a watcher thread
instead, through :func:`signal.set_wakeup_fd` (the C-level handler writes the signal
number to a pipe whatever the main thread is doing; jax releases the GIL while it
computes), which waits for any results write in progress to finish (:data:`WRITE_LOCK`,
at most ``grace_s``), says where the last checkpoint is and ends the process with
``os._exit(128 + signum)`` (130 for SIGINT, 143 for SIGTERM).

Nothing is lost that a resume needs: every file of a run is written atomically (a
temporary, then a rename; the temporaries of a cut write are removed on resume), the
locks are ``flock`` locks the kernel frees, and the run continues from its newest
checkpoint with the same command (``plugins/training/run.py``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Iterator, Optional

#: held while a run's files (metrics, manifest, checkpoint, policy, DONE) are written
WRITE_LOCK = threading.RLock()
#: the newest checkpoint written by this process (for the message), set by the trainer loop
LAST_CHECKPOINT: dict[str, Optional[Path]] = {"path": None}
SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ACTIVE = [False]


def _message(signum: int, waited: bool) -> str:
    name = signal.Signals(signum).name
    last = LAST_CHECKPOINT["path"]
    where = (f"the last checkpoint, {last}, is intact" if last is not None else "no checkpoint was written yet")
    note = "" if waited else " (a write was still running after the grace period; its temporary file is removed on resume)"
    return f"\nstopped by {name}: {where}{note}; rerun the same command to continue\n"


@contextlib.contextmanager
def stop_on_signals(grace_s: float = 3.0) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM end the process within ``grace_s`` + a moment.

    A no-op where it cannot work (not the main thread) or is already active (nested)."""
    if _ACTIVE[0] or threading.current_thread() is not threading.main_thread():
        yield
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    old_handlers = {s: signal.getsignal(s) for s in SIGNALS}
    try:
        old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # pragma: no cover - not the main thread of the main interpreter
        os.close(r)
        os.close(w)
        yield
        return

    def watch() -> None:
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data:
                return  # the context ended (write end closed)
            for signum in data:
                if signum in SIGNALS:
                    waited = WRITE_LOCK.acquire(timeout=grace_s)
                    try:
                        sys.stderr.write(_message(signum, waited))
                        sys.stderr.flush()
                    finally:
                        os._exit(128 + signum)

    for s in SIGNALS:
        signal.signal(s, lambda signum, frame: None)  # the watcher acts; the main thread carries on meanwhile
    thread = threading.Thread(target=watch, name="actionbench-stop-on-signal", daemon=True)
    thread.start()
    _ACTIVE[0] = True
    try:
        yield
    finally:
        _ACTIVE[0] = False
        signal.set_wakeup_fd(old_fd)
        for s, h in old_handlers.items():
            signal.signal(s, h)
        os.close(w)
        thread.join(timeout=1.0)
        os.close(r)
