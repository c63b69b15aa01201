"""Stopping a server process on SIGTERM or SIGINT, with no lock in the signal handler.

Python runs a signal handler in the main thread, between two bytecodes of whatever the
main thread is doing. The servers used to do `signal.signal(sig, lambda *_: stop.set())`
with a `threading.Event`: `Event.set` takes the Event's (non-reentrant) lock, and the main
thread holds that same lock while it is inside `stop.wait()` or a second handler is
inside `set()`, so a signal landing there deadlocks the process for good (seen: an
orphaned recorder with nested handler frames blocked in `Condition.__enter__`, only
SIGKILL ended it).

`Stop` is the replacement: the handler only stores a plain flag and writes one byte to a
self-pipe (a system call, no Python lock, harmless when repeated or nested); `wait()`
blocks in `select` on that pipe, which is never drained, so once stopped every wait, in
any thread, returns at once. It offers what the servers used of `threading.Event`:
`is_set`, `set` and `wait`.

    stop = shutdown.on_signals()      # SIGTERM and SIGINT, in the main thread
    while not stop.wait(0.2):
        ...
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
from collections.abc import Iterable
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Stop:
    """A stop flag that a signal handler may set: `is_set`, `set` and `wait` as `threading.Event`'s.

    One per process, for the process's life: its pipe is never closed (the process's end closes it).
    """

    def __init__(self) -> None:
        self._flag = False
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)  # a full pipe already wakes everyone: drop the byte
        os.set_blocking(self._r, False)

    def is_set(self) -> bool:
        return self._flag

    def set(self, *_signal_args: object) -> None:
        """Stop (also the signal handler: a flag and a byte on the pipe, nothing that takes a lock)."""
        self._flag = True
        try:
            os.write(self._w, b"\0")
        except OSError:  # BlockingIOError: the pipe is full of earlier wake-ups, which is enough
            pass

    def wait(self, timeout: float | None = None) -> bool:
        """Until stopped or `timeout` seconds have passed; whether stopped, as `threading.Event.wait` returns it."""
        if self._flag:
            return True
        # a signal during select runs the handler and select resumes (PEP 475), then sees
        # the byte the handler wrote; a signal caught by another thread (one of Zenoh's)
        # writes its byte through the wake-up fd (`on_signals`) before the main thread has
        # run the handler: a readable pipe is a stop either way
        readable, _, _ = select.select([self._r], [], [], timeout)
        return self._flag or bool(readable)


def on_signals(stop: Stop | None = None, signals: Iterable[signal.Signals] = SIGNALS) -> Stop:
    """`stop` (a new `Stop` by default), set by any of `signals` (SIGTERM and SIGINT); call from the main thread."""
    stop = Stop() if stop is None else stop
    for sig in signals:
        signal.signal(sig, stop.set)
    # Python runs handlers in the main thread only; a signal the kernel hands to another
    # thread would leave a main thread asleep in select: the C-level handler writes to the
    # pipe too, from whichever thread it runs on
    signal.set_wakeup_fd(stop._w, warn_on_full_buffer=False)
    return stop


def terminate(popen: subprocess.Popen[Any], timeout_s: float) -> None:
    """Stop a child process: SIGTERM, and SIGKILL if it is not gone within `timeout_s`."""
    popen.send_signal(signal.SIGTERM)
    try:
        popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        popen.kill()
        popen.wait()
