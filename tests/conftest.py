"""Suite-wide settings: one torch thread for every test (on 2 shared cores a second intra-op thread
mostly spin-waits and small nets ran up to 20x slower), so no test module sets its own."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)
