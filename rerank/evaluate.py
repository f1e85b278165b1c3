"""``rerank-eval``: does the critic predict returns, rank candidates, and raise success?

Three parts, each resumable (results are appended per finished episode to JSONL files in the
run folder, and a rerun skips what is there; Ctrl-C or SIGTERM keeps every finished episode's
row, the workers' last ones included, in whole lines, says so in one line and exits with status
130, see :mod:`rl.interrupts`):

- **online**: ``episodes`` paired start states on the chosen variant set. Arms: base (N=1),
  random-of-N, reranked-of-N, and (for tasks with a success signal) the best-of-N oracle, whose
  success is the unbiased pass@N over ``oracle_samples`` base replicates per start. Every arm and
  every replicate starts episode ``e`` from the identical simulator state: each episode records
  a digest of its start state and the report checks that they agree (``pairing``). Success with
  Wilson 95% intervals, returns undiscounted (the environment's scale) and discounted, and for
  every arm against base the paired return difference with a 95% t-interval and McNemar's test
  on success, and ``headroom_captured = (reranked − base) / (oracle − base)``.

  Randomness: an arm's policy draws per episode from ``noise_seed = mix(seed, digest(noise key))``
  (see :class:`~rl.data.rollout.RolloutRunner`), never from ``hash()``, so the same config gives
  the same figures in any process, with any number of workers. Every arm that draws from the base
  shares the base arm's noise key (:func:`noise_key`: common random numbers), so a reranker's
  candidate 0 is the base's own draw and reranked-of-4's candidates are the first 4 of
  reranked-of-16's; the oracle's replicates draw afresh. ``extra_selectors`` adds a reranked-of-N
  arm per selector (``reranked/<selector>``, and ``reranked[<critic>]/<selector>`` for each online
  extra critic); each reranked arm reports how often it executed candidate 0
  (``chose_base_fraction``) and how often the safe selector overruled its critic
  (``kept_base_fraction``).
- **offline**: the critic's prediction for every executed chunk of the base arm's held-out
  episodes against the observed return-to-go (MSE, R², Spearman, Kendall, success AUROC,
  return calibration error, SoftOPC).
- **branched**: M saved states of those episodes *where the base policy's N candidates differ*
  (after a committed grasp all candidates can be identical, and ranking them says nothing),
  each candidate rolled out R times by restoring the simulator (base policy continuing); the
  mean return is ground truth. States whose truth is constant are counted, not scored; top-1
  agreement, regret ratio and within-state Spearman are reported on the informative states with
  bootstrap 95% intervals over states (:mod:`rl.critics.within_state`, the estimate
  ``rerank-train-critic`` also makes); a critic whose within-state ranking is not shown better
  than random gets a one-line warning, printed and in ``report.json``'s ``warnings``.

With ``videos=K`` the first K starts of the base arm and of reranked-of-``video.n`` are also
recorded (their joint commands, and the reranked arm's N candidates and scores at every
decision) and rendered after the run, side by side, by replaying them (:mod:`rerank.videos`);
``report.md`` and ``report.html`` link the videos.

Before any episode runs, every critic's saved layout (task, state size, chunk shape) is checked
against the evaluated task and base policy (and, for videos, that a GL backend loads).
``report.json`` is strict JSON (``null`` for a missing number).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections import defaultdict
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from rl import interrupts, keys
from rl.cli import hydra_command
from rl.config import plain, typed
from rl.outputs import json_safe, run_dir
from rl.data.rollout import episode_spec
from rl.policies.config import RerankedPolicyConfig
from rl.policies.loading import build_policy
from rl.data import store
from rl.data.pool import run_workers
from rl.data.ray_pool import backend_runtime, check_backend, run_ray_workers
from rl.interrupts import Interrupted
from rl.threads import config_threads, set_torch_threads
from rl.data.rollout import EpisodeSpec, RolloutRunner
from rl.envs.config import env_options, task_key
from rl.envs.gym_names import is_gym_task
from rl.envs.gym_task import prepare_config, task_supports_state
from rl.envs.registry import task_from_config
from rl.critics import within_state as WS
from rl.seeding import digest, mix
from rerank import metrics as M
from rerank.config import EvaluateConfig
from rerank.videos import VideoSettings, evaluation_videos, recording_from_episode, recording_path, save_recording

EVAL_SEED_OFFSET = 1_000_003  # evaluation starts never coincide with a collection's episode seeds


# ----------------------------------------------------------------------------- arms and jobs
SPECIAL_CRITICS = ("random", "sb3_q")  # not files: a uniform scorer; the SB3 base's own Q networks


@dataclass(frozen=True)
class ArmPolicy:
    """What a job's worker builds: a typed policy config, and whether the arm executes the policy's
    mode (:func:`~rl.policies.loading.build_policy`'s ``deterministic``)."""

    config: Any
    deterministic: bool = False


def arm_policy(cfg: EvaluateConfig, arm: str, n: int, chunk_len: int, critic: str | None = None, include_mode: bool = False,
               selector=None) -> ArmPolicy:
    """The policy of an arm: ``base``, ``mode`` (the base's deterministic chunk), ``random``
    (random-of-N) or ``reranked`` (by ``critic``, default the main one; ``include_mode``: the
    base's mode joins the N candidates; ``selector``: default the config's). ``chunk_len``: the
    built base policy's, recorded in a reranked arm's config."""
    if arm == "base":
        return ArmPolicy(cfg.policy)
    if arm == "mode":
        return ArmPolicy(cfg.policy, deterministic=True)
    return ArmPolicy(RerankedPolicyConfig(
        base=plain(cfg.policy), critic_path="random" if arm == "random" else (critic or cfg.critic_path), n=int(n),
        selector="argmax" if arm == "random" else (cfg.selector if selector is None else selector),
        chunk_len=int(chunk_len), include_mode=include_mode))


def selector_label(selector) -> str:
    """How an extra selector's arm is named: ``lcb``, or ``lcb(kappa=2.0)`` for a dict with settings."""
    if isinstance(selector, str):
        return selector
    d = dict(selector)
    name = d.pop("name")
    return name + ("(" + ",".join(f"{k}={v}" for k, v in sorted(d.items())) + ")" if d else "")


def arm_label(key: str) -> str:
    """How a job is named to a person: ``base#0`` -> ``base``, ``reranked@16`` -> ``reranked-of-16``."""
    if key.startswith("base#"):
        return "base" if key == "base#0" else f"base (replicate {key[5:]})"
    arm, _, n = key.rpartition("@")
    return f"{arm}-of-{n}" if arm else key


def video_arms(cfg: EvaluateConfig) -> list[str]:
    """The job keys whose first ``videos`` episodes are recorded: the base and the reranked arm at
    ``video.n`` (``null``: the largest N)."""
    ns = sorted({int(x) for x in cfg.n})
    n = cfg.video.n or ns[-1]
    if int(n) not in ns:
        raise ValueError(f"video.n={n} is not one of the evaluated n={ns}")
    return ["base#0", f"reranked@{int(n)}"]


def extra_critic_label(path: str) -> str:
    """How an extra critic is named in the report: its run folder (``sb3_q`` as is)."""
    return path if path in SPECIAL_CRITICS else Path(path).parent.name


def noise_key(key: str) -> str:
    """The key a job's noise is drawn under. Every arm that draws from the base (the base, random-
    and reranked-of-N at any N, with any critic or selector) shares the base arm's: common random
    numbers, so at the same observation a reranker's candidate 0 is the base's own draw and
    reranked-of-4's candidates are the first 4 of reranked-of-16's (:mod:`rerank.policy`); arm
    differences are then not mixed with sampling noise. The oracle's replicates ``base#j`` and
    the branched rollouts keep their own streams (they must be independent draws)."""
    return "base#0" if "@" in key else key


def arm_noise_seed(cfg: EvaluateConfig, key: str) -> int:
    """The noise seed of a job (an arm, an oracle replicate, the branched rollouts): a stable
    function of the config's seed and the job's :func:`noise_key`, the same in every process and worker."""
    return mix(int(cfg.seed), digest(noise_key(key)))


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
        env = make_env(task_key(cfg.task), num_envs=min(int(cfg.envs_per_worker), len(specs)),
                       variant_set=str(cfg.variants), shaped_reward=bool(cfg.task.shaped_reward), **env_options(cfg.task))
        # the policy's own generator (used only where an observation carries no noise seed) is
        # seeded per worker too, so no two workers ever draw the same stream
        policy = build_policy(arm.config, seed=mix(int(cfg.seed), digest(key), worker), deterministic=arm.deterministic)
        full = key == "base#0"
        runner = RolloutRunner(env, policy, replan_every=int(cfg.replan_every), gamma=float(cfg.gamma),
                               record_sim_state=full, noise_seed=arm_noise_seed(cfg, key))

        for rec in runner.episodes([EpisodeSpec(**s) for s in specs]):
            out = {"key": key, "episode": rec.episode, "success": bool(rec.success), "return": rec.episode_return,
                   "discounted_return": rec.discounted_return, "start_digest": rec.start_digest,
                   "steps": int(rec.steps.shape[0])}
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
                out["recording"] = recording_from_episode(rec, task_key(cfg.task), key, arm_label(key),
                                                          record[rec.episode])
            yield "episode", out


def run_jobs(cfg: EvaluateConfig, jobs: list[tuple[str, ArmPolicy, list[dict]]], on_result, progress_desc: str = "episodes") -> None:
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


# ----------------------------------------------------------------------------- persistence
class ResultLog:
    """Append-only JSONL of finished episodes; a torn last line (a kill mid-write) is ignored, and
    an interrupt (:mod:`rl.interrupts`) waits for the line being written."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict] = []
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    self.rows.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
            # rewrite without a torn tail so later appends start on a fresh line
            path.write_text("".join(json.dumps(r) + "\n" for r in self.rows))
        self._fh = open(path, "a")

    def done(self, key: str) -> set[int]:
        return {r["episode"] for r in self.rows if r["key"] == key}

    def append(self, row: dict) -> None:
        line = json.dumps(row) + "\n"
        with interrupts.deferred():
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self.rows.append(row)

    def close(self) -> None:
        self._fh.close()


def _spec_dict(s: EpisodeSpec) -> dict:
    return {"episode": s.episode, "variant": s.variant, "seed": s.seed}


# ----------------------------------------------------------------------------- online
def online(cfg: EvaluateConfig, out: Path, log: ResultLog, chunk_len: int) -> dict:
    """The online arms' episodes (module doc); ``chunk_len``: the built base policy's."""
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
                    add(f"reranked[{label}]/{selector_label(sel)}@{n}",
                        arm_policy(cfg, "reranked", n, chunk_len, critic=path, selector=sel))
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
            store.commit_shard(dec_dir, f"e{row['episode']:07d}-{time.time_ns() % 10**9:09d}", TensorDict({}, [0]), decisions,
                               {"episodes": [row["episode"]], "success": [row["success"]], "steps": row["steps"]})
        log.append(row)

    run_jobs(cfg, jobs, on_result, "online episodes")
    return summarise_online(log.rows, e, ns, m, has_success=has_success)


def _arm_row(arm: str, n: int, recs: list[dict], has_success: bool) -> dict:
    """Success (with its Wilson interval) and returns (with a t-interval) of one arm's episodes."""
    ret = np.array([r["return"] for r in recs], float)
    disc = np.array([r.get("discounted_return", np.nan) for r in recs], float)
    lo_r, hi_r = M.mean_interval(ret)
    row = {"arm": arm, "n": n, "episodes": len(recs), "mean_return": float(ret.mean()), "return_ci_low": lo_r,
           "return_ci_high": hi_r, "mean_discounted_return": float(disc.mean()), "success_rate": None,
           "ci_low": None, "ci_high": None}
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
    return {"paired": not mismatched, "checked_episodes": len(digests), "jobs": len(keys_seen),
            "mismatched_episodes": mismatched}


def summarise_online(rows: list[dict], episodes: int, ns: list[int], m: int, has_success: bool = True) -> dict:
    """The online section of the report from the finished episodes' rows (see the module doc)."""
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
                arms.append({"arm": "oracle", "n": n, "episodes": len(p), "success_rate": rate, "ci_low": lo, "ci_high": hi,
                             "mean_return": None, "return_ci_low": None, "return_ci_high": None,
                             "mean_discounted_return": None})
                oracle_rates[n] = rate
        # every other arm at this N: random, reranked, reranked+mode, reranked[<critic>], mode (N = 1)
        for key in sorted(k for k in by_key if "@" in k and int(k.rsplit("@", 1)[1]) == n):
            arm, res = key.rsplit("@", 1)[0], by_key[key]
            common = [i for i in have if i in res]
            if not common:
                continue
            arms.append(_arm_row(arm, n, [res[i] for i in common], has_success))
            diff = M.paired_difference([res[i]["return"] for i in common], [base[i]["return"] for i in common])
            cmp = {"arm": arm, "n": n, "episodes": len(common), "return_difference": diff["mean"],
                   "return_diff_ci_low": diff["ci_low"], "return_diff_ci_high": diff["ci_high"],
                   "return_diff_p": diff["p_value"], "success_difference": None, "mcnemar_p": None, "mcnemar_test": None}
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
    return {"episodes": episodes, "has_success": has_success, "arms": arms, "vs_base": vs_base,
            "headroom_captured": headroom, "mcnemar_p": mcnemar, "oracle_samples": m, "pairing": _pairing(rows),
            "start_digests": _start_digests(by_key, ids), "per_episode": _per_episode(by_key, ids)}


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
        out.append({"episode": i, "start_digest": digest,
                    "outcomes": {a: {"success": bool(r["success"]), "return": float(r["return"]), "steps": int(r.get("steps", 0))}
                                 for a, r in got.items()}})
    return out


# ----------------------------------------------------------------------------- offline
def _predict_executed(critic, decisions: TensorDict) -> np.ndarray:
    preds = []
    for start in range(0, decisions.shape[0], 4096):
        d = decisions[start : start + 4096]
        mean, _ = critic.score(d, d[keys.CHUNK][:, None])
        preds.append(mean[:, 0])
    return torch.cat(preds).numpy()


def offline(cfg: EvaluateConfig, out: Path, critics: dict) -> dict:
    dec_dir = out / "base_decisions"
    shards = store.committed_shards(dec_dir)
    if not shards:
        return {}
    decisions = store.cat_tables([store.load_table(s, "decisions") for s in shards])
    decisions = decisions[torch.argsort(decisions[keys.EPISODE] * 10_000 + decisions[keys.DECISION_T])]  # arrival order -> canonical
    observed = decisions[keys.RETURN_TO_GO].numpy().astype(float)
    success = decisions[keys.SUCCESS].numpy().astype(bool)
    result = {}
    for name, critic in critics.items():
        pred = _predict_executed(critic, decisions)
        cal = M.return_calibration(pred, observed, n_bins=10)
        first = decisions[keys.DECISION_T].numpy() == 0
        row = {
            "mse": M.mse(pred, observed), "r2": M.r2(pred, observed), "spearman": M.spearman(pred, observed),
            "spearman_ceiling": M.spearman_ceiling(observed), "kendall": M.kendall(pred, observed), "auroc": M.auroc(pred, success),
            "auroc_initial_state": M.auroc(pred[first], success[first]) if first.any() else float("nan"),
            "ece": cal["error"], "ece_kind": "binned return calibration (mean |predicted - observed| over 10 bins)",
            "soft_opc": M.soft_opc(pred, success), "n_decisions": int(len(pred)),
            "n_episodes": int(len(np.unique(decisions[keys.EPISODE].numpy()))),
        }
        rng = np.random.default_rng(0)
        pick = rng.choice(len(pred), size=min(len(pred), 2000), replace=False)
        row["scatter"] = {"pred": pred[pick].tolist(), "observed": observed[pick].tolist()}
        row["calibration"] = {k: cal[k] for k in ("centres", "predicted", "observed", "counts")}
        result[name] = row
    return result


# ----------------------------------------------------------------------------- branched
def branched(cfg: EvaluateConfig, out: Path, critics: dict, log: ResultLog) -> dict:
    """Branched truth on informative held-out states (:mod:`rl.critics.within_state`), rolled out
    over the evaluation's workers; every critic's within-state figures and verdict."""
    bcfg = cfg.branched
    m_states, n_cand, reps = int(bcfg.states), int(bcfg.n), int(bcfg.rollouts)
    shards = store.committed_shards(out / "base_decisions")
    if not shards:
        return {}
    cand_path = out / "branched_candidates.pt"
    if cand_path.exists():
        saved = torch.load(cand_path, weights_only=False)
        states, cands, selection = saved["states"], saved["candidates"], saved["selection"]
    else:
        decisions = store.cat_tables([store.load_table(s, "decisions") for s in shards])
        order = torch.argsort(decisions[keys.EPISODE] * 10_000 + decisions[keys.DECISION_T])  # shard order is arrival order
        base = build_policy(cfg.policy, seed=int(cfg.seed) + 17)
        states, cands, selection = WS.informative_states(base, decisions[order], m_states, n_cand, int(cfg.seed),
                                                         float(bcfg.min_candidate_spread))
        torch.save({"states": states, "candidates": cands, "selection": selection}, cand_path)
    m_states = states.shape[0]
    if m_states == 0:
        return {"states": 0, "n": n_cand, "rollouts": reps, **selection}
    common = bool(bcfg.common_noise)
    specs = WS.branch_specs(states, cands, reps, skip=log.done("branch"), common_noise=common)
    run_jobs(cfg, [("branch", ArmPolicy(cfg.policy), specs)], log.append, "branched rollouts")
    truth = WS.truth_matrix({r["episode"]: r["return"] for r in log.rows if r["key"] == "branch"}, m_states, n_cand, reps)
    informative = truth.max(1) > truth.min(1)  # some candidate's truth differs from another's
    result = {"states": m_states, "n": n_cand, "rollouts": reps, "common_noise": common, **selection,
              "informative_states": int(informative.sum()), "constant_truth_states": int((~informative).sum())}
    per = {}
    for name, critic in critics.items():
        per[name] = WS.ranking_figures(critic, states, cands, truth, seed=int(cfg.seed))
        per[name]["better_than_random"] = WS.better_than_random(per[name])
        per[name]["warning"] = WS.verdict(per[name], who=f"critic {name}")
    result["by_critic"] = per
    return result


# ----------------------------------------------------------------------------- main
def gated_line(name: str, critic) -> str:
    """The line said of a critic whose saved within-state estimate is no better than random."""
    ws = critic.within_state
    rr = ws.get("regret_ratio_ci") or [float("nan")] * 2
    return (f"WARNING: critic {name} was not better than random at ranking candidates at one state when trained "
            f"(regret ratio {ws.get('regret_ratio', float('nan')):.2f} [{rr[0]:.2f}, {rr[1]:.2f}] on "
            f"{ws.get('informative_states')} held-out states): the safe selector executes the base's own draw with it")


def check_compatible(cfg: EvaluateConfig, critics: dict, critic_paths: dict) -> dict:
    """Raise one line naming what differs when a critic or the base policy was trained on another
    task or layout than the evaluation runs (checked before any episode, not after a traceback).
    Returns the evaluation's layout: ``task``, ``state_dim``, ``chunk_len`` (the built base
    policy's) and, where the policy has one, ``action_dim``."""
    task, name = task_from_config(cfg.task), task_key(cfg.task)
    policy = build_policy(cfg.policy, seed=0)
    want = {"task": name, "state_dim": int(task.state_dim()), "chunk_len": int(policy.chunk_len)}
    if hasattr(policy, "action_dim"):
        want["action_dim"] = int(policy.action_dim)
    for what, obj in [("base policy", policy)] + [(f"critic {critic_paths[k]}", c) for k, c in critics.items()]:
        layout = getattr(obj, "layout", None)
        have = layout if isinstance(layout, dict) else (layout.to_dict() if layout is not None else None)
        if have is None:
            continue
        diffs = [f"{k} {have[k]!r} (evaluation: {v!r})" for k, v in want.items()
                 if k in have and have[k] not in (None, "", "unknown") and have[k] != v]
        if diffs:
            raise ValueError(f"{what} does not fit this evaluation of {name}: it was trained with " + ", ".join(diffs)
                             + "; pass one trained on this task's data")
    return want


def evaluate(cfg: EvaluateConfig | Mapping[str, Any]) -> Path:
    """Run ``rerank-eval`` (module doc) on its typed config (a mapping is typed: :func:`rl.config.typed`);
    returns the run folder, which holds ``report.json``, ``report.md`` and ``report.html``."""
    from rl.critics import load as load_critic
    from rerank.report import write_report

    cfg = typed(EvaluateConfig, cfg)
    cfg = dataclasses.replace(cfg, torch_threads=set_torch_threads(config_threads(cfg, processes=max(1, int(cfg.workers)))))
    cfg = prepare_config(cfg)  # gym tasks: replan_every 1, no branched mode
    check_backend(cfg)
    out = run_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    resolve = lambda p: p if p in SPECIAL_CRITICS else str(Path(p).expanduser().resolve())  # noqa: E731
    cfg = dataclasses.replace(cfg, critic_path=resolve(cfg.critic_path), extra_critics=[resolve(p) for p in cfg.extra_critics])
    critic_paths = {"critic": cfg.critic_path, **{f"extra_{i}": p for i, p in enumerate(cfg.extra_critics)}}
    critics, paths_by_name = {}, {}
    for name, path in critic_paths.items():
        if path == "sb3_q":  # the SB3 base's own Q networks
            from rl.critics.sb3_q import SB3QCritic

            c = SB3QCritic(build_policy(cfg.policy, seed=0))
        elif not Path(path).is_file():
            raise FileNotFoundError(f"no critic checkpoint at {path} (write one with rerank-train-critic)")
        else:
            c = load_critic(path)
        key = f"{c.name}:{extra_critic_label(path)}" if name != "critic" else c.name
        critics[key], paths_by_name[key] = c, path
    chunk_len = int(check_compatible(cfg, critics, paths_by_name)["chunk_len"])
    gated = [name for name, c in critics.items() if not WS.trusted(c)]
    distrusted = [gated_line(name, critics[name]) for name in gated]
    for line in distrusted:
        print(line)
    modes = {str(m) for m in cfg.modes}
    if int(cfg.videos) > 0:  # before any episode runs: the arms, the task and a GL backend
        if "online" not in modes:
            raise ValueError("videos=K shows online episodes: add online to modes")
        if is_gym_task(task_key(cfg.task)) and not task_supports_state(task_key(cfg.task)):
            raise ValueError(f"videos=K replays episodes in their simulator; {task_key(cfg.task)} is not MuJoCo-backed "
                             "and has none to replay (videos need a robot task, a MuJoCo gym env or Meta-World)")
        video_arms(cfg)
        VideoSettings.from_config(cfg.video)
        from rl.envs.render import check_renderer

        check_renderer()
    main_name = next(iter(critics))
    log = ResultLog(out / "episodes.jsonl")
    report: dict = {"config": plain(cfg), "hashes": {n: (p if p in SPECIAL_CRITICS else hashlib.sha256(Path(p).read_bytes()).hexdigest()[:16])
                                              for n, p in critic_paths.items()}}
    report["hashes"]["critic_dataset"] = getattr(critics[main_name], "dataset_hash", "")
    report["warnings"] = list(distrusted)
    # which critics the gate turned off, by name (the verdict reads this, not the warning's wording)
    report["gated_critics"] = gated
    report["main_critic"] = main_name
    # SIGINT, SIGTERM: every finished episode stays in episodes.jsonl (a rerun skips it), one line, status 130
    with interrupts.handled():
        try:
            with backend_runtime(cfg):  # Ray (backend=ray) started once for every pool of the evaluation
                t0 = time.time()
                run_modes(cfg, out, modes, critics, log, report, chunk_len)
        except Interrupted:
            log.close()
            interrupts.exit_interrupted(interrupted_line(cfg, out, log))
    log.close()
    report["seconds"] = time.time() - t0
    report = json_safe(report)
    (out / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False))
    write_report(report, out)
    print_summary(report, out)
    return out


def run_modes(cfg: EvaluateConfig, out: Path, modes: set[str], critics: dict, log: ResultLog, report: dict,
              chunk_len: int) -> None:
    """The evaluation's parts (online, its videos, offline, branched), each into ``report``;
    ``chunk_len``: the built base policy's."""
    main_name = next(iter(critics))
    report["online"] = online(cfg, out, log, chunk_len) if "online" in modes else {}
    report["online"]["variants"] = str(cfg.variants)
    if int(cfg.videos) > 0 and "online" in modes:
        report["videos"] = evaluation_videos(out, video_arms(cfg), min(int(cfg.videos), int(cfg.episodes)),
                                             VideoSettings.from_config(cfg.video), labels=[arm_label(k) for k in video_arms(cfg)])
    if "offline" in modes:
        off = offline(cfg, out, critics)
        report["offline"] = off.get(main_name, {})
        report["offline_by_critic"] = {k: {kk: vv for kk, vv in v.items() if kk not in ("scatter", "calibration")} for k, v in off.items()}
    if "branched" in modes:
        br = branched(cfg, out, critics, log)
        if br:
            by_critic = br.pop("by_critic", {})
            report["branched"] = {**br, **by_critic.get(main_name, {})}
            report["branched_by_critic"] = {k: {kk: vv for kk, vv in v.items() if kk != "example"} for k, v in by_critic.items()}
            report["warnings"] += [v["warning"] for v in by_critic.values() if v.get("warning")]


def interrupted_line(cfg: EvaluateConfig, out: Path, log: ResultLog) -> str:
    """What an interrupted evaluation says: the episodes kept and how to resume (a run folder
    Hydra named, ``out`` unset, is a new one on every run: the rerun names it)."""
    again = "rerun the same command to resume" if cfg.out else f"rerun it with out={out} to resume"
    return f"rerank-eval: interrupted: {len(log.rows)} finished episodes kept in {log.path}; {again}"


def _f(x, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def print_summary(report: dict, out: Path) -> None:
    on = report.get("online") or {}
    if on.get("arms"):
        succ = on.get("has_success", True)
        print(f"{'arm':<10}{'N':>4}" + (f"{'success':>10}{'95% CI':>18}" if succ else "")
              + f"{'return':>10}{'95% CI':>20}{'episodes':>10}")
        for a in on["arms"]:
            line = f"{a['arm']:<10}{a['n']:>4}"
            if succ:
                line += f"{_f(a['success_rate']):>10}   [{_f(a['ci_low'])}, {_f(a['ci_high'])}]"
            line += f"{_f(a.get('mean_return'), '.2f'):>10}   [{_f(a.get('return_ci_low'), '.2f')}, {_f(a.get('return_ci_high'), '.2f')}]"
            print(line + f"{a['episodes']:>10}")
        print("returns are undiscounted episode returns; paired against base (same starts):")
        for c in on.get("vs_base", []):
            line = (f"  {c['arm']}@{c['n']}: return {c['return_difference']:+.3f} [{_f(c['return_diff_ci_low'])}, "
                    f"{_f(c['return_diff_ci_high'])}]")
            if succ:
                line += f", success {c['success_difference']:+.3f}, McNemar p {_f(c['mcnemar_p'], '.2g')}"
            print(line)
        for n, h in on.get("headroom_captured", {}).items():
            print(f"N={n}: headroom captured {_f(h, '.2f')}")
        pairing = on.get("pairing", {})
        if pairing:
            verdict = "identical start states in every arm" if pairing["paired"] else \
                f"START STATES DIFFER in episodes {pairing['mismatched_episodes'][:10]}: the comparison is not paired"
            print(f"pairing: {verdict} ({pairing['checked_episodes']} episodes, {pairing['jobs']} arms and replicates)")
    off = report.get("offline") or {}
    if off:
        print("offline: " + ", ".join(f"{k} {_f(off[k])}" for k in ("mse", "r2", "spearman", "kendall", "auroc", "ece", "soft_opc") if k in off))
    br = report.get("branched") or {}
    if br and "top1_agreement" in br:
        print(f"branched ({br['informative_states']} informative of {br['states']} states"
              f"{', common noise' if br.get('common_noise') else ''}; "
              f"{br['close_candidate_states']} examined states had candidates within min_candidate_spread): "
              + ", ".join(f"{k} {_f(br[k])} [{_f(br[k + '_ci'][0])}, {_f(br[k + '_ci'][1])}]"
                          for k in ("within_state_spearman", "top1_agreement", "regret_ratio")))
    for line in report.get("warnings") or []:
        print(line)
    from rerank.headline import verdict
    from rerank.report import report_pages

    print(verdict(report).text)
    for page in report_pages(out):  # report.html first
        print(f"report: {page}")


main = hydra_command("evaluate", evaluate, "rerank-eval")


if __name__ == "__main__":
    main()
