"""rl.config: a mapping becomes its schema's instance (defaults filled, groups typed by name, unknown
keys refused), and plain() gives back the JSON a manifest records."""

from __future__ import annotations

import dataclasses
import json

import pytest

from rl.config import plain, typed
from rl.data.config import CollectConfig
from rl.envs.config import GymTaskConfig, MetaWorldTaskConfig, RobotTaskConfig, task_config, task_key
from rerank.config import RerankedPolicyConfig
from rl.policies.config import SB3PolicyConfig, ScriptedPolicyConfig, policy_config

LIFT = {"task": {"name": "lift_cube"}, "policy": {"name": "scripted", "task_name": "lift_cube"}, "out": "x"}


def test_a_mapping_is_typed_with_the_schema_defaults_and_its_groups_by_name():
    cfg = typed(CollectConfig, {**LIFT, "episodes": 3})
    assert isinstance(cfg, CollectConfig) and cfg.episodes == 3 and cfg.workers == CollectConfig.workers
    assert isinstance(cfg.task, RobotTaskConfig) and isinstance(cfg.policy, ScriptedPolicyConfig)
    gym = typed(
        CollectConfig,
        {**LIFT, "task": {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 25}, "policy": {"name": "scripted"}},
    )
    assert isinstance(gym.task, GymTaskConfig) and gym.task.max_episode_steps == 25
    assert gym.policy.task_name == "gym" and gym.policy.task_id == "Pendulum-v1"  # interpolations against the whole config
    mw = typed(CollectConfig, {**LIFT, "task": {"name": "metaworld", "id": "assembly-v3"}})
    assert isinstance(mw.task, MetaWorldTaskConfig) and task_key(mw.task) == "metaworld:assembly-v3"


def test_an_instance_is_returned_as_is():
    cfg = typed(CollectConfig, LIFT)
    assert typed(CollectConfig, cfg) is cfg


@pytest.mark.parametrize(
    "bad, message",
    [
        ({**LIFT, "episods": 3}, "unknown key 'episods': did you mean 'episodes'?"),
        ({**LIFT, "task": {"name": "lift_cube", "idd": 3}}, "unknown key 'task.idd'"),
        (
            {**LIFT, "policy": {"name": "scriptd"}},
            "unknown policy 'scriptd'; the policy names are flow, reranked, sb3, scripted: did you mean 'scripted'?",
        ),
        ({**LIFT, "episodes": 0}, "episodes must be >= 1, got 0"),
        ({**LIFT, "policy": {"name": "sb3"}}, "missing mandatory value: path"),
        ({**LIFT, "policy": {"name": "scripted", "noise": "abc"}}, "Value 'abc' of type 'str' could not be converted to Float"),
        ({**LIFT, "variant_set": "unsen"}, "Invalid value 'unsen', expected one of [seen, unseen]"),
    ],
)
def test_a_bad_mapping_is_one_line_naming_what_is_wrong(bad, message):
    with pytest.raises(ValueError) as e:
        typed(CollectConfig, bad)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_what_is_not_a_config_is_a_type_error():
    with pytest.raises(TypeError, match="expected a CollectConfig or a mapping of its fields, got list"):
        typed(CollectConfig, [1, 2])
    with pytest.raises(TypeError, match="expected a CollectConfig .* got a RobotTaskConfig"):
        typed(CollectConfig, RobotTaskConfig(name="reach"))


def test_plain_is_the_json_a_manifest_records_and_types_back():
    cfg = typed(CollectConfig, {**LIFT, "variant_set": "unseen"})
    d = plain(cfg)
    assert d["variant_set"] == "unseen" and type(d["variant_set"]) is str  # enum members as their strings
    assert d["task"] == {"name": "lift_cube", "shaped_reward": False, "chunk_frame": None, "object_block": None}
    assert json.loads(json.dumps(d)) == d
    assert typed(CollectConfig, d) == cfg


def test_group_configs_type_from_recorded_mappings():
    assert task_config({"name": "gym", "id": "Hopper-v4"}) == GymTaskConfig(id="Hopper-v4")
    assert policy_config({"name": "sb3", "path": "a.zip"}) == SB3PolicyConfig(path="a.zip")
    with pytest.raises(ValueError, match="a task config needs a 'name'"):
        task_config({"id": "Hopper-v4"})
    reranked = policy_config({"name": "reranked", "critic_path": "c.pt", "base": {"name": "scripted", "task_name": "reach"}})
    # a dict field merges over its default, as on the command line (policy.base.noise=0.5 keeps the rest)
    assert isinstance(reranked, RerankedPolicyConfig)
    assert reranked.base == {"name": "scripted", "task_name": "reach", "noise": 1.0, "chunk_len": 16}


def test_config_enums_read_as_their_strings():
    cfg = typed(CollectConfig, LIFT)
    assert f"{cfg.variant_set}" == str(cfg.variant_set) == "seen" == cfg.variant_set
    assert json.dumps(cfg.backend) == '"local"'
    assert dataclasses.replace(cfg, episodes=5).episodes == 5
