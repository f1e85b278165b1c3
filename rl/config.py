"""Typed configs: the schema dataclasses of :mod:`rl.schemas` are the library's API.

A command's run function takes its schema's instance (``collect(cfg: CollectConfig)``); the
command line gives it one (:func:`rl.cli.hydra_command` composes, checks, then
``OmegaConf.to_object``), library callers get one from :func:`rl.cli.compose`, from a schema's
constructor or from ``dataclasses.replace``. Where a config arrives as a mapping (a user's dict, a
config recorded in a manifest or a checkpoint), :func:`typed` turns it into the schema's instance
with the schema's defaults for what it leaves out, and refuses a key the schema lacks: an unknown
field is an error everywhere, not only on the command line. :func:`plain` is the way back, for
JSON: the dict a manifest, a report or a checkpoint records.

A schema declares what its types cannot say as class variables: ``AT_LEAST``, the least value of
each integer size (:func:`check`), and ``GROUPS``, for each config-group field (``task``,
``policy``, ``critic``), the function from an option's ``name`` to its schema (:func:`typed`).

A shared leaf, torch-free (OmegaConf and :mod:`rl.suggest` only): every layer's config module and
the commands' front door import it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import is_dataclass
from typing import Any, TypeVar

T = TypeVar("T")


def typed(schema: type[T], value: Any) -> T:
    """``value`` as an instance of the dataclass ``schema``.

    * an instance of ``schema``: returned as is;
    * a mapping or an OmegaConf ``DictConfig``: merged over the schema's defaults and checked
      (:func:`check`: no key the schema lacks, sizes at least their bound). A config-group field
      given as a mapping takes the schema its ``name`` selects (``schema.GROUPS``), so
      ``{"task": {"name": "gym", "id": "Pendulum-v1"}}`` is checked against the gym task's schema.

    Interpolations (``${task.name}``) resolve against the whole config; a mistake is a one-line
    ``ValueError`` naming the key.
    """
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(value, schema):
        return value
    if is_dataclass(value) and not isinstance(value, type):
        raise TypeError(f"expected a {schema.__name__} (or a mapping of its fields), got a {type(value).__name__}")
    if not isinstance(value, (Mapping, DictConfig)):
        raise TypeError(f"expected a {schema.__name__} or a mapping of its fields, got {type(value).__name__}")
    try:
        node = OmegaConf.structured(schema)
        given = value if isinstance(value, DictConfig) else OmegaConf.create(_plain_mapping(value))
        _type_groups(schema, node, given)
        _whole_mappings(node, given)
        merged = OmegaConf.merge(node, given)
        check(merged)
        out = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        raise ValueError(f"{schema.__name__}: {explain_omegaconf_error(e)}") from e
    return out  # type: ignore[return-value]


def _type_groups(schema: type, node: Any, given: Any) -> None:
    """Give every config-group field of ``node`` that ``given`` sets by ``name`` its option's schema
    (``schema.GROUPS``; a reranked policy's ``base`` is no group field and stays a mapping)."""
    from omegaconf import DictConfig, OmegaConf

    for group, schema_of in getattr(schema, "GROUPS", {}).items():
        if group not in given:
            continue
        sub = given[group]
        if isinstance(sub, DictConfig) and "name" in sub and not OmegaConf.is_missing(sub, "name"):
            node[group] = OmegaConf.structured(schema_of(str(sub["name"])))


def _whole_mappings(node: Any, given: Any) -> None:
    """A field typed ``Any`` whose default mapping names one kind (a reranked policy's ``base``,
    ``name: scripted``) and that ``given`` sets to a mapping naming another (``name: sb3``) takes
    that mapping whole: merged, the other kind would keep the default's keys. A mapping of the
    default's kind (or naming none) is merged over it, as on the command line."""
    from omegaconf import DictConfig, OmegaConf

    for key in given.keys():
        if key not in node.keys():
            continue  # a key the schema lacks: the merge refuses it
        sub, default = given._get_node(key), node._get_node(key)
        if not isinstance(sub, DictConfig) or not isinstance(default, DictConfig) or sub._is_missing() or sub._is_none():
            continue
        if OmegaConf.get_type(default) is dict and default._metadata.ref_type is Any:
            if "name" in sub and "name" in default and sub["name"] != default["name"]:
                node[key] = {}
        elif is_dataclass(OmegaConf.get_type(default)):
            _whole_mappings(default, sub)


def _plain_mapping(value: Mapping) -> dict:
    """A mapping whose values may hold schema instances (a typed task inside a dict) as plain containers."""
    out: dict = {}
    for k, v in value.items():
        if is_dataclass(v) and not isinstance(v, type):
            out[k] = plain(v)
        elif isinstance(v, Mapping):
            out[k] = _plain_mapping(v)
        else:
            out[k] = v
    return out


def plain(cfg: Any) -> Any:
    """A typed config (or any value holding them) as plain JSON-ready containers: enum members as
    their strings, interpolations resolved. A mapping or list is converted item by item."""
    from enum import Enum

    from omegaconf import OmegaConf

    if is_dataclass(cfg) and not isinstance(cfg, type):
        return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True, enum_to_str=True)
    if isinstance(cfg, Mapping):
        return {k: plain(v) for k, v in cfg.items()}
    if isinstance(cfg, (list, tuple)):
        return [plain(v) for v in cfg]
    return cfg.value if isinstance(cfg, Enum) else cfg


# ----------------------------------------------------------------------------- checks
def bounds_of(schema: type) -> dict[str, int]:
    """The ``AT_LEAST`` bounds of ``schema``, its bases' included (the subclass's win)."""
    out: dict[str, int] = {}
    for cls in reversed(schema.__mro__):
        out.update(cls.__dict__.get("AT_LEAST", {}))
    return out


def check(cfg: Any, prefix: str = "") -> None:
    """Check a composed config (an OmegaConf ``DictConfig``) for what its types cannot say; a
    ``ValueError`` names the first problem.

    * a key its schema does not know: Hydra's ``+key=value`` adds one even to a structured
      config (it opens the node for the addition), so ``+episods=10`` would otherwise run with
      the default ``episodes``; it is refused like the typo ``episods=10``, with a close match.
      Nodes that are plain dicts (``ray.resources_per_worker``, ``train.overrides``) take any key.
    * a size below its bound (``AT_LEAST``): ``episodes must be >= 1, got 0``.
    """
    from dataclasses import fields

    from omegaconf import DictConfig, ListConfig, OmegaConf

    schema = OmegaConf.get_type(cfg)
    if isinstance(schema, type) and is_dataclass(schema):
        known = [f.name for f in fields(schema)]
        present = set(cfg.keys())  # (`in` is False for a mandatory ??? value; keys() holds it)
        for key in cfg.keys():
            if key not in known:
                raise ValueError(unknown_key(str(key), known, prefix))
        for name in known:  # ~key deletes one: the command would fail on it later, in the middle of its work
            if name not in present:
                raise ValueError(f"{prefix}{name} cannot be removed (~{prefix}{name}): the command reads it; set it instead")
        bounds = bounds_of(schema)
        unknown_bounds = sorted(set(bounds) - set(known))
        if unknown_bounds:  # a renamed field must not drop its check silently
            raise RuntimeError(f"{schema.__name__}.AT_LEAST names {unknown_bounds}, which it has no field for")
        for name, low in bounds.items():
            if OmegaConf.is_missing(cfg, name) or cfg[name] is None:
                continue
            value = cfg[name]
            items = list(enumerate(value)) if isinstance(value, ListConfig) else [(None, value)]
            for i, item in items:
                if isinstance(item, int) and not isinstance(item, bool) and item < low:
                    where = f"{prefix}{name}" + (f"[{i}]" if i is not None else "")
                    raise ValueError(f"{where} must be >= {low}, got {item}")
    for key in cfg.keys():
        if not OmegaConf.is_missing(cfg, key) and isinstance(cfg[key], DictConfig):
            check(cfg[key], f"{prefix}{key}.")


def unknown_key(key: str, known: list[str], prefix: str = "") -> str:
    """The one-line message for a key ``prefix + key`` its node does not hold: a close match, else the valid keys."""
    from rl.suggest import did_you_mean

    hint = did_you_mean(key, known, prefix)
    if hint:
        return f"unknown key '{prefix}{key}': {hint}"
    if not known:  # a plain dict left empty (train.overrides: {}): a key is added to it with +
        return (
            f"unknown key '{prefix}{key}': {prefix.rstrip('.') or 'the config'} holds no keys; add one with '+{prefix}{key}=...'"
        )
    where = f" of {prefix.rstrip('.')}" if prefix else ""
    return f"unknown key '{prefix}{key}'; the valid keys{where} are {', '.join(sorted(known))}"


def explain_omegaconf_error(error: Exception) -> str:
    """One line for an OmegaConf error: an unknown key with a close match, else OmegaConf's reason
    without the ``full_key:`` / ``object_type=`` lines it appends."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    if isinstance(error, (ConfigAttributeError, ConfigKeyError)) and getattr(error, "key", None) is not None:
        key, full = str(error.key), str(error.full_key or error.key)
        prefix = full[: -len(key)] if full.endswith(key) else ""
        return unknown_key(key, keys_of(error), prefix)
    lines = (getattr(error, "msg", None) or str(error)).splitlines()
    return one_line("\n".join(line for line in lines if not _CONTEXT_LINE.match(line)))


def keys_of(error: Any) -> list[str]:
    """The keys of the node an OmegaConf key error is about: the node's own, else its schema's fields."""
    from dataclasses import fields

    node = getattr(error, "parent_node", None)
    if node is not None and hasattr(node, "keys"):
        return [str(k) for k in node.keys()]
    schema = getattr(error, "object_type", None)
    return [f.name for f in fields(schema)] if isinstance(schema, type) and is_dataclass(schema) else []


_CONTEXT_LINE = re.compile(r"\s*(full_key:|object_type=|reference_type=)")


def one_line(message: str) -> str:
    """A multi-line message joined into one line (its blank lines and indentation dropped)."""
    return "; ".join(line.strip() for line in message.splitlines() if line.strip())
