"""The rebuild of step and decision rows from a format's frames is the collector's own assembly:
on collected data it reproduces every row bit for bit; on frames with missing flags it fills them
as documented."""

import torch
from tensordict import TensorDict

from rl import keys
from rl.data.formats.columns import differing_keys
from rl.data.formats.rebuild import build_decisions, complete_steps

FRAME_KEYS = (
    keys.OBS,
    keys.ACTION,
    keys.TARGET,
    keys.REWARD,
    keys.DONE,
    keys.TERMINATED,
    keys.TRUNCATED,
    keys.SUCCESS_NEXT,
    keys.DIK_POSITION_ERROR,
    keys.DIK_ORIENTATION_ERROR,
    keys.EPISODE,
    keys.STEP,
)


def test_collected_rows_are_rebuilt_bit_for_bit(lift):
    steps, dec = lift.steps(), lift.decisions()
    ep = steps.get(keys.EPISODE)
    last = torch.cat([ep[1:] != ep[:-1], torch.tensor([True])])
    first = torch.cat([torch.tensor([True]), ep[1:] != ep[:-1]])
    rebuilt = complete_steps(
        steps.select(*FRAME_KEYS),
        gamma=lift.manifest["gamma"],
        final_obs=steps.get(("next", keys.OBS))[last],
        variants=steps.get(keys.VARIANT)[first],
    )
    assert differing_keys(steps, rebuilt) == [] and differing_keys(rebuilt, steps) == []
    side = dec.select(keys.EPISODE, keys.DECISION_T, keys.CHUNK, keys.SIM_STATE)
    rebuilt_dec = build_decisions(steps, gamma=lift.manifest["gamma"], side=side)
    assert differing_keys(dec, rebuilt_dec) == [] and differing_keys(rebuilt_dec, dec) == []


def _frames(n_per_episode, **flags):
    n = sum(n_per_episode)
    td = TensorDict(
        {
            keys.STATE: torch.arange(n, dtype=torch.float32)[:, None],
            keys.ACTION: torch.ones(n, 2),
            keys.REWARD: torch.ones(n, 1),
            keys.EPISODE: torch.repeat_interleave(torch.arange(len(n_per_episode)), torch.tensor(n_per_episode)),
            keys.STEP: torch.cat([torch.arange(k) for k in n_per_episode]),
        },
        batch_size=[n],
    )
    for name, value in flags.items():
        td.set(("next", name), value.reshape(n, 1))
    return td


def test_missing_flags_are_filled_as_documented():
    report_steps = complete_steps(_frames([3, 2]), gamma=1.0)
    assert report_steps.get(keys.TRUNCATED).reshape(-1).tolist() == [False, False, True, False, True]
    assert not report_steps.get(keys.TERMINATED).any() and torch.equal(
        report_steps.get(keys.DONE), report_steps.get(keys.TRUNCATED)
    )
    assert report_steps.get(keys.RETURN_TO_GO).tolist() == [3.0, 2.0, 1.0, 2.0, 1.0]
    # the last observation is repeated as the next one; inside an episode the next frame's is
    assert report_steps.get(("next", keys.OBS, "state")).reshape(-1).tolist() == [1.0, 2.0, 2.0, 4.0, 4.0]
    done = torch.tensor([False, False, True, False, False])  # the second episode stops without a flag
    filled = complete_steps(_frames([3, 2], done=done), gamma=1.0)
    assert filled.get(keys.TERMINATED).reshape(-1).tolist() == [False, False, True, False, False]
    assert filled.get(keys.TRUNCATED).reshape(-1).tolist() == [False, False, False, False, True]
    assert filled.get(keys.DONE).reshape(-1).tolist() == [False, False, True, False, True]
    assert torch.equal(filled.get(keys.TARGET), filled.get(keys.ACTION)) and not filled.get(keys.SUCCESS_NEXT).any()
