"""Suite-wide settings: one torch thread for every test (on 2 shared cores a second intra-op thread
mostly spin-waits and small nets ran up to 20x slower), so no test module sets its own; and rl
imported first, so that MuJoCo renders through EGL on a machine without a display."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import rl  # noqa: E402,F401  (before any test module imports mujoco: MUJOCO_GL=egl without a display, see rl/__init__.py)

import torch  # noqa: E402

torch.set_num_threads(1)
