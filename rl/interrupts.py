"""Interrupting a long command (Ctrl-C, SIGTERM): what was finished is kept, one line is said.

A terminal sends Ctrl-C's SIGINT to every process of the command's group, a job scheduler or
``kill`` sends SIGTERM to the command alone. Under :func:`handled` the command's main thread
raises :class:`Interrupted` (a ``KeyboardInterrupt``) on the first of either; the command then
commits what its workers finished, prints one line and exits with status 130
(:func:`exit_interrupted`), without a traceback. Later signals are ignored while it shuts down,
so that a second Ctrl-C cannot cut a commit in half.

- :func:`deferred` marks a section a signal must not cut (a shard's commit, a log line, a
  message taken off a worker queue): a signal arriving inside it is raised at its end.
- A worker process (:func:`as_worker`) ignores SIGINT (its parent got the same Ctrl-C and decides)
  and takes SIGTERM, which its parent sends, as its interrupt; :func:`blocked` holds both signals
  back while the parent starts it (a spawned worker imports for seconds before it can take them).
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import NoReturn

EXIT_STATUS = 130  # 128 + SIGINT: what a shell reports for a command stopped by Ctrl-C
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (``signum`` says which)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


class InterruptedExit(SystemExit):
    """An interrupted command's exit (status 130) once it has said what it kept in ``message``."""

    def __init__(self, message: str):
        super().__init__(EXIT_STATUS)
        self.message = message


@dataclass
class _State:
    installed: int = 0  # nesting of handled()
    deferring: int = 0  # nesting of deferred() in the main thread
    pending: int | None = None  # a signal that arrived inside deferred()
    fired: bool = False  # Interrupted was raised: later signals are ignored


_state = _State()


def _on_signal(signum: int, frame) -> None:
    if _state.fired:  # the command is already shutting down: it does so once
        return
    if _state.deferring:
        _state.pending = signum
        return
    _state.fired = True
    raise Interrupted(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def handled() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (the previous handlers are
    restored after it). Outside the main thread it does nothing: only that thread may set handlers."""
    if not _main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    if not _state.installed:
        _state.pending, _state.fired, _state.deferring = None, False, 0
    _state.installed += 1
    for s in SIGNALS:
        signal.signal(s, _on_signal)
    try:
        yield
    finally:
        _state.installed -= 1
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def install() -> None:
    """(Re)install the interrupt handlers where a library (Ray's ``ray.init``) replaced them
    inside :func:`handled`; nothing otherwise."""
    if _state.installed and _main_thread():
        for s in SIGNALS:
            signal.signal(s, _on_signal)


@contextmanager
def deferred() -> Iterator[None]:
    """A section a signal does not cut: one arriving inside is raised when it ends (if the
    section itself raised, that error goes on instead). Only the main thread defers: it is the
    one that takes the signals."""
    if not _main_thread():
        yield
        return
    _state.deferring += 1
    try:
        yield
    except BaseException:
        if _state.deferring == 1:  # the section's own error goes on; the signal that waited goes with it
            _state.pending = None
        raise
    finally:
        _state.deferring -= 1
    if not _state.deferring and _state.pending is not None and not _state.fired:
        signum, _state.pending = _state.pending, None
        if not _state.installed:  # outside handled() no interrupt was asked for: nothing to raise
            return
        _state.fired = True
        raise Interrupted(signum)


@contextmanager
def blocked() -> Iterator[None]:
    """SIGINT and SIGTERM held back from this thread inside the block: a process started in it
    inherits the mask and releases it in :func:`as_worker`, once its own handling is set."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def as_worker() -> None:
    """In a worker process: SIGINT ignored (the parent got the same Ctrl-C and stops it), SIGTERM
    raises :class:`Interrupted`; then the signals :func:`blocked` held back are let through (a
    SIGINT held back is dropped, being ignored; a SIGTERM raises at once)."""
    global _state
    _state = _State(installed=1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_signal)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)


def exit_interrupted(message: str) -> NoReturn:
    """Say ``message`` (what was kept, how to go on) as one line on stderr and exit with status 130."""
    print(message, file=sys.stderr, flush=True)
    raise InterruptedExit(message)
