"""One gtr run per run folder: an exclusive lock on ``OUT/.gtr.lock``, and clean stops on SIGINT/SIGTERM.

The lock is an ``fcntl.flock`` on a file inside the run folder, so the kernel releases it when its holder
dies (kill -9 included): a stale lock never blocks a later run. The file records the holder's host and
pid for the message a second run prints.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import time
from pathlib import Path

from gtr.errors import GtrError, Problem

LOCK_NAME = ".gtr.lock"


class RunLock:
    """Context manager holding the exclusive lock of ``run_dir``; ``wait`` blocks until it is free
    (polling every ``poll_s`` seconds) instead of refusing at once with a :class:`GtrError`."""

    def __init__(self, run_dir: Path, wait: bool = False, poll_s: float = 1.0):
        self.path = Path(run_dir) / LOCK_NAME
        self.wait = wait
        self.poll_s = poll_s
        self._file = None

    def __enter__(self) -> "RunLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if not self.wait:
                    holder = self.holder()
                    handle.close()
                    raise GtrError([Problem(self.path.parent, f"another gtr run is using this run folder "
                                                              f"({holder}); wait for it to finish, or pass "
                                                              f"wait=true to queue behind it")]) from None
                time.sleep(self.poll_s)
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "since": time.time()}))
        handle.flush()
        self._file = handle
        return self

    def holder(self) -> str:
        """'host H, pid P' of the current holder, as far as the lock file tells."""
        try:
            info = json.loads(self.path.read_text() or "{}")
            return f"host {info.get('host', '?')}, pid {info.get('pid', '?')}"
        except (OSError, ValueError):
            return "holder unknown"

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            try:
                self._file.seek(0)
                self._file.truncate()
            except OSError:  # a full or read-only disk: the flock below is what holds the folder
                pass
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``exit_code`` is 128 + the signal number (130, 143).

    A ``KeyboardInterrupt`` so that code waiting in compiled loops (Ray's ``get``) reports it as an
    interrupt instead of swallowing an unknown exception; :func:`raise_if_interrupted` catches the
    signal at the next stage boundary should anything still swallow it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


received_signal: int | None = None  # the stop signal that arrived, if any


def _raise_interrupted(signum, _frame) -> None:
    global received_signal
    received_signal = signum
    raise Interrupted(signum)


def interruption(error: BaseException) -> Interrupted | None:
    """The :class:`Interrupted` behind ``error``: itself, or — when the signal landed inside compiled
    code (Ray's ``get``), which then reports a ``SystemError`` — the recorded signal."""
    if isinstance(error, Interrupted):
        return error
    return Interrupted(received_signal) if received_signal is not None else None


def raise_if_interrupted() -> None:
    """Raise :class:`Interrupted` when a stop signal arrived earlier and was swallowed on its way up."""
    if received_signal is not None:
        raise Interrupted(received_signal)


def install_stop_handlers() -> None:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the main thread (call again after ``ray.init``,
    which installs its own)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _raise_interrupted)
