"""``torch_threads``: ``auto`` (the commands' default) from the usable cores and the worker
processes (half the cores for training); an integer as given; anything else a one-line error; the rule applied by the commands."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from rl.threads import choose_threads, config_threads, set_torch_threads, usable_cores

BIN = Path(sys.executable).parent


@pytest.mark.parametrize(
    "cores, processes, training, want",
    [
        (2, 1, True, 1),  # training on a 2-core machine: 1 thread (2 ran 5-10x slower beside other work)
        (16, 1, True, 8),
        (1, 1, True, 1),
        (2, 1, False, 2),  # one rollout worker takes both cores
        (2, 2, False, 1),  # two workers on two cores: one thread each
        (16, 2, False, 8),
        (16, 32, False, 1),
    ],
)
def test_auto_shares_the_usable_cores(cores, processes, training, want):
    choice = choose_threads("auto", processes, training=training, cores=cores)
    assert choice.threads == want
    assert choice.describe().startswith(f"torch threads: {want} (auto: ")
    assert (f"{processes} worker" in choice.describe()) != training


def test_auto_reads_this_process_affinity_and_not_the_load(monkeypatch):
    import os

    monkeypatch.setattr(os, "getloadavg", lambda: (50.0, 50.0, 50.0), raising=False)
    choice = choose_threads("auto", 1)
    assert choice.threads == usable_cores() >= 1
    assert (
        choice.describe()
        == f"torch threads: {usable_cores()} (auto: {usable_cores()} usable core{'s' if usable_cores() > 1 else ''}, 1 worker)"
    )
    assert choose_threads("auto", 1, training=True).threads == max(1, usable_cores() // 2)


@pytest.mark.parametrize("setting, want", [(1, 1), (3, 3), ("2", 2), (" auto ", None), ("AUTO", None)])
def test_an_integer_means_that_integer_whatever_the_cores(setting, want):
    choice = choose_threads(setting, 4, cores=2)
    assert choice.threads == (want if want is not None else 1)
    assert (choice.reason == "set") == (want is not None)


@pytest.mark.parametrize("bad", [0, -1, "two", 1.5, True, None, [2], "2.0"])
def test_anything_else_is_a_one_line_error_naming_what_is_accepted(bad):
    with pytest.raises(ValueError, match=r"torch_threads must be 'auto' or a positive integer, got "):
        choose_threads(bad)


def test_on_ray_auto_is_what_ray_reserves_per_worker():
    from rl.cli import compose

    ray = ["backend=ray", "torch_threads=auto"]
    assert config_threads(compose("collect", [*ray, "ray.cpus_per_worker=2.0"]), 8).threads == 2
    assert config_threads(compose("collect", [*ray, "ray.cpus_per_worker=0.5"]), 8).threads == 1
    assert config_threads(compose("collect", ["backend=ray", "torch_threads=3", "ray.cpus_per_worker=1.0"]), 8).threads == 3
    assert config_threads(compose("collect"), 1).reason.startswith("auto: ")  # the default: auto


def test_set_torch_threads_applies_and_logs_one_line(capsys):
    before = torch.get_num_threads()
    try:
        assert set_torch_threads(choose_threads(1)) == 1 and torch.get_num_threads() == 1
        assert capsys.readouterr().out == "torch threads: 1 (set)\n"
        set_torch_threads(choose_threads(1), log=False)
        assert capsys.readouterr().out == ""
    finally:
        torch.set_num_threads(before)


REQUIRED = {
    "train_critic": ["dataset=d"],
    "train_policy": ["dataset=d"],
    "collect": [],
    "evaluate": ["critic_path=c"],
    "improve": ["base=b", "critic_path=c"],
}


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_every_command_defaults_to_auto_and_keeps_an_integer(command):
    from rl.cli import compose

    assert compose(command, REQUIRED[command]).torch_threads == "auto"
    assert compose(command, [*REQUIRED[command], "torch_threads=3"]).torch_threads == 3


def test_cfg_job_prints_auto():
    r = subprocess.run(
        [str(BIN / "rerank-train-critic"), "dataset=d", "--cfg", "job"], capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "torch_threads: auto" in r.stdout


def test_a_command_logs_its_choice_and_refuses_a_bad_setting(tmp_path, capsys):
    """Through the collection itself: the chosen threads in one line; a bad value stops it before any episode."""
    from rl.data.collection import collect

    cfg = {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": 2,
        "workers": 1,
        "envs_per_worker": 2,
        "variant_set": "seen",
        "out": str(tmp_path / "d"),
        "seed": 0,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
        "torch_threads": "many",
    }
    with pytest.raises(ValueError, match="torch_threads must be 'auto' or a positive integer, got 'many'"):
        collect(cfg)
    assert not (tmp_path / "d").exists()
    before = torch.get_num_threads()
    try:
        collect({**cfg, "torch_threads": "auto", "workers": 2})
    finally:
        torch.set_num_threads(before)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("torch threads:")]
    assert len(lines) == 1 and re.fullmatch(r"torch threads: \d+ \(auto: \d+ usable cores?, 2 workers\)", lines[0]), lines
