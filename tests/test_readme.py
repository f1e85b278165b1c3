"""Every command in the README runs as written: Hydra commands compose their config from the
exact overrides shown (``--cfg job`` composes without running), the DIK check runs for real, and
the two set-up commands are the ones CI uses. (The commands' behaviour itself is covered by the
end-to-end tests.)"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    lines = [ln.split("  #")[0].strip() for b in blocks for ln in b.splitlines()]
    return [ln for ln in lines if ln.startswith("rerank-")]


def test_readme_lists_every_pipeline_command():
    names = {c.split()[0] for c in _commands()}
    assert {
        "rerank-collect",
        "rerank-train-critic",
        "rerank-train-policy",
        "rerank-eval",
        "rerank-dik-check",
        "rerank-demo",
        "rerank-render",
        "rerank-improve",
    } <= names


CONFIG_NAMES = {
    "rerank-collect": "collect",
    "rerank-train-critic": "train_critic",
    "rerank-eval": "evaluate",
    "rerank-demo": "demo",
    "rerank-train-policy": "train_policy",
    "rerank-export": "export",
    "rerank-import": "import",
    "rerank-render": "render",
    "rerank-improve": "improve",
}


def _select(cfg: dict, key: str):
    """The value at a dotted key of a plain config dict; a missing key fails, naming it."""
    node = cfg
    for i, part in enumerate(key.split(".")):
        assert isinstance(node, dict) and part in node, f"{key}: the composed config has no {'.'.join(key.split('.')[: i + 1])}"
        node = node[part]
    return node


@pytest.mark.parametrize("line", [c for c in _commands() if not c.startswith("rerank-dik-check")])
def test_hydra_commands_compose_as_written(line):
    """Compose each command's config from its exact overrides (a sweep: its first job), and find
    every override in what it composed: a value at its key (``episodes=200``, ``'n=[4,16]'``,
    ``policy.n=16``; a mapping's keys among the node's), a config group's option as the name of
    the node it selected (``task=lift_cube``, ``critic=mc``)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from rl.cli import compose

    words = shlex.split(line)
    overrides = [w for w in words[1:] if w != "-m"]
    if "-m" in words:
        overrides = [w.split(",")[0] if "=" in w else w for w in overrides]
    composed = compose(CONFIG_NAMES[words[0]], overrides)  # a plain dict or the command's schema instance
    cfg = OmegaConf.to_container(OmegaConf.create(composed), resolve=True, enum_to_str=True)
    for override in OverridesParser.create().parse_overrides(overrides):
        key, value = override.key_or_group, override.value()
        node = _select(cfg, key)
        if isinstance(value, dict):
            assert isinstance(node, dict) and value.items() <= node.items(), f"{key}={value!r} composed as {node!r}"
        elif isinstance(node, dict):  # a group's option: the node it selected carries that name
            assert node.get("name") == value, f"{key}={value!r} selected a node named {node.get('name')!r}"
        else:
            assert node == value, f"{key}={value!r} composed as {node!r}"


def test_dik_check_runs_as_written(tmp_path):
    line = next(c for c in _commands() if c.startswith("rerank-dik-check"))
    args = shlex.split(line)[1:]
    args = [("200" if a == "20000" else a) for a in args]  # same command, fewer samples
    args = [str(tmp_path / a) if a.endswith(".json") else a for a in args]
    r = subprocess.run([sys.executable, "-m", "rl.dik_check", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "dik.json").exists()


def test_ci_runs_the_readme_test_command():
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    first = [ln.split("#")[0].strip() for ln in blocks[0].splitlines() if ln.strip()]
    assert len(first) == 2, "the README opens with exactly two commands: install, test"
    ci = (ROOT / ".ci" / "run").read_text()
    assert first[1] in ci
    assert "python -m pytest -q -m slow" in ci, "CI runs the slow tests the README's test command leaves out"
    assert "ruff check" in ci
    install = "pip install -e '.[dev,ray]'"  # the Ray extra too: tests/rl/data/test_ray_*.py run on a real Ray
    assert install in first[0] and install in ci


#: the README's critics that are variants on purpose (a small critic, the advantage target), by their out=
DELIBERATE_VARIANTS = {
    "runs/reacher_mc_small": ["critic.epochs=10"],
    "runs/reacher_mc_adv": ["critic.target=advantage"],
    "runs/reacher_mc_adv_small": ["critic.epochs=10", "critic.target=advantage"],
    "runs/hopper_mc_small": ["critic.epochs=10"],
    "runs/hopper_mc_adv": ["critic.target=advantage"],
    "runs/hopper_mc_adv_small": ["critic.epochs=10", "critic.target=advantage"],
}


def test_the_default_critic_config_is_the_one_behind_the_published_figures():
    """`rerank-train-critic critic=mc dataset=DIR` with no overrides composes the critic of every
    MC line in the README's measured-results commands: the figures come from the default."""
    from rl.cli import compose

    default = compose("train_critic", ["critic=mc", "dataset=x"]).critic
    lines = [c for c in _commands() if c.startswith("rerank-train-critic") and "critic=mc" in c.split()]
    assert lines, "the README has no rerank-train-critic critic=mc command"
    for line in lines:
        words = shlex.split(line)
        overrides = [w for w in words[1:] if w != "-m"]
        if "-m" in words:  # a sweep: its first job
            overrides = [w.split(",")[0] if "=" in w else w for w in overrides]
        out = next((w.split("=", 1)[1] for w in overrides if w.startswith("out=")), "")
        if out in DELIBERATE_VARIANTS:  # a critic the README measures *as* a variant, with exactly these overrides
            assert sorted(w for w in overrides if w.startswith("critic.")) == DELIBERATE_VARIANTS[out], line
            continue
        assert not [w for w in overrides if w.startswith("critic.")], f"a README critic command overrides the default: {line}"
        assert compose("train_critic", overrides).critic == default, line
    assert default.loss == "hl_gauss"
