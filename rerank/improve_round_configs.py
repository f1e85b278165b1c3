"""The configs of ``rerank-improve``'s stages: each stage runs another command's config (collect,
train_policy, train_critic, evaluate): what that command's YAML composes (:func:`rl.cli.compose`,
as its command line would), with the loop's settings set over it (``dataclasses.replace``); the
round's critic config is validated against the round-0 critic's schema."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

from rerank.config import EvaluateConfig, Mode
from rerank.improve_config import DistilData, ImproveConfig, ImproveCriticConfig
from rerank.improve_run import RunFolder
from rl.cli import compose, override
from rl.config import plain
from rl.data.config import BCConfig, CollectConfig, TrainPolicyConfig, WorkerStart
from rl.envs.config import VariantSet
from rl.policies.flow.config import FlowPolicyConfig
from rerank.config import RerankedPolicyConfig

COLLECT_SEED_STRIDE = 1000


def flow_config(cfg: ImproveConfig, checkpoint: Path) -> FlowPolicyConfig:
    """The policy config of a flow base checkpoint, at the run's temperature (``temperature: null``:
    the checkpoint's). Its fields are the checkpoint's own: a flow config's sampling fields
    (``temperature``, ``num_steps``, ``device``) apply to the policy it loads, so the schema's
    defaults would override what the checkpoint was trained with; ``device``: the CPU, where a
    checkpoint is loaded without one."""
    from rl.policies.flow import FlowChunkPolicy

    values = {**asdict(FlowChunkPolicy.load(checkpoint).cfg), "device": "cpu"}
    if cfg.temperature is not None:
        values["temperature"] = float(cfg.temperature)
    return FlowPolicyConfig(**values, checkpoint=str(checkpoint))


def reranked_config(cfg: ImproveConfig, base: Path, critic: Path, chunk_len: int) -> RerankedPolicyConfig:
    return RerankedPolicyConfig(
        base=plain(flow_config(cfg, base)), critic_path=str(critic), n=int(cfg.n), selector=cfg.selector, chunk_len=chunk_len
    )


def collect_config(cfg: ImproveConfig, run: RunFolder, k: int, chunk_len: int) -> CollectConfig:
    return replace(
        compose("collect"),
        task=cfg.task,
        policy=reranked_config(cfg, run.policy(k - 1), run.critic(k - 1), chunk_len),
        episodes=cfg.episodes_per_round,
        workers=cfg.workers,
        envs_per_worker=cfg.collect.envs_per_worker,
        variant_set=VariantSet.seen,  # the loop's own: the evaluation holds the unseen variants out
        out=str(run.data(k)),
        seed=cfg.seed + COLLECT_SEED_STRIDE * k,
        gamma=cfg.gamma,
        replan_every=cfg.replan_every,
        shard_episodes=cfg.collect.shard_episodes,
        progress=cfg.progress,
        # this process trains with several torch threads between collections: its workers
        # run with 1 each, and forked ones would inherit a used thread pool (rl.data.pool), so they are spawned
        torch_threads=1,
        worker_start=WorkerStart.spawn,
        **backend_fields(cfg),
    )


def finetune_config(cfg: ImproveConfig, run: RunFolder, k: int) -> TrainPolicyConfig:
    d = cfg.distil
    data = [str(run.data(k))] if d.data == DistilData.round else [str(run.data(j)) for j in range(1, k + 1)]
    dataset = data[0] if len(data) == 1 else data
    base = compose("train_policy", ["policy=flow", override("dataset", dataset)])
    training = {f: getattr(d, f) for f in ("epochs", "lr", "batch_size", "weight_decay", "grad_clip", "ema", "device")}
    return replace(
        base,
        policy=replace(base.policy, **training),
        seed=cfg.seed + k,
        val_fraction=d.val_fraction,
        bc=BCConfig(**{f.name: getattr(d, f.name) for f in fields(BCConfig)}),
        init=str(run.policy(k - 1)),
        rows=d.rows,
        progress=cfg.progress,
        torch_threads=cfg.torch_threads,
        out=str(run.policy(k).parent),
    )


def critic_datasets(cfg: ImproveConfig, run: RunFolder, k: int) -> list[tuple[str, int | None]]:
    """``(dataset, round)`` of every rollout so far: the initial data (round ``None``), then rounds 1..k."""
    initial = [(str(Path(p).expanduser().resolve()), None) for p in cfg.initial_data]
    return initial + [(str(run.data(j)), j) for j in range(1, k + 1)]


def critic_overrides(fit: ImproveCriticConfig) -> dict:
    """``critic_fit.overrides`` as a dict (``None``: no overrides); anything but a mapping is an error."""
    overrides = fit.overrides
    if overrides is None:
        return {}
    if not isinstance(overrides, Mapping):
        raise ValueError(
            f"critic_fit.overrides must be a dict of critic fields, e.g. critic_fit.overrides={{epochs: 30}}, got {overrides!r}"
        )
    return dict(overrides)


def retrained_critic_config(initial: dict, fit: ImproveCriticConfig) -> Any:
    """The config a round's critic retrains with (a :class:`~rl.critics.config.CriticConfig`): the
    round-0 critic's own config with ``critic_fit.overrides`` (and ``critic_fit.device``) on top,
    validated against that critic's schema, so an unknown or out-of-range field is a one-line
    ``ValueError`` naming the valid ones."""
    from rl.critics.config import CriticConfig

    critic_cfg = {**initial, **critic_overrides(fit)}
    if fit.device:
        critic_cfg["device"] = fit.device
    try:
        return CriticConfig.from_dict(critic_cfg)
    except (TypeError, ValueError) as e:
        raise ValueError(f"critic_fit.overrides {critic_overrides(fit)} do not fit the round-0 critic's config: {e}") from e


def critic_config(cfg: ImproveConfig, run: RunFolder, k: int) -> Any:
    """The round's ``rerank-train-critic`` config (a :class:`~rl.critics.train_config.TrainCriticConfig`)."""
    from rl.critics import load as load_critic
    from rl.critics.train_config import Logger

    fit = cfg.critic_fit
    critic = retrained_critic_config(load_critic(run.critic(0)).cfg.to_dict(), fit)
    base = compose("train_critic", [f"critic={critic.name}", override("dataset", [p for p, _ in critic_datasets(cfg, run, k)])])
    return replace(
        base,
        critic=critic,
        seed=cfg.seed + k,
        split_by=fit.split_by,
        val_fraction=fit.val_fraction,
        logger=Logger.none,  # the loop's stage files are its record
        # no within-state estimate (rerank-train-critic's within_state.states): the loop's critics
        # have always been trained without one, and the safe selector reads it from the checkpoint
        within_state=replace(base.within_state, states=0),
        progress=cfg.progress,
        torch_threads=cfg.torch_threads,
        out=str(run.critic(k).parent),
    )


def eval_config(cfg: ImproveConfig, run: RunFolder, k: int) -> EvaluateConfig:
    e = cfg.eval
    return replace(
        compose("evaluate", [override("critic_path", str(run.critic(k)))]),
        task=cfg.task,
        policy=flow_config(cfg, run.policy(k)),
        variants=VariantSet.unseen,
        episodes=e.episodes,
        n=[int(cfg.n)],
        oracle_samples=e.oracle_samples,
        random_arm=e.random_arm,
        modes=[Mode.online],
        selector=cfg.selector,
        workers=cfg.workers,
        envs_per_worker=e.envs_per_worker,
        replan_every=cfg.replan_every,
        gamma=cfg.gamma,
        seed=e.seed,
        out=str(run.eval(k)),
        progress=cfg.progress,
        torch_threads=1,  # 1 per worker, as in the collection: this process trains with several
        **backend_fields(cfg),
    )


def backend_fields(cfg: ImproveConfig) -> dict:
    """Where the round's collection and evaluation run (``backend``, ``ray``): as the loop's own config says."""
    return {"backend": cfg.backend, "ray": cfg.ray}
