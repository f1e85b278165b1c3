"""One source of truth for every setting: the library code restates no schema default, builds no
command's config by hand, and swallows no unknown field.

The scans read the source (``ast``) of every module of ``rl`` and ``rerank``:

* ``x.get("<field>", <literal>)`` where ``<field>`` is a field of any config schema: the schema
  holds that default; the code reads the typed config's attribute instead. Reading a recorded
  JSON file (a manifest, a report) whose older versions lack a key is not a restated default:
  those reads are listed in :data:`RECORDED`, each with the reason.
* a dict literal of a command schema's fields (two strays at most), among them the fields that
  make it that command's (``task`` with ``policy``, ``dataset`` with ``critic``, ...) and two
  more: a hand-built command config, which no schema checks; ``rl.cli.compose`` or ``dataclasses.replace``
  make derived configs.
* a ``**_ignored``-style catch-all parameter: an unknown field must be an error.

And the YAML files of ``configs/`` set only what differs from their schema (the dataclass their
defaults list names first): a key whose composed value is the schema's default, ``???`` where the
schema already says ``MISSING`` included, restates it; the schema's docstring documents it.
"""

from __future__ import annotations

import ast
from dataclasses import fields, is_dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: reads of recorded JSON (not of a config) whose key older files may lack: (module path, key) -> why
RECORDED: dict[tuple[str, str], str] = {
    ("rerank/render.py", "name"): "a dataset manifest's policy, whose name labels the video (imported datasets record none)",
    ("rerank/videos.py", "task"): "an episode recording (not a config); partial recordings carry no task",
    ("rl/data/formats/importing.py", "chunk_len"): "the side data's manifest; -1 (never equal) when an older export lacks it",
    ("rl/data/formats/importing.py", "replan_every"): "the side data's manifest; -1 (never equal) when an older export lacks it",
    ("rl/data/formats/lerobot_meta.py", "task"): "a dataset manifest read for column names",
    ("rl/data/formats/minari.py", "name"): "a dataset manifest's policy, named as Minari's algorithm_name",
    ("rl/data/ray_pool.py", "num_cpus"): "a Ray task's options (Ray's own default of 1 CPU), not a config",
    ("rl/data/table_build.py", "rows"): "a cached decision table's meta.json; -1 (never a row count) when absent",
}
#: dict literals that are keyword arguments of dataclasses.replace over a typed config (checked by its schema):
#: (module path, their keys) -> where they go
REPLACE_KWARGS: dict[tuple[str, tuple[str, ...]], str] = {
    (
        "rerank/demo.py",
        ("backend", "envs_per_worker", "policy", "ray", "seed", "task", "workers"),
    ): "the demo's settings replaced into the composed collect and evaluate configs",
}


def _schemas() -> list[type]:
    from rl import schemas

    schemas.register()  # the entry points' command schemas (rerank's) too
    found: list[type] = []

    def walk(schema: type) -> None:
        if schema in found:
            return
        found.append(schema)
        for f in fields(schema):
            default = f.default_factory() if callable(f.default_factory) else f.default  # type: ignore[misc]
            if is_dataclass(default):
                walk(type(default))

    for table in (*schemas.group_options().values(), schemas.COMMANDS):
        for schema in table.values():
            walk(schema)
    return found


def _field_names() -> set[str]:
    return {f.name for s in _schemas() for f in fields(s)}


def _modules(root: Path = ROOT) -> list[tuple[str, Path]]:
    """``(path relative to root, path)`` of every module of ``rl`` and ``rerank`` under ``root``."""
    return sorted((str(p.relative_to(root)), p) for pkg in ("rl", "rerank") for p in (root / pkg).rglob("*.py"))


def _is_literal(node: ast.AST) -> bool:
    try:
        ast.literal_eval(node)
    except ValueError:
        return False
    return True


def restated_defaults(root: Path = ROOT) -> list[str]:
    names = _field_names()
    found = []
    for rel, path in _modules(root):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "get"
                and len(node.args) == 2
                and isinstance(node.args[0], ast.Constant)
                and node.args[0].value in names
                and _is_literal(node.args[1])
                and (rel, node.args[0].value) not in RECORDED
            ):
                found.append(f"{rel}:{node.lineno}: .get({node.args[0].value!r}, {ast.unparse(node.args[1])})")
    return found


#: the fields that make a dict a given command's config (a dict holding them and two more of its fields)
COMMAND_MARKS = {
    "collect_schema": {"task", "policy"},
    "evaluate_schema": {"task", "policy", "critic_path"},
    "train_critic_schema": {"critic", "dataset"},
    "train_policy_schema": {"policy", "dataset"},
    "improve_schema": {"task", "base", "critic_path"},
    "demo_schema": {"task", "policy"},
    "export_schema": {"dataset", "format"},
    "import_schema": {"format", "path", "out"},
}


def hand_built_configs(root: Path = ROOT) -> list[str]:
    from rl import schemas

    schemas.register()
    found = []
    for rel, path in _modules(root):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Dict):
                continue
            keys = {k.value for k in node.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
            for name, marks in COMMAND_MARKS.items():
                own = {f.name for f in fields(schemas.COMMANDS[name])}
                # (a manifest holds many keys no schema has; a hand-built config, one or two strays at most)
                if (
                    marks <= keys
                    and len(keys & own) >= len(marks) + 2
                    and len(keys - own) <= 2
                    and (rel, tuple(sorted(keys))) not in REPLACE_KWARGS
                ):
                    found.append(f"{rel}:{node.lineno}: a hand-built {name.removesuffix('_schema')} config {sorted(keys)}")
                    break
    return found


def catch_all_parameters(root: Path = ROOT) -> list[str]:
    found = []
    for rel, path in _modules(root):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                and node.args.kwarg is not None
                and node.args.kwarg.arg.lstrip("_") in ("ignored", "unused")
            ):
                found.append(f"{rel}:{node.lineno}: {node.name}(**{node.args.kwarg.arg})")
    return found


def test_the_scans_find_what_they_look_for(tmp_path):
    """The scans are not vacuous: a module with each pattern is found."""
    (tmp_path / "rl").mkdir()
    (tmp_path / "rl" / "probe.py").write_text(
        'def f(cfg, **_ignored):\n    return cfg.get("episodes", 200), {"task": 1, "policy": 2, "episodes": 3, "seed": 0}\n'
    )
    assert restated_defaults(tmp_path) == ["rl/probe.py:2: .get('episodes', 200)"]
    assert hand_built_configs(tmp_path) == ["rl/probe.py:2: a hand-built collect config ['episodes', 'policy', 'seed', 'task']"]
    assert catch_all_parameters(tmp_path) == ["rl/probe.py:1: f(**_ignored)"]


@pytest.mark.parametrize("scan", [restated_defaults, hand_built_configs, catch_all_parameters])
def test_library_code_has_none(scan):
    found = scan()
    assert not found, "\n".join(found)


def test_recorded_reads_still_exist():
    """Every allowed read of recorded JSON is still in its module (a stale entry would hide a new one)."""
    for (rel, key), why in RECORDED.items():
        assert f'.get("{key}", ' in (ROOT / rel).read_text(), (
            f"{rel}: no .get({key!r}, ...) any more ({why}); drop it from RECORDED"
        )


def _yaml_schema(path: Path, configs: Path) -> type:
    """The schema ``path``'s defaults list names first: a command's (``collect_schema``) or, in a
    group folder (``task/``), that group's option (``robot_schema``)."""
    from omegaconf import OmegaConf

    from rl import schemas

    schemas.register()
    defaults = OmegaConf.load(path).get("defaults") or []
    first = defaults[0] if defaults else None
    assert isinstance(first, str), f"{path}: the defaults list must name the schema first, got {first!r}"
    group = path.parent.relative_to(configs).as_posix()
    table = schemas.COMMANDS if group == "." else schemas.group_options().get(group, {})
    assert first in table, f"{path}: {first!r} is not a schema of {'the commands' if group == '.' else group}"
    return table[first]


def _leaf_keys(node, prefix: str = "") -> list[str]:
    """The dotted keys of ``node``'s leaves, a non-empty mapping's keys one by one (a list is a leaf)."""
    from omegaconf import DictConfig

    keys = []
    for key in node.keys():
        sub = node._get_node(key)
        if isinstance(sub, DictConfig) and not (sub._is_none() or sub._is_missing() or sub._is_interpolation()) and len(sub):
            keys += _leaf_keys(sub, f"{prefix}{key}.")
        else:
            keys.append(f"{prefix}{key}")
    return keys


def _raw(cfg, key: str):
    """The value at ``key`` as it stands, unresolved (``${task.name}``, ``???``), with its type
    (an enum member, a float), or ``None`` where ``cfg`` has no such key."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    node = cfg
    for part in key.split("."):
        node = node._get_node(part) if isinstance(node, DictConfig) else None
        if node is None:
            return None
    if isinstance(node, (DictConfig, ListConfig)) and not (node._is_none() or node._is_missing() or node._is_interpolation()):
        value = OmegaConf.to_container(node, resolve=False)
    else:
        value = node._value()
    return (type(node).__name__, type(value).__name__, repr(value))


def restated_yaml_defaults(configs: Path = ROOT / "configs") -> list[str]:
    """``file:key`` of every key of a YAML under ``configs`` whose value, merged over its schema as
    Hydra composes it, is the schema's own default (the defaults list and ``hydra:`` aside)."""
    from omegaconf import OmegaConf

    found = []
    for path in sorted(configs.rglob("*.yaml")):
        schema = OmegaConf.structured(_yaml_schema(path, configs))
        own = OmegaConf.load(path)
        for key in ("defaults", "hydra"):
            own.pop(key, None)
        merged = OmegaConf.merge(schema, own)
        for key in _leaf_keys(own):
            if _raw(merged, key) == _raw(schema, key):
                found.append(f"{path.relative_to(configs).as_posix()}:{key} (= {_raw(own, key)[2]})")
    return found


def test_the_yaml_scan_finds_restated_defaults(tmp_path):
    """The YAML scan is not vacuous: restated defaults are found, leaf by leaf, and a value that
    differs (a task's ``name`` over ``MISSING``, a longer ``n``) is not."""
    (tmp_path / "task").mkdir()
    (tmp_path / "evaluate.yaml").write_text(
        "defaults:\n  - evaluate_schema\n  - _self_\ncritic_path: ???\n"
        "episodes: 200\nn: [2, 4]\nbranched:\n  states: 50\n  n: 8\n"
        "video:\n  fps: 15\nhydra:\n  job:\n    chdir: false\n"
    )
    (tmp_path / "task" / "reach.yaml").write_text("defaults:\n  - robot_schema\n  - _self_\nname: reach\nshaped_reward: false\n")
    assert [f.split(" ")[0] for f in restated_yaml_defaults(tmp_path)] == [
        "evaluate.yaml:critic_path",
        "evaluate.yaml:episodes",
        "evaluate.yaml:branched.states",
        "evaluate.yaml:video.fps",
        "task/reach.yaml:shaped_reward",
    ]


def test_yaml_files_restate_no_schema_default():
    found = restated_yaml_defaults()
    assert not found, (
        "these YAML keys restate their schema's default (drop them; the schema's docstring documents them):\n" + "\n".join(found)
    )
