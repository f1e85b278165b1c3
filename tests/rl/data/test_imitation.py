"""Behaviour-cloning rows: step windows carry their episode's outcome, whatever its episode id."""

import torch
from tensordict import TensorDict

from rl import keys
from rl.data.imitation import step_windows


def _steps(episodes: list[int], lengths: list[int], succeeded: set[int]) -> TensorDict:
    ep = torch.cat([torch.full((n,), e) for e, n in zip(episodes, lengths)])
    success = torch.cat([torch.tensor([False] * (n - 1) + [e in succeeded]) for e, n in zip(episodes, lengths)])
    n = ep.shape[0]
    target = torch.arange(n, dtype=torch.float32)[:, None].expand(n, 16).clone()
    return TensorDict({keys.OBS: TensorDict({"state": torch.zeros(n, 3)}, batch_size=[n]), keys.TARGET: target,
                       keys.EPISODE: ep, keys.VARIANT: torch.zeros(n, dtype=torch.long),
                       "next": TensorDict({"success": success[:, None]}, batch_size=[n])}, batch_size=[n])


def test_windows_stop_at_their_episode_and_carry_its_success_for_union_sized_ids():
    # a union offsets each dataset's ids by 1e9 per part: rows must not allocate a slot per possible id
    ids = [3, 500_000_000_002]
    rows = step_windows(_steps(ids, [5, 4], succeeded={500_000_000_002}), chunk_len=3)
    assert rows.get(keys.SUCCESS).tolist() == [False] * 5 + [True] * 4
    chunk = rows.get(keys.CHUNK)[:, :, 0]
    assert chunk[3].tolist() == [3, 4, 4] and chunk[4].tolist() == [4, 4, 4]  # the last target repeated, never the next episode's
    assert chunk[5].tolist() == [5, 6, 7] and chunk[8].tolist() == [8, 8, 8]
