"""A small process pool for rollout workers that report finished episodes through a queue.

Each worker runs ``target(*args, queue)`` and sends ``(kind, payload)`` messages, ending with
``("done", worker)``; every other message goes to ``handle(kind, payload)`` in the parent. One
worker runs in-process (no spawn cost, plain tracebacks). Workers are spawned, not forked: a
forked torch or MuJoCo runtime is not safe to reuse.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from typing import Any


class _Inline:
    def __init__(self, handle: Callable[[str, Any], None]):
        self.handle = handle

    def put(self, msg: tuple[str, Any]) -> None:
        if msg[0] != "done":
            self.handle(*msg)


def run_workers(target: Callable, worker_args: list[tuple], handle: Callable[[str, Any], None], what: str = "worker") -> None:
    if len(worker_args) == 1:
        target(*worker_args[0], _Inline(handle))
        return
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=target, args=(*args, queue), daemon=True) for args in worker_args]
    for p in procs:
        p.start()
    alive = len(procs)
    while alive:
        try:
            kind, payload = queue.get(timeout=1.0)
        except Exception:  # queue.Empty: check nobody died
            if any(p.exitcode not in (None, 0) for p in procs):
                raise RuntimeError(f"a {what} process failed (exit codes {[p.exitcode for p in procs]}); "
                                   "finished episodes are kept, rerun to resume")
            continue
        if kind == "done":
            alive -= 1
        else:
            handle(kind, payload)
    for p in procs:
        p.join()
