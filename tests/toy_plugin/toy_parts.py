"""A toy critic and a toy policy registered from outside the package, as another project would.

* ``toy_uniform`` (:class:`ToyUniformPolicy`): chunks of i.i.d. uniform actions in ``[-scale, scale]``
  for a gymnasium task with a box action space, drawn per row from the observation's noise seeds
  (so paired evaluation works);
* ``toy_linear`` (:class:`ToyLinearCritic`): ridge regression of the return to go on the
  normalised observation and chunk features, ``mean = [x_obs, x_chunk, 1] w``, ``std = 0``.

:func:`register` is this module's ``chunk_rerank.parts`` entry point (the test writes a
``dist-info`` declaring it), and it is also called directly by in-process tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.critics.config import CriticConfig
from rl.critics.evaluation import value_report
from rl.critics.offline import OfflineCritic
from rl.policies.noise import RowNoise, row_seeds


@dataclass
class ToyUniformConfig:
    """``policy=toy_uniform``: uniform chunks of ``chunk_len`` actions of ``action_dim`` entries."""

    name: str = "toy_uniform"
    action_dim: int = 2
    chunk_len: int = 8
    scale: float = 1.0

    AT_LEAST: ClassVar[dict[str, int]] = {"action_dim": 1, "chunk_len": 1}


class ToyUniformPolicy:
    """Uniform chunks; row ``i`` of a call draws from its own seed when the observation has one."""

    def __init__(self, cfg: ToyUniformConfig) -> None:
        self.chunk_len, self.action_dim, self.scale = int(cfg.chunk_len), int(cfg.action_dim), float(cfg.scale)
        self.generator = torch.Generator().manual_seed(0)

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def reset(self, batch_size: int) -> None:
        pass

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        rows = int(obs.batch_size[0])
        u = RowNoise(rows, row_seeds(obs), self.generator).rand(n, self.chunk_len, self.action_dim)
        return (2.0 * u - 1.0) * self.scale

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        return torch.zeros(int(obs.batch_size[0]), 1, self.chunk_len, self.action_dim)


@dataclass
class ToyLinearConfig(CriticConfig):
    """``critic=toy_linear``: the shared critic fields plus the ridge penalty."""

    name: str = "toy_linear"
    ridge: float = 1e-3
    use_pose: bool = False


class ToyLinearCritic(OfflineCritic):
    """``mean = [x_obs, x_chunk, 1] w`` with ``w`` the ridge solution; ``std = 0``."""

    name = "toy_linear"

    def __init__(self, cfg: ToyLinearConfig, layout: Any) -> None:
        super().__init__(cfg, layout)
        self.register_buffer("w", torch.zeros(self.features.obs_dim + self.features.chunk_dim + 1))

    def fit_statistics(self, td: TensorDictBase) -> None:
        self.features.fit(td)

    def design(self, x_obs: torch.Tensor, x_chunk: torch.Tensor) -> torch.Tensor:
        return torch.cat([x_obs, x_chunk, torch.ones(*x_chunk.shape[:-1], 1)], dim=-1)

    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        group, chunks = self.check_inputs(obs, chunks)
        x_obs = self.features.obs(group)  # [B, O]
        x_chunk = self.features.chunk(chunks, self.features.pose_of(group))  # [B, n, T*D]
        x = self.design(x_obs.unsqueeze(1).expand(-1, x_chunk.shape[1], -1), x_chunk)
        mean = x @ self.w
        return mean, torch.zeros_like(mean)


def fit_toy_linear(
    critic: ToyLinearCritic,
    cfg: ToyLinearConfig,
    table: TensorDictBase,
    train_rows: torch.Tensor,
    val_rows: torch.Tensor | None,
    device: torch.device,
    loop: Any,
    stats_rows: int,
) -> None:
    """The registered trainer: statistics, then the closed-form ridge fit; one history row."""
    train = table[train_rows]
    critic.fit_statistics(train)
    x = critic.design(*critic.features.decision_features(train))
    y = train.get(keys.RETURN_TO_GO).float().reshape(-1)
    gram = x.T @ x + cfg.ridge * torch.eye(x.shape[1])
    critic.w.copy_(torch.linalg.solve(gram, x.T @ y))
    row = {"epoch": 1, "train_loss": float(((x @ critic.w - y) ** 2).mean())}
    if val_rows is not None:  # the held-out figures every critic reports (rl.critics.evaluation)
        val = table[val_rows]
        pred, _ = critic.predict(val)
        report = value_report(pred, val.get(keys.RETURN_TO_GO).float().reshape(-1))
        row.update(val_loss=report["mse"], **{f"val_{k}": v for k, v in report.items()})
    loop.record(row)


def register() -> None:
    """Register both parts (the ``chunk_rerank.parts`` entry point; idempotent)."""
    from rl.critics.registry import CRITICS
    from rl.policies.registry import POLICIES

    POLICIES.register("toy_uniform", config=ToyUniformConfig, build=ToyUniformPolicy, replace=True)
    CRITICS.register(
        "toy_linear",
        config=ToyLinearConfig,
        build=ToyLinearCritic,
        load=ToyLinearCritic.from_checkpoint,
        train=fit_toy_linear,
        replace=True,
    )
