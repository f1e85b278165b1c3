"""Device resolution, and denormal flushing that does not leak out of its block."""

import pytest
import torch

from rl.device import flush_denormals, resolve_device


def test_denormals_flush_inside_the_block_only():
    tiny = torch.tensor([1e-40], dtype=torch.float32)  # a float32 denormal
    assert float(tiny * 1.0) != 0.0
    with flush_denormals():
        assert float(tiny * 1.0) == 0.0
        with flush_denormals():
            pass
        assert float(tiny * 1.0) == 0.0, "a nested block must not switch flushing off"
    assert float(tiny * 1.0) != 0.0, "flushing leaked out of the block"


def test_device_names():
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            resolve_device("cuda")
