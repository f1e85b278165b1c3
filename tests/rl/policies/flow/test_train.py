"""train_flow: the held-out loss falls; the config composes from the policy group and refuses bad values."""

import pytest
import torch
from tensordict import TensorDict

from rl.cli import compose
from rl.config import plain
from rl.policies.flow.config import FlowPolicyConfig
from rl.policies.flow import FlowConfig, train_flow


def test_val_loss_decreases(trained):
    _, m, _, _ = trained
    assert len(m["train_loss"]) == len(m["val_loss"]) == 60
    assert m["val_loss"][-1] < 0.5 * m["initial_val_loss"] and m["val_loss"][-1] < m["val_loss"][0]


def test_the_policy_group_composes_the_flow_config_defaults():
    cfg = compose("train_policy", ["policy=flow", "dataset=unused"]).policy
    assert type(cfg) is FlowPolicyConfig
    assert cfg.name == "flow" and cfg.checkpoint is None and cfg.temperature == 1.0
    fields = {k: v for k, v in plain(cfg).items() if k not in ("name", "checkpoint")}
    assert FlowConfig.from_mapping(plain(cfg)) == FlowConfig() and set(fields) == set(FlowConfig.__dataclass_fields__)
    flow = FlowConfig.of(cfg)  # the flow's own fields, without the policy group's name and checkpoint
    assert type(flow) is FlowConfig and flow == FlowConfig() and FlowConfig.of(flow) is flow
    with pytest.raises(ValueError, match=r"expected one of \[sample, velocity\]"):
        compose("train_policy", ["policy=flow", "dataset=unused", "policy.prediction=vel"])


def test_config_errors():
    with pytest.raises(ValueError, match="chunk_frame must be one of"):
        FlowConfig(chunk_frame="delta")
    with pytest.raises(ValueError, match="object_block"):
        FlowConfig(chunk_frame="object")
    with pytest.raises(ValueError, match="unknown FlowConfig keys"):
        FlowConfig.from_mapping({"name": "flow", "hiden": 3})
    s = torch.rand(16, 2)
    td = TensorDict({"observation": TensorDict({"state": s}, [16]), "chunk": torch.rand(16, 2, 16)}, [16])
    with pytest.raises(ValueError, match="relative"):  # no pose in the data: no tool to be relative to
        train_flow(FlowConfig(chunk_frame="relative", epochs=1, device="cpu"), td, progress=False)


def test_the_policy_groups_config_trains_as_its_flow_fields(tmp_path):
    from rl.policies.flow import FlowChunkPolicy

    cfg = FlowPolicyConfig(hidden=16, blocks=1, epochs=1, device="cpu", checkpoint="not_read.pt")
    policy, m = train_flow(cfg, *_rows(32), progress=False, task="synthetic")
    assert type(policy.cfg) is FlowConfig and not {"name", "checkpoint"} & set(m["config"])
    assert FlowChunkPolicy.load(policy.save(tmp_path / "flow.pt")).cfg == policy.cfg  # the checkpoint loads as before


# ----------------------------------------------------------------------------- fine-tuning and weights
def test_fine_tuning_starts_from_the_trained_policy_and_keeps_its_normalisers(trained):
    from .conftest import make_data

    policy, _, _, _ = trained
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    g = torch.Generator().manual_seed(5)
    rows, _ = make_data(600, g)
    val, _ = make_data(300, g)
    rows["observation", "state"] += 0.5  # data the normalisers were not fitted on: they must stay as trained
    val["observation", "state"] += 0.5
    cfg = FlowConfig(hidden=16, blocks=1, epochs=2, lr=1e-4, ema=0.9, device="cpu", seed=3)  # hidden, blocks: the init's
    tuned, m = train_flow(cfg, rows, val, progress=False, task="synthetic", init=policy)
    _, fresh = train_flow(
        FlowConfig(hidden=128, blocks=2, epochs=1, lr=1e-4, device="cpu", chunk_frame="relative"),
        rows,
        val,
        progress=False,
        task="synthetic",
    )
    assert m["fine_tuned"] and not fresh["fine_tuned"]
    assert (tuned.cfg.hidden, tuned.cfg.blocks, tuned.cfg.chunk_frame) == (policy.cfg.hidden, policy.cfg.blocks, "relative")
    assert (tuned.cfg.lr, tuned.cfg.epochs, tuned.cfg.seed) == (1e-4, 2, 3)
    state = tuned.state_dict()
    norms = [k for k in state if "norm" in k]
    assert norms and all(torch.equal(state[k], before[k]) for k in norms), "fine-tuning refitted the normalisers"
    assert any(not torch.equal(state[k], before[k]) for k in state if k.startswith("net.")), "the weights did not move"
    assert all(torch.equal(v, before[k]) for k, v in policy.state_dict().items()), "the init policy was modified"
    # it starts where the trained policy is, far below a new network's loss on the same rows
    assert m["initial_val_loss"] < 0.5 * fresh["initial_val_loss"], (m["initial_val_loss"], fresh["initial_val_loss"])


def test_fine_tuning_refuses_rows_of_another_layout(trained):
    policy, _, _, _ = trained
    s = torch.rand(16, 5)  # 5 state values, the policy was trained on 3
    td = TensorDict(
        {"observation": TensorDict({"state": s, "pose": torch.rand(16, 16)}, [16]), "chunk": torch.rand(16, 4, 16)}, [16]
    )
    with pytest.raises(ValueError, match="the policy to fine-tune .*state_dim"):
        train_flow(FlowConfig(epochs=1, device="cpu"), td, progress=False, task="synthetic", init=policy)


def test_weighted_loss_counts_each_row_by_its_weight(trained):
    policy, _, _, _ = trained
    g = torch.Generator().manual_seed(0)
    obs, target = torch.randn(6, policy.features.obs_dim, generator=g), torch.randn(6, policy.features.chunk_dim, generator=g)
    x0, t = torch.randn(6, policy.features.chunk_dim, generator=g), torch.rand(6, generator=g)
    with torch.no_grad():
        plain = policy.flow_loss(obs, target, x0, t)
        ones = policy.flow_loss(obs, target, x0, t, torch.ones(6))
        rows = torch.stack([policy.flow_loss(obs[i : i + 1], target[i : i + 1], x0[i : i + 1], t[i : i + 1]) for i in range(6)])
        only_2 = policy.flow_loss(obs, target, x0, t, torch.tensor([0.0, 0, 6, 0, 0, 0]))
    assert torch.allclose(plain, ones, rtol=1e-5) and torch.allclose(only_2, rows[2], rtol=1e-4)
    with pytest.raises(ValueError, match="weights has 3 entries for"):
        train_flow(
            FlowConfig(epochs=1, device="cpu"), *_rows(8), progress=False, task="synthetic", init=policy, weights=torch.ones(3)
        )
    with pytest.raises(ValueError, match="not all zero"):
        train_flow(
            FlowConfig(epochs=1, device="cpu"), *_rows(8), progress=False, task="synthetic", init=policy, weights=torch.zeros(8)
        )


def _rows(n: int):
    from .conftest import make_data

    td, _ = make_data(n, torch.Generator().manual_seed(1))
    return td, None
