"""Conditional flow-matching policy over action chunks: sampling, the mode, and the checkpoint.

The policy models the distribution of a whole chunk ``x_1 in R^{T x D}`` given an observation
``o``, both seen through a :class:`~rl.policies.features.FeatureBuilder`: standardised
observation features and the chunk standardised per entry in its frame (``absolute``,
``relative`` to the current tool, or relative to a task's ``object``), which is what makes a
centimetre-precise grasp learnable: in the object frame the grasp offset is the target itself.
A network ``f_theta(x_t, t, o)`` (:mod:`rl.policies.flow.network`) is trained on the straight path
from Gaussian noise to data (rectified flow, Liu et al. 2022; flow matching, Lipman et al. 2022):

.. math::

    x_0 \\sim \\mathcal N(0, I), \\quad x_t = (1 - t)\\, x_0 + t\\, x_1, \\quad
    \\mathcal L = \\mathbb E \\lVert f_\\theta(x_t, t, o) - x_1 \\rVert^2 \\ \\text{(sample prediction)}
    \\ \\text{or}\\ \\mathbb E \\lVert f_\\theta - (x_1 - x_0) \\rVert^2 \\ \\text{(velocity)}.

Sampling integrates ``dx/dt = v(x, t)`` with ``K`` Euler steps from ``x_0 = tau * eps``
(``tau`` the temperature). With sample prediction ``v = (x_hat_1 - x_t) / (1 - t)`` and the step
from ``t_k = k/K`` is ``x_{k+1} = x_k + (x_hat_1 - x_k) / (K - k)``: the last step lands on the
network's clean-chunk prediction, so a chunk the data always repeats at a state comes out exactly.
Returned quaternions are unit and sign-continuous (:func:`~rl.policies.flow.chunks.canonicalize_pose_chunk`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from rl import checkpoint, keys
from rl.device import resolve_device
from rl.policies.features import FeatureBuilder
from rl.policies.flow.chunks import canonicalize_pose_chunk_
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.network import ChunkDenoiser
from rl.policies.layout import ObsLayout
from rl.policies.noise import RowNoise, row_seeds

CHECKPOINT_KIND = "flow_policy"
CHECKPOINT_VERSION = 2


class FlowChunkPolicy(nn.Module):
    """A :class:`~rl.policies.base.ChunkPolicy` that samples chunks with a learned flow.

    Build one with :func:`~rl.policies.flow.train.train_flow` or :meth:`load`; ``cfg.chunk_frame``
    must be resolved (not ``None``). ``layout`` says what it was trained on.
    """

    def __init__(self, cfg: FlowConfig, layout: ObsLayout) -> None:
        super().__init__()
        cfg.validate()
        if cfg.chunk_frame is None:
            raise ValueError("FlowChunkPolicy needs a resolved chunk_frame (train_flow takes the task's)")
        self.cfg = cfg
        self.layout = layout
        self.features = FeatureBuilder(
            layout, chunk_frame=cfg.chunk_frame, object_block=cfg.object_block, use_pose=True, use_joints=False
        )
        self.net = ChunkDenoiser(self.features.chunk_dim, self.features.obs_dim, cfg.hidden, cfg.blocks, cfg.time_dim)
        self.chunk_len, self.action_dim = layout.chunk_len, layout.action_dim
        self.temperature = float(cfg.temperature)
        self.generator = torch.Generator().manual_seed(cfg.seed)

    # ---- description ---------------------------------------------------------------------
    @property
    def task(self) -> str:
        return self.layout.task

    @property
    def device(self) -> torch.device:
        return self.features.obs_norm.mean.device

    def reset(self, batch_size: int) -> None:
        """Stateless: nothing to forget between episodes."""

    def seed(self, seed: int) -> None:
        """Seed the generator used when an observation carries no ``"noise_seed"``."""
        self.generator.manual_seed(int(seed))

    # ---- sampling ------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        obs: TensorDictBase,
        n: int,
        *,
        temperature: float | None = None,
        num_steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw ``n`` chunks per observation: batch ``[B]`` -> ``[B, n, T, D]`` float32, absolute.

        Noise comes per row from the observation's ``"noise_seed"`` (:mod:`rl.policies.noise`),
        else from ``generator`` or the policy's own (:meth:`seed`); ``temperature`` (default
        ``cfg.temperature``) scales it, and ``0`` gives the mode (:meth:`mode`).
        """
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        steps = self.cfg.num_steps if num_steps is None else int(num_steps)
        if steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {steps}")
        tau = self.temperature if temperature is None else float(temperature)
        if tau < 0:
            raise ValueError(f"temperature must be >= 0, got {tau}")
        group = self.features.read(obs, self.device, "FlowChunkPolicy.sample", finite=True)
        b, flat = group["state"].shape[0], self.features.chunk_dim
        encoded = self.net.encode(self.features.obs(group))
        noise = RowNoise(b, row_seeds(obs), generator if generator is not None else self.generator, self.device)
        x = noise.randn(n, flat).reshape(b * n, flat) * tau
        x = self.integrate(x, encoded, n, steps)
        chunk = self.features.chunk_from_features(x.view(b, n, flat), self.features.pose_of(group))
        if self.action_dim == keys.POSE_DIM:
            pose = group.get("pose")
            chunk = canonicalize_pose_chunk_(chunk.contiguous(), None if pose is None else pose[:, None])
        return chunk.float().to(obs.get(keys.STATE).device)

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        """The policy's deterministic chunk (zero noise): ``[B, 1, T, D]``."""
        return self.sample(obs, 1, temperature=0.0)

    def integrate(self, x: torch.Tensor, encoded: torch.Tensor, n: int, steps: int, fast: bool = True) -> torch.Tensor:
        """``steps`` Euler steps from ``x [B * n, F]`` (``n`` rows per encoded observation ``[B, H]``);
        ``fast``: the network's batched, cached loop (:meth:`ChunkDenoiser.integrate`), else this plain one."""
        if fast:
            return self.net.integrate(x, encoded, n, steps, self.cfg.prediction == "sample")
        b = encoded.shape[0]
        for k in range(steps):
            t = torch.full((b,), k / steps, device=x.device)
            out = self.net(x, self.net.modulations(encoded, t), repeats=n)
            if self.cfg.prediction == "sample":  # v = (x_hat_1 - x_t) / (1 - t_k), dt = 1 / K
                x = x + (out - x) / (steps - k)
            else:
                x = x + out / steps
        return x

    def flow_loss(
        self,
        obs_features: torch.Tensor,
        target: torch.Tensor,
        x0: torch.Tensor,
        t: torch.Tensor,
        weight: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss on standardised rows (see the module docstring), mean over rows and
        entries; with ``weight [B]`` (weighted behaviour cloning) each row's mean over entries is
        scaled by its weight before the mean over rows (weights normalised to mean 1 over the
        training rows keep the loss on plain BC's scale)."""
        x_t = (1 - t[:, None]) * x0 + t[:, None] * target
        out = self.net(x_t, self.net.modulations(self.net.encode(obs_features), t))
        goal = target if self.cfg.prediction == "sample" else target - x0
        if weight is None:
            return (out - goal).square().mean()
        return ((out - goal).square().mean(-1) * weight).mean()

    # ---- persistence ---------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """One checkpoint (:mod:`rl.checkpoint`): config, layout, normalisers and weights."""
        body = {
            "config": dataclasses.asdict(self.cfg),
            "obs_layout": self.layout.to_dict(),
            "state": {k: v.detach().cpu() for k, v in self.state_dict().items()},
        }
        return checkpoint.write(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, body)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        expect_layout: Mapping[str, Any] | ObsLayout | None = None,
        *,
        device: str = "cpu",
        temperature: float | None = None,
        num_steps: int | None = None,
    ) -> FlowChunkPolicy:
        """Read a checkpoint written by :meth:`save`; ``expect_layout`` (any of the layout's fields)
        is compared with the saved one and every difference named; ``temperature`` and
        ``num_steps`` override the saved sampling settings."""
        ckpt = checkpoint.read(path, CHECKPOINT_KIND, CHECKPOINT_VERSION)
        layout = ObsLayout.from_dict(ckpt["obs_layout"])
        if expect_layout is not None:
            layout.check(expect_layout, what=f"flow checkpoint {os.fspath(path)}")
        values = dict(ckpt["config"])
        if temperature is not None:
            values["temperature"] = float(temperature)
        if num_steps is not None:
            values["num_steps"] = int(num_steps)
        policy = cls(FlowConfig(**values), layout)
        policy.load_state_dict(ckpt["state"])
        return policy.to(resolve_device(device)).eval()
