"""Within-state ranking, measured before deployment: does the critic order candidates *at one state*?

A critic can rank states well (high Spearman over a dataset, where the return is dominated by
where the state is) and still not know which of N near-identical chunks at one state is better;
reranking needs the second. The truth for that is branched: restore a saved simulator state,
execute each of the base policy's N candidates from it, let the base policy continue, and take
the mean return of R such rollouts as the candidate's value ``y_mn``. Against that truth
(:mod:`rl.ranking`): within-state Spearman, top-1 agreement and the regret ratio of the critic's
pick against a uniform random pick, each with a bootstrap interval over states.

States are drawn where the base's candidates differ (:func:`informative_states`: after a
committed grasp the scripted policy's candidates are identical and ranking them says nothing),
and states whose truth is constant (every candidate fails, say) are counted, not scored.

``rerank-train-critic`` runs :func:`estimate` on a small budget of held-out states (default 20)
in its own process; ``rerank-eval``'s branched mode runs the same selection and figures over
its worker pool (:func:`rerank.eval_branched.branched`). :func:`verdict` is the warning both print
when the critic's within-state ranking is not better than random.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from rl import keys
from rl.critics.config import WithinStateConfig  # its torch-free home: the schemas import it
from rl.data import store
from rl.data.dataset import EpisodeDataset, UnionDataset
from rl.policies.base import policy_input
from rl.policies.features import POSITION_INDEX
from rl.policies.noise import with_row_seeds
from rl.ranking import ranking_intervals, regret_ratio, top1_agreement, within_state_spearman
from rl.seeding import digest, mix

#: the figures reported per critic, each with a ``<name>_ci`` bootstrap interval
FIGURES = (("within_state_spearman", within_state_spearman), ("top1_agreement", top1_agreement), ("regret_ratio", regret_ratio))


# ----------------------------------------------------------------------------- states
def candidate_spread(cands: torch.Tensor) -> torch.Tensor:
    """``[S, n, T, D] -> [S]``: how far the farthest candidate strays from the first (tool positions
    of both arms in metres for 16D pose chunks, else the largest entry difference)."""
    gap = cands - cands[:, :1]
    if gap.shape[-1] == keys.POSE_DIM:  # tool positions of both arms: [S, n, T, 2, 3]
        return gap[..., list(POSITION_INDEX)].unflatten(-1, (2, 3)).norm(dim=-1).flatten(1).amax(1)
    return gap.abs().flatten(1).amax(1)


def informative_states(
    policy, decisions: TensorDictBase, m_states: int, n_cand: int, seed: int, min_spread: float
) -> tuple[TensorDictBase, torch.Tensor, dict[str, int]]:
    """Up to ``m_states`` open decision rows (the episode goes on after them) at which ``policy``'s
    ``n_cand`` candidates differ by more than ``min_spread`` (:func:`candidate_spread`). Rows are
    visited in a seeded random order, and each row's candidates are drawn from a noise seed of
    ``(seed, row)``, so the selection is the same in every process. Returns the rows, their
    candidates ``[M, n, T, D]`` and ``{"examined_states", "close_candidate_states"}``."""
    open_rows = torch.nonzero(~decisions[keys.DONE_K].reshape(-1)).flatten()
    order = open_rows[torch.randperm(len(open_rows), generator=torch.Generator().manual_seed(int(seed)))]
    keep_rows, keep_cands, examined, close = [], [], 0, 0
    for start in range(0, len(order), 256):
        rows = order[start : start + 256]
        states = decisions[rows]
        seeds = [mix(int(seed), digest("branched candidates"), int(r)) for r in rows]
        cands = policy.sample(with_row_seeds(policy_input(states, policy), seeds), n_cand)
        differs = candidate_spread(cands) > float(min_spread)
        for j in range(len(rows)):
            if len(keep_rows) == m_states:
                break
            examined += 1
            if differs[j]:
                keep_rows.append(int(rows[j]))
                keep_cands.append(cands[j])
            else:
                close += 1
        if len(keep_rows) == m_states:
            break
    pick = torch.tensor(keep_rows, dtype=torch.long)
    cands = torch.stack(keep_cands) if keep_cands else torch.zeros(0, n_cand, 1, 1)
    return decisions[pick], cands, {"examined_states": examined, "close_candidate_states": close}


def branch_specs(
    states: TensorDictBase, cands: torch.Tensor, rollouts: int, skip: Iterable[int] = (), common_noise: bool = False
) -> list[dict]:
    """The episode specs of the branched rollouts: episode ``(i * n + c) * R + r`` starts from
    state ``i``'s saved simulator state and executes candidate ``c`` first (``skip``: done ids).

    With ``common_noise`` the ``r``-th rollout of every candidate of state ``i`` draws the base's
    continuation noise from one key, ``i * R + r``: for a difference of two candidates' truths
    ``Var(y_a - y_b) = Var(y_a) + Var(y_b) - 2 Cov(y_a, y_b)``, and the shared noise makes the
    covariance large wherever the continuation's randomness, not the first chunk, spreads returns."""
    done, n = set(skip), cands.shape[1]
    specs = []
    for i in range(states.shape[0]):
        st = states[i]
        for c in range(n):
            for r in range(rollouts):
                ep = (i * n + c) * rollouts + r
                if ep in done:
                    continue
                shared = i * rollouts + r
                specs.append(
                    {
                        "episode": ep,
                        "variant": int(st[keys.VARIANT]),
                        "seed": shared if common_noise else ep,
                        "state": st[keys.SIM_STATE].numpy(),
                        "first_chunk": cands[i, c],
                        **({"noise_key": shared} if common_noise else {}),
                    }
                )
    return specs


def truth_matrix(returns: Mapping[int, float], m_states: int, n_cand: int, rollouts: int) -> np.ndarray:
    """``[M, n]`` mean return of each candidate's rollouts, from ``{branch episode id: return}`` (nan where missing)."""
    sums: dict[int, list[float]] = {}
    for ep, ret in returns.items():
        sums.setdefault(int(ep) // rollouts, []).append(float(ret))
    truth = np.full((m_states, n_cand), np.nan)
    for idx, vals in sums.items():
        truth[idx // n_cand, idx % n_cand] = float(np.mean(vals))
    return truth


# ----------------------------------------------------------------------------- figures
def ranking_figures(critic, states: TensorDictBase, cands: torch.Tensor, truth: np.ndarray, seed: int = 0) -> dict[str, Any]:
    """The critic's within-state figures on the informative states (truth not constant), each with
    a 95% bootstrap interval over states, plus the clearest example (the widest truth spread)."""
    informative = truth.max(1) > truth.min(1)
    pred = critic.score(states, cands)[0].numpy()
    p_inf, t_inf = pred[informative], truth[informative]
    out: dict[str, Any] = {"informative_states": int(informative.sum())}
    intervals = ranking_intervals(p_inf, t_inf, seed=int(seed)) if len(t_inf) else {}
    for key, fn in FIGURES:
        out[key] = fn(p_inf, t_inf) if len(t_inf) else math.nan
        out[key + "_ci"] = list(intervals[key]) if len(t_inf) else [math.nan, math.nan]
    if len(t_inf):
        best = int(np.argmax(t_inf.max(1) - t_inf.min(1)))
        out["example"] = {"pred": p_inf[best].tolist(), "truth": t_inf[best].tolist()}
    return out


def better_than_random(figures: Mapping[str, Any]) -> bool | None:
    """Whether the within-state ranking is shown better than random: the within-state Spearman's
    interval lies above 0 (the critic orders a state's candidates better than chance) and the
    critic's pick did not do worse than a uniform random pick (regret ratio below 1). ``None``
    without informative states.

    The Spearman is the test, the regret ratio a guard: the ratio ``sum(max - pick) / sum(max -
    mean)`` rests on one pick per state and its interval stays wide long after the ordering is
    clear (Reacher, 40 states: Spearman 0.26 [0.16, 0.35], ratio 0.81 [0.62, 1.05], a critic whose
    argmax lifts the return significantly online); a ratio at or above 1 still flags a critic that
    orders the bulk of the candidates and picks badly at the top."""
    if not figures or not figures.get("informative_states"):
        return None
    rr = figures.get("regret_ratio")
    rho_lo = (figures.get("within_state_spearman_ci") or [math.nan, math.nan])[0]
    if rr is None or rho_lo is None or math.isnan(rr) or math.isnan(rho_lo):
        return None
    return bool(rho_lo > 0.0 and rr < 1.0)


def summary(figures: Mapping[str, Any]) -> dict[str, Any]:
    """What a checkpoint keeps of an estimate: the budget, the three figures with their intervals
    and ``better_than_random`` (``None``: not measured)."""
    keep = ("states", "n", "rollouts", "common_noise", "informative_states", "skipped")
    out = {k: figures[k] for k in keep if k in figures}
    for key, _ in FIGURES:
        if key in figures:
            out[key], out[key + "_ci"] = figures[key], list(figures[key + "_ci"])
    out["better_than_random"] = None if figures.get("skipped") else better_than_random(figures)
    return out


def trusted(critic) -> bool:
    """False only for a critic whose saved within-state estimate showed it *not* better than random
    (a critic never measured, or measured without an informative state, is not distrusted). The
    rule is applied to the saved figures, so a checkpoint written under an earlier rule is judged
    by this one."""
    ws = getattr(critic, "within_state", None)
    if not isinstance(ws, Mapping):
        return True
    ok = better_than_random(ws)
    return (ws.get("better_than_random") if ok is None else ok) is not False


def verdict(figures: Mapping[str, Any], who: str = "critic") -> str | None:
    """The one-line warning when ``figures`` do not show a within-state ranking better than random, else ``None``."""
    ok = better_than_random(figures)
    if ok is None:
        return (
            f"WARNING: {who}'s within-state ranking could not be measured (no state where the candidates' "
            "returns differ): nothing shows that reranking with it beats a random pick"
        )
    if ok:
        return None
    rr, rho = figures["regret_ratio_ci"], figures["within_state_spearman_ci"]
    return (
        f"WARNING: {who} does not rank candidates at one state better than random (regret ratio "
        f"{figures['regret_ratio']:.2f} [{rr[0]:.2f}, {rr[1]:.2f}], 1 = random; within-state Spearman "
        f"{figures['within_state_spearman']:.2f} [{rho[0]:.2f}, {rho[1]:.2f}] over {figures['informative_states']} "
        "states): reranking with it may make the policy worse; selector=safe falls back to the base where it is unsure, "
        "more data or target=advantage may help"
    )


# ----------------------------------------------------------------------------- before deployment
def held_out_decisions(ds: EpisodeDataset, episodes: Iterable[int], max_episodes: int, seed: int) -> TensorDict | None:
    """Decision rows (with ``sim_state``) of up to ``max_episodes`` of ``episodes``, drawn in a seeded
    order, read from the shards that hold them; ``None`` when the data holds no simulator states."""
    wanted = [int(e) for e in episodes]
    rng = np.random.default_rng(int(seed))
    chosen = set(rng.permutation(wanted)[:max_episodes].tolist()) if wanted else set()
    tables = []
    for shard in ds.shards:
        if chosen.isdisjoint(store.read_meta(shard)["episodes"]):
            continue
        td = store.load_table(shard, "decisions")
        if keys.SIM_STATE not in td.keys():
            return None
        mask = torch.isin(td[keys.EPISODE].reshape(-1), torch.tensor(sorted(chosen), dtype=torch.long))
        tables.append(td[mask].clone())
    if not tables:
        return None
    td = store.cat_tables(tables)
    return td[torch.argsort(td[keys.EPISODE] * 10_000 + td[keys.DECISION_T])]


def estimate(critic, ds: EpisodeDataset, val_episodes: Iterable[int], cfg: WithinStateConfig, seed: int = 0) -> dict[str, Any]:
    """The within-state figures of ``critic`` on held-out episodes of ``ds``, branched with the
    policy the data was collected with, in this process. Returns the figures, the budget, the
    selection counts and ``"skipped"`` (a reason) where the data cannot be branched."""
    from rl.data.rollout import EpisodeSpec, RolloutRunner
    from rl.envs.config import env_options, task_config, task_key
    from rl.envs.env import make_env
    from rl.policies.loading import build_policy

    m = ds.manifest
    budget = {"states": cfg.states, "n": cfg.n, "rollouts": cfg.rollouts, "common_noise": bool(cfg.common_noise)}
    if isinstance(ds, UnionDataset):  # each part has its own base policy: no one policy continues the rollouts
        return {**budget, "skipped": "a union of datasets (each with its own policy): estimate it on one dataset"}
    decisions = held_out_decisions(ds, val_episodes, max(cfg.states, 50), seed)
    if decisions is None:
        return {**budget, "skipped": "the dataset holds no simulator states (sim_state) of its held-out episodes"}
    policy = build_policy(m["policy"], seed=int(seed) + 17)  # the recorded policy config, typed by its name
    states, cands, selection = informative_states(policy, decisions, cfg.states, cfg.n, seed, cfg.min_candidate_spread)
    out: dict[str, Any] = {**budget, **selection, "states_branched": int(states.shape[0])}
    if states.shape[0] == 0:
        return {**out, "informative_states": 0}
    specs = branch_specs(states, cands, cfg.rollouts, common_noise=cfg.common_noise)
    task = task_config(m.get("task_config") or {"name": ds.task})  # (an imported dataset may record no task config)
    env = make_env(
        task_key(task),
        num_envs=min(cfg.envs, len(specs)),
        variant_set=str(m["variant_set"]),
        shaped_reward=bool(task.shaped_reward),
        **env_options(task),
    )
    runner = RolloutRunner(
        env,
        policy,
        replan_every=int(m["replan_every"]),
        gamma=float(m["gamma"]),
        record_sim_state=False,
        noise_seed=mix(int(seed), digest("within-state rollouts")),
    )
    returns = {rec.episode: rec.episode_return for rec in runner.episodes([EpisodeSpec(**s) for s in specs])}
    env.close()
    truth = truth_matrix(returns, states.shape[0], cfg.n, cfg.rollouts)
    figures = ranking_figures(critic, states, cands, truth, seed)
    figures.pop("example", None)
    return {
        **out,
        **figures,
        "constant_truth_states": int(states.shape[0] - figures["informative_states"]),
        "better_than_random": better_than_random(figures),
    }
