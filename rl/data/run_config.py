"""The settings every command shares, declared once: each command's schema inherits the ones it has.

* :class:`RunConfig`: ``seed``, ``progress``, ``torch_threads`` (every command that computes);
* :class:`PoolConfig`: ``workers``, ``backend``, ``ray`` (the commands that run episodes in worker
  processes or Ray tasks);
* :class:`RolloutConfig`: ``gamma``, ``replan_every`` (the commands that run or score episodes).

Inherited rather than nested (``run.workers``) so that the command lines, the YAML files and every
recorded config keep their flat keys (``workers=4``). ``envs_per_worker`` and ``out`` are not here:
each command sizes and places its own (a collection steps 256 envs per worker, an evaluation 8).

Torch-free, for the commands' front door.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from rl.data.ray_pool import Backend, RayConfig


@dataclass
class RunConfig:
    """Attributes:
    seed: the run's seed (every draw of the command derives from it, :mod:`rl.seeding`).
    progress: show progress bars.
    torch_threads: ``"auto"`` or a positive integer (:func:`rl.threads.choose_threads`). ``auto``:
        the usable cores shared among the command's worker processes, at least 1 (collection,
        evaluation); half the usable cores, at least 1, for training (``rerank-train-critic``,
        ``rerank-train-policy``, ``rerank-improve``'s fine-tuning and retraining).
    """

    seed: int = 0
    progress: bool = True
    torch_threads: Any = "auto"


@dataclass
class PoolConfig:
    """Attributes:
    workers: worker processes (or Ray tasks at once).
    backend: ``local``: worker processes on this machine. ``ray``: one Ray task per worker, on a
        Ray started here (``ray.address: null``) or a cluster (``auto`` / ``HOST:PORT``); the
        workers send their results to the command's process, which writes them, so the nodes
        need no shared filesystem (docs/scaling.md).
    ray: the Ray cluster's address, resources and retries (:class:`~rl.data.ray_pool.RayConfig`),
        read with ``backend=ray``.
    """

    workers: int = 2
    backend: Backend = Backend.local
    ray: RayConfig = field(default_factory=RayConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"workers": 1}


@dataclass
class RolloutConfig:
    """Attributes:
    gamma: the discount of returns to go.
    replan_every: steps executed of each chunk before the policy is asked again (the first k
        steps of each T-step chunk, then decide again; at most its chunk length).
    """

    gamma: float = 0.99
    replan_every: int = 8

    AT_LEAST: ClassVar[dict[str, int]] = {"replan_every": 1}
