"""``rerank-render``: render recorded episodes of a dataset by replaying their recorded commands.

No policy and no critic run: each episode starts from its recorded start (the first decision's
saved simulator state where the dataset has one, else ``reset(variant, seed)`` with the seed the
collection derived for it, :func:`rl.data.rollout.episode_spec`) and is stepped with its recorded
joint commands, which retraces it exactly; the replay is checked against the recorded first
observation and outcome. Each episode becomes ``episode_00003.mp4`` (and ``.gif``, a frame strip
and a poster frame; :func:`rerank.videos.video_name`, as ``rerank-eval``'s) in ``out`` (default
``<dataset>/videos``), the executed chunk drawn at each decision (:mod:`rerank.videos`).

    rerank-render dataset=data/lift_scripted 'episodes=[0,1,2]'
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rl import keys
from rl.cli import hydra_command
from rl.config import typed
from rl.data.dataset import EpisodeDataset
from rl.data.rollout import episode_spec
from rl.envs.registry import supports_state
from rerank.config import RenderConfig
from rerank.videos import RECORDING_FORMAT, VideoSettings, paired_video, video_name


def dataset_recording(ds: EpisodeDataset, episode: int) -> dict:
    """The recording (:func:`rerank.videos.recording_from_episode`'s layout) of one dataset episode."""
    steps, decisions = ds.steps(), ds.decisions()
    rows = steps[steps[keys.EPISODE] == episode]
    dec = decisions[decisions[keys.EPISODE] == episode]
    if rows.shape[0] == 0:
        ids = ds.episode_ids()
        raise ValueError(
            f"{ds.root} has no episode {episode} (it has {len(ids)} episodes, ids {ids[0]}..{ids[-1]})"
            if ids
            else f"{ds.root} has no episodes"
        )
    m = ds.manifest
    spec = episode_spec(ds.task, m["variant_set"], int(m["seed"]), episode)
    variant = int(rows[keys.VARIANT][0])
    state = None
    if keys.SIM_STATE in dec.keys() and dec.shape[0] and int(dec[keys.DECISION_T][0]) == 0:
        state = dec[keys.SIM_STATE][0].numpy()
    info = dec[keys.DECISION_INFO] if keys.DECISION_INFO in dec.keys() else None
    policy = (m.get("policy") or {}).get("name", "policy")
    return {
        "format": RECORDING_FORMAT,
        "task": ds.task,
        "key": policy,
        "label": f"{policy} ({ds.root.name})",
        "episode": int(episode),
        "variant": variant,
        "seed": spec.seed,
        "state": state,
        "start_digest": "",
        "success": bool(rows["next", "success"].any()),
        "return": float(rows["next", "reward"].sum()),
        "steps": int(rows.shape[0]),
        "actions": rows[keys.ACTION],
        "first_observation": rows[keys.STATE][0].numpy(),
        "decision_t": dec[keys.DECISION_T],
        "decision_pose": dec[keys.POSE] if keys.POSE in dec.keys(True) else None,
        "chunks": dec[keys.CHUNK],
        "candidates": info["candidates"] if info is not None and "candidates" in info.keys() else None,
        "scores": info["candidate_mean"] if info is not None else None,
        "chosen": info["chosen_index"] if info is not None else None,
    }


def render_dataset(cfg: RenderConfig | Mapping[str, Any]) -> list[dict]:
    """Render ``cfg.episodes`` of ``cfg.dataset`` (a mapping is typed: :func:`rl.config.typed`);
    returns one dict of files per episode."""
    from rl.envs.render import check_renderer

    cfg = typed(RenderConfig, cfg)
    ds = EpisodeDataset.open(Path(cfg.dataset).expanduser())
    if not supports_state(ds.task):
        raise ValueError(
            f"rerank-render replays episodes in their simulator; {ds.task} is not MuJoCo-backed and has "
            "none to replay (a robot task, a MuJoCo gym env or Meta-World)"
        )
    settings = VideoSettings.from_config(cfg.video)
    episodes = [int(e) for e in cfg.episodes]
    if not episodes:
        raise ValueError("episodes is empty: name the episode ids to render, e.g. 'episodes=[0,1]'")
    check_renderer()  # one clear line before any work when no GL backend loads
    out = Path(cfg.out).expanduser().resolve() if cfg.out else ds.root.resolve() / "videos"
    done = []
    for e in episodes:
        info = paired_video([dataset_recording(ds, e)], settings, out, video_name(e))
        done.append({"episode": e, **info})
        print(f"episode {e}: {out / info['mp4']} ({info['frames']} frames, {info['width']}x{info['height']})")
    return done


main = hydra_command("render", render_dataset, "rerank-render")


if __name__ == "__main__":
    main()
