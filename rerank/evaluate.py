"""``rerank-eval``: does the critic predict returns, rank candidates, and raise success?

Three parts, each resumable (results are appended per finished episode to JSONL files in the
run folder, and a rerun skips what is there):

- **online**: ``episodes`` paired start states (same seeds for every arm) on the chosen variant
  set. Arms: base (N=1), random-of-N, reranked-of-N, and the best-of-N oracle, whose success is
  the unbiased pass@N over ``oracle_samples`` independent base episodes per start. Success with
  Wilson 95% intervals, mean return, McNemar (reranked vs base, paired) and
  ``headroom_captured = (reranked − base) / (oracle − base)``.
- **offline**: the critic's prediction for every executed chunk of the base arm's held-out
  episodes against the observed return-to-go (MSE, R², Spearman, Kendall, success AUROC,
  return calibration error, SoftOPC).
- **branched**: from M saved states of those episodes, N base candidates each rolled out R
  times by restoring the simulator (base policy continuing); the mean return is ground truth
  for the within-state ranking metrics.
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from rl import keys
from rl.collect import CONFIG_DIR, build_policy, episode_spec
from rl.data import store
from rl.data.pool import run_workers
from rl.data.rollout import EpisodeRecord, EpisodeSpec, RolloutRunner
from rl.envs.gym_env import env_options, prepare_config, task_key
from rerank import metrics as M

EVAL_SEED_OFFSET = 1_000_003  # evaluation starts never coincide with a collection's episode seeds


# ----------------------------------------------------------------------------- arms and jobs
def arm_policy(cfg: dict, arm: str, n: int, critic: str | None = None) -> dict:
    base = dict(cfg["policy"])
    if arm == "base":
        return base
    return {"name": "reranked", "_target_": "rerank.policy.build_reranked", "_recursive_": False, "base": base,
            "critic": "random" if arm == "random" else (critic or cfg["critic"]), "n": int(n),
            "selector": cfg.get("selector", "argmax"), "chunk_len": base.get("chunk_len", 16)}


def _worker(cfg: dict, worker: int, jobs: list[tuple[str, dict, list[dict]]], queue) -> None:
    """Run ``jobs`` = [(job key, policy config, [spec dicts])]; report each finished episode."""
    torch.set_num_threads(int(cfg.get("torch_threads", 1)))
    from rl.envs.env import make_env

    parent = os.getppid()
    for key, policy_cfg, specs in jobs:
        if not specs:
            continue
        env = make_env(task_key(cfg["task"]), num_envs=min(int(cfg["envs_per_worker"]), len(specs)),
                       variant_set=cfg["variants"], shaped_reward=bool(cfg["task"].get("shaped_reward", False)),
                       **env_options(cfg["task"]))
        policy = build_policy(policy_cfg, seed=int(cfg["seed"]) * 7919 + worker * 104729 + hash(key) % 10007)
        runner = RolloutRunner(env, policy, replan_every=int(cfg["replan_every"]), gamma=float(cfg["gamma"]),
                               record_sim_state=key.startswith("base#0"))
        full = key.startswith("base#0")

        def on_episode(rec: EpisodeRecord, key=key, full=full) -> None:
            if os.getppid() != parent:
                raise SystemExit(1)
            out = {"key": key, "episode": rec.episode, "success": bool(rec.success), "return": rec.episode_return,
                   "steps": int(rec.steps.shape[0])}
            if full:
                out["decisions"] = rec.decisions.exclude("info") if "info" in rec.decisions.keys() else rec.decisions
            if "info" in rec.decisions.keys():
                info = rec.decisions["info"]
                out["fallbacks"] = int(info["fallback"].sum())
                out["chosen_std_mean"] = float(info["chosen_std"].mean())
            queue.put(("episode", out))

        runner.run([EpisodeSpec(**s) for s in specs], on_episode)
    queue.put(("done", worker))


def run_jobs(cfg: dict, jobs: list[tuple[str, dict, list[dict]]], on_result, progress_desc: str = "episodes") -> None:
    """Spread jobs over ``workers`` processes (each job's specs split round-robin)."""
    total = sum(len(s) for _, _, s in jobs)
    if total == 0:
        return
    workers = max(1, min(int(cfg.get("workers", 1)), total))
    shares: list[list] = [[] for _ in range(workers)]
    for key, pol, specs in jobs:
        for w in range(workers):
            shares[w].append((key, pol, specs[w::workers]))
    bar = None
    if cfg.get("progress", True):
        from tqdm import tqdm

        bar = tqdm(total=total, desc=progress_desc, unit="ep")
    def handle(kind: str, payload: dict) -> None:
        if kind == "episode":
            on_result(payload)
            if bar is not None:
                bar.update(1)

    run_workers(_worker, [(cfg, w, shares[w]) for w in range(workers)], handle, "evaluation")
    if bar is not None:
        bar.close()


# ----------------------------------------------------------------------------- persistence
class ResultLog:
    """Append-only JSONL of finished episodes; a torn last line (a kill mid-write) is ignored."""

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
        self.rows.append(row)
        self._fh.write(json.dumps(row) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def _spec_dict(s: EpisodeSpec) -> dict:
    return {"episode": s.episode, "variant": s.variant, "seed": s.seed}


# ----------------------------------------------------------------------------- online
def online(cfg: dict, out: Path, log: ResultLog) -> dict:
    task, variants = task_key(cfg["task"]), cfg["variants"]
    seed = int(cfg["seed"]) + EVAL_SEED_OFFSET
    e = int(cfg["episodes"])
    starts = [episode_spec(task, variants, seed, i) for i in range(e)]
    ns = sorted({int(x) for x in cfg["n"]})
    m = int(cfg["oracle_samples"])
    jobs = []

    def add(key: str, policy: dict) -> None:
        done = log.done(key)
        jobs.append((key, policy, [_spec_dict(s) for s in starts if s.episode not in done]))

    # Replicate j of the base runs every start again with fresh policy noise; replicate 0 is the
    # base arm. The compared arms run first, the oracle's extra replicates last.
    add("base#0", arm_policy(cfg, "base", 1))
    for n in ns:
        for arm in ["reranked"] + (["random"] if cfg.get("random_arm", True) else []):
            add(f"{arm}@{n}", arm_policy(cfg, arm, n))
    for j in range(1, max(1, m)):
        add(f"base#{j}", arm_policy(cfg, "base", 1))
    dec_dir = out / "base_decisions"

    def on_result(row: dict) -> None:
        decisions = row.pop("decisions", None)
        if decisions is not None:
            store.commit_shard(dec_dir, f"e{row['episode']:07d}-{time.time_ns() % 10**9:09d}", TensorDict({}, [0]), decisions,
                               {"episodes": [row["episode"]], "success": [row["success"]], "steps": row["steps"]})
        log.append(row)

    run_jobs(cfg, jobs, on_result, "online episodes")
    return summarise_online(log.rows, e, ns, m)


def summarise_online(rows: list[dict], episodes: int, ns: list[int], m: int) -> dict:
    by_key: dict[str, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        by_key[r["key"]][r["episode"]] = r
    ids = list(range(episodes))

    def arm_row(arm: str, n: int, succ: np.ndarray, ret: np.ndarray) -> dict:
        k = int(succ.sum()) if succ.dtype == bool else float(succ.sum())
        rate = float(np.mean(succ))
        lo, hi = M.wilson_interval(int(round(rate * len(succ))), len(succ))
        return {"arm": arm, "n": n, "success_rate": rate, "ci_low": lo, "ci_high": hi,
                "mean_return": float(np.mean(ret)) if len(ret) else float("nan"), "episodes": len(succ)}

    base = by_key.get("base#0", {})
    have = [i for i in ids if i in base]
    base_s = np.array([base[i]["success"] for i in have], bool)
    base_r = np.array([base[i]["return"] for i in have], float)
    arms = [arm_row("base", 1, base_s, base_r)]
    reps = [by_key.get(f"base#{j}", {}) for j in range(m)]
    headroom, mcnemar, oracle_rates = {}, {}, {}
    for n in ns:
        if n <= m:
            starts = [i for i in ids if all(i in r for r in reps)]
            if starts:
                p = np.array([M.pass_at_n(sum(r[i]["success"] for r in reps), m, n) for i in starts])
                rate = float(p.mean())
                lo, hi = M.wilson_interval(int(round(rate * len(p))), len(p))
                arms.append({"arm": "oracle", "n": n, "success_rate": rate, "ci_low": lo, "ci_high": hi,
                             "mean_return": float("nan"), "episodes": len(p)})
                oracle_rates[n] = rate
        for arm in ("random", "reranked"):
            res = by_key.get(f"{arm}@{n}", {})
            common = [i for i in have if i in res]
            if not common:
                continue
            s = np.array([res[i]["success"] for i in common], bool)
            arms.append(arm_row(arm, n, s, np.array([res[i]["return"] for i in common], float)))
            if arm == "reranked":
                b = np.array([base[i]["success"] for i in common], bool)
                mcnemar[str(n)] = M.mcnemar(b, s)["p_value"]
                if n in oracle_rates:
                    o = oracle_rates[n]
                    headroom[str(n)] = M.headroom_captured(float(s.mean()), float(b.mean()), o) if o != b.mean() else float("nan")
    return {"episodes": episodes, "arms": arms, "headroom_captured": headroom, "mcnemar_p": mcnemar,
            "oracle_samples": m}


# ----------------------------------------------------------------------------- offline
def _predict_executed(critic, decisions: TensorDict) -> np.ndarray:
    preds = []
    for start in range(0, decisions.shape[0], 4096):
        d = decisions[start : start + 4096]
        mean, _ = critic.score(d, d[keys.CHUNK][:, None])
        preds.append(mean[:, 0])
    return torch.cat(preds).numpy()


def offline(cfg: dict, out: Path, critics: dict) -> dict:
    dec_dir = out / "base_decisions"
    shards = store.committed_shards(dec_dir)
    if not shards:
        return {}
    decisions = store.cat_tables([store.load_table(s, "decisions") for s in shards])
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
def branched(cfg: dict, out: Path, critics: dict, log: ResultLog) -> dict:
    bcfg = cfg["branched"]
    m_states, n_cand, reps = int(bcfg["states"]), int(bcfg["n"]), int(bcfg["rollouts"])
    shards = store.committed_shards(out / "base_decisions")
    if not shards:
        return {}
    cand_path = out / "branched_candidates.pt"
    if cand_path.exists():
        saved = torch.load(cand_path, weights_only=False)
        states, cands = saved["states"], saved["candidates"]
    else:
        decisions = store.cat_tables([store.load_table(s, "decisions") for s in shards])
        # states where the outcome is still open: not the last decision of an episode
        open_rows = torch.nonzero(~decisions[keys.DONE_K]).flatten()
        g = torch.Generator().manual_seed(int(cfg["seed"]))
        pick = open_rows[torch.randperm(len(open_rows), generator=g)[:m_states]]
        states = decisions[pick]
        base = build_policy(dict(cfg["policy"]), seed=int(cfg["seed"]) + 17)
        cands = base.sample(states, n_cand)
        torch.save({"states": states, "candidates": cands}, cand_path)
    m_states = states.shape[0]
    specs_by_job = []
    for i in range(m_states):
        st = states[i]
        for c in range(n_cand):
            for r in range(reps):
                ep = (i * n_cand + c) * reps + r
                if ep in log.done("branch"):
                    continue
                specs_by_job.append({"episode": ep, "variant": int(st[keys.VARIANT]), "seed": ep,
                                     "state": st["sim_state"].numpy(), "first_chunk": cands[i, c]})
    run_jobs(cfg, [("branch", dict(cfg["policy"]), specs_by_job)], log.append, "branched rollouts")
    truth = np.full((m_states, n_cand), np.nan)
    sums = defaultdict(list)
    for row in log.rows:
        if row["key"] == "branch":
            sums[row["episode"] // reps].append(row["return"])
    for idx, vals in sums.items():
        truth[idx // n_cand, idx % n_cand] = float(np.mean(vals))
    result = {"states": m_states, "n": n_cand, "rollouts": reps}
    per = {}
    for name, critic in critics.items():
        pred = critic.score(states, cands)[0].numpy()
        rr = {"within_state_spearman": M.within_state_spearman(pred, truth), "top1_agreement": M.top1_agreement(pred, truth),
              "regret_ratio": M.regret_ratio(pred, truth)}
        best = int(np.argmax(truth.max(1) - truth.min(1)))  # the state with the widest spread: the clearest example
        rr["example"] = {"pred": pred[best].tolist(), "truth": truth[best].tolist()}
        per[name] = rr
    result["by_critic"] = per
    return result


# ----------------------------------------------------------------------------- main
def evaluate(cfg: dict) -> Path:
    from rl.critics import load as load_critic
    from rerank.report import write_report

    torch.set_num_threads(int(cfg.get("torch_threads", 1)))
    cfg = prepare_config(cfg)  # gym tasks: replan_every 1, no branched mode
    out = Path(cfg["out"]).expanduser().resolve() if cfg.get("out") else Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.get("critic_checkpoint") in (None, "???"):
        raise ValueError("rerank-eval needs critic=PATH/TO/critic.pt (written by rerank-train-critic)")
    cfg["critic"] = str(Path(cfg.pop("critic_checkpoint")).expanduser().resolve())
    critic_paths = {"critic": cfg["critic"], **{f"extra_{i}": str(Path(p).resolve()) for i, p in enumerate(cfg.get("extra_critics", []) or [])}}
    critics = {}
    for name, path in critic_paths.items():
        c = load_critic(path)
        critics[f"{c.name}:{Path(path).parent.name}" if name != "critic" else c.name] = c
    main_name = next(iter(critics))
    modes = set(cfg.get("modes", ["online", "offline", "branched"]))
    log = ResultLog(out / "episodes.jsonl")
    report: dict = {"config": cfg, "hashes": {n: store.config_hash(open(p, "rb").read().hex()[:4096]) for n, p in critic_paths.items()}}
    report["hashes"]["critic_dataset"] = getattr(critics[main_name], "dataset_hash", "")
    t0 = time.time()
    report["online"] = online(cfg, out, log) if "online" in modes else {}
    report["online"]["variants"] = cfg["variants"]
    if "offline" in modes:
        off = offline(cfg, out, critics)
        report["offline"] = off.get(main_name, {})
        report["offline_by_critic"] = {k: {kk: vv for kk, vv in v.items() if kk not in ("scatter", "calibration")} for k, v in off.items()}
    if "branched" in modes:
        br = branched(cfg, out, critics, log)
        if br:
            main = br["by_critic"][main_name]
            report["branched"] = {"states": br["states"], "n": br["n"], "rollouts": br["rollouts"], **main}
            report["branched_by_critic"] = {k: {kk: vv for kk, vv in v.items() if kk != "example"} for k, v in br["by_critic"].items()}
    log.close()
    report["seconds"] = time.time() - t0
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    write_report(report, out)
    print_summary(report, out)
    return out


def print_summary(report: dict, out: Path) -> None:
    on = report.get("online") or {}
    if on.get("arms"):
        print(f"{'arm':<10}{'N':>4}{'success':>10}{'95% CI':>18}{'episodes':>10}")
        for a in on["arms"]:
            print(f"{a['arm']:<10}{a['n']:>4}{a['success_rate']:>10.3f}   [{a['ci_low']:.3f}, {a['ci_high']:.3f}]{a['episodes']:>10}")
        for n, h in on.get("headroom_captured", {}).items():
            print(f"N={n}: headroom captured {h:.2f}, McNemar p {on['mcnemar_p'].get(n, float('nan')):.2g}")
    off = report.get("offline") or {}
    if off:
        print("offline: " + ", ".join(f"{k} {off[k]:.3f}" for k in ("mse", "r2", "spearman", "kendall", "auroc", "ece", "soft_opc") if k in off))
    br = report.get("branched") or {}
    if br:
        print("branched: " + ", ".join(f"{k} {br[k]:.3f}" for k in ("within_state_spearman", "top1_agreement", "regret_ratio")))
    print(f"report: {out / 'report.md'}")


@hydra.main(version_base=None, config_path=CONFIG_DIR, config_name="evaluate")
def _hydra_main(cfg: DictConfig) -> None:
    evaluate(OmegaConf.to_container(cfg, resolve=True))


def main() -> None:
    # `critic=PATH` names a checkpoint here, but configs/critic/ is a config group (for training),
    # so Hydra would read it as a group choice: hand it over as `critic_checkpoint` instead.
    import sys

    sys.argv = [("critic_checkpoint=" + a.split("=", 1)[1]) if a.startswith("critic=") else a for a in sys.argv]
    _hydra_main()


if __name__ == "__main__":
    main()
