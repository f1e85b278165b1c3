"""``rerank-demo``: collect scripted rollouts, train the MC critic, evaluate base vs reranked.

Stages write into ``out/`` (``data/``, ``critic/``, ``eval/``) and each reads its inputs from
the previous stage's files, so any stage can be rerun alone; finished stages are skipped
unless ``force=true``. The demo ends with the report's verdict (:func:`rerank.headline.verdict`)
and the report's pages, each named once, ``report.html`` first.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
from collections.abc import Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from rerank.config import DemoConfig
from rl.cli import compose, hydra_command, override
from rl.config import typed
from rl.critics.config import CriticConfig
from rl.data.collection import collect
from rl.critics.fit import train_critic_from_config
from rl.data.config import CollectConfig
from rl.data.ray_pool import backend_runtime
from rl.envs.config import VariantSet


class _DropLines(io.TextIOBase):
    """A text stream that passes whole lines on to ``target`` except those starting with ``prefix``."""

    def __init__(self, target, prefix: str):
        self.target, self.prefix, self._part = target, prefix, ""

    def fileno(self) -> int:  # what writes to the descriptor itself (a child process) is not filtered
        return self.target.fileno()

    def isatty(self) -> bool:
        return self.target.isatty()

    def write(self, text: str) -> int:
        self._part += text
        *lines, self._part = self._part.split("\n")
        for line in lines:
            if not line.startswith(self.prefix):
                self.target.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        if self._part and not self._part.startswith(self.prefix):
            self.target.write(self._part)
        self._part = ""
        self.target.flush()


@contextlib.contextmanager
def _without_report_lines() -> Iterator[None]:
    """Stdout without ``report: ...`` lines: rerank-eval ends by naming its report.md, and the demo
    names the report's pages itself, once each, after the verdict."""
    stream = _DropLines(sys.stdout, "report: ")
    try:
        with contextlib.redirect_stdout(stream):
            yield
    finally:
        stream.flush()


def run_demo(cfg: DemoConfig | Mapping[str, Any]) -> Path:
    """Run the demo's stages as ``cfg`` (``configs/demo.yaml``: a :class:`~rerank.config.DemoConfig`,
    or a mapping of its fields) says; returns its output folder."""
    cfg = typed(DemoConfig, cfg)
    with backend_runtime(cfg):  # backend=ray: one Ray runtime for the collection and the evaluation
        return _run_demo(cfg)


def _run_demo(cfg: DemoConfig) -> Path:
    out = Path(cfg.out).expanduser().resolve()
    data, critic_dir, eval_dir = out / "data", out / "critic", out / "eval"
    stages = list(cfg.stages)
    force = bool(cfg.force)
    # Each stage runs its command's config: what the command's YAML composes (rl.cli.compose, as
    # its command line would), with the demo's settings set over it (dataclasses.replace).
    # rerank-collect's config also gives the evaluation its gamma and replan_every, so that it
    # discounts and replans as the data the critic learnt from.
    collection = compose("collect")
    common = {
        "task": cfg.task,
        "policy": cfg.policy,
        "seed": cfg.seed,
        "workers": cfg.workers,
        "envs_per_worker": cfg.envs_per_worker,
        "backend": cfg.backend,
        "ray": cfg.ray,
    }
    if "collect" in stages:
        _collect_stage(cfg, collection, common, data, force)
    if "train" in stages:
        _train_stage(cfg, data, critic_dir, force)
    if "eval" in stages:
        _eval_stage(cfg, collection, common, critic_dir, eval_dir, force)
    return out


def _collect_stage(cfg: DemoConfig, collection: CollectConfig, common: dict[str, Any], data: Path, force: bool) -> None:
    """Stage 1: the scripted episodes on seen variants, the critic's training data."""
    print(f"[1/3] collect {cfg.collect.episodes} scripted episodes on seen variants -> {data}")
    if force and data.exists():
        shutil.rmtree(data)
    collect(
        replace(
            collection,
            **common,
            episodes=cfg.collect.episodes,
            variant_set=VariantSet.seen,  # the demo's own: the evaluation holds the unseen variants out
            out=str(data),
            shard_episodes=8,  # the demo's own (rerank-collect's is 32), kept: the same shards as before
            overwrite=force,
        )
    )


def _train_stage(cfg: DemoConfig, data: Path, critic_dir: Path, force: bool) -> None:
    """Stage 2: the critic trained on the collected data, unless one exists (and no ``force``)."""
    ckpt = critic_dir / "critic.pt"
    if ckpt.exists() and not force:
        print(f"[2/3] critic exists: {ckpt} (force=true to retrain)")
        return
    if not (data / "manifest.json").exists():
        raise FileNotFoundError(f"no dataset at {data}: run the collect stage first")
    print(f"[2/3] train the {cfg.train.critic} critic -> {critic_dir}")
    training = compose("train_critic", [f"critic={cfg.train.critic}", override("dataset", str(data))])
    critic = CriticConfig.from_dict({**training.critic.to_dict(), "epochs": cfg.train.epochs, **dict(cfg.train.overrides or {})})
    # torch_threads=1 and no within-state estimate (rerank-train-critic's defaults: auto and
    # within_state.states=20): the demo's own, kept, so that its critic and figures stay as they
    # were (the safe selector reads the estimate from the checkpoint)
    train_critic_from_config(
        replace(
            training,
            critic=critic,
            seed=cfg.seed,
            within_state=replace(training.within_state, states=0),
            torch_threads=1,
            out=str(critic_dir),
        )
    )


def _eval_stage(
    cfg: DemoConfig, collection: CollectConfig, common: dict[str, Any], critic_dir: Path, eval_dir: Path, force: bool
) -> None:
    """Stage 3: base vs reranked on unseen variants, then the verdict and the report's pages, each named once."""
    from rerank.evaluate import evaluate
    from rerank.headline import verdict
    from rerank.report import report_pages

    ckpt = critic_dir / "critic.pt"
    if not ckpt.exists():
        raise FileNotFoundError(f"no critic at {ckpt}: run the train stage first")
    if force and eval_dir.exists():
        shutil.rmtree(eval_dir)
    e = cfg.eval
    print(f"[3/3] evaluate base vs reranked on {e.episodes} paired unseen-variant starts -> {eval_dir}")
    evaluation = compose("evaluate", [override("critic_path", str(ckpt))])
    with _without_report_lines():
        evaluate(
            replace(
                evaluation,
                **common,
                gamma=collection.gamma,
                replan_every=collection.replan_every,
                variants=VariantSet.unseen,  # the demo's claim: on variants the critic never saw
                episodes=e.episodes,
                n=list(e.n),
                oracle_samples=e.oracle_samples,
                modes=list(e.modes),
                # the demo's own budget (rerank-eval's: 50 states, 16 candidates, 4 rollouts) and
                # 1 torch thread per worker (rerank-eval's: auto), kept: the demo's figures stay as they were
                branched=replace(evaluation.branched, states=20, n=8, rollouts=2),
                torch_threads=1,
                out=str(eval_dir),
            )
        )
    report = json.loads((eval_dir / "report.json").read_text())
    print(f"\n{verdict(report).text}")
    for page in report_pages(eval_dir):
        print(f"report: {page}")


main = hydra_command("demo", run_demo, "rerank-demo")


if __name__ == "__main__":
    main()
