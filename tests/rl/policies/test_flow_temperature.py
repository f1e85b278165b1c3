"""The flow policy's sampling temperature, set when loading: it narrows samples, never breaks them."""

import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.policies.flow import FlowChunkPolicy, FlowConfig, mean_pairwise_distance
from rl.policies.loading import load


def test_temperature_narrows_the_samples(tmp_path):
    torch.manual_seed(0)
    pol = FlowChunkPolicy(FlowConfig(hidden=32, depth=1, num_steps=4), state_dim=5, chunk_len=4, action_dim=16,
                          has_pose=False, task="t")
    path = tmp_path / "p.pt"
    pol.save(path)
    obs = TensorDict({keys.OBS: TensorDict({"state": torch.zeros(1, 5)}, [1])}, [1])
    wide = load({"name": "flow", "checkpoint": str(path)})
    narrow = load({"name": "flow", "checkpoint": str(path), "temperature": 0.1})
    assert narrow.temperature == 0.1 and wide.temperature == 1.0
    torch.manual_seed(1)
    d_wide = mean_pairwise_distance(wide.sample(obs, 32)[0])
    torch.manual_seed(1)
    d_narrow = mean_pairwise_distance(narrow.sample(obs, 32)[0])
    assert 0 < d_narrow < d_wide
    with pytest.raises(ValueError, match="temperature"):
        load({"name": "flow", "checkpoint": str(path), "temperature": 0.0})
