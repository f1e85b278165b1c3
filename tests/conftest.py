"""Suite-wide settings: one torch thread (with the second core busy, a second thread mostly waits)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)
