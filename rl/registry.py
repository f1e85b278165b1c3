"""One registry per kind of part (task families, robot tasks, policies, critics, selectors), keyed by name.

A part is registered once, in one module, with what every user of it needs:

* ``config``: its schema dataclass (torch-free), which the command line composes and checks
  (``policy=<name>``, ``critic=<name>``) and :func:`rl.config.typed` types a recorded mapping by;
* ``build``: the function from a config (and what the kind passes) to the part;
* ``load``: for parts written to disk, the function from what was saved to the part;
* anything else the kind asks of its parts (``suffixes`` of a policy file, a critic's trainer,
  a task family's key prefix), as keyword arguments kept in :attr:`Part.extras`.

A schema or a callable may be given as ``"module:attribute"``: it is imported on first use, so that
looking up a part's schema (what ``--help`` and a config error need) never loads torch or MuJoCo,
and a registry module imports nothing of what it registers (the config modules look their
schemas up in it without an import cycle).

**Other packages' parts.** Every registry first calls the functions of the ``chunk_rerank.parts``
entry-point group (once per process): a package that declares

.. code-block:: toml

    [project.entry-points."chunk_rerank.parts"]
    my_parts = "my_package.parts:register"

has its critics and policies found by name by every command (``rerank-train-critic critic=my_critic``)
and by the loaders. ``rerank`` registers its reranked policy, its selectors and its random critic
this way, since ``rl`` never imports ``rerank``.

A shared leaf: the standard library and :mod:`rl.suggest` only.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from rl.suggest import did_you_mean

#: the entry-point group whose functions register other packages' parts
ENTRY_POINTS = "chunk_rerank.parts"


def resolve(ref: Callable[..., Any] | str) -> Callable[..., Any]:
    """``ref`` itself, or the attribute ``"module:attribute"`` names (dotted attributes allowed)."""
    if callable(ref):
        return ref
    module, sep, attr = str(ref).partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"a part's function is a callable or 'module:attribute', got {ref!r}")
    value: Any = importlib.import_module(module)
    for name in attr.split("."):
        value = getattr(value, name)
    return value


@dataclass(frozen=True)
class Part:
    """One registered part: its name, schema, builder, loader and the kind's extras."""

    kind: str
    name: str
    config_ref: type | str | None
    build_ref: Callable[..., Any] | str | None
    load_ref: Callable[..., Any] | str | None = None
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def config(self) -> type | None:
        """The part's config schema (a ``"module:Class"`` reference is imported here)."""
        return None if self.config_ref is None else resolve(self.config_ref)

    def target(self) -> Any:
        """What ``build`` names, not called (a robot task's simulator class)."""
        if self.build_ref is None:
            raise ValueError(f"{self.kind} {self.name!r} names nothing to build")
        return resolve(self.build_ref)

    def build(self, *args: Any, **kwargs: Any) -> Any:
        """Make the part (the arguments are the kind's: a config, a layout, a seed ...)."""
        if self.build_ref is None:
            raise ValueError(f"{self.kind} {self.name!r} is not built from a config; it is only loaded")
        return resolve(self.build_ref)(*args, **kwargs)

    def load(self, *args: Any, **kwargs: Any) -> Any:
        """Read the part back from what it saved."""
        if self.load_ref is None:
            raise ValueError(f"{self.kind} {self.name!r} has no loader: it is built from its config only")
        return resolve(self.load_ref)(*args, **kwargs)

    def extra(self, key: str, default: Any = None) -> Any:
        """A kind-specific attribute; a ``"module:attribute"`` string stays a string (:meth:`function` resolves)."""
        return self.extras.get(key, default)

    def function(self, key: str) -> Callable[..., Any]:
        """The kind-specific function ``key`` (a critic's ``train``), resolved."""
        ref = self.extras.get(key)
        if ref is None:
            raise ValueError(f"{self.kind} {self.name!r} registers no {key!r} function")
        return resolve(ref)


class Registry:
    """The parts of one kind by name. ``group`` is the Hydra config group their schemas are
    offered in (``policy``, ``critic``), ``None`` for a kind with no group."""

    def __init__(self, kind: str, group: str | None = None) -> None:
        self.kind = kind
        self.group = group
        self._parts: dict[str, Part] = {}

    def register(
        self,
        name: str,
        *,
        config: type | str | None = None,
        build: Callable[..., Any] | str | None = None,
        load: Callable[..., Any] | str | None = None,
        replace: bool = False,
        **extras: Any,
    ) -> Part:
        """Add a part; a second registration of a name is an error unless ``replace``."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.kind} name is a non-empty string, got {name!r}")
        if name in self._parts and not replace:
            raise ValueError(
                f"{self.kind} {name!r} is already registered (by {self._parts[name].build_ref!r}); "
                "pass replace=True to replace it"
            )
        part = Part(self.kind, name, config, build, load, dict(extras))
        self._parts[name] = part
        return part

    def unregister(self, name: str) -> None:
        """Drop a part (a test's toy part, after the test)."""
        self._parts.pop(name, None)

    def get(self, name: str) -> Part:
        """The part ``name``; an unknown name is a ``ValueError`` listing the registered ones."""
        load_plugins()
        part = self._parts.get(str(name))
        if part is None:
            hint = did_you_mean(str(name), self._parts)
            raise ValueError(f"unknown {self.kind} {name!r}; registered: {sorted(self._parts)}" + (f"; {hint}" if hint else ""))
        return part

    def __contains__(self, name: object) -> bool:
        load_plugins()
        return name in self._parts

    def __iter__(self) -> Iterator[Part]:
        load_plugins()
        return iter(list(self._parts.values()))

    def names(self) -> list[str]:
        load_plugins()
        return list(self._parts)

    def configured_names(self) -> list[str]:
        """The names of the parts that have a config schema (the config-group options)."""
        return [p.name for p in self if p.config_ref is not None]

    def by_suffix(self, path: str) -> Part | None:
        """The part whose ``suffixes`` extra ends ``path`` (a file of its own format), else ``None``."""
        lower = str(path).lower()
        for part in self:
            if any(lower.endswith(s) for s in part.extra("suffixes", ())):
                return part
        return None


_plugins_loaded = False


def load_plugins() -> None:
    """Call every ``chunk_rerank.parts`` entry point's function, once per process."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True  # first: a plugin's registrations look parts up
    from importlib.metadata import entry_points

    for entry in sorted(entry_points(group=ENTRY_POINTS), key=lambda e: e.name):
        entry.load()()
