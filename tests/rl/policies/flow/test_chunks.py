"""Pose-chunk helpers: quaternion canonicalisation against the pose contract, sample diversity."""

import pytest
import torch

from rl.policies.flow import canonicalize_pose_chunk, mean_pairwise_distance
from rl.robot import pose as pose_mod


def _reference_canonicalize(chunk, pose=None):
    out = chunk.clone()
    for sl in (slice(3, 7), slice(11, 15)):
        q = out[..., sl]
        if pose is None:
            ref = torch.zeros_like(q[..., :1, :])
            ref[..., 0] = 1.0
        else:
            ref = pose[..., sl].unsqueeze(-2).to(q)
            ref = ref / ref.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        norm = q.norm(dim=-1, keepdim=True)
        q = torch.where(norm < 1e-6, ref.expand_as(q), q / norm.clamp_min(1e-6))
        prev = torch.cat([ref.expand_as(q[..., :1, :]), q[..., :-1, :]], dim=-2)
        sign = torch.where((prev * q).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q)
        out[..., sl] = q * sign.cumprod(dim=-2)
    return out


def test_canonicalize_matches_pose_contract():
    g = torch.Generator().manual_seed(3)
    chunk = torch.randn(5, 7, 16, generator=g)
    pose = torch.randn(5, 16, generator=g)
    pose[:, 3:7] /= pose[:, 3:7].norm(dim=-1, keepdim=True)
    pose[:, 11:15] /= pose[:, 11:15].norm(dim=-1, keepdim=True)
    unit = chunk.clone()
    for sl in (slice(3, 7), slice(11, 15)):
        unit[..., sl] = unit[..., sl] / unit[..., sl].norm(dim=-1, keepdim=True)
    assert torch.allclose(canonicalize_pose_chunk(chunk, pose), pose_mod.make_pose_continuous(unit, reference=pose), atol=1e-6)


def test_canonicalize_matches_arm_by_arm_reference():
    g = torch.Generator().manual_seed(4)
    chunk = torch.randn(6, 5, 16, generator=g)
    chunk[0, 2, 3:7] = 0.0  # degenerate quaternions take the reference's
    chunk[1, 0, 11:15] = 1e-8
    pose = torch.randn(6, 16, generator=g)
    assert torch.equal(canonicalize_pose_chunk(chunk, pose), _reference_canonicalize(chunk, pose))
    assert torch.equal(canonicalize_pose_chunk(chunk), _reference_canonicalize(chunk))
    big = torch.randn(2, 3, 5, 16, generator=g)  # more leading dims and a non-contiguous input
    view = big.transpose(0, 1)
    ref_pose = pose[:3, None].expand(3, 2, 16)
    assert torch.equal(canonicalize_pose_chunk(view, ref_pose), _reference_canonicalize(view, ref_pose))
    assert torch.equal(view, big.transpose(0, 1))  # the input is not modified


def test_mean_pairwise_distance_exact():
    x = torch.zeros(3, 1, 2)
    x[1, 0, 0] = 3.0
    x[2, 0, 1] = 4.0  # distances 3, 4, 5
    assert mean_pairwise_distance(x) == pytest.approx(4.0)
    with pytest.raises(ValueError):
        mean_pairwise_distance(x[:1])
