"""Which torch device a config's ``device`` names, and denormal flushing for CPU training."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """``"auto"``: CUDA when available, else the CPU; ``"cuda"`` without a GPU is an error that says so."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if str(name).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} but torch.cuda.is_available() is False; use 'auto' or 'cpu'")
    return torch.device(name)


_flushing = False  # torch offers no getter for the flag: what this module last set it to


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush denormal floats to zero inside the block, then restore the previous setting.

    Tiny gradients of near-zero weights made CPU training steps up to 10x slower on small
    datasets (0.26 s against 0.03 s a step for the flow policy on 500 episodes); zero is as good a
    value for them. Restored afterwards, since the flag is process-wide and other code (float
    property tests among them) expects IEEE arithmetic.
    """
    global _flushing
    previous = _flushing
    torch.set_flush_denormal(True)
    _flushing = True
    try:
        yield
    finally:
        torch.set_flush_denormal(previous)
        _flushing = previous
