"""The policies by name: each one's config schema, its builder from that config, and its loader from a file.

One registration (:mod:`rl.registry`) per policy::

    POLICIES.register("flow", config="rl.policies.flow.config:FlowPolicyConfig", build="rl.policies.loading:build_flow",
                      load="rl.policies.flow:FlowChunkPolicy.load", suffixes=(".pt", ".pth"),
                      mapping="rl.policies.loading:flow_mapping")

* ``config``: the schema ``policy=<name>`` composes, ``name`` its registered name;
* ``build(cfg)``: the :class:`~rl.policies.base.ChunkPolicy` a typed config describes
  (:func:`rl.policies.loading.build_policy` seeds it);
* ``load(path, **kw)`` with ``suffixes``: a policy file :func:`rl.policies.load` opens by its suffix;
* ``mapping(cfg) -> (cfg, check)``: :func:`rl.policies.load`'s shorthands for a plain mapping
  (a required key's message; ``check(policy)`` after building).

``rerank`` registers ``reranked`` (its :class:`~rerank.config.RerankedPolicyConfig`) through the
``chunk_rerank.parts`` entry point. Torch-free and import-free: the schemas and functions are
``"module:attribute"`` references, imported on first use (:mod:`rl.policies.config` looks its
schemas up here).
"""

from __future__ import annotations

from rl.registry import Part, Registry

POLICIES = Registry("policy", group="policy")

POLICIES.register(
    "scripted",
    config="rl.policies.config:ScriptedPolicyConfig",
    build="rl.policies.loading:build_scripted",
    mapping="rl.policies.loading:scripted_mapping",
)
POLICIES.register(
    "flow",
    config="rl.policies.flow.config:FlowPolicyConfig",
    build="rl.policies.loading:build_flow",
    load="rl.policies.flow:FlowChunkPolicy.load",
    suffixes=(".pt", ".pth"),
    mapping="rl.policies.loading:flow_mapping",
)
POLICIES.register(
    "sb3",
    config="rl.policies.config:SB3PolicyConfig",
    build="rl.policies.loading:build_sb3",
    load="rl.policies.sb3:SB3ChunkPolicy.load",
    suffixes=(".zip",),
    mapping="rl.policies.loading:sb3_mapping",
)


def policy_part(name: str) -> Part:
    """The registered policy ``name`` (an unknown one: a ``ValueError`` listing those registered)."""
    return POLICIES.get(name)


def file_policy(path: str) -> Part | None:
    """The policy whose file suffix ``path`` has (``.pt``: flow, ``.zip``: sb3), else ``None``."""
    return POLICIES.by_suffix(path)


def file_suffixes() -> dict[str, tuple[str, ...]]:
    """Each file-loadable policy's suffixes (for an error that lists them)."""
    return {p.name: tuple(p.extra("suffixes")) for p in POLICIES if p.extra("suffixes")}
