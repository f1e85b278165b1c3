"""How many torch threads a command's process uses: its config's ``torch_threads``, ``auto`` unless set.

The one rule, :func:`choose_threads`, is used by every command that sets torch's thread count
from a config (collection, evaluation, critic and policy training, ``rerank-improve``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

AUTO = "auto"


@dataclass(frozen=True)
class ThreadChoice:
    """The threads chosen and why (the command logs :meth:`describe`)."""

    threads: int
    reason: str

    def describe(self) -> str:
        return f"torch threads: {self.threads} ({self.reason})"


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, which containers and ``taskset``
    narrow), else the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def choose_threads(setting: Any, processes: int = 1, *, training: bool = False, cores: int | None = None) -> ThreadChoice:
    """The torch threads of each of ``processes`` worker processes for a ``torch_threads`` setting.

    An integer (or its string, as a command line gives it) means exactly that many. ``auto``::

        rollouts (collection, evaluation; processes = workers):  threads = max(1, cores // processes)
        training (one process):                                   threads = max(1, cores // 2)

    ``cores``: :func:`usable_cores` (the process's affinity). Training takes half the cores: its
    networks are small, and on a 2-core machine shared with other work, critic and flow training
    with 2 threads ran 5-10x slower than with 1 (a second thread mostly waits for a busy core, and
    every parallel region waits for it). The rule reads no load: the same machine and config give
    the same thread count, hence the same floats, in every run. Anything else is a ``ValueError``
    naming what is accepted.
    """
    if processes < 1:
        raise ValueError(f"processes must be >= 1, got {processes}")
    if isinstance(setting, str) and setting.strip().lower() == AUTO:
        cores = usable_cores() if cores is None else max(1, int(cores))
        plural = "s" if cores != 1 else ""
        if training:
            return ThreadChoice(max(1, cores // 2), f"auto: half of {cores} usable core{plural}, for training")
        what = f"{processes} worker{'s' if processes != 1 else ''}"
        return ThreadChoice(max(1, cores // processes), f"auto: {cores} usable core{plural}, {what}")
    return ThreadChoice(_explicit(setting), "set")


def _explicit(setting: Any) -> int:
    """A positive integer ``torch_threads`` (an int, or its digits as a string)."""
    if isinstance(setting, bool) or not isinstance(setting, (int, str)):
        raise ValueError(f"torch_threads must be 'auto' or a positive integer, got {setting!r}")
    try:
        n = int(setting)
    except ValueError:
        raise ValueError(f"torch_threads must be 'auto' or a positive integer, got {setting!r}") from None
    if n < 1:
        raise ValueError(f"torch_threads must be 'auto' or a positive integer, got {setting!r}")
    return n


def config_threads(cfg: Any, processes: int = 1, *, training: bool = False) -> ThreadChoice:
    """:func:`choose_threads` for a command's typed config (its ``torch_threads``). On
    ``backend=ray`` (a command that has a backend) the workers run on the cluster's nodes, not
    among this machine's cores: ``auto`` there is ``ray.cpus_per_worker`` (at least 1), what Ray
    reserves for each."""
    setting = cfg.torch_threads
    on_ray = hasattr(cfg, "backend") and str(cfg.backend) == "ray"  # training commands have no backend
    if on_ray and isinstance(setting, str) and setting.strip().lower() == AUTO:
        per_worker = max(1, int(float(cfg.ray.cpus_per_worker or 1.0)))
        return ThreadChoice(per_worker, f"auto: ray.cpus_per_worker {per_worker}")
    return choose_threads(setting, processes, training=training)


def set_torch_threads(choice: ThreadChoice, *, log: bool = True) -> int:
    """Apply ``choice`` to torch in this process (printed in one line when ``log``); returns the threads."""
    import torch

    torch.set_num_threads(choice.threads)
    if log:
        print(choice.describe(), flush=True)
    return choice.threads
