"""Behaviour-cloning rows: step windows carry their episode's outcome, whatever its episode id;
``rerank-train-policy``'s library path takes the command's typed config or a mapping of its fields."""

import json

import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.cli import compose
from rl.config import plain
from rl.data.config import TrainPolicyConfig
from rl.data.imitation import BCRule, step_windows, train_policy_from_config
from tests.rl.synthetic_decisions import make_decisions, write_dataset


def _steps(episodes: list[int], lengths: list[int], succeeded: set[int]) -> TensorDict:
    ep = torch.cat([torch.full((n,), e) for e, n in zip(episodes, lengths)])
    success = torch.cat([torch.tensor([False] * (n - 1) + [e in succeeded]) for e, n in zip(episodes, lengths)])
    n = ep.shape[0]
    target = torch.arange(n, dtype=torch.float32)[:, None].expand(n, 16).clone()
    return TensorDict(
        {
            keys.OBS: TensorDict({"state": torch.zeros(n, 3)}, batch_size=[n]),
            keys.TARGET: target,
            keys.EPISODE: ep,
            keys.VARIANT: torch.zeros(n, dtype=torch.long),
            "next": TensorDict({"success": success[:, None]}, batch_size=[n]),
        },
        batch_size=[n],
    )


def test_windows_stop_at_their_episode_and_carry_its_success_for_union_sized_ids():
    # a union offsets each dataset's ids by 1e9 per part: rows must not allocate a slot per possible id
    ids = [3, 500_000_000_002]
    rows = step_windows(_steps(ids, [5, 4], succeeded={500_000_000_002}), chunk_len=3)
    assert rows.get(keys.SUCCESS).tolist() == [False] * 5 + [True] * 4
    chunk = rows.get(keys.CHUNK)[:, :, 0]
    assert chunk[3].tolist() == [3, 4, 4] and chunk[4].tolist() == [4, 4, 4]  # the last target repeated, never the next episode's
    assert chunk[5].tolist() == [5, 6, 7] and chunk[8].tolist() == [8, 8, 8]


def test_an_unknown_key_in_a_mapping_is_refused_before_any_work():
    with pytest.raises(ValueError, match=r"^TrainPolicyConfig: unknown key 'row': did you mean 'rows'\?$"):
        train_policy_from_config({"policy": {"name": "flow"}, "dataset": "no/such/data", "row": "steps"})
    with pytest.raises(ValueError, match=r"^TrainPolicyConfig: unknown key 'policy.hiden': did you mean 'policy.hidden'\?$"):
        train_policy_from_config({"policy": {"name": "flow", "hiden": 8}, "dataset": "no/such/data"})
    with pytest.raises(ValueError, match=r"^TrainPolicyConfig: unknown key 'bc.filtr': did you mean 'bc.filter'\?$"):
        train_policy_from_config({"policy": {"name": "flow"}, "dataset": "no/such/data", "bc": {"filtr": "success"}})
    with pytest.raises(ValueError, match=r"^rerank-train-policy trains policy=flow; got policy='scripted'$"):
        train_policy_from_config({"policy": {"name": "scripted"}, "dataset": "no/such/data"})


def test_the_bc_rule_of_a_typed_config():
    def rule(*overrides: str) -> BCRule:
        return BCRule.from_config(compose("train_policy", ["policy=flow", "dataset=unused", *overrides]))

    assert rule() == BCRule() and type(rule().filter) is str
    assert rule("success_only=true") == BCRule(filter="success")
    assert rule("bc.filter=top_fraction", "bc.top_fraction=0.25", "bc.weighting=exp_return", "bc.beta=2") == BCRule(
        filter="top_fraction", top_fraction=0.25, weighting="exp_return", beta=2.0
    )
    with pytest.raises(ValueError, match=r"success_only=true contradicts bc.filter='top_fraction'"):
        rule("success_only=true", "bc.filter=top_fraction")


def test_the_typed_config_and_its_mapping_train_the_same_policy(tmp_path):
    data = write_dataset(tmp_path / "data", make_decisions(16, seed=3))
    cfg = compose(
        "train_policy",
        [
            f"dataset={data}",
            "policy=flow",
            "policy.epochs=1",
            "policy.hidden=16",
            "policy.blocks=1",
            "policy.device=cpu",
            "seed=2",
            "val_fraction=0.25",
            "progress=false",
            "torch_threads=1",
            f"out={tmp_path / 'typed'}",
        ],
    )
    assert isinstance(cfg, TrainPolicyConfig)
    typed_path, typed_metrics = train_policy_from_config(cfg)
    mapping = {**plain(cfg), "out": str(tmp_path / "mapping")}
    path, metrics = train_policy_from_config(mapping)
    written = json.loads((tmp_path / "typed" / "metrics.json").read_text())
    assert written["command_config"] == plain(cfg) and written["command_config"]["rows"] == "decisions"
    assert metrics["command_config"] == mapping and metrics["config"] == typed_metrics["config"]
    assert metrics["config"]["seed"] == 2 and not {"name", "checkpoint"} & set(metrics["config"])  # the flow's own fields
    a, b = torch.load(typed_path, weights_only=False), torch.load(path, weights_only=False)
    assert a["config"] == b["config"] == metrics["config"]
    assert all(torch.equal(a["state"][k], b["state"][k]) for k in a["state"])
