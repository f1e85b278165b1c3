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
from collections.abc import Iterator
from pathlib import Path

from rl.cli import hydra_command
from rl.critics.config import CriticConfig
from rl.data.collection import collect
from rl.critics.fit import train_critic_from_config
from rl.data.ray_pool import backend_runtime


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


def _critic_defaults(name: str) -> dict:
    """The defaults of critic ``name`` (its YAML in configs/critic/ holds only its schema)."""
    return CriticConfig.from_dict({"name": name}).to_dict()


def run_demo(cfg: dict) -> Path:
    with backend_runtime(cfg):  # backend=ray: one Ray runtime for the collection and the evaluation
        return _run_demo(cfg)


def _run_demo(cfg: dict) -> Path:
    out = Path(cfg["out"]).expanduser().resolve()
    data, critic_dir, eval_dir = out / "data", out / "critic", out / "eval"
    stages = list(cfg["stages"])
    force = bool(cfg.get("force", False))
    common = {"task": cfg["task"], "policy": cfg["policy"], "seed": int(cfg["seed"]), "workers": int(cfg["workers"]),
              "envs_per_worker": int(cfg["envs_per_worker"]), "gamma": 0.99, "replan_every": 8, "progress": True,
              "backend": str(cfg.get("backend", "local")), "ray": dict(cfg.get("ray") or {})}
    if "collect" in stages:
        print(f"[1/3] collect {cfg['collect']['episodes']} scripted episodes on seen variants -> {data}")
        if force and data.exists():
            shutil.rmtree(data)
        collect({**common, "episodes": int(cfg["collect"]["episodes"]), "variant_set": "seen", "out": str(data),
                 "shard_episodes": 8, "overwrite": force})
    if "train" in stages:
        ckpt = critic_dir / "critic.pt"
        if ckpt.exists() and not force:
            print(f"[2/3] critic exists: {ckpt} (force=true to retrain)")
        else:
            if not (data / "manifest.json").exists():
                raise FileNotFoundError(f"no dataset at {data}: run the collect stage first")
            print(f"[2/3] train the {cfg['train']['critic']} critic -> {critic_dir}")
            critic_cfg = {**_critic_defaults(cfg["train"]["critic"]), "epochs": int(cfg["train"]["epochs"]),
                          **dict(cfg["train"].get("overrides") or {})}
            train_critic_from_config({"critic": critic_cfg, "dataset": str(data), "seed": int(cfg["seed"]), "split_by": "episode",
                                      "val_fraction": 0.2, "split_seed": 0, "logger": "csv", "progress": True,
                                      "torch_threads": 1, "out": str(critic_dir)})
    if "eval" in stages:
        from rerank.evaluate import evaluate
        from rerank.headline import verdict
        from rerank.report import report_pages

        ckpt = critic_dir / "critic.pt"
        if not ckpt.exists():
            raise FileNotFoundError(f"no critic at {ckpt}: run the train stage first")
        if force and eval_dir.exists():
            shutil.rmtree(eval_dir)
        e = cfg["eval"]
        print(f"[3/3] evaluate base vs reranked on {e['episodes']} paired unseen-variant starts -> {eval_dir}")
        with _without_report_lines():
            evaluate({**common, "critic_path": str(ckpt), "extra_critics": [], "variants": "unseen",
                      "episodes": int(e["episodes"]), "n": list(e["n"]), "oracle_samples": int(e["oracle_samples"]),
                      "random_arm": True, "modes": list(e["modes"]), "branched": {"states": 20, "n": 8, "rollouts": 2},
                      "selector": "safe", "out": str(eval_dir), "torch_threads": 1})
        report = json.loads((eval_dir / "report.json").read_text())
        print(f"\n{verdict(report).text}")
        for page in report_pages(eval_dir):
            print(f"report: {page}")
    return out


main = hydra_command("demo", run_demo, "rerank-demo")


if __name__ == "__main__":
    main()
