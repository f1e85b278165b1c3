"""Where a policy's random draws come from: one stream per batch row when the observation names it.

A batched rollout asks a policy for the chunks of many episodes at once. Drawn from one generator
for the whole batch, an episode's noise would depend on which other episodes share its batch, so
a resumed collection, another worker count or another backend would record other episodes. The
rollout runner therefore writes ``"noise_seed"`` ``[B]`` (int64) into the observation it hands
the policy: row ``i``'s draws then come from a generator seeded with ``noise_seed[i]``, in the
order the policy asks for them, and from nothing else. Without that key (a user calling
``sample`` on a plain observation) the draws come from the policy's own seeded generator.

Per-row generators cost a few microseconds a row and a decision; the physics of one control
step costs far more.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.seeding import mix


def row_seeds(obs: TensorDictBase) -> list[int] | None:
    """The observation's per-row noise seeds as Python ints, or ``None`` when it has none."""
    if not isinstance(obs, TensorDictBase) or keys.NOISE_SEED not in obs.keys():
        return None
    return [int(s) for s in obs.get(keys.NOISE_SEED).reshape(-1).tolist()]


def derive(seeds: list[int] | None, *salt: int) -> list[int] | None:
    """Per-row seeds for a sub-stream (``mix(seed_i, *salt)``); ``None`` stays ``None``."""
    return None if seeds is None else [mix(s, *salt) for s in seeds]


def with_row_seeds(obs: TensorDictBase, seeds: list[int] | None) -> TensorDictBase:
    """A shallow copy of ``obs`` carrying ``seeds`` as its ``"noise_seed"`` (``None``: none)."""
    out = obs.copy()
    if seeds is None:
        if keys.NOISE_SEED in out.keys():
            del out[keys.NOISE_SEED]
        return out
    out.set(keys.NOISE_SEED, torch.tensor(seeds, dtype=torch.int64, device=obs.device))
    return out


class RowNoise:
    """Draws of shape ``[B, *shape]``: row ``i`` from its own generator when ``seeds`` is given,
    else the whole batch from ``fallback``.

    Successive calls continue each row's stream, so a policy that asks for its draws in a fixed
    order gets, for row ``i``, values that depend on ``seeds[i]`` alone.
    """

    def __init__(
        self, batch: int, seeds: list[int] | None, fallback: torch.Generator | None = None, device: torch.device | str = "cpu"
    ) -> None:
        if seeds is not None and len(seeds) != batch:
            raise ValueError(f"{len(seeds)} noise seeds for a batch of {batch} rows")
        self.batch = int(batch)
        self.device = torch.device(device)
        self.fallback = fallback
        self._gens = None if seeds is None else [torch.Generator().manual_seed(s) for s in seeds]

    @property
    def per_row(self) -> bool:
        return self._gens is not None

    def randn(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return self._draw(torch.randn, shape, dtype)

    def rand(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return self._draw(torch.rand, shape, dtype)

    def _draw(self, fn, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        if self._gens is None:
            return fn(self.batch, *shape, generator=self.fallback, dtype=dtype).to(self.device)
        # drawn on the CPU, where a generator's stream does not depend on the device
        return torch.stack([fn(*shape, generator=g, dtype=dtype) for g in self._gens]).to(self.device)
