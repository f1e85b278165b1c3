"""Running normaliser and the critic's feature vector (frames, inverse, layout checks)."""

from __future__ import annotations

import pytest
import torch

from rl import keys
from rl.policies.features import FeatureBuilder
from rl.policies.layout import ObsLayout
from rl.normalize import RunningNormalizer

from tests.rl.synthetic_decisions import make_decisions, make_gym_decisions


def test_running_normalizer_matches_full_batch_statistics() -> None:
    x = torch.randn(1000, 3) * torch.tensor([1.0, 5.0, 0.0]) + torch.tensor([2.0, -1.0, 7.0])
    norm = RunningNormalizer(3)
    for part in x.split(137):
        norm.update(part)
    assert torch.allclose(norm.mean, x.mean(0), atol=1e-5)
    assert torch.allclose(norm.var, x.var(0, correction=0), atol=1e-4)
    assert int(norm.count) == 1000
    assert norm.std[2] == 1.0  # constant dimension: centred, not scaled
    y = norm(x)
    assert torch.allclose(y[:, :2].mean(0), torch.zeros(2), atol=1e-5)
    assert torch.allclose(y[:, :2].std(0, correction=0), torch.ones(2), atol=1e-4)
    assert torch.allclose(norm.denormalize(y), x, atol=1e-5)
    with pytest.raises(ValueError, match="trailing shape"):
        norm.update(torch.zeros(4, 2))


def test_relative_frame_subtracts_current_positions_per_arm_only() -> None:
    td = make_decisions(8)
    layout = ObsLayout.from_decisions(td)
    f = FeatureBuilder(layout, chunk_frame="relative")
    pose, chunk = td.get(keys.POSE), td.get(keys.CHUNK)
    ref = f.pose_of(td.get(keys.OBS))
    rel = f.raw_chunk(chunk, ref).unflatten(-1, (layout.chunk_len, 16))
    assert torch.allclose(rel[..., 0:3], chunk[..., 0:3] - pose[:, None, 0:3])
    assert torch.allclose(rel[..., 8:11], chunk[..., 8:11] - pose[:, None, 8:11])
    untouched = [3, 4, 5, 6, 7, 11, 12, 13, 14, 15]  # quaternions and grippers
    assert torch.equal(rel[..., untouched], chunk[..., untouched])
    # candidates [B, n, T, D] use the same per-state offset
    cand = chunk.unsqueeze(1).expand(-1, 3, -1, -1)
    assert torch.allclose(f.raw_chunk(cand, ref)[:, 2], rel.flatten(-2))


@pytest.mark.parametrize("frame", ["absolute", "relative"])
def test_chunk_features_invert(frame: str) -> None:
    td = make_decisions(16)
    f = FeatureBuilder(ObsLayout.from_decisions(td), chunk_frame=frame)
    f.fit(td)
    ref = f.pose_of(td.get(keys.OBS))
    feats = f.chunk(td.get(keys.CHUNK), ref)
    assert torch.allclose(f.chunk_from_features(feats, ref), td.get(keys.CHUNK), atol=1e-5)
    assert f.obs_dim == 9 + 16 and f.chunk_dim == 4 * 16


def test_gym_layout_without_pose_uses_state_only_and_rejects_relative() -> None:
    td = make_gym_decisions(20, state_dim=5, chunk_len=2, action_dim=3)
    layout = ObsLayout.from_decisions(td, task="Pusher-v5")
    assert (layout.has_pose, layout.has_joints, layout.action_dim) == (False, False, 3)
    f = FeatureBuilder(layout)
    assert f.obs_dim == 5 and f.chunk_dim == 6
    with pytest.raises(ValueError, match="chunk_frame='relative'.*has_pose=False"):
        FeatureBuilder(layout, chunk_frame="relative")


def test_joints_are_optional_features() -> None:
    td = make_decisions(4)
    f = FeatureBuilder(ObsLayout.from_decisions(td), use_joints=True)
    assert f.obs_dim == 9 + 16 + 12
    assert f.raw_obs(td.get(keys.OBS)).shape == (td.shape[0], 37)


def test_object_frame_subtracts_the_named_state_block_from_both_arms() -> None:
    td = make_decisions(8)
    s = td.get(keys.STATE).shape[-1]
    names = [f"x[{i}]" for i in range(s - 3)] + [f"obj[{i}]" for i in range(3)]
    layout = ObsLayout.from_decisions(td, state_names=names)
    f = FeatureBuilder(layout, chunk_frame="object", object_block="obj")
    chunk, obj = td.get(keys.CHUNK), td.get(keys.STATE)[:, -3:]
    out = f.raw_chunk(chunk, f.pose_of(td.get(keys.OBS))).unflatten(-1, (layout.chunk_len, 16))
    assert torch.allclose(out[..., 0:3], chunk[..., 0:3] - obj[:, None])
    assert torch.allclose(out[..., 8:11], chunk[..., 8:11] - obj[:, None])
    assert torch.equal(out[..., 3:8], chunk[..., 3:8])
    with pytest.raises(ValueError, match="state blocks here"):
        FeatureBuilder(layout, chunk_frame="object", object_block="cube")
