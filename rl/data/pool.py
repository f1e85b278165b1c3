"""A small process pool for rollout workers that stream ``(kind, payload)`` messages.

A worker is a generator function: ``target(*args)`` yields ``(kind, payload)`` messages (a
finished episode, a committed shard, ...) and each goes to ``handle(kind, payload)`` in the
parent. The same generator runs unchanged on the Ray backend (:mod:`rl.data.ray_pool`), where it
is a Ray streaming-generator task.

Worker 0 always runs in-process (no spawn cost, plain tracebacks) and the others are spawned:
with ``n`` workers there are ``n`` busy processes, not ``n`` plus a parent that competes with
them for the cores, and one fewer interpreter to start and import torch into. While worker 0
runs, the others' messages are handled between its own.
Workers are spawned by default. ``start_method="fork"`` starts them in milliseconds instead of
the 3-4 s a spawned interpreter takes to import torch, torchrl and MuJoCo (which on a 2-core
machine is a core idle for that long); it is safe only when the parent has not yet run torch
with more than one thread nor started MuJoCo threads, and the workers use one torch thread, as
the collector's do (the same conditions as torch's own DataLoader workers, which fork on Linux).
A worker whose parent died stops after its next message, leaving what it committed.

Interrupts (:mod:`rl.interrupts`): when the parent's command is interrupted (SIGINT or SIGTERM
raise :class:`~rl.interrupts.Interrupted` in it), :func:`run_workers` sends every worker
process SIGTERM, hands the interrupt to worker 0's generator, handles the messages the workers
still send until they have exited, and raises it again. A worker generator takes
``Interrupted`` (raised inside it, or thrown in at a ``yield``) as its cue to commit what it has
finished and re-raise; the worker processes ignore SIGINT, exit quietly with status 128 + the
signal, and so print no traceback. ``handle`` runs inside :func:`~rl.interrupts.deferred`: an
interrupt never cuts a message's handling (a commit, a log line) in half.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import time
from collections.abc import Callable, Generator, Iterator
from typing import Any

from rl import interrupts
from rl.interrupts import Interrupted

Message = tuple[str, Any]
WorkerTarget = Callable[..., Iterator[Message]]
SHUTDOWN_GRACE_S = 120.0  # after an interrupt, how long the workers get to commit and exit before they are killed


def stop(gen: Iterator[Message], exc: Interrupted) -> None:
    """Hand ``exc``, an interrupt that landed outside the worker generator ``gen`` (between its
    messages), to it at its ``yield``, so that it commits what it finished; one that landed inside
    it was taken there, and ``gen`` is closed."""
    if not isinstance(gen, Generator):
        return
    try:
        gen.throw(exc)
    except (Interrupted, StopIteration):
        pass
    finally:
        gen.close()


def drive(gen: Iterator[Message], handle: Callable[[str, Any], None]) -> None:
    """Every message of the worker generator ``gen`` to ``handle`` (each handled whole); an interrupt goes to ``gen`` too."""
    try:
        for kind, payload in gen:
            with interrupts.deferred():
                handle(kind, payload)
    except Interrupted as e:
        stop(gen, e)
        raise


def _child(target: WorkerTarget, args: tuple, worker: int, queue) -> None:
    """A spawned worker: forward the generator's messages, then ``("done", worker)``. Interrupted
    (its parent's SIGTERM): the generator commits what it finished, the messages already put still
    reach the parent, and the process exits with status 128 + the signal, without a traceback."""
    parent = os.getppid()
    gen = target(*args)  # (runs nothing until its first message)
    try:
        interrupts.as_worker()  # a SIGTERM sent while it started raises here
        for msg in gen:
            with interrupts.deferred():
                queue.put(msg)
            if os.getppid() != parent:  # the parent was killed: stop, leaving committed work
                raise SystemExit(1)
    except Interrupted as e:
        stop(gen, e)
        raise SystemExit(128 + e.signum) from None
    queue.put(("done", worker))


def run_workers(
    target: WorkerTarget,
    worker_args: list[tuple],
    handle: Callable[[str, Any], None],
    what: str = "worker",
    start_method: str = "spawn",
) -> None:
    """Run ``target(*worker_args[w])`` for every worker ``w``, handing every message to ``handle``."""
    if start_method not in mp.get_all_start_methods():
        raise ValueError(f"start_method {start_method!r} is not available here; choose one of {mp.get_all_start_methods()}")
    if len(worker_args) == 1:
        drive(target(*worker_args[0]), handle)
        return
    ctx = mp.get_context(start_method)
    queue = ctx.Queue()
    procs = [ctx.Process(target=_child, args=(target, args, w + 1, queue), daemon=True) for w, args in enumerate(worker_args[1:])]
    started: list = []
    alive = len(procs)

    def check() -> None:
        if any(p.exitcode not in (None, 0) for p in procs):
            raise RuntimeError(
                f"a {what} process failed (exit codes {[p.exitcode for p in procs]}); finished episodes are kept, rerun to resume"
            )

    def receive(timeout: float | None, check_exits: bool = True) -> bool:
        """Handle one message of the spawned workers (whole: an interrupt waits for its end); False when none came."""
        nonlocal alive
        with interrupts.deferred():
            try:
                kind, payload = queue.get(timeout=timeout) if timeout is not None else queue.get_nowait()
            except queue_mod.Empty:
                if check_exits:
                    check()
                return False
            if kind == "done":
                alive -= 1
            else:
                handle(kind, payload)
            return True

    gen = target(*worker_args[0])
    try:
        # the workers inherit SIGINT and SIGTERM blocked, and take them once their handling is set
        with interrupts.deferred(), interrupts.blocked():
            for p in procs:
                p.start()
                started.append(p)
        for kind, payload in gen:
            with interrupts.deferred():
                handle(kind, payload)
            while alive and receive(None):  # the others' messages, between worker 0's own
                pass
        while alive:
            receive(1.0)
    except Interrupted as e:
        for p in started:  # first, so that they commit while worker 0 does
            if p.exitcode is None:
                p.terminate()
        stop(gen, e)
        _wait_for(started, lambda: receive(0.1, check_exits=False))
        while receive(None, check_exits=False):  # what they sent before they exited
            pass
        raise
    for p in procs:
        p.join()


def _wait_for(procs: list, receive: Callable[[], bool]) -> None:
    """Handle the interrupted workers' last messages until every one has exited (so that none
    blocks on a full queue); one still running after :data:`SHUTDOWN_GRACE_S` is killed."""
    deadline = time.monotonic() + SHUTDOWN_GRACE_S
    while any(p.exitcode is None for p in procs) and time.monotonic() < deadline:
        receive()
    for p in procs:
        if p.exitcode is None:
            p.kill()
        p.join()
