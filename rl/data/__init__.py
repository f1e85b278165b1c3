"""Episode datasets on disk, decision-level rows, returns, splits."""

from rl.data.dataset import EpisodeDataset, Split

__all__ = ["EpisodeDataset", "Split"]
