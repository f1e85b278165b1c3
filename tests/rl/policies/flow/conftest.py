"""A synthetic chunk task for the flow policy, and shared trained policies.

State ``s in [-1, 1]^3`` and a random 16D pose. The left tool moves by
``frac_t * (0.05 s + (+-0.08) e_x)`` with the sign a fair coin (the *mode*, also written into the
left gripper): a bimodal part. The right tool moves by ``frac_t * 0.03 s`` exactly, with no noise:
a part the data repeats at every state, which a flow policy must reproduce exactly, not with
spurious spread (the failure that kept the first flow policy from grasping). Quaternions stay at
the pose's.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from rl.policies.flow import FlowConfig, train_flow

T, S, OFFSET = 4, 3, 0.08


def unit_quats(n: int, g: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=g)
    return q / q.norm(dim=-1, keepdim=True)


def make_data(n: int, g: torch.Generator, state=None, pose=None) -> tuple[TensorDict, torch.Tensor]:
    s = torch.rand(n, S, generator=g) * 2 - 1 if state is None else state.expand(n, S).clone()
    if pose is None:
        pose = torch.zeros(n, 16)
        pose[:, 0:3] = 0.1 * torch.randn(n, 3, generator=g) + torch.tensor([-0.15, 0.0, 0.5])
        pose[:, 8:11] = 0.1 * torch.randn(n, 3, generator=g) + torch.tensor([0.15, 0.0, 0.5])
        pose[:, 3:7], pose[:, 11:15] = unit_quats(n, g), unit_quats(n, g)
        pose[:, 7], pose[:, 15] = torch.rand(n, generator=g), torch.rand(n, generator=g)
    else:
        pose = pose.expand(n, 16).clone()
    mode = torch.randint(0, 2, (n,), generator=g).float()
    frac = torch.arange(1, T + 1).float() / T
    disp_l = 0.05 * s.clone()
    disp_l[:, 0] += (2 * mode - 1) * OFFSET
    chunk = pose[:, None, :].repeat(1, T, 1)
    chunk[..., 0:3] += frac[None, :, None] * disp_l[:, None, :] + 0.003 * torch.randn(n, T, 3, generator=g)
    chunk[..., 8:11] += frac[None, :, None] * (0.03 * s)[:, None, :]
    chunk[..., 7] = mode[:, None]
    chunk[..., 15] = 0.5
    td = TensorDict({"observation": TensorDict({"state": s, "pose": pose}, [n]), "chunk": chunk}, [n])
    return td, mode


def train(prediction: str = "sample", frame: str = "relative", epochs: int = 60):
    g = torch.Generator().manual_seed(0)
    train_td, _ = make_data(4000, g)
    val_td, _ = make_data(1000, g)
    cfg = FlowConfig(
        hidden=128,
        blocks=2,
        epochs=epochs,
        batch_size=256,
        lr=2e-3,
        prediction=prediction,
        chunk_frame=frame,
        ema=0.99,
        device="cpu",
    )
    policy, metrics = train_flow(cfg, train_td, val_td, progress=False, task="synthetic")
    one, _ = make_data(1, g)
    return policy, metrics, one.select("observation"), g


@pytest.fixture(scope="package")
def trained():
    return train()


@pytest.fixture(scope="package")
def trained_velocity():
    return train(prediction="velocity")
