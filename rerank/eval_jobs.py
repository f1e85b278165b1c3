"""The evaluation's workers and sharding: a worker runs its share of the jobs' episodes and yields
one row per finished episode (``_worker``); :func:`run_jobs` splits every job's episodes over
``workers`` processes or Ray tasks and hands each row on once."""

from __future__ import annotations

from collections.abc import Iterator

from rl import keys
from rl.policies.loading import build_policy
from rl.data.pool import run_workers
from rl.data.ray_pool import check_backend, run_ray_workers
from rl.threads import config_threads, set_torch_threads
from rl.data.rollout import EpisodeSpec, RolloutRunner
from rl.envs.config import env_options, task_key
from rl.seeding import digest, mix
from rerank.arms import ArmPolicy, arm_label, arm_noise_seed
from rerank.config import EvaluateConfig
from rerank.videos import recording_from_episode


def _worker(cfg: EvaluateConfig, worker: int, jobs: list[tuple[str, ArmPolicy, list[dict]]]) -> Iterator[tuple[str, dict]]:
    """Run ``jobs`` = [(job key, its :class:`ArmPolicy`, [spec dicts])]; yield ``("episode", row)`` per finished episode."""
    set_torch_threads(config_threads(cfg, processes=max(1, int(cfg.workers))), log=False)  # evaluate() resolved auto
    from rl.envs.env import make_env

    for key, arm, specs in jobs:
        if not specs:
            continue
        # episodes to record for a video (their commands, decisions and candidates; see rerank.videos)
        record = {s["episode"]: s["seed"] for s in specs if s.get("record")}
        specs = [{k: v for k, v in s.items() if k != "record"} for s in specs]
        env = make_env(
            task_key(cfg.task),
            num_envs=min(int(cfg.envs_per_worker), len(specs)),
            variant_set=str(cfg.variants),
            shaped_reward=bool(cfg.task.shaped_reward),
            **env_options(cfg.task),
        )
        # the policy's own generator (used only where an observation carries no noise seed) is
        # seeded per worker too, so no two workers ever draw the same stream
        policy = build_policy(arm.config, seed=mix(int(cfg.seed), digest(key), worker), deterministic=arm.deterministic)
        full = key == "base#0"
        runner = RolloutRunner(
            env,
            policy,
            replan_every=int(cfg.replan_every),
            gamma=float(cfg.gamma),
            record_sim_state=full,
            noise_seed=arm_noise_seed(cfg, key),
        )

        for rec in runner.episodes([EpisodeSpec(**s) for s in specs]):
            out = {
                "key": key,
                "episode": rec.episode,
                "success": bool(rec.success),
                "return": rec.episode_return,
                "discounted_return": rec.discounted_return,
                "start_digest": rec.start_digest,
                "steps": int(rec.steps.shape[0]),
            }
            if full:
                out["decisions"] = rec.decisions.exclude(keys.DECISION_INFO)
            if keys.DECISION_INFO in rec.decisions.keys():
                info = rec.decisions[keys.DECISION_INFO]
                out["fallbacks"] = int(info["fallback"].sum())
                out["chosen_std_mean"] = float(info["chosen_std"].mean())
                out["n_decisions"] = int(info.shape[0])
                if "kept_base" in info.keys():  # the safe selector executed the base's own draw
                    out["kept_base"] = int(info["kept_base"].sum())
                out["chose_base"] = int((info["chosen_index"] == 0).sum())
            if rec.episode in record:
                out["recording"] = recording_from_episode(rec, task_key(cfg.task), key, arm_label(key), record[rec.episode])
            yield "episode", out


def run_jobs(
    cfg: EvaluateConfig, jobs: list[tuple[str, ArmPolicy, list[dict]]], on_result, progress_desc: str = "episodes"
) -> None:
    """Spread jobs over ``workers`` processes or Ray tasks (``backend``; each job's specs split round-robin)."""
    total = sum(len(s) for _, _, s in jobs)
    if total == 0:
        return
    workers = max(1, min(int(cfg.workers), total))
    shares: list[list] = [[] for _ in range(workers)]
    for key, pol, specs in jobs:
        for w in range(workers):
            shares[w].append((key, pol, specs[w::workers]))
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=progress_desc, unit="ep")
    try:
        _run_shares(cfg, shares, on_result, bar)
    finally:  # an interrupt too: the bar's line ends before the command says what it kept
        if bar is not None:
            bar.close()


def _run_shares(cfg: EvaluateConfig, shares: list[list], on_result, bar) -> None:
    """Run one worker per share (:func:`run_jobs`), every episode's row to ``on_result`` once."""
    workers = len(shares)
    reported: set[tuple[str, int]] = set()

    def handle(kind: str, payload: dict) -> None:
        # each episode once: a Ray task re-run after its worker died reports its episodes again
        if kind == "episode" and (payload["key"], payload["episode"]) not in reported:
            reported.add((payload["key"], payload["episode"]))
            on_result(payload)
            if bar is not None:
                bar.update(1)

    if check_backend(cfg) == "ray":
        run_ray_workers(_worker, [(cfg, w, shares[w]) for w in range(workers)], handle, "evaluation", cfg.ray)
    else:
        run_workers(_worker, [(cfg, w, shares[w]) for w in range(workers)], handle, "evaluation")
