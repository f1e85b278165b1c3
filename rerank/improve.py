"""``rerank-improve``: make the base as good as its reranked self, round after round.

Expert iteration (Anthony et al. 2017) / ReST-style self-training (Gulcehre et al. 2023) with the
reranker as the expert: reranking buys success with N samples per decision, and distilling the
reranked policy's successful behaviour into the base keeps the gain at N = 1, so that the next
round of reranking starts from a better base.

Round 0 evaluates the initial base and base-reranked-by-the-critic (no training). Round ``k >= 1``:

1. ``collect``: ``episodes_per_round`` episodes of reranked(base_{k-1}, critic_{k-1})-of-N on seen
   variants (:func:`rl.data.collection.collect`, seed ``seed + 1000 k`` so that every round starts
   from new states) -> ``round_k/data``;
2. ``finetune``: base_{k-1} fine-tuned by filtered or return-weighted behaviour cloning
   (:func:`rl.data.imitation.train_policy_from_config` with ``init``) -> ``round_k/policy/policy.pt``;
3. ``critic``: the critic retrained on every rollout so far -> ``round_k/critic/critic.pt``;
4. ``eval``: base_k and reranked(base_k, critic_k)-of-N on unseen variants, paired
   (:func:`rerank.evaluate.evaluate`, the same ``eval.seed`` every round, so episode ``e`` starts
   from the same state in every round and arm; the report checks the start digests against round 0's
   and pairs McNemar's test by episode) -> ``round_k/eval``.

Choices (``distil`` and ``critic_fit`` in ``configs/improve.yaml``):

* **Filtered BC on the round's successful episodes** (``distil.filter=success``, ``data=round``):
  the rows imitated are the chunks the reranker chose in episodes that reached the goal, the
  improve step of expert iteration and ReST. With a binary success signal it needs no reward
  scale; return weighting (``weighting=exp_return``) additionally prefers faster successes but adds
  a temperature ``beta`` to tune, and ``top_fraction`` keeps only the best returns (see
  :mod:`rl.data.imitation`). The base is *fine-tuned* from the previous round's weights (its
  normalisers kept; fewer epochs and a lower lr than training from scratch) on the latest round's
  data only: that data comes from the strongest reranked policy so far, earlier rounds' data is
  already in the weights being fine-tuned, and replaying it every round would weight the weakest
  policies' data most (``data=all`` replays every round's collection, for comparison).
* **The critic is retrained from scratch**, with the initial critic's own config
  (``critic_fit.overrides`` on top), on ``initial_data`` plus every round's collection read as one
  :class:`~rl.data.dataset.UnionDataset` (each row keeps the index of its dataset, hence the policy
  that produced it, in ``"source"``; ``critic.json`` maps sources to rounds and policies). An MC
  critic trains in about a minute here, so retraining costs little, and it refits the return
  normalisers and HL-Gauss support to the new return distribution (success rises from ~45% to
  ~95% over the rounds) instead of inheriting the first round's; early stopping on held-out whole
  episodes of all sources works as before. Its targets mix the returns of several policies'
  continuations (the successive reranked bases), as any critic of replayed data does.

The run folder::

    RUN/improve_config.json     the config the run started with (a rerun must agree; rounds may grow)
    RUN/events.jsonl            every stage start and finish: what a resumed run redid
    RUN/round_0/{policy,critic,eval}/, init.json, eval.json
    RUN/round_k/{data,policy,critic,eval}/, collect.json, finetune.json, critic.json, eval.json
    RUN/improve_report.{json,md}, RUN/success_vs_round.png

A stage is done when its ``<stage>.json`` exists: written atomically, last, after its outputs are
complete. A rerun skips done stages; a killed ``collect`` resumes through the collector's own
resume (whole episodes are kept), a killed ``eval`` through the evaluation's episode log, and a
killed ``finetune`` or ``critic`` is trained again from its start (training is seeded: the same
checkpoint comes out). ``seconds`` in a stage file is the wall time of the attempt that finished it.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rerank.improve_config import ImproveConfig
from rerank.improve_round_configs import (
    collect_config,
    critic_config,
    critic_datasets,
    critic_overrides,
    eval_config,
    finetune_config,
    retrained_critic_config,
)
from rerank.improve_run import RunFolder, sha256
from rl.cli import hydra_command
from rl.config import plain, typed
from rl.data import store
from rl.threads import choose_threads, set_torch_threads

STAGES = ("collect", "finetune", "critic", "eval")
#: config fields that change no result, so a rerun may change them and still resume the run
FREE_FIELDS = ("rounds", "progress", "workers", "torch_threads", "out", "backend", "ray")


# ----------------------------------------------------------------------------- checks
def check_inputs(cfg: ImproveConfig) -> dict:
    """One-line errors for bad input before anything runs: a missing or wrong base or critic
    checkpoint, one trained for another task, a missing initial dataset, out-of-range counts.
    Returns ``{"chunk_len", "task"}`` of the base."""
    from rl.critics import load as load_critic
    from rl.data.dataset import EpisodeDataset
    from rl.envs.config import task_key
    from rl.policies.flow import FlowChunkPolicy

    task = task_key(cfg.task)
    for name in ("rounds", "episodes_per_round", "n"):
        minimum = 0 if name == "rounds" else 1
        if int(getattr(cfg, name)) < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {getattr(cfg, name)}")
    if int(cfg.eval.episodes) < 1:
        raise ValueError(f"eval.episodes must be >= 1, got {cfg.eval.episodes}")
    for what in ("base", "critic_path"):
        if getattr(cfg, what) in (None, "", "???"):
            raise ValueError(
                f"rerank-improve needs {what}=PATH (the round-0 {'flow policy.pt' if what == 'base' else 'critic.pt'})"
            )
        if not Path(getattr(cfg, what)).expanduser().is_file():
            raise FileNotFoundError(f"no {what.replace('_path', '')} checkpoint at {getattr(cfg, what)}")
    base = FlowChunkPolicy.load(Path(cfg.base).expanduser())
    critic = load_critic(Path(cfg.critic_path).expanduser())
    retrained_critic_config(critic.cfg.to_dict(), cfg.critic_fit)  # a typo in critic_fit.overrides fails here, not in round 1
    for what, path, obj in (("base", cfg.base, base), ("critic", cfg.critic_path, critic)):
        trained_on = obj.layout.task
        if trained_on != task:
            raise ValueError(
                f"the {what} {path} was trained on {trained_on!r}, not on task={task!r}; pass one trained on this task"
            )
    if base.layout.state_dim != critic.layout.state_dim or base.layout.chunk_len != critic.layout.chunk_len:
        raise ValueError(
            f"base {cfg.base} (state {base.layout.state_dim}, chunk {base.layout.chunk_len}) and critic "
            f"{cfg.critic_path} (state {critic.layout.state_dim}, chunk {critic.layout.chunk_len}) do not fit together"
        )
    for path in cfg.initial_data:
        ds = EpisodeDataset.open(Path(path).expanduser())
        if ds.task != task:
            raise ValueError(f"initial_data {path} holds {ds.task!r} episodes, not {task!r}")
        # the evaluation's variants are never trained on; a mismatch would otherwise surface only in round 1's critic
        if ds.manifest.get("variant_set") == "unseen":
            raise ValueError(
                f"initial_data {path} was collected on unseen variants, which the evaluation holds out; "
                "pass data collected on seen variants"
            )
        for key, want in (
            ("gamma", float(cfg.gamma)),
            ("replan_every", int(cfg.replan_every)),
            ("chunk_len", int(base.layout.chunk_len)),
        ):
            if ds.manifest.get(key) is not None and ds.manifest[key] != want:
                raise ValueError(
                    f"initial_data {path} has {key}={ds.manifest[key]!r}, this run {key}={want!r}; "
                    "collect it with the run's settings"
                )
    return {"task": task, "chunk_len": int(base.layout.chunk_len)}


def identity(cfg: ImproveConfig) -> dict:
    """What a rerun must share with the run it continues: every field but :data:`FREE_FIELDS`,
    input paths resolved, and the checkpoints' contents (a plain dict, as ``improve_config.json`` records it)."""
    ident = {k: v for k, v in plain(cfg).items() if k not in FREE_FIELDS}
    # no overrides: null now, {} in runs started before; the same run
    ident["critic_fit"] = {**ident["critic_fit"], "overrides": critic_overrides(cfg.critic_fit)}
    ident["base"] = str(Path(cfg.base).expanduser().resolve())
    ident["critic_path"] = str(Path(cfg.critic_path).expanduser().resolve())
    ident["initial_data"] = [str(Path(p).expanduser().resolve()) for p in cfg.initial_data]
    ident["base_sha256"], ident["critic_sha256"] = sha256(Path(ident["base"])), sha256(Path(ident["critic_path"]))
    return ident


_UNSET = "(unset)"


def _dotted(d: dict, prefix: str = "") -> dict:
    """``{"collect": {"episodes": 8}}`` -> ``{"collect.episodes": 8}``: a refusal names the leaf
    that changed, not two whole dicts."""
    out: dict = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_run_folder(run: RunFolder, cfg: ImproveConfig) -> None:
    """Write the run's config on its first start; refuse to continue a run started otherwise."""
    path = run.root / "improve_config.json"
    ident = identity(cfg)
    if path.exists():
        old, new = _dotted(json.loads(path.read_text())["identity"]), _dotted(ident)
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
            raise ValueError(
                f"{run.root} holds an improvement run started with a different config: "
                f"{', '.join(f'{k} {old.get(k, _UNSET)!r} -> {new.get(k, _UNSET)!r}' for k in diff[:4])}{more}; "
                "rerun with its settings, or choose another out="
            )
        return
    run.root.mkdir(parents=True, exist_ok=True)
    store.write_json_atomic(path, {"identity": ident, "config": plain(cfg)})


# ----------------------------------------------------------------------------- the stages
def stage_init(cfg: ImproveConfig, run: RunFolder, k: int, info: dict) -> dict:
    """Round 0: the initial base and critic copied into the run folder (it stays self-contained)."""
    for src, dst in ((cfg.base, run.policy(0)), (cfg.critic_path, run.critic(0))):
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(src).expanduser(), dst.with_name(dst.name + ".tmp"))
        dst.with_name(dst.name + ".tmp").replace(dst)
    return {
        "base": str(Path(cfg.base).expanduser().resolve()),
        "critic": str(Path(cfg.critic_path).expanduser().resolve()),
        "base_sha256": sha256(run.policy(0)),
        "critic_sha256": sha256(run.critic(0)),
    }


def stage_collect(cfg: ImproveConfig, run: RunFolder, k: int, info: dict) -> dict:
    from rl.data.collection import collect
    from rl.data.dataset import EpisodeDataset

    ccfg = collect_config(cfg, run, k, info["chunk_len"])
    collect(ccfg)
    ds = EpisodeDataset.open(run.data(k))
    if ds.num_episodes != int(cfg.episodes_per_round):
        raise RuntimeError(f"{run.data(k)} holds {ds.num_episodes} of {cfg.episodes_per_round} episodes; rerun to resume")
    return {
        "dataset": str(run.data(k)),
        "episodes": ds.num_episodes,
        "success_rate": ds.success_rate(),
        "seed": ccfg.seed,
        "policy": plain(ccfg.policy),
    }


def stage_finetune(cfg: ImproveConfig, run: RunFolder, k: int, info: dict) -> dict:
    from rl.data.imitation import train_policy_from_config

    fcfg = finetune_config(cfg, run, k)
    path, metrics = train_policy_from_config(fcfg)
    bc = {key: v for key, v in metrics["bc"].items() if key != "train_episodes"}
    bc["episodes_trained"] = len(metrics["bc"]["train_episodes"])  # kept by the rule, less the held-out ones
    return {
        "policy": str(path),
        "init": fcfg.init,
        "data": fcfg.dataset,
        "bc": bc,
        "num_train": metrics["num_train"],
        "num_val": metrics["num_val"],
        "initial_val_loss": metrics.get("initial_val_loss"),
        "final_val_loss": (metrics.get("val_loss") or [None])[-1],
        "train_seconds": metrics.get("seconds"),
    }


def stage_critic(cfg: ImproveConfig, run: RunFolder, k: int, info: dict) -> dict:
    from rl.critics.fit import train_critic_from_config
    from rl.data.dataset import EpisodeDataset

    ccfg = critic_config(cfg, run, k)
    path, metrics = train_critic_from_config(ccfg)
    sources = [
        {"source": i, "dataset": p, "round": r, "policy": EpisodeDataset.open(p).manifest.get("policy")}
        for i, (p, r) in enumerate(critic_datasets(cfg, run, k))
    ]
    keep = ("val_spearman", "val_spearman_ceiling", "val_auroc", "val_r2", "epochs", "wall_time_s")
    return {"critic": str(path), "sources": sources, "metrics": {key: metrics.get(key) for key in keep}}


def stage_eval(cfg: ImproveConfig, run: RunFolder, k: int, info: dict) -> dict:
    from rerank.evaluate import evaluate

    out = evaluate(eval_config(cfg, run, k))
    report = json.loads((Path(out) / "report.json").read_text())
    arms = {(a["arm"], a["n"]): a for a in report["online"]["arms"]}
    return {
        "report": str(Path(out) / "report.json"),
        "base_success": arms.get(("base", 1), {}).get("success_rate"),
        "reranked_success": arms.get(("reranked", int(cfg.n)), {}).get("success_rate"),
    }


STAGE_FUNCTIONS = {
    "init": stage_init,
    "collect": stage_collect,
    "finetune": stage_finetune,
    "critic": stage_critic,
    "eval": stage_eval,
}


def run_stage(cfg: ImproveConfig, run: RunFolder, k: int, stage: str, info: dict) -> dict:
    """Run ``stage`` of round ``k`` unless its marker says it is done; returns the marker."""
    done = run.done(k, stage)
    if done is not None:
        return done
    resumed = any(e["event"] == "start" and e["round"] == k and e["stage"] == stage for e in run.events())
    print(f"[round {k}] {stage}{' (resumed)' if resumed else ''}")
    run.log("start", k, stage)
    run.round(k).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = STAGE_FUNCTIONS[stage](cfg, run, k, info)
    marker = {
        "stage": stage,
        "round": k,
        "seconds": time.perf_counter() - t0,
        "resumed": resumed,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        **result,
    }
    store.write_json_atomic(run.marker(k, stage), marker)  # last: the stage is done
    run.log("done", k, stage, seconds=marker["seconds"])
    return marker


def run_improve(cfg: ImproveConfig | Mapping[str, Any]) -> Path:
    """Run (or resume) the loop described by ``cfg`` (``configs/improve.yaml``: an
    :class:`~rerank.config.ImproveConfig`, or a mapping of its fields); returns the run folder."""
    from rl.data.ray_pool import backend_runtime

    cfg = typed(ImproveConfig, cfg)

    with backend_runtime(cfg):  # backend=ray: one Ray runtime for every round's collection and evaluation
        return _run_improve(cfg)


def _run_improve(cfg: ImproveConfig) -> Path:
    from rerank.improve_report import write_improve_report

    # this process trains (its stages resolve torch_threads again, each at its own start); collection
    # and evaluation stages run with 1 thread per worker
    set_torch_threads(choose_threads(cfg.torch_threads, training=True))
    info = check_inputs(cfg)
    run = RunFolder(Path(cfg.out).expanduser().resolve())
    check_run_folder(run, cfg)
    for k in range(int(cfg.rounds) + 1):
        for stage in ("init", "eval") if k == 0 else STAGES:
            run_stage(cfg, run, k, stage, info)
        write_improve_report(run.root, cfg)  # after every round: a long run can be read as it goes
    report = json.loads((run.root / "improve_report.json").read_text())
    for r in report["rounds"]:
        print(
            f"round {r['round']}: base {fmt(r['base_success'])} {fmt_ci(r['base_ci'])}, reranked-of-{cfg.n} "
            f"{fmt(r['reranked_success'])} {fmt_ci(r['reranked_ci'])}, McNemar p vs round 0 {fmt(r['mcnemar_p_vs_round0'], '.2g')}"
        )
    print(f"report: {run.root / 'improve_report.md'}")
    return run.root


def fmt(x, spec: str = ".3f") -> str:
    return "n/a" if x is None else format(x, spec)


def fmt_ci(ci) -> str:
    return "[n/a]" if not ci or ci[0] is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]"


main = hydra_command("improve", run_improve, "rerank-improve")


if __name__ == "__main__":
    main()
