"""The evaluation's online mode: the arms' paired episodes run (:func:`online`, videos' episodes
recorded) and summarised into the report's online section (:func:`summarise_online`: success,
returns, paired differences against base, the oracle's pass@N, headroom, pairing by start digest)."""

from __future__ import annotations

import dataclasses
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from tensordict import TensorDict

from rl.data import store
from rl.data.rollout import EpisodeSpec, episode_spec
from rl.envs.config import task_key
from rl.envs.registry import task_from_config
from rerank import metrics as M
from rerank.arms import ArmPolicy, arm_label, arm_policy, extra_critic_label, selector_label, video_arms
from rerank.config import EvaluateConfig
from rerank.eval_jobs import run_jobs
from rerank.result_log import ResultLog
from rerank.videos import recording_path, save_recording

EVAL_SEED_OFFSET = 1_000_003  # evaluation starts never coincide with a collection's episode seeds


def _spec_dict(s: EpisodeSpec) -> dict:
    return {"episode": s.episode, "variant": s.variant, "seed": s.seed}


def online(cfg: EvaluateConfig, out: Path, log: ResultLog, chunk_len: int) -> dict:
    """The online arms' episodes (:mod:`rerank.evaluate`'s doc); ``chunk_len``: the built base policy's."""
    task, variants = task_key(cfg.task), str(cfg.variants)
    has_success = bool(getattr(task_from_config(cfg.task), "has_success", True))
    seed = int(cfg.seed) + EVAL_SEED_OFFSET
    e = int(cfg.episodes)
    starts = [episode_spec(task, variants, seed, i) for i in range(e)]
    ns = sorted({int(x) for x in cfg.n})
    # pass@N is an oracle of success: a task without a success signal runs no replicates for it
    m = int(cfg.oracle_samples) if has_success else 1
    if not has_success and int(cfg.oracle_samples) > 1:
        print(f"{task} has no success signal: arms are compared by return, no best-of-N oracle (oracle_samples ignored)")
    jobs = []
    k_videos = min(int(cfg.videos), e)
    recorded = video_arms(cfg) if k_videos else []
    rec_dir = out / "videos" / "recordings"

    def add(key: str, policy: ArmPolicy) -> None:
        done = log.done(key)
        if key not in recorded:
            jobs.append((key, policy, [_spec_dict(s) for s in starts if s.episode not in done]))
            return
        # The video episodes run as their own job of the same arm (same key, so the same noise:
        # an episode does not depend on its batch) whose policy records the candidates; one that
        # finished in an earlier run without a recording runs again for it (logged once).
        jobs.append((key, policy, [_spec_dict(s) for s in starts[k_videos:] if s.episode not in done]))
        todo = [s for s in starts[:k_videos] if s.episode not in done or not recording_path(rec_dir, key, s.episode).exists()]
        if key != "base#0":  # a reranked arm: its candidates and their scores at every decision
            policy = dataclasses.replace(policy, config=dataclasses.replace(policy.config, record_candidates=True))
        jobs.append((key, policy, [{**_spec_dict(s), "record": True} for s in todo]))

    # Replicate j of the base runs every start again with fresh policy noise; replicate 0 is the
    # base arm. The compared arms run first, the oracle's extra replicates last.
    add("base#0", arm_policy(cfg, "base", 1, chunk_len))
    if cfg.mode_arm:
        add("mode@1", arm_policy(cfg, "mode", 1, chunk_len))
    for n in ns:
        for arm in ["reranked"] + (["random"] if cfg.random_arm else []):
            add(f"{arm}@{n}", arm_policy(cfg, arm, n, chunk_len))
        for sel in cfg.extra_selectors:
            add(f"reranked/{selector_label(sel)}@{n}", arm_policy(cfg, "reranked", n, chunk_len, selector=sel))
        if cfg.mode_candidate_arm:
            add(f"reranked+mode@{n}", arm_policy(cfg, "reranked", n, chunk_len, include_mode=True))
        if cfg.online_extra_critics:
            for path in cfg.extra_critics:
                label = extra_critic_label(path)
                add(f"reranked[{label}]@{n}", arm_policy(cfg, "reranked", n, chunk_len, critic=path))
                for sel in cfg.extra_selectors:  # every online critic under every selector
                    add(
                        f"reranked[{label}]/{selector_label(sel)}@{n}",
                        arm_policy(cfg, "reranked", n, chunk_len, critic=path, selector=sel),
                    )
    for j in range(1, max(1, m)):
        add(f"base#{j}", arm_policy(cfg, "base", 1, chunk_len))
    dec_dir = out / "base_decisions"

    def on_result(row: dict) -> None:
        decisions = row.pop("decisions", None)
        recording = row.pop("recording", None)
        if recording is not None:
            save_recording(recording_path(rec_dir, row["key"], row["episode"]), recording)
            if row["episode"] in log.done(row["key"]):  # re-run only for its recording
                return
        if decisions is not None:
            store.commit_shard(
                dec_dir,
                f"e{row['episode']:07d}-{time.time_ns() % 10**9:09d}",
                TensorDict({}, [0]),
                decisions,
                {"episodes": [row["episode"]], "success": [row["success"]], "steps": row["steps"]},
            )
        log.append(row)

    run_jobs(cfg, jobs, on_result, "online episodes")
    return summarise_online(log.rows, e, ns, m, has_success=has_success)


def _arm_row(arm: str, n: int, recs: list[dict], has_success: bool) -> dict:
    """Success (with its Wilson interval) and returns (with a t-interval) of one arm's episodes."""
    ret = np.array([r["return"] for r in recs], float)
    disc = np.array([r.get("discounted_return", np.nan) for r in recs], float)
    lo_r, hi_r = M.mean_interval(ret)
    row = {
        "arm": arm,
        "n": n,
        "episodes": len(recs),
        "mean_return": float(ret.mean()),
        "return_ci_low": lo_r,
        "return_ci_high": hi_r,
        "mean_discounted_return": float(disc.mean()),
        "success_rate": None,
        "ci_low": None,
        "ci_high": None,
    }
    if has_success:
        k = sum(bool(r["success"]) for r in recs)
        lo, hi = M.wilson_interval(k, len(recs))
        row.update(success_rate=k / len(recs), ci_low=lo, ci_high=hi)
    decided = sum(int(r.get("n_decisions", 0)) for r in recs)
    if decided:  # a reranked arm: how often it executed the base's own draw (candidate 0)
        row["chose_base_fraction"] = sum(int(r.get("chose_base", 0)) for r in recs) / decided
        if any("kept_base" in r for r in recs):  # the safe selector overruled the critic's pick
            row["kept_base_fraction"] = sum(int(r.get("kept_base", 0)) for r in recs) / decided
    return row


def _pairing(rows: list[dict]) -> dict:
    """Whether every job started each episode from the same state, by the recorded digests."""
    digests: dict[int, set[str]] = defaultdict(set)
    keys_seen = set()
    for r in rows:
        if r.get("key", "").startswith("branch") or "start_digest" not in r:
            continue
        digests[r["episode"]].add(r["start_digest"])
        keys_seen.add(r["key"])
    mismatched = sorted(e for e, d in digests.items() if len(d) > 1)
    return {"paired": not mismatched, "checked_episodes": len(digests), "jobs": len(keys_seen), "mismatched_episodes": mismatched}


def summarise_online(rows: list[dict], episodes: int, ns: list[int], m: int, has_success: bool = True) -> dict:
    """The online section of the report from the finished episodes' rows (see :mod:`rerank.evaluate`'s doc)."""
    by_key: dict[str, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        if r["key"] != "branch":
            by_key[r["key"]][r["episode"]] = r
    ids = list(range(episodes))
    base = by_key.get("base#0", {})
    have = [i for i in ids if i in base]
    arms = [_arm_row("base", 1, [base[i] for i in have], has_success)] if have else []
    reps = [by_key.get(f"base#{j}", {}) for j in range(m)]
    headroom, mcnemar, oracle_rates, vs_base = {}, {}, {}, []
    for n in sorted(set(ns) | ({1} if "mode@1" in by_key else set())):
        if has_success and n <= m and n > 1:
            starts = [i for i in ids if all(i in r for r in reps)]
            if starts:
                p = np.array([M.pass_at_n(sum(bool(r[i]["success"]) for r in reps), m, n) for i in starts])
                rate = float(p.mean())
                lo, hi = M.wilson_interval(int(round(rate * len(p))), len(p))
                arms.append(
                    {
                        "arm": "oracle",
                        "n": n,
                        "episodes": len(p),
                        "success_rate": rate,
                        "ci_low": lo,
                        "ci_high": hi,
                        "mean_return": None,
                        "return_ci_low": None,
                        "return_ci_high": None,
                        "mean_discounted_return": None,
                    }
                )
                oracle_rates[n] = rate
        # every other arm at this N: random, reranked, reranked+mode, reranked[<critic>], mode (N = 1)
        for key in sorted(k for k in by_key if "@" in k and int(k.rsplit("@", 1)[1]) == n):
            arm, res = key.rsplit("@", 1)[0], by_key[key]
            common = [i for i in have if i in res]
            if not common:
                continue
            arms.append(_arm_row(arm, n, [res[i] for i in common], has_success))
            diff = M.paired_difference([res[i]["return"] for i in common], [base[i]["return"] for i in common])
            cmp = {
                "arm": arm,
                "n": n,
                "episodes": len(common),
                "return_difference": diff["mean"],
                "return_diff_ci_low": diff["ci_low"],
                "return_diff_ci_high": diff["ci_high"],
                "return_diff_p": diff["p_value"],
                "success_difference": None,
                "mcnemar_p": None,
                "mcnemar_test": None,
            }
            if has_success:
                s = np.array([res[i]["success"] for i in common], bool)
                b = np.array([base[i]["success"] for i in common], bool)
                test = M.mcnemar(b, s)
                cmp.update(success_difference=float(s.mean() - b.mean()), mcnemar_p=test["p_value"], mcnemar_test=test["method"])
                if arm == "reranked":
                    mcnemar[str(n)] = cmp["mcnemar_p"]
                    if n in oracle_rates and oracle_rates[n] != b.mean():
                        headroom[str(n)] = M.headroom_captured(float(s.mean()), float(b.mean()), oracle_rates[n])
            vs_base.append(cmp)
    return {
        "episodes": episodes,
        "has_success": has_success,
        "arms": arms,
        "vs_base": vs_base,
        "headroom_captured": headroom,
        "mcnemar_p": mcnemar,
        "oracle_samples": m,
        "pairing": _pairing(rows),
        "start_digests": _start_digests(by_key, ids),
        "per_episode": _per_episode(by_key, ids),
    }


def _start_digests(by_key: dict[str, dict[int, dict]], ids: list[int]) -> dict[str, list[str | None]]:
    """Every online job's (arm's and oracle replicate's) start digest per episode id (``None``
    where it has no row), so that a reader can check the pairing from report.json alone."""
    return {key: [rows[i].get("start_digest") if i in rows else None for i in ids] for key, rows in sorted(by_key.items())}


def _per_episode(by_key: dict[str, dict[int, dict]], ids: list[int]) -> list[dict]:
    """One row per start: its digest and each compared arm's outcome (the oracle's replicates left out)."""
    arms = ["base#0"] + sorted(k for k in by_key if "@" in k)
    out = []
    for i in ids:
        got = {arm_label(k): by_key[k][i] for k in arms if i in by_key.get(k, {})}
        if not got:
            continue
        digest = next((r.get("start_digest") for r in got.values() if r.get("start_digest")), None)
        out.append(
            {
                "episode": i,
                "start_digest": digest,
                "outcomes": {
                    a: {"success": bool(r["success"]), "return": float(r["return"]), "steps": int(r.get("steps", 0))}
                    for a, r in got.items()
                },
            }
        )
    return out
