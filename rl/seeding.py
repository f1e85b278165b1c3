"""Stable seeds: integers mixed into integers, identical in every process and on every backend.

Python's ``hash()`` of a string is salted per process (``PYTHONHASHSEED``), so a seed derived
from it changes between two runs of the same command. Every seed in this project comes from
:func:`mix` of integers, or from :func:`digest` of a string (SHA-256, not salted).

:func:`mix` chains SplitMix64 (Steele, Lea and Flood 2014), whose finaliser is a bijection of
64-bit words with full avalanche: ``h_0 = 0``, ``h_{i+1} = f(h_i xor v_i)``, where
``f(x) = z_3``, ``z_1 = (x + φ) ⊕ ((x + φ) >> 30) · c_1``, ... (constants below). The result is
shifted to 63 bits so that it fits a non-negative ``int64`` tensor and ``torch.manual_seed``.
"""

from __future__ import annotations

import hashlib

_MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_C1, _C2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB


def _splitmix64(x: int) -> int:
    z = (x + _GOLDEN) & _MASK64
    z = ((z ^ (z >> 30)) * _C1) & _MASK64
    z = ((z ^ (z >> 27)) * _C2) & _MASK64
    return z ^ (z >> 31)


def mix(*values: int) -> int:
    """A 63-bit seed that depends on every value and their order (negative values wrap mod 2^64)."""
    h = 0
    for v in values:
        h = _splitmix64(h ^ (int(v) & _MASK64))
    return h >> 1


def digest(text: str) -> int:
    """A 63-bit integer of a string's SHA-256: the same in every process, unlike ``hash()``."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1
