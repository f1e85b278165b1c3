"""What `pip install .` ships, and the import layering the docs draw (tools/import_graph.py)."""

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import import_graph  # noqa: E402


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_of_the_tree_is_installed():
    found = {".".join(p.parent.relative_to(ROOT).parts) for pkg in ("rl", "rerank") for p in (ROOT / pkg).rglob("__init__.py")}
    assert set(_setuptools()["packages"]) == found | {"rl.configs"}


def test_every_config_file_is_package_data():
    patterns = _setuptools()["package-data"]["rl.configs"]
    shipped = {p for pat in patterns for p in (ROOT / "configs").glob(pat)}
    assert shipped == set((ROOT / "configs").rglob("*.yaml"))
    assert _setuptools()["package-dir"]["rl.configs"] == "configs"


def test_the_import_graph_has_no_back_edge_and_no_cycle():
    graph = import_graph.graph()
    assert import_graph.violations(graph) == []
    assert not any(dep.startswith("rerank") for mod, deps in graph.items() if mod.startswith("rl") for dep in deps)
    # the checker itself catches what it is for
    bad = {**graph, "rl.envs.env": graph["rl.envs.env"] | {"rl.policies.scripted"}, "rl.robot.pose": {"rl.robot.dik"}}
    found = import_graph.violations(bad)
    assert any("rl.envs.env imports rl.policies.scripted" in v for v in found)
    assert any("import cycle" in v and "rl.robot.pose" in v for v in found)
    # rerank's front door: its schemas import only config modules; nothing imports the console scripts' module
    bad = {
        **graph,
        "rerank.config": graph["rerank.config"] | {"rl.critics.train"},
        "rerank.demo": graph["rerank.demo"] | {"rerank.commands"},
    }
    found = import_graph.violations(bad)
    assert "rerank.config imports rl.critics.train: it holds schemas only (config modules, torch-free)" in found
    assert "rerank.demo imports rerank.commands: only the console scripts enter through it" in found
    # a layer's code takes its typed config from the layer's own config module, never from rl.schemas
    bad = {**graph, "rl.data.collection": graph["rl.data.collection"] | {"rl.schemas"}}
    assert "rl.data.collection imports the command module rl.schemas" in import_graph.violations(bad)
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "import_graph.py")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "no cycle" in r.stdout.splitlines()[-1]
