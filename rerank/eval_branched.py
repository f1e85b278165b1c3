"""The evaluation's branched mode: candidates at informative held-out states rolled out from the
saved simulator state, every critic's within-state ranking scored against that truth; and the line
said of a critic whose saved within-state estimate gates it off (:func:`gated_line`)."""

from __future__ import annotations

from pathlib import Path

import torch

from rl import keys
from rl.policies.loading import build_policy
from rl.data import store
from rl.critics import within_state as WS
from rerank.arms import ArmPolicy
from rerank.config import EvaluateConfig
from rerank.eval_jobs import run_jobs
from rerank.result_log import ResultLog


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
        states, cands, selection = WS.informative_states(
            base, decisions[order], m_states, n_cand, int(cfg.seed), float(bcfg.min_candidate_spread)
        )
        torch.save({"states": states, "candidates": cands, "selection": selection}, cand_path)
    m_states = states.shape[0]
    if m_states == 0:
        return {"states": 0, "n": n_cand, "rollouts": reps, **selection}
    common = bool(bcfg.common_noise)
    specs = WS.branch_specs(states, cands, reps, skip=log.done("branch"), common_noise=common)
    run_jobs(cfg, [("branch", ArmPolicy(cfg.policy), specs)], log.append, "branched rollouts")
    truth = WS.truth_matrix({r["episode"]: r["return"] for r in log.rows if r["key"] == "branch"}, m_states, n_cand, reps)
    informative = truth.max(1) > truth.min(1)  # some candidate's truth differs from another's
    result = {
        "states": m_states,
        "n": n_cand,
        "rollouts": reps,
        "common_noise": common,
        **selection,
        "informative_states": int(informative.sum()),
        "constant_truth_states": int((~informative).sum()),
    }
    per = {}
    for name, critic in critics.items():
        per[name] = WS.ranking_figures(critic, states, cands, truth, seed=int(cfg.seed))
        per[name]["better_than_random"] = WS.better_than_random(per[name])
        per[name]["warning"] = WS.verdict(per[name], who=f"critic {name}")
    result["by_critic"] = per
    return result


def gated_line(name: str, critic) -> str:
    """The line said of a critic whose saved within-state estimate is no better than random."""
    ws = critic.within_state
    rr = ws.get("regret_ratio_ci") or [float("nan")] * 2
    return (
        f"WARNING: critic {name} was not better than random at ranking candidates at one state when trained "
        f"(regret ratio {ws.get('regret_ratio', float('nan')):.2f} [{rr[0]:.2f}, {rr[1]:.2f}] on "
        f"{ws.get('informative_states')} held-out states): the safe selector executes the base's own draw with it"
    )
