"""Pose-chunk helpers of the flow policy: quaternion canonicalisation and sample diversity."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from rl.keys import POSE_DIM
from rl.policies.features import POSITION_INDEX


def canonicalize_pose_chunk(chunk: torch.Tensor, pose: torch.Tensor | None = None) -> torch.Tensor:
    """Unit, sign-continuous quaternions in pose chunks ``[..., T, 16]``.

    Each arm's ``q_t`` is divided by its norm (a degenerate ``|q| < 1e-6`` becomes the pose's
    quaternion, or identity without a pose), then multiplied by ``f_t = prod_{j<=t} s_j`` with
    ``s_0 = sign<q_ref, q_0>`` and ``s_j = sign<q_{j-1}, q_j>`` (``sign 0 = +1``): flipping
    ``q_{t-1}`` flips its product with ``q_t``, so the cumulative product of signs makes every
    consecutive inner product ``>= 0``. ``q_ref`` is the arm's quaternion in ``pose [..., 16]``
    (broadcast over time), or ``[1, 0, 0, 0]`` when ``pose`` is ``None``.
    """
    if chunk.shape[-1] != POSE_DIM:
        raise ValueError(f"canonicalize_pose_chunk expects [..., T, {POSE_DIM}] pose chunks, got {tuple(chunk.shape)}")
    return canonicalize_pose_chunk_(chunk.clone(memory_format=torch.contiguous_format), pose)


def canonicalize_pose_chunk_(out: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
    """:func:`canonicalize_pose_chunk` in place on a contiguous ``out [..., T, 16]``."""
    # both arms at once: [..., T, 16] viewed as [..., T, arm, 8], quaternions at [..., 3:7]
    # (per arm [x, y, z, qw, qx, qy, qz, g]); the arithmetic is the same, element for element, as arm by arm
    t_len = out.shape[-2]
    quats = out.view(*out.shape[:-1], 2, POSE_DIM // 2).narrow(-1, 3, 4)  # [..., T, 2, 4], a view
    if pose is None:
        ref = quats.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(*quats.shape[:-3], 1, 2, 4)
    else:
        ref = pose.reshape(*pose.shape[:-1], 2, POSE_DIM // 2).narrow(-1, 3, 4).unsqueeze(-3).to(quats)
        ref = ref / torch.linalg.vector_norm(ref, dim=-1, keepdim=True).clamp_min(1e-12)
    norm = torch.linalg.vector_norm(quats, dim=-1, keepdim=True)
    q = torch.where(norm < 1e-6, ref, quats / norm.clamp_min(1e-6))
    prev = torch.cat([ref.expand(*q.shape[:-3], 1, 2, 4), q.narrow(-3, 0, t_len - 1)], dim=-3)
    sign = torch.where((prev * q).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q)
    quats.copy_(q * sign.cumprod(dim=-3))
    return out


def mean_pairwise_distance(chunks: torch.Tensor, dims: Sequence[int] | None = None) -> float:
    """Diversity of ``n`` chunk samples ``[n, T, D]``: mean over pairs ``i < j`` of
    ``|| x_i - x_j ||_2`` where ``x`` is the chunk restricted to ``dims`` and flattened.

    ``dims`` defaults to the six position coordinates for pose chunks (``D = 16``) and to every
    dimension otherwise. Compare the figure for a policy's samples at one state with the same
    figure for the data's chunks at that state: a much smaller value means mode collapse.
    """
    if chunks.ndim != 3 or chunks.shape[0] < 2:
        raise ValueError(f"mean_pairwise_distance expects [n, T, D] with n >= 2, got {tuple(chunks.shape)}")
    if dims is None:
        dims = POSITION_INDEX if chunks.shape[-1] == POSE_DIM else range(chunks.shape[-1])
    flat = chunks[..., list(dims)].reshape(chunks.shape[0], -1).double()
    return float(torch.pdist(flat).mean())
