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
  shares the base arm's noise key (:func:`~rerank.arms.noise_key`: common random numbers), so a reranker's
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
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rl import interrupts
from rl.cli import hydra_command
from rl.config import plain, typed
from rl.outputs import json_safe, run_dir
from rl.policies.loading import build_policy
from rl.data.ray_pool import backend_runtime, check_backend
from rl.interrupts import Interrupted
from rl.threads import config_threads, set_torch_threads
from rl.envs.config import task_key
from rl.envs.gym_task import prepare_config
from rl.envs.registry import supports_state
from rl.envs.registry import task_from_config
from rl.critics import within_state as WS
from rerank.arms import arm_label, is_scorer, extra_critic_label, video_arms
from rerank.config import EvaluateConfig
from rerank.eval_branched import branched, gated_line
from rerank.eval_offline import offline
from rerank.eval_online import online
from rerank.eval_summary import print_summary
from rerank.result_log import ResultLog
from rerank.videos import VideoSettings, evaluation_videos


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
        diffs = [
            f"{k} {have[k]!r} (evaluation: {v!r})"
            for k, v in want.items()
            if k in have and have[k] not in (None, "", "unknown") and have[k] != v
        ]
        if diffs:
            raise ValueError(
                f"{what} does not fit this evaluation of {name}: it was trained with "
                + ", ".join(diffs)
                + "; pass one trained on this task's data"
            )
    return want


def evaluate(cfg: EvaluateConfig | Mapping[str, Any]) -> Path:
    """Run ``rerank-eval`` (module doc) on its typed config (a mapping is typed: :func:`rl.config.typed`);
    returns the run folder, which holds ``report.json``, ``report.md`` and ``report.html``."""
    from rl.critics import load as load_critic
    from rl.critics.registry import critic_part, make_scorer
    from rerank.report import write_report

    cfg = typed(EvaluateConfig, cfg)
    cfg = dataclasses.replace(cfg, torch_threads=set_torch_threads(config_threads(cfg, processes=max(1, int(cfg.workers)))))
    cfg = prepare_config(cfg)  # gym tasks: replan_every 1, no branched mode
    check_backend(cfg)
    out = run_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    resolve = lambda p: p if is_scorer(p) else str(Path(p).expanduser().resolve())  # noqa: E731
    cfg = dataclasses.replace(cfg, critic_path=resolve(cfg.critic_path), extra_critics=[resolve(p) for p in cfg.extra_critics])
    critic_paths = {"critic": cfg.critic_path, **{f"extra_{i}": p for i, p in enumerate(cfg.extra_critics)}}
    critics, paths_by_name = {}, {}
    for name, path in critic_paths.items():
        if is_scorer(path) and critic_part(path).extra("scores_offline", False):  # made for the base: sb3_q's Q nets
            c = make_scorer(path, build_policy(cfg.policy, seed=0), 0)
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
        if not supports_state(task_key(cfg.task)):
            raise ValueError(
                f"videos=K replays episodes in their simulator; {task_key(cfg.task)} is not MuJoCo-backed "
                "and has none to replay (videos need a robot task, a MuJoCo gym env or Meta-World)"
            )
        video_arms(cfg)
        VideoSettings.from_config(cfg.video)
        from rl.envs.render import check_renderer

        check_renderer()
    main_name = next(iter(critics))
    log = ResultLog(out / "episodes.jsonl")
    report: dict = {
        "config": plain(cfg),
        "hashes": {
            n: (p if is_scorer(p) else hashlib.sha256(Path(p).read_bytes()).hexdigest()[:16]) for n, p in critic_paths.items()
        },
    }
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


def run_modes(
    cfg: EvaluateConfig, out: Path, modes: set[str], critics: dict, log: ResultLog, report: dict, chunk_len: int
) -> None:
    """The evaluation's parts (online, its videos, offline, branched), each into ``report``;
    ``chunk_len``: the built base policy's."""
    main_name = next(iter(critics))
    report["online"] = online(cfg, out, log, chunk_len) if "online" in modes else {}
    report["online"]["variants"] = str(cfg.variants)
    if int(cfg.videos) > 0 and "online" in modes:
        report["videos"] = evaluation_videos(
            out,
            video_arms(cfg),
            min(int(cfg.videos), int(cfg.episodes)),
            VideoSettings.from_config(cfg.video),
            labels=[arm_label(k) for k in video_arms(cfg)],
        )
    if "offline" in modes:
        off = offline(cfg, out, critics)
        report["offline"] = off.get(main_name, {})
        report["offline_by_critic"] = {
            k: {kk: vv for kk, vv in v.items() if kk not in ("scatter", "calibration")} for k, v in off.items()
        }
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


main = hydra_command("evaluate", evaluate, "rerank-eval")


if __name__ == "__main__":
    main()
