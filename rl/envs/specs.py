"""What every batched env of the project shares: its done flags, start requests and step masks.

A *start request* is ``"reset_seed"`` and ``"reset_variant"`` ``[B]`` (int64) in a reset
TensorDict: slot ``i`` starts from the initial state that seed and variant define. They are
declared in the env's ``state_spec``, so torchrl's ``TransformedEnv`` forwards them to the base
env's ``_reset`` (it selects the reset keys and the state keys of its input and drops the rest;
undeclared, the request never reached the simulator). The env writes back, in the same keys of
its reset output, the seed and variant every slot started from, requested or drawn, so a caller
can check that it got what it asked for (:func:`check_start_echo`).

These envs do not set ``_supports_set_state``: torchrl then forwards no ``set_state`` flag and
warns about nothing, and its rollouts' automatic resets (``select_reset_only``) keep drawing
fresh starts.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded

from rl import keys


def done_spec(b: int) -> Composite:
    """``done``, ``terminated`` and ``truncated`` flags ``[B, 1]`` of a batched env."""
    flag = Categorical(2, shape=(b, 1), dtype=torch.bool)
    return Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(b,))


def start_request_spec(b: int) -> Composite:
    """The ``state_spec`` of a batched env: ``"reset_seed"`` and ``"reset_variant"`` ``[B]`` int64."""
    return Composite({name: Unbounded(shape=(b,), dtype=torch.int64) for name in keys.START_REQUEST}, shape=(b,))


def parse_reset_request(tensordict: TensorDictBase | None, b: int):
    """``(mask [B] bool, seeds [B] | None, variant ids [B] | None)`` of a (partial) reset request."""
    mask = torch.ones(b, dtype=torch.bool)
    seeds = variants = None
    if tensordict is not None:
        if keys.RESET in tensordict.keys():
            mask = tensordict.get(keys.RESET).reshape(b)
        if keys.RESET_SEED in tensordict.keys():
            seeds = tensordict.get(keys.RESET_SEED).reshape(b)
        if keys.RESET_VARIANT in tensordict.keys():
            variants = tensordict.get(keys.RESET_VARIANT).reshape(b)
    return mask, seeds, variants


def check_start_echo(reset_out: TensorDictBase, slots: list[int], seeds: torch.Tensor, variants: torch.Tensor) -> None:
    """Raise unless the reset output reports that ``slots`` started from the requested seeds and variants.

    An env that dropped the request (for instance a wrapper that does not forward undeclared
    keys) either reports nothing or reports another start; either way the episode would not be
    the one asked for, so nothing is run from it.
    """
    missing = [k for k in keys.START_REQUEST if k not in reset_out.keys()]
    if missing:
        raise RuntimeError(
            f"the env's reset output has no {missing}: it cannot show that it honoured the requested start; "
            "use an env built by rl.envs.make_env (or one that declares reset_seed/reset_variant in its state_spec "
            "and writes back the start each slot used)"
        )
    idx = torch.as_tensor(slots, dtype=torch.long)
    got_seed = reset_out.get(keys.RESET_SEED).reshape(-1)[idx]
    got_variant = reset_out.get(keys.RESET_VARIANT).reshape(-1)[idx]
    if not (
        torch.equal(got_seed, seeds[idx].to(got_seed.dtype)) and torch.equal(got_variant, variants[idx].to(got_variant.dtype))
    ):
        bad = [int(s) for s, a, b, c, d in zip(idx, got_seed, seeds[idx], got_variant, variants[idx]) if a != b or c != d]
        raise RuntimeError(f"slots {bad} did not start from the requested seed and variant: the env ignored the start request")


def step_mask(tensordict: TensorDictBase, b: int) -> np.ndarray | None:
    """The ``"step_mask"`` ``[B, 1]`` of a step request as a numpy bool ``[B]`` (None: step every slot)."""
    if keys.STEP_MASK not in tensordict.keys():
        return None
    mask = tensordict.get(keys.STEP_MASK).reshape(b).numpy()
    return None if mask.all() else mask
