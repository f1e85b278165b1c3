"""The Ray backend of :func:`rl.data.pool.run_workers`: each worker a Ray streaming-generator task.

``backend=ray`` runs the same worker generators as the local pool (``target(*args)`` yielding
``(kind, payload)``), one Ray task per worker, and hands every message to ``handle`` in the
driver as it arrives (``ray.wait`` over the task generators, so no worker waits on another).

Where data lands: by default a task never writes the dataset. It yields its results (a
collection's shard tensors, an evaluation's episode rows) and the driver commits them, so a
cluster needs no shared filesystem and the dataset is exactly as the local backend writes it.
With ``ray.shared_filesystem: true`` (the dataset folder is the same path on every node, e.g.
NFS) collection workers write their shards themselves under a temporary name and the driver
publishes each with a rename, which takes shard bytes off the driver for very large clusters
(docs/scaling.md); a worker whose driver died publishes nothing. Files a worker must read
(a critic's or a base policy's checkpoint, named in its config under ``critic_path``,
``checkpoint`` or ``path``) are put in Ray's object store by the driver and written once per node
into a local cache, so they need not exist on the workers' machines either.

Fault tolerance: a worker process that dies (SIGKILL, OOM, a lost node) fails its task and Ray
re-runs it up to ``max_retries`` times. A re-run generator starts from the beginning; because
episode ``e`` is a pure function of the config and ``e`` (:mod:`rl.seeding`), it yields the same
results, and the caller drops what it has already committed (the collector checks by episode id),
so the dataset ends with each episode exactly once.

Progress and interrupts: a collection worker reports its finished episodes to the driver's bar
at most every ``ray.progress_every_s`` seconds (:class:`rl.data.collect_worker.EpisodeReports`), so
that the bar moves per episode without a message per episode. Ray's driver sets its own SIGTERM
handler in ``ray.init``; :func:`ray_runtime` puts a command's interrupt handling
(:mod:`rl.interrupts`) back, and an interrupted driver cancels its tasks, keeping what it handled.

``ray.address``: ``null`` starts a Ray runtime on this machine for the command's duration (with
``ray.num_cpus`` CPUs, default all); ``auto`` joins the cluster this node belongs to (``ray start``
was run here); ``HOST:PORT`` joins the cluster whose head listens there. A runtime that is
already initialised in the process (``ray.init`` by the caller) is used as it is.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from enum import StrEnum
from typing import Any, ClassVar, Dict, Optional

from rl import interrupts
from rl.data.pool import Message, WorkerTarget
from rl.interrupts import Interrupted

FILE_KEYS = ("critic_path", "checkpoint", "path")  # config keys whose values are files a worker reads
INSTALL_HINT = "backend=ray needs Ray: pip install -e '.[ray]' (or pip install 'ray[default]==2.60.0')"


def _ray():
    try:
        import ray
    except ImportError as e:  # an extra, not a core dependency
        raise ImportError(INSTALL_HINT) from e
    return ray


class Backend(StrEnum):
    """Where a command's workers run: processes on this machine, or Ray tasks."""

    local = "local"
    ray = "ray"


@dataclass
class RayConfig:
    """The ``ray`` block of ``backend=ray`` commands: where Ray runs the workers and what each asks
    of it. The commands' schema (:mod:`rl.schemas`) and :func:`check_ray_config` both use it.

    Attributes:
        address: ``null``: start Ray here for the command (with ``num_cpus`` CPUs); ``auto``: this
            node's cluster; ``HOST:PORT``: the cluster whose head listens there.
        num_cpus: CPUs of a Ray started here (``address: null``); ``null``: all.
        cpus_per_worker: Ray's CPU resource per worker task.
        memory_per_worker_mb: Ray's memory resource per worker (scheduling, not a hard limit).
        resources_per_worker: custom resources per worker, e.g. ``{sim: 1}``.
        max_retries: a worker whose process or node dies is re-run this many times (its episodes
            are kept once).
        shared_filesystem: collection: ``true`` when ``out`` is the same folder on every node; the
            workers write their shards there and the driver publishes them.
        progress_every_s: collection with progress: a worker reports its finished episodes to the
            driver's bar at most this often (``0``: every episode, a message each for the driver).
    """

    address: Optional[str] = None
    num_cpus: Optional[int] = None
    cpus_per_worker: float = 1.0
    memory_per_worker_mb: Optional[int] = None
    resources_per_worker: Dict[str, float] = field(default_factory=dict)
    max_retries: int = 3
    shared_filesystem: bool = False
    progress_every_s: float = 0.5

    AT_LEAST: ClassVar[dict[str, int]] = {"num_cpus": 1, "memory_per_worker_mb": 1, "max_retries": 0}


def check_ray_config(ray_cfg: RayConfig | Mapping[str, Any] | None) -> RayConfig:
    """The ``ray`` block of a config as a :class:`RayConfig` (a mapping is typed: an unknown field
    is refused), checked: a clear error names the field."""
    if ray_cfg is None:
        cfg = RayConfig()
    elif isinstance(ray_cfg, RayConfig):
        cfg = ray_cfg
    else:
        settings = [f.name for f in fields(RayConfig)]
        unknown = set(ray_cfg) - set(settings)
        if unknown:
            raise ValueError(f"unknown ray settings {sorted(unknown)}; valid: {', '.join(settings)}")
        cfg = RayConfig(**dict(ray_cfg))
    address = cfg.address
    if address is not None and address != "auto" and not (isinstance(address, str) and ":" in address):
        raise ValueError(
            f"ray.address must be null (start a local Ray), 'auto' (join this node's cluster) or 'HOST:PORT', got {address!r}"
        )
    if float(cfg.cpus_per_worker) < 0 or int(cfg.max_retries) < 0 or float(cfg.progress_every_s) < 0:
        raise ValueError(
            f"ray.cpus_per_worker, ray.max_retries and ray.progress_every_s must be >= 0, got "
            f"{cfg.cpus_per_worker}, {cfg.max_retries} and {cfg.progress_every_s}"
        )
    if cfg.num_cpus is not None and address is not None:
        raise ValueError(
            "ray.num_cpus sizes a Ray started here (address: null); a cluster's CPUs are set by `ray start --num-cpus`"
        )
    return cfg


def check_backend(cfg: Any) -> str:
    """A command config's ``backend`` (``local`` or ``ray``), with its ``ray`` block checked, before any work."""
    backend = str(cfg.backend)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' (processes on this machine) or 'ray' (Ray tasks), got {backend!r}")
    if backend == "ray":
        check_ray_config(cfg.ray)
    return backend


@contextlib.contextmanager
def ray_runtime(ray_cfg: RayConfig | Mapping[str, Any] | None) -> Iterator[Any]:
    """Ray initialised as ``ray_cfg`` says for the block; shut down after only if started here
    (so a command that runs several pools, like ``rerank-eval``, starts Ray once)."""
    ray = _ray()
    cfg = check_ray_config(ray_cfg)
    if ray.is_initialized():
        yield ray
        return
    # "local": always a new Ray here, never a cluster that `ray start` left running on this machine
    kwargs: dict[str, Any] = {"address": cfg.address or "local", "include_dashboard": False, "log_to_driver": True}
    if cfg.address is None and cfg.num_cpus is not None:
        kwargs["num_cpus"] = int(cfg.num_cpus)
    ray.init(**kwargs)
    interrupts.install()  # ray.init sets its own SIGTERM handler (exit 15); a command's interrupt handling stays
    try:
        yield ray
    finally:
        ray.shutdown()


@contextlib.contextmanager
def backend_runtime(cfg: Any) -> Iterator[None]:
    """For a command that runs several pools: Ray kept up across them (``backend=ray``), else nothing."""
    if check_backend(cfg) == "ray":
        with ray_runtime(cfg.ray):
            yield
    else:
        yield


@dataclass(frozen=True)
class ShippedFile:
    """A file the driver put in the object store: its name, digest and object ref."""

    name: str
    sha256: str
    ref: Any


def ship_files(obj: Any, put: Callable[[bytes], Any], cache: dict[str, ShippedFile] | None = None) -> Any:
    """``obj`` with every existing file under a :data:`FILE_KEYS` key replaced by a :class:`ShippedFile`."""
    cache = {} if cache is None else cache
    if is_dataclass(obj) and not isinstance(obj, type):  # a typed config: its fields as a mapping's items
        return replace(obj, **ship_files({f.name: getattr(obj, f.name) for f in fields(obj) if f.init}, put, cache))
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if k in FILE_KEYS and isinstance(v, (str, os.PathLike)) and os.path.isfile(v):
                key = os.path.realpath(v)
                if key not in cache:
                    data = Path(key).read_bytes()
                    cache[key] = ShippedFile(Path(key).name, hashlib.sha256(data).hexdigest(), put(data))
                out[k] = cache[key]
            else:
                out[k] = ship_files(v, put, cache)
        return out
    if isinstance(obj, (list, tuple)):
        return type(obj)(ship_files(v, put, cache) for v in obj)
    return obj


def materialise_files(obj: Any, get: Callable[[Any], bytes]) -> Any:
    """The inverse of :func:`ship_files` on a worker: each shipped file written once per node
    (content-addressed, atomically) and replaced by its local path."""
    if isinstance(obj, ShippedFile):
        folder = Path(tempfile.gettempdir()) / "chunk-rerank-files" / obj.sha256
        path = folder / obj.name
        if not path.exists():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{obj.name}.{os.getpid()}.tmp"
            tmp.write_bytes(get(obj.ref))
            os.replace(tmp, path)
        return str(path)
    if is_dataclass(obj) and not isinstance(obj, type):
        return replace(obj, **materialise_files({f.name: getattr(obj, f.name) for f in fields(obj) if f.init}, get))
    if isinstance(obj, Mapping):
        return {k: materialise_files(v, get) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(materialise_files(v, get) for v in obj)
    return obj


def current_node() -> str | None:
    """The Ray node id this process runs on (``None`` outside Ray): shards name where they were collected."""
    import sys

    ray = sys.modules.get("ray")  # imported only by a Ray worker or driver
    return ray.get_runtime_context().get_node_id() if ray is not None and ray.is_initialized() else None


def _task(target: WorkerTarget, args: tuple) -> Iterator[Message]:
    """One worker, run as a Ray streaming-generator task."""
    import ray

    yield from target(*materialise_files(args, ray.get))


def run_ray_workers(
    target: WorkerTarget,
    worker_args: list[tuple],
    handle: Callable[[str, Any], None],
    what: str,
    ray_cfg: RayConfig | Mapping[str, Any] | None,
) -> None:
    """:func:`rl.data.pool.run_workers` on Ray: one task per entry of ``worker_args``."""
    cfg = check_ray_config(ray_cfg)
    with ray_runtime(cfg) as ray:
        options: dict[str, Any] = {
            "num_cpus": float(cfg.cpus_per_worker),
            "max_retries": int(cfg.max_retries),
            "num_returns": "streaming",
            "name": f"chunk_rerank_{what}",
        }
        if cfg.memory_per_worker_mb:
            options["memory"] = int(cfg.memory_per_worker_mb) * 2**20
        if cfg.resources_per_worker:
            options["resources"] = {str(k): float(v) for k, v in dict(cfg.resources_per_worker).items()}
        check_feasible(ray, options)
        remote = ray.remote(_task).options(**options)
        files: dict[str, ShippedFile] = {}
        pending = [remote.remote(target, ship_files(args, ray.put, files)) for args in worker_args]
        try:
            _stream(ray, pending, handle, what, int(cfg.max_retries))
        except Interrupted:  # what was handled is kept; what the tasks hold is not collected
            _cancel(ray, pending)
            raise


def _stream(ray, pending: list, handle: Callable[[str, Any], None], what: str, max_retries: int) -> None:
    """Hand the messages of the task generators ``pending`` to ``handle`` as they arrive, each
    whole (:func:`rl.interrupts.deferred`), until every task has ended; ``pending`` shrinks as they do."""
    while pending:
        ready, _ = ray.wait(pending, num_returns=1, timeout=5.0)
        for gen in ready:
            try:
                kind, payload = ray.get(next(gen))
            except StopIteration:
                pending.remove(gen)
                continue
            except ray.exceptions.RayTaskError:  # the worker's own exception: no retry, as locally
                _cancel(ray, pending)
                raise
            except ray.exceptions.RayError as e:  # the worker process or its node died past the retries
                _cancel(ray, pending)
                raise RuntimeError(
                    f"a Ray {what} task failed after {max_retries} retries ({type(e).__name__}: "
                    f"{str(e).splitlines()[0] if str(e) else ''}); finished episodes are kept, rerun to resume"
                ) from e
            with interrupts.deferred():
                handle(kind, payload)


def check_feasible(ray, options: Mapping[str, Any]) -> None:
    """Refuse, before submitting anything, a worker that no live node can host (Ray would queue
    its tasks forever): each resource it asks for must be offered by some node in that amount."""
    need = {"CPU": float(options.get("num_cpus", 1.0)), **dict(options.get("resources") or {})}
    if options.get("memory"):
        need["memory"] = float(options["memory"])
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    short = {k: v for k, v in need.items() if v > 0 and max((r.get(k, 0.0) for r in nodes), default=0.0) < v}
    if short:
        offered = sorted({k for r in nodes for k in r if not k.startswith("node:")})
        raise ValueError(
            f"no node of the Ray cluster can host a worker asking for {short} (ray.cpus_per_worker, "
            f"ray.memory_per_worker_mb, ray.resources_per_worker); its nodes offer {offered}: lower the "
            "request, or start nodes with more (ray start --num-cpus / --resources='{\"name\": n}')"
        )


def _cancel(ray, pending: list) -> None:
    for gen in pending:
        with contextlib.suppress(Exception):
            ray.cancel(gen, force=True)
