"""Suite-wide settings: one torch thread for every test (on 2 shared cores a second intra-op thread
mostly spin-waits and small nets ran up to 20x slower), so no test module sets its own, restored
after every test (a command run with ``torch_threads: auto`` may choose more, and a later test
would otherwise inherit them); and rl imported first, so that MuJoCo renders through EGL on a
machine without a display."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

import rl  # noqa: E402,F401  (before any test module imports mujoco: MUJOCO_GL=egl without a display, see rl/__init__.py)

import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Every test starts with one torch thread, whatever the one before it set."""
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    yield


def pytest_collection_modifyitems(config, items):
    """Under ``--dist loadgroup`` (pytest-xdist, the suite's default) a test file's tests run on one
    worker, so its module fixtures (a collection, a trained critic) are built once; tests marked
    ``xdist_group`` share their group's worker (every Ray test: ``ray``)."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
