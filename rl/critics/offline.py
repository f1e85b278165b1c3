"""What every offline critic shares: input checks, batched row prediction and the checkpoint.

Checkpoint (the :mod:`rl.checkpoint` convention: one ``.pt`` written by :meth:`OfflineCritic.save`,
read by :func:`rl.critics.load`; only tensors and builtins)::

    {
      "format": "chunk-rerank/critic",
      "format_version": 1,
      "torch_version": str,
      "critic": "mc" | "cql_latent",
      "config": CriticConfig.to_dict(),
      "obs_layout": ObsLayout.to_dict(),   # task, state_dim, state_names, chunk_len, action_dim, has_pose, has_joints
      "dataset_hash": str,                 # given by the caller: which data this critic learned from
      "normalization": {module_name: {"count", "mean", "var", "std"}},  # every RunningNormalizer
      "value_range": [v_min, v_max] | None,  # HL-Gauss support (also inside "weights")
      "weights": state_dict without the normaliser entries,
    }
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase
from torch import nn

from rl import checkpoint, keys
from rl.critics.config import CriticConfig
from rl.policies.features import FeatureBuilder
from rl.policies.layout import ObsLayout
from rl.normalize import Moments, RunningNormalizer

CHECKPOINT_KIND = "critic"
CHECKPOINT_VERSION = 1


class OfflineCritic(nn.Module):
    """Base of :class:`~rl.critics.mc.MCCritic` and :class:`~rl.critics.latent.LatentPlanCritic`.

    Subclasses implement :meth:`score` (the :class:`~rl.critics.base.Critic` protocol) and
    :meth:`fit_statistics`; they build all their modules in ``__init__(cfg, layout)`` so that a
    checkpoint can rebuild them.
    """

    name: ClassVar[str]

    def __init__(self, cfg: CriticConfig, layout: ObsLayout) -> None:
        super().__init__()
        if cfg.name != self.name:
            raise ValueError(f"{type(self).__name__} needs CriticConfig.name={self.name!r}, got {cfg.name!r}")
        self.cfg = cfg
        self.layout = layout
        self.dataset_hash = ""
        #: the within-state estimate rerank-train-critic made on held-out states (rl.critics.within_state),
        #: kept in the checkpoint: the safe selector executes the base for a critic shown no better than random
        self.within_state: dict[str, Any] | None = None
        self.features = FeatureBuilder(
            layout,
            chunk_frame=cfg.chunk_frame,
            use_pose=cfg.use_pose,
            use_joints=cfg.use_joints,
            object_block=cfg.object_block,
        )

    # ----------------------------------------------------------------------------- the protocol
    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def fit_statistics(self, td: TensorDictBase) -> None:
        """Fit normalisers (and any data-derived constants) on the training rows."""
        raise NotImplementedError

    @property
    def device(self) -> torch.device:
        return self.features.obs_norm.mean.device

    @torch.no_grad()
    def feature_moments(self, td: TensorDictBase) -> tuple[Moments, Moments]:
        """The float64 moments of decision rows' raw observation and chunk features: what
        ``features.fit(td)`` folds into ``obs_norm`` and ``chunk_norm`` (for statistics over a stream)."""
        f = self.features
        group = td.get(keys.OBS)
        return (
            Moments.of(f.raw_obs(group).float(), f.obs_norm.shape),
            Moments.of(f.raw_chunk(td.get(keys.CHUNK).float(), f.pose_of(group)), f.chunk_norm.shape),
        )

    # ---------------------------------------------------------------------------------- checks
    def check_inputs(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Validate ``score`` inputs against the layout.

        Returns ``(observation tensors by name, chunks)`` on the critic's device, float32. Raises
        ``ValueError`` saying what was given and what the checkpoint expects.
        """
        device = self.device
        group = self.obs_group(obs, device)
        batch = group["state"].shape[0]
        lay = self.layout
        if not isinstance(chunks, torch.Tensor):
            raise TypeError(
                f"chunks must be a torch.Tensor [B, n, {lay.chunk_len}, {lay.action_dim}], got "
                f"{type(chunks).__module__.split('.')[0]}.{type(chunks).__name__} (torch.as_tensor(x) converts an array)"
            )
        if chunks.dim() != 4:
            shape = list(chunks.shape)
            raise ValueError(f"chunks must be [B, n, T, D] = [B, n, {lay.chunk_len}, {lay.action_dim}], got {shape}")
        if chunks.shape[0] != batch or tuple(chunks.shape[2:]) != (lay.chunk_len, lay.action_dim):
            raise ValueError(
                f"chunks shape {list(chunks.shape)} does not match the critic: expected "
                f"[{batch}, n, {lay.chunk_len}, {lay.action_dim}] (B from the observation; T={lay.chunk_len}, "
                f"D={lay.action_dim} from the checkpoint)"
            )
        return group, _to(chunks, device)

    def obs_group(self, obs: TensorDictBase, device: torch.device | None = None) -> dict[str, torch.Tensor]:
        """The observation tensors the features use, checked and on the critic's device
        (:meth:`~rl.policies.features.FeatureBuilder.read`)."""
        return self.features.read(obs, self.device if device is None else device, "a critic's score")

    # ---------------------------------------------------------------------------- row prediction
    @torch.no_grad()
    def predict(self, td: TensorDictBase, batch_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Score each decision row's own chunk: ``(mean [N], std [N])``, in batches."""
        batch_size = batch_size or self.cfg.eval_batch_size
        means, stds = [], []
        for start in range(0, td.shape[0], batch_size):
            part = td[start : start + batch_size]
            m, s = self.score(part, part.get(keys.CHUNK).unsqueeze(1))
            means.append(m[:, 0])
            stds.append(s[:, 0])
        if not means:
            empty = torch.zeros(0, device=self.device)
            return empty, empty
        return torch.cat(means), torch.cat(stds)

    # -------------------------------------------------------------------------------- checkpoint
    def _normalizer_names(self) -> list[str]:
        return [name for name, m in self.named_modules() if isinstance(m, RunningNormalizer)]

    def value_range(self) -> list[float] | None:
        """``[v_min, v_max]`` of a histogram value head, ``None`` otherwise."""
        return None

    def save(self, path: str | os.PathLike[str], dataset_hash: str | None = None) -> Path:
        """Write the checkpoint (format in this module's docstring); returns the path."""
        if dataset_hash is not None:
            self.dataset_hash = str(dataset_hash)
        norm_names = self._normalizer_names()
        state = {k: v.detach().cpu() for k, v in self.state_dict().items()}
        normalization = {n: {k[len(n) + 1 :]: v for k, v in state.items() if k.startswith(n + ".")} for n in norm_names}
        weights = {k: v for k, v in state.items() if not any(k.startswith(n + ".") for n in norm_names)}
        body: dict[str, Any] = {
            "critic": self.name,
            "config": self.cfg.to_dict(),
            "obs_layout": self.layout.to_dict(),
            "dataset_hash": self.dataset_hash,
            "normalization": normalization,
            "value_range": self.value_range(),
            "weights": weights,
            "within_state": self.within_state,
        }
        return checkpoint.write(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, body)

    @classmethod
    def from_checkpoint(cls, ckpt: dict[str, Any]) -> OfflineCritic:
        """Rebuild from a loaded checkpoint dict (see :func:`rl.critics.load`)."""
        cfg = CriticConfig.from_dict(ckpt["config"], drop_unknown=True)  # early checkpoints held every variant's fields
        layout = ObsLayout.from_dict(ckpt["obs_layout"])
        critic = cls(cfg, layout)
        state = dict(ckpt["weights"])
        for name, stats in ckpt["normalization"].items():
            state.update({f"{name}.{k}": v for k, v in stats.items()})
        critic.load_state_dict(state, strict=True)
        critic.dataset_hash = str(ckpt.get("dataset_hash", ""))
        critic.within_state = ckpt.get("within_state")
        critic.eval()
        return critic


def _to(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``x`` as float32 on ``device``, without a copy when it already is."""
    if x.device != device or x.dtype != torch.float32:
        return x.to(device=device, dtype=torch.float32)
    return x
