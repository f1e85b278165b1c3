"""The critics by name: each one's config schema, its network, its checkpoint loader and its trainer.

A critic is one registration (:mod:`rl.registry`)::

    CRITICS.register("mc", config="rl.critics.config:MCConfig", build="rl.critics.mc:MCCritic",
                     load="rl.critics.mc:MCCritic.from_checkpoint", train="rl.critics.train_mc:fit_mc")

* ``config``: the schema ``critic=<name>`` composes (a subclass of
  :class:`~rl.critics.config.CriticConfig`, ``name`` its registered name);
* ``build(cfg, layout)``: an untrained critic (an :class:`~rl.critics.offline.OfflineCritic`);
* ``load(ckpt)``: the critic a checkpoint dict holds (:func:`rl.critics.load` reads the file and
  picks the part by the checkpoint's ``critic`` name);
* ``train(critic, cfg, table, train_rows, val_rows, device, loop, stats_rows)``: fit the built
  critic on rows of a decision table (:func:`rl.critics.train.train_critic_stream` does the rest:
  typing, layout, seeding, metrics);
* ``required_keys``: the decision-table keys its trainer reads beyond state, chunk and return.

Critics that are not trained files but scorers made for one evaluation register ``scorer(base,
seed)`` instead (``sb3_q``: an SB3 base's own Q networks; rerank adds ``random``); ``suffixes``
lets a file of another format name its critic (an SB3 agent's ``.zip``); ``scores_offline``: an
evaluation may use it as its critic (it has a layout to check and scores recorded decisions).

Torch-free and import-free: every schema and function is a ``"module:attribute"`` reference,
imported on first use (:mod:`rl.critics.config` looks its variants up here).
"""

from __future__ import annotations

from typing import Any

from rl import keys
from rl.registry import Part, Registry

CRITICS = Registry("critic", group="critic")

CRITICS.register(
    "mc",
    config="rl.critics.config:MCConfig",
    build="rl.critics.mc:MCCritic",
    load="rl.critics.mc:MCCritic.from_checkpoint",
    train="rl.critics.train_mc:fit_mc",
)
CRITICS.register(
    "cql_latent",
    config="rl.critics.config:CQLLatentConfig",
    build="rl.critics.latent:LatentPlanCritic",
    load="rl.critics.latent:LatentPlanCritic.from_checkpoint",
    train="rl.critics.train_latent:fit_latent",
    required_keys=(keys.REWARD_K, keys.EXEC_LEN, keys.DONE_K, keys.EPISODE, keys.DECISION_T, keys.NEXT_STATE),
)
CRITICS.register(
    "sb3_q",
    load="rl.critics.sb3_q:SB3QCritic.load",
    scorer="rl.critics.sb3_q:base_q_critic",
    suffixes=(".zip",),
    scores_offline=True,
)


def critic_part(name: str) -> Part:
    """The registered critic ``name`` (an unknown name: a ``ValueError`` listing the registered ones)."""
    return CRITICS.get(name)


def trained_critics() -> list[str]:
    """The critics ``rerank-train-critic`` can train: those with a config and a trainer."""
    return [p.name for p in CRITICS if p.config_ref is not None and p.extra("train") is not None]


def scorer_names() -> list[str]:
    """The critics an evaluation makes instead of loading a file (``critic_path=sb3_q``)."""
    return [p.name for p in CRITICS if p.extra("scorer") is not None]


def file_part(path: str) -> Part | None:
    """The critic whose own file format ``path``'s suffix names (``.zip``: ``sb3_q``), else ``None``
    (a critic checkpoint, which names its critic inside)."""
    return CRITICS.by_suffix(path)


def make_scorer(name: str, base: Any, seed: int) -> Any:
    """The scorer critic ``name`` for the base policy ``base`` (``sb3_q``: its Q networks)."""
    return critic_part(name).function("scorer")(base, seed)
