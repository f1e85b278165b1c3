"""``rerank-demo``: collect scripted rollouts, train the MC critic, evaluate base vs reranked.

Stages write into ``out/`` (``data/``, ``critic/``, ``eval/``) and each reads its inputs from
the previous stage's files, so any stage can be rerun alone; finished stages are skipped
unless ``force=true``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from rl.cli import hydra_command
from rl.critics.config import CriticConfig
from rl.data.collection import collect
from rl.critics.fit import train_critic_from_config
from rl.data.ray_pool import backend_runtime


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

        ckpt = critic_dir / "critic.pt"
        if not ckpt.exists():
            raise FileNotFoundError(f"no critic at {ckpt}: run the train stage first")
        if force and eval_dir.exists():
            shutil.rmtree(eval_dir)
        e = cfg["eval"]
        print(f"[3/3] evaluate base vs reranked on {e['episodes']} paired unseen-variant starts -> {eval_dir}")
        evaluate({**common, "critic_path": str(ckpt), "extra_critics": [], "variants": "unseen",
                  "episodes": int(e["episodes"]), "n": list(e["n"]), "oracle_samples": int(e["oracle_samples"]),
                  "random_arm": True, "modes": list(e["modes"]), "branched": {"states": 20, "n": 8, "rollouts": 2},
                  "selector": "safe", "out": str(eval_dir), "torch_threads": 1})
        report = json.loads((eval_dir / "report.json").read_text())
        arms = report.get("online", {}).get("arms", [])
        base = next((a for a in arms if a["arm"] == "base"), None)
        best = max((a for a in arms if a["arm"] == "reranked"), key=lambda a: a["n"], default=None)
        if base and best:
            verdict = "above" if best["success_rate"] > base["success_rate"] else "NOT above"
            print(f"\nreranked-of-{best['n']} success {best['success_rate']:.2f} vs base {base['success_rate']:.2f}: {verdict} base")
        print(f"report: {eval_dir / 'report.md'}")
    return out


main = hydra_command("demo", run_demo, "rerank-demo")


if __name__ == "__main__":
    main()
