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
imports ``rerank``). What types cannot say is checked by :func:`rl.config.check`.

Torch-free: a command answers ``--help`` or a config error without loading the stack (:mod:`rl.cli`).
"""

from __future__ import annotations

from rl.critics.config import CQLLatentConfig, MCConfig
from rl.critics.train_config import TrainCriticConfig
from rl.data.config import CollectConfig, TrainPolicyConfig
from rl.data.formats.config import ExportConfig, ImportConfig
from rl.envs.config import GymTaskConfig, MetaWorldTaskConfig, RobotTaskConfig
from rl.policies.config import FlowPolicyConfig, RerankedPolicyConfig, SB3PolicyConfig, ScriptedPolicyConfig

#: the entry-point group through which other packages (``rerank``) add their command schemas
ENTRY_POINTS = "chunk_rerank.schemas"

GROUPS: dict[str, dict[str, type]] = {
    "task": {"robot_schema": RobotTaskConfig, "gym_schema": GymTaskConfig, "metaworld_schema": MetaWorldTaskConfig},
    "policy": {"scripted_schema": ScriptedPolicyConfig, "flow_schema": FlowPolicyConfig, "sb3_schema": SB3PolicyConfig,
               "reranked_schema": RerankedPolicyConfig},
    "critic": {"mc_schema": MCConfig, "cql_latent_schema": CQLLatentConfig},
}
#: the commands' schemas by ConfigStore name; :func:`register` adds the entry points' (rerank-eval, ...)
COMMANDS: dict[str, type] = {"collect_schema": CollectConfig, "train_critic_schema": TrainCriticConfig,
                             "train_policy_schema": TrainPolicyConfig, "export_schema": ExportConfig,
                             "import_schema": ImportConfig}


def is_schema_option(name: str) -> bool:
    """Whether ``name`` is one of these schemas' entries in a config group (``task/robot_schema``):
    an implementation detail of the defaults lists, never an option to offer a user."""
    return name.endswith("_schema")


_registered = False


def register() -> None:
    """Store every schema in Hydra's ConfigStore, the entry points' included (idempotent: the
    second call does nothing)."""
    global _registered
    if _registered:  # a module of several commands (rerank.commands) registers once
        return
    from importlib.metadata import entry_points

    from hydra.core.config_store import ConfigStore

    for entry in entry_points(group=ENTRY_POINTS):
        COMMANDS.update(entry.load()())
    cs = ConfigStore.instance()
    for group, nodes in GROUPS.items():
        for name, node in nodes.items():
            cs.store(group=group, name=name, node=node)
    for name, node in COMMANDS.items():
        cs.store(name=name, node=node)
    _registered = True
