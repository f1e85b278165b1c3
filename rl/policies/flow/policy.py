"""Conditional flow-matching (rectified flow) policy over action chunks.

The policy models the distribution of a whole chunk ``x1 in R^{T x D}`` given an observation
``o`` (the flat task state, and the 16D tool pose when the data has it). A velocity field
``v_theta(x_t, t, o)`` is regressed onto the straight path from Gaussian noise to data
(rectified flow, Liu et al. 2022; flow matching, Lipman et al. 2022):

.. math::

    x_0 \\sim \\mathcal N(0, I), \\quad x_t = (1 - t)\\, x_0 + t\\, x_1, \\quad
    \\mathcal L(\\theta) = \\mathbb E_{t, x_0, (o, x_1)}
        \\tfrac{1}{TD} \\lVert v_\\theta(x_t, t, o) - (x_1 - x_0) \\rVert^2

with ``t ~ U(0, 1)`` (``time_sampling="uniform"``) or ``t = sigmoid(u), u ~ N(0, 1)``
(``"logit_normal"``, which spends more of the training signal on the middle of the path).
Sampling integrates ``dx/dt = v_theta(x, t, o)`` from ``t = 0`` (noise) to ``t = 1`` (data)
with ``num_steps`` explicit Euler steps ``x_{k+1} = x_k + v_theta(x_k, k/K, o) / K``.

Everything the network sees is standardised (:mod:`rl.policies.normalize`): the observation
features ``[state, pose]`` and the flattened chunk targets, with statistics fitted on the
training set and stored in the checkpoint.

Pose chunks (``D = 16``, per arm ``[x, y, z, qw, qx, qy, qz, g]``, left then right, camera
frame) get two extra treatments:

* ``target_frame="delta"``: the network's target positions are relative to the current tool
  positions of the same arm, ``x1[t, pos_a] = chunk[t, pos_a] - pose[pos_a]``; quaternions and
  grippers stay absolute. :meth:`FlowChunkPolicy.sample` adds the pose back, so it always
  returns absolute chunks.
* Returned quaternions are re-normalised to unit length and made sign-continuous: the first
  step agrees in sign with the current pose's quaternion (``<q_pose, q_0> >= 0``) and every
  later step with the one before (``<q_{t-1}, q_t> >= 0``), the same rule as
  :func:`rl.robot.pose.make_pose_continuous` (vectorised here, because it sits on the sampling
  path). Without a pose in the observation, the first step is made ``qw >= 0``.
"""


from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn

from rl.device import resolve_device
from rl.keys import POSE, POSE_DIM, STATE
from rl.policies.base import all_finite
from rl.policies.flow.chunks import canonicalize_pose_chunk_, positions_to_delta
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.network import FlowNet
from rl.policies.noise import RowNoise, row_seeds
from rl.policies.normalize import Standardizer

CHECKPOINT_FORMAT = "chunk-rerank.flow"
CHECKPOINT_VERSION = 1
LAYOUT_FIELDS = ("state_dim", "has_pose", "chunk_len", "action_dim", "task")


class FlowChunkPolicy(nn.Module):
    """A :class:`~rl.policies.base.ChunkPolicy` that samples chunks with a learned flow.

    Build one with :func:`train_flow` or :meth:`load`. Attributes ``chunk_len`` (``T``),
    ``action_dim`` (``D``), ``state_dim``, ``has_pose`` (whether the pose is an input) and
    ``task`` describe the data it was trained on (:attr:`layout`).
    """

    def __init__(
        self,
        cfg: FlowConfig,
        *,
        state_dim: int,
        chunk_len: int,
        action_dim: int,
        has_pose: bool,
        task: str = "",
        obs_norm: Standardizer | None = None,
        chunk_norm: Standardizer | None = None,
    ) -> None:
        super().__init__()
        cfg.validate()
        if min(state_dim, chunk_len, action_dim) < 1:
            raise ValueError(
                f"state_dim, chunk_len and action_dim must be >= 1, got {state_dim}, {chunk_len}, {action_dim}"
            )
        if cfg.target_frame == "delta" and not (has_pose and action_dim == POSE_DIM):
            raise ValueError(
                "target_frame='delta' needs pose chunks (action_dim=16) and ('observation', 'pose') in the "
                f"data, got action_dim={action_dim}, has_pose={has_pose}; use target_frame='absolute'"
            )
        self.cfg = cfg
        self.state_dim = int(state_dim)
        self.chunk_len = int(chunk_len)
        self.action_dim = int(action_dim)
        self.has_pose = bool(has_pose)
        self.task = str(task)
        self.num_steps = cfg.num_steps
        obs_dim = self.state_dim + (POSE_DIM if self.has_pose else 0)
        flat_dim = self.chunk_len * self.action_dim
        self.obs_norm = obs_norm if obs_norm is not None else Standardizer(obs_dim)
        self.chunk_norm = chunk_norm if chunk_norm is not None else Standardizer(flat_dim)
        if self.obs_norm.dim != obs_dim or self.chunk_norm.dim != flat_dim:
            raise ValueError(
                f"normaliser sizes ({self.obs_norm.dim}, {self.chunk_norm.dim}) do not match the layout: "
                f"obs features {obs_dim} = state {self.state_dim} + pose {POSE_DIM if self.has_pose else 0}, "
                f"chunk {flat_dim} = {self.chunk_len} x {self.action_dim}"
            )
        self.net = FlowNet(obs_dim, flat_dim, cfg)

    # ---- description ---------------------------------------------------------------------

    @property
    def layout(self) -> dict[str, Any]:
        """``{state_dim, has_pose, chunk_len, action_dim, task}``, as stored in a checkpoint."""
        return {
            "state_dim": self.state_dim,
            "has_pose": self.has_pose,
            "chunk_len": self.chunk_len,
            "action_dim": self.action_dim,
            "task": self.task,
        }

    @property
    def device(self) -> torch.device:
        return self.obs_norm.mean.device

    @property
    def pose_chunks(self) -> bool:
        """Chunks are 16D pose targets (quaternion handling applies) iff ``action_dim == 16``."""
        return self.action_dim == POSE_DIM

    def reset(self, batch_size: int) -> None:
        """Stateless: nothing to forget between episodes."""

    # ---- observation handling ------------------------------------------------------------

    def _read_obs(self, obs: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Validated ``(state [B, S], pose [B, 16] or None)`` on the policy's device.

        The pose is required when the network takes it (``has_pose``) or the frame is delta;
        with pose chunks it is also used, when present, to sign-align quaternions.
        """
        if not isinstance(obs, TensorDictBase):
            raise TypeError(f"FlowChunkPolicy.sample expects a TensorDict observation, got {type(obs).__name__}")
        state = obs.get(STATE, None)
        if state is None:
            raise ValueError(f"observation lacks {STATE}; the flow policy needs the flat task state [B, {self.state_dim}]")
        if state.ndim != 2:
            raise ValueError(
                f"{STATE} must be [B, S] (batch size [B]); got shape {tuple(state.shape)}. "
                "For a single observation use obs.unsqueeze(0)."
            )
        if state.shape[-1] != self.state_dim:
            raise ValueError(
                f"{STATE} has dimension {state.shape[-1]}, but this policy was trained on state_dim="
                f"{self.state_dim} (task {self.task!r}); the observation comes from a different task or layout"
            )
        check_finite(state, STATE)
        pose = None
        need_pose = self.has_pose or self.cfg.target_frame == "delta"
        pose_in = obs.get(POSE, None) if (need_pose or self.pose_chunks) else None
        if pose_in is not None:
            pose = pose_in
            if pose.shape != (state.shape[0], POSE_DIM):
                raise ValueError(f"{POSE} must be [B, {POSE_DIM}] with B={state.shape[0]}, got {tuple(pose.shape)}")
            check_finite(pose, POSE)
            pose = pose.to(self.device, torch.float32)
        elif need_pose:
            raise ValueError(
                f"observation lacks {POSE}, which this policy was trained with (has_pose={self.has_pose}, "
                f"target_frame={self.cfg.target_frame!r})"
            )
        return state.to(self.device, torch.float32), pose

    def _features(self, state: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        feats = torch.cat([state, pose], dim=-1) if self.has_pose else state
        return self.obs_norm(feats)

    def chunk_to_target(self, chunk: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        """Absolute chunks ``[M, T, D]`` → standardised network targets ``[M, T*D]``."""
        if self.cfg.target_frame == "delta":
            assert pose is not None
            chunk = positions_to_delta(chunk, pose, -1.0)
        return self.chunk_norm(chunk.reshape(chunk.shape[0], -1))

    def target_to_chunk(self, y: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        """Standardised network outputs ``[M, T*D]`` → absolute chunks ``[M, T, D]``.

        Inverse of :meth:`chunk_to_target`, followed by :func:`canonicalize_pose_chunk` for
        pose chunks.
        """
        chunk = self.chunk_norm.inverse(y).reshape(y.shape[0], self.chunk_len, self.action_dim)
        if self.cfg.target_frame == "delta":
            assert pose is not None
            chunk = positions_to_delta(chunk, pose, +1.0)
        if self.pose_chunks:
            chunk = canonicalize_pose_chunk_(chunk, pose)  # chunk is a fresh tensor here
        return chunk

    # ---- training and sampling -----------------------------------------------------------

    def flow_loss(
        self, feats: torch.Tensor, target: torch.Tensor, x0: torch.Tensor | None = None, t: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Flow-matching loss on standardised ``feats [M, F]`` and ``target [M, T*D]``.

        ``x0`` and ``t`` default to fresh draws (``t`` per :attr:`FlowConfig.time_sampling`);
        pass them to evaluate with fixed noise.
        """
        m = target.shape[0]
        if x0 is None:
            x0 = torch.randn_like(target)
        if t is None:
            t = sample_time(m, self.cfg.time_sampling, target.device)
        xt = (1 - t[:, None]) * x0 + t[:, None] * target
        cond = self.net.velocity.project_cond(self.net.encoder(feats))
        v = self.net.velocity(xt, t, cond)
        return F.mse_loss(v, target - x0)

    def sample(
        self,
        obs: TensorDictBase,
        n: int,
        *,
        num_steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw ``n`` chunks per observation: ``obs`` of batch ``[B]`` → ``[B, n, T, D]`` float32.

        The initial noise is scaled by ``self.temperature`` (1.0 unless set at load time).
        The observation is encoded once (``[B]``), its conditioning shared by its ``n`` samples,
        and each of the ``num_steps`` (default: the trained ``cfg.num_steps``) Euler steps is one
        batched evaluation of the velocity field on all ``B*n`` samples
        (:meth:`VelocityField.integrate`). Noise comes per row from the observation's
        ``"noise_seed"`` (:mod:`rl.policies.noise`), else from torch's default generator on the
        policy's device, or from ``generator``. Returned chunks are
        absolute, on the device of the observation's state tensor.
        """
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        steps = self.num_steps if num_steps is None else int(num_steps)
        if steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {steps}")
        state, pose = self._read_obs(obs)
        out_device = obs.get(STATE).device
        b = state.shape[0]
        vf = self.net.velocity
        # no_grad rather than inference_mode: the chunks go on to critics and rerankers, and
        # inference tensors could not be saved for backward or updated in place there.
        with torch.no_grad():
            # W_c c once per observation [B, hidden]; integrate() adds the cached time terms and
            # broadcasts it over the observation's n samples
            cond = vf.project_cond(self.net.encoder(self._features(state, pose)))
            seeds = row_seeds(obs)
            if seeds is None:
                x = torch.randn(b * n, self.chunk_len * self.action_dim, device=self.device, generator=generator)
            else:  # one stream per observation row (rl.policies.noise)
                x = RowNoise(b, seeds, device=self.device).randn(n, self.chunk_len * self.action_dim).reshape(b * n, -1)
            # temperature < 1 starts the flow from narrower noise: samples nearer the modes
            temperature = float(getattr(self, "temperature", 1.0))
            if temperature != 1.0:
                x.mul_(temperature)
            vf.integrate(x, cond, steps)
            pose_rep = pose if pose is None or n == 1 else pose.repeat_interleave(n, dim=0)
            chunk = self.target_to_chunk(x, pose_rep)
        chunk = chunk.reshape(b, n, self.chunk_len, self.action_dim)
        return chunk.to(out_device)

    # ---- persistence ---------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str], *, task: str | None = None) -> None:
        """Write one ``.pt`` file: a dict of tensors and primitives only (``weights_only`` safe).

        Keys: ``format`` (``"chunk-rerank.flow"``), ``format_version``, ``config`` (the
        :class:`FlowConfig` as a dict), ``obs_layout`` (:attr:`layout`), ``normalization``
        (``obs_mean``/``obs_std`` ``[S(+16)]``, ``chunk_mean``/``chunk_std`` ``[T*D]``, in the
        network's target frame), ``weights`` (``FlowNet`` state dict), ``torch_version``.
        ``task`` (default: :attr:`task`) is recorded in ``obs_layout`` so that :meth:`load`
        can refuse a checkpoint trained for another task.
        """
        if task is not None:
            self.task = str(task)
        ckpt = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": dataclasses.asdict(self.cfg),
            "obs_layout": self.layout,
            "normalization": {
                "obs_mean": self.obs_norm.stats()["mean"],
                "obs_std": self.obs_norm.stats()["std"],
                "chunk_mean": self.chunk_norm.stats()["mean"],
                "chunk_std": self.chunk_norm.stats()["std"],
            },
            "weights": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "torch_version": str(torch.__version__),
        }
        path = os.fspath(path)
        parent = os.path.dirname(path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        torch.save(ckpt, path)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        expect_layout: Mapping[str, Any] | None = None,
        *,
        device: str = "cpu",
    ) -> "FlowChunkPolicy":
        """Read a checkpoint written by :meth:`save` (``weights_only`` unpickling: safe).

        ``expect_layout`` may hold any of ``state_dim``, ``has_pose``, ``chunk_len``,
        ``action_dim``, ``task``; every field that differs from the checkpoint's ``obs_layout``
        is named, with the saved and the expected value, in one ``ValueError``.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"flow checkpoint {path!r} does not exist")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            raise ValueError(f"{path!r} is not a readable torch checkpoint: {e}") from e
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise ValueError(f"{path!r} is not a flow policy checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})")
        if ckpt.get("format_version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"{path!r} has flow checkpoint version {ckpt.get('format_version')!r}; this code reads version "
                f"{CHECKPOINT_VERSION}"
            )
        layout = ckpt["obs_layout"]
        if expect_layout is not None:
            check_layout(layout, expect_layout, source=path)
        cfg = FlowConfig(**ckpt["config"])
        norm = ckpt["normalization"]
        policy = cls(
            cfg,
            state_dim=layout["state_dim"],
            chunk_len=layout["chunk_len"],
            action_dim=layout["action_dim"],
            has_pose=layout["has_pose"],
            task=layout["task"],
            obs_norm=Standardizer.from_stats(norm["obs_mean"], norm["obs_std"]),
            chunk_norm=Standardizer.from_stats(norm["chunk_mean"], norm["chunk_std"]),
        )
        policy.net.load_state_dict(ckpt["weights"])
        return policy.to(resolve_device(device)).eval()


def check_layout(saved: Mapping[str, Any], expected: Mapping[str, Any], *, source: str = "checkpoint") -> None:
    """Raise ``ValueError`` naming each field of ``expected`` whose value differs in ``saved``."""
    unknown = sorted(set(expected) - set(LAYOUT_FIELDS))
    if unknown:
        raise ValueError(f"expect_layout has unknown fields {unknown}; valid fields are {list(LAYOUT_FIELDS)}")
    diffs = [
        f"{name}: saved {saved.get(name)!r}, expected {value!r}"
        for name, value in expected.items()
        if saved.get(name) != value
    ]
    if diffs:
        raise ValueError(f"{source} does not match the expected layout: " + "; ".join(diffs))


def check_finite(x: torch.Tensor, key: tuple[str, str]) -> None:
    if all_finite(x):
        return
    bad = ~torch.isfinite(x).reshape(x.shape[0], -1).all(dim=-1)
    if bad.any():
        rows = bad.nonzero().flatten()[:8].tolist()
        raise ValueError(f"{key} holds NaN or inf in batch rows {rows}; the observation must be finite")


def sample_time(m: int, kind: str, device: torch.device, generator: torch.Generator | None = None) -> torch.Tensor:
    if kind == "uniform":
        return torch.rand(m, device=device, generator=generator)
    return torch.sigmoid(torch.randn(m, device=device, generator=generator))
