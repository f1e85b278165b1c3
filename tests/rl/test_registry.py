"""The parts registries (:mod:`rl.registry`): lookup, errors, lazy builders, and a part registered
in-process becoming a config-group option."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import pytest

from rl.registry import Registry, resolve


def test_a_part_is_found_by_name_and_an_unknown_name_lists_the_registered_ones():
    reg = Registry("widget")
    reg.register("sprocket", build=lambda x: x * 2, teeth=12)
    part = reg.get("sprocket")
    assert part.build(21) == 42 and part.extra("teeth") == 12 and "sprocket" in reg and reg.names() == ["sprocket"]
    with pytest.raises(ValueError, match=r"unknown widget 'sprockt'; registered: \['sprocket'\]; did you mean 'sprocket'\?"):
        reg.get("sprockt")


def test_a_name_is_registered_once_unless_replaced():
    reg = Registry("widget")
    reg.register("cog", build=int)
    with pytest.raises(ValueError, match="already registered"):
        reg.register("cog", build=float)
    assert reg.register("cog", build=float, replace=True).build("2.5") == 2.5
    reg.unregister("cog")
    assert "cog" not in reg


def test_a_module_reference_is_imported_only_when_first_used():
    reg = Registry("widget")
    reg.register("lazy", build="json:dumps", load="json:loads")
    assert reg.get("lazy").build({"a": 1}) == '{"a": 1}' and reg.get("lazy").load("[2]") == [2]
    assert resolve("os.path:join")("a", "b").endswith("b")
    with pytest.raises(ValueError, match="module:attribute"):
        resolve("not-a-reference")
    with pytest.raises(ValueError, match="only loaded"):
        Registry("widget").register("x", load=len).build()


def test_looking_up_the_shipped_parts_loads_neither_torch_nor_mujoco():
    code = (
        "import sys; from rl.critics.registry import CRITICS; from rl.policies.registry import POLICIES; "
        "from rl.envs.families import TASK_FAMILIES; "
        "print(sorted(CRITICS.names()), sorted(POLICIES.names()), sorted(TASK_FAMILIES.names()), "
        "'torch' in sys.modules, 'mujoco' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == (
        "['cql_latent', 'mc', 'random', 'sb3_q'] ['flow', 'reranked', 'sb3', 'scripted'] "
        "['gym', 'metaworld', 'robot'] False False"
    )  # rerank's parts came through its entry point


def test_a_critic_registered_in_process_is_a_config_option_of_the_commands():
    from rl.cli import compose
    from rl.critics.config import CriticConfig
    from rl.critics.registry import CRITICS

    @dataclass
    class StubConfig(CriticConfig):
        name: str = "stub_critic"
        depth: int = 3

    CRITICS.register("stub_critic", config=StubConfig, build=lambda cfg, layout: None, train=lambda *a: None)
    try:
        cfg = compose("train_critic", ["dataset=somewhere", "critic=stub_critic", "critic.depth=5"])
        assert isinstance(cfg.critic, StubConfig) and cfg.critic.depth == 5
        with pytest.raises(ValueError, match="depht"):
            compose("train_critic", ["dataset=somewhere", "critic=stub_critic", "critic.depht=5"])
    finally:
        CRITICS.unregister("stub_critic")
