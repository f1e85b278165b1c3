"""A small process pool for rollout workers that report finished episodes through a queue.

Each worker runs ``target(*args, queue)`` and sends ``(kind, payload)`` messages, ending with
``("done", worker)``; every other message goes to ``handle(kind, payload)`` in the parent.
Worker 0 always runs in-process (no spawn cost, plain tracebacks) and the others are spawned:
with ``n`` workers there are ``n`` busy processes, not ``n`` plus a parent that competes with
them for the cores, and one fewer interpreter to start and import torch into. While worker 0
runs, the others' messages are handled between its own (whenever it reports an episode).
Workers are spawned by default. ``start_method="fork"`` starts them in milliseconds instead of
the 3-4 s a spawned interpreter takes to import torch, torchrl and MuJoCo (which on a 2-core
machine is a core idle for that long); it is safe only when the parent has not yet run torch
with more than one thread nor started MuJoCo threads, and the workers use one torch thread, as
the collector's do (the same conditions as torch's own DataLoader workers, which fork on Linux).
"""

from __future__ import annotations

import multiprocessing as mp
import queue as queue_mod
from collections.abc import Callable
from typing import Any


class _Inline:
    def __init__(self, handle: Callable[[str, Any], None], after_put: Callable[[], None] | None = None):
        self.handle = handle
        self.after_put = after_put

    def put(self, msg: tuple[str, Any]) -> None:
        if msg[0] != "done":
            self.handle(*msg)
        if self.after_put is not None:
            self.after_put()


def run_workers(target: Callable, worker_args: list[tuple], handle: Callable[[str, Any], None], what: str = "worker",
                start_method: str = "spawn") -> None:
    if start_method not in mp.get_all_start_methods():
        raise ValueError(f"start_method {start_method!r} is not available here; choose one of {mp.get_all_start_methods()}")
    if len(worker_args) == 1:
        target(*worker_args[0], _Inline(handle))
        return
    ctx = mp.get_context(start_method)
    queue = ctx.Queue()
    procs = [ctx.Process(target=target, args=(*args, queue), daemon=True) for args in worker_args[1:]]
    for p in procs:
        p.start()
    alive = len(procs)

    def check() -> None:
        if any(p.exitcode not in (None, 0) for p in procs):
            raise RuntimeError(f"a {what} process failed (exit codes {[p.exitcode for p in procs]}); "
                               "finished episodes are kept, rerun to resume")

    def receive(timeout: float | None) -> bool:
        """Handle one message of the spawned workers; False when none came."""
        nonlocal alive
        try:
            kind, payload = queue.get(timeout=timeout) if timeout is not None else queue.get_nowait()
        except queue_mod.Empty:
            check()
            return False
        if kind == "done":
            alive -= 1
        else:
            handle(kind, payload)
        return True

    def drain() -> None:
        while alive and receive(None):
            pass

    target(*worker_args[0], _Inline(handle, after_put=drain))
    while alive:
        receive(1.0)
    for p in procs:
        p.join()
