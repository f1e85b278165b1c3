"""train_flow: the held-out loss falls; the config composes from the policy group and refuses bad values."""

import pytest
import torch
from tensordict import TensorDict

from rl.cli import compose
from rl.policies.flow import FlowConfig, train_flow


def test_val_loss_decreases(trained):
    _, m, _, _ = trained
    assert len(m["train_loss"]) == len(m["val_loss"]) == 60
    assert m["val_loss"][-1] < 0.5 * m["initial_val_loss"] and m["val_loss"][-1] < m["val_loss"][0]


def test_the_policy_group_composes_the_flow_config_defaults():
    cfg = compose("train_policy", ["policy=flow", "dataset=unused"])["policy"]
    assert cfg["name"] == "flow" and cfg["checkpoint"] is None and cfg["temperature"] == 1.0
    fields = {k: v for k, v in cfg.items() if k not in ("name", "checkpoint")}
    assert FlowConfig.from_mapping(cfg) == FlowConfig() and set(fields) == set(FlowConfig.__dataclass_fields__)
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
