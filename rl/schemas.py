"""Every command's and config group's schema in Hydra's ConfigStore (a command module).

Each YAML file in ``configs/`` names its schema first in its defaults list (``collect_schema``,
``task/robot_schema``, ``critic/mc_schema``, ...), so composing a command's config checks every
key and value against these dataclasses: an unknown key or a value outside a choice
(``critic.loss=hl_guass``, ``variant_set=unsen``) fails before anything runs, with the valid
choices in the message. The schemas live beside what they configure: tasks in
:mod:`rl.envs.config`, policies in :mod:`rl.policies.config`, collection and behaviour cloning in
:mod:`rl.data.config`, export and import in :mod:`rl.data.formats.config`, critics in
:mod:`rl.critics.config` and :mod:`rl.critics.train_config`; ``rerank``'s commands in
:mod:`rerank.config`, found through the ``chunk_rerank.schemas`` entry point (``rl`` never
imports ``rerank``). The config-group options are the registered parts' schemas (task families,
policies, critics: :mod:`rl.registry`), so a part another package registers is an option too.
What types cannot say is checked by :func:`rl.config.check`.

Torch-free: a command answers ``--help`` or a config error without loading the stack (:mod:`rl.cli`).
"""

from __future__ import annotations

from rl.critics.train_config import TrainCriticConfig
from rl.data.config import CollectConfig, TrainPolicyConfig
from rl.data.formats.config import ExportConfig, ImportConfig

#: the entry-point group through which other packages (``rerank``) add their command schemas
ENTRY_POINTS = "chunk_rerank.schemas"

#: the commands' schemas by ConfigStore name; :func:`register` adds the entry points' (rerank-eval, ...)
COMMANDS: dict[str, type] = {
    "collect_schema": CollectConfig,
    "train_critic_schema": TrainCriticConfig,
    "train_policy_schema": TrainPolicyConfig,
    "export_schema": ExportConfig,
    "import_schema": ImportConfig,
}


def registries() -> list:
    """The registries whose parts are config-group options: task families, policies, critics."""
    from rl.critics.registry import CRITICS
    from rl.envs.families import TASK_FAMILIES
    from rl.policies.registry import POLICIES

    return [TASK_FAMILIES, POLICIES, CRITICS]


def group_options() -> dict[str, dict[str, type]]:
    """Every registered part's schema as its config group's ``<name>_schema`` option (what a YAML
    file's defaults list names first): ``{"task": {"robot_schema": RobotTaskConfig, ...}, ...}``."""
    return {r.group: {f"{p.name}_schema": p.config for p in r if p.config is not None} for r in registries()}


def is_schema_option(name: str) -> bool:
    """Whether ``name`` is one of these schemas' entries in a config group (``task/robot_schema``):
    an implementation detail of the defaults lists, never an option to offer a user."""
    return name.endswith("_schema")


def _has_yaml(group: str, name: str) -> bool:
    """Whether ``configs/<group>/<name>.yaml`` ships with this package."""
    from importlib.resources import files

    return files("rl.configs").joinpath(group, f"{name}.yaml").is_file()


_stored: set[tuple[str, str]] = set()  # (group, part name) of every part option stored
_commands_stored = False


def register() -> None:
    """Store every schema in Hydra's ConfigStore, the entry points' included. A registered part with
    no YAML file of its own (another package's critic or policy) is also stored as the option
    ``<group>=<name>``, with its schema's defaults, unless it says ``option=False`` (the robot task
    family: its tasks are the options). Each call stores what the last did not (a part registered
    in between: a test's toy critic); the rest is done once."""
    global _commands_stored
    from importlib.metadata import entry_points

    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    if not _commands_stored:  # a module of several commands (rerank.commands) registers once
        for entry in entry_points(group=ENTRY_POINTS):
            COMMANDS.update(entry.load()())
        for name, node in COMMANDS.items():
            cs.store(name=name, node=node)
        _commands_stored = True
    for registry in registries():
        for part in registry:
            if part.config is None or (registry.group, part.name) in _stored:
                continue
            cs.store(group=registry.group, name=f"{part.name}_schema", node=part.config)
            if part.extra("option", True) and not _has_yaml(registry.group, part.name):
                cs.store(group=registry.group, name=part.name, node=part.config)
            _stored.add((registry.group, part.name))
