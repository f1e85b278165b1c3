"""Print the import graph of ``rl`` and ``rerank`` and check the layering the docs draw.

Every ``import`` statement counts, at module level or deferred inside a function: a deferred
import still makes one module depend on another. The rules (docs/architecture.md):

* ``rl`` never imports ``rerank``;
* the layers ``rl.robot`` <- ``rl.envs`` <- ``rl.policies`` <- ``rl.data`` <- ``rl.critics``:
  a module imports only its own layer or lower ones;
* shared leaf modules (``rl.keys``, ``rl.seeding``, ...) import no layer and no command;
* the command modules (``rl.collect``, ``rl.train``, ``rl.dik_check``, ``rl.export``, ``rl.import_data``,
  ``rl.cli``, ``rl.schemas``) may import any layer, and no layer imports them;
* ``rerank``'s front door: ``rerank.config`` (and the ``rerank.<command>_config`` modules it
  gathers) imports only config modules (``rl.config``, a
  layer's ``config``, ``rl.critics.train_config``, ``rl.data.ray_pool`` and ``rl.data.run_config``
  for the shared run settings, the torch-free registries) and
  no other ``rerank`` module, and nothing imports ``rerank.commands`` (the console scripts' module);
* no cycle among modules.

    python tools/import_graph.py            # the graph, then the verdict; exit 1 on a violation
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rl", "rerank")
LAYERS = ("rl.robot", "rl.envs", "rl.policies", "rl.data", "rl.critics")
COMMANDS = ("rl.collect", "rl.train", "rl.dik_check", "rl.export", "rl.import_data", "rl.cli", "rl.schemas")
#: what rerank's config module may import: the torch-free config modules (its schemas nest theirs)
CONFIG_MODULES = (
    "rl.config",
    "rl.frames",
    "rl.suggest",
    "rl.data.ray_pool",
    "rl.data.run_config",
    "rl.critics.train_config",
    "rl.registry",
    "rl.envs.families",
    "rl.policies.registry",
    "rl.critics.registry",
)


def is_rerank_config(mod: str) -> bool:
    """rerank's schema modules: ``rerank.config`` and the ``rerank.<command>_config`` it gathers."""
    return mod == "rerank.config" or (mod.startswith("rerank.") and mod.endswith("_config"))


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found[module_name(path)] = path
    return found


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports (``from a import b`` counts ``a.b`` when it is a module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()

    def add(target: str) -> None:
        while target and target not in known:  # an attribute or an outside package: its module
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:  # "from pkg import module" depends on the module, not on pkg's __init__
                sub = f"{base}.{alias.name}"
                add(sub if sub in known else base)
    return out


def layer_of(mod: str) -> int | None:
    for i, layer in enumerate(LAYERS):
        if mod == layer or mod.startswith(layer + "."):
            return i
    return None


def is_leaf(mod: str) -> bool:
    return mod.startswith("rl.") and layer_of(mod) is None and mod not in COMMANDS and mod != "rl.configs"


def violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(graph.items()):
        for dep in sorted(deps):
            if mod.split(".")[0] == "rl" and dep.split(".")[0] == "rerank":
                bad.append(f"{mod} imports {dep}: rl must not import rerank")
            lm, ld = layer_of(mod), layer_of(dep)
            if lm is not None and ld is not None and ld > lm:
                bad.append(f"{mod} imports {dep}: {LAYERS[lm]} must not import the higher layer {LAYERS[ld]}")
            if (lm is not None or is_leaf(mod)) and dep in COMMANDS:
                bad.append(f"{mod} imports the command module {dep}")
            if is_leaf(mod) and ld is not None:
                bad.append(f"{mod} is a shared leaf module but imports the layer module {dep}")
            if dep == "rerank.commands":
                bad.append(f"{mod} imports rerank.commands: only the console scripts enter through it")
            if is_rerank_config(mod) and not (dep in CONFIG_MODULES or is_rerank_config(dep) or dep.endswith(".config")):
                bad.append(f"{mod} imports {dep}: it holds schemas only (config modules, torch-free)")
    bad += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def main() -> int:
    g = graph()
    for mod in sorted(g):
        print(f"{mod} -> {', '.join(sorted(g[mod])) or '-'}")
    bad = violations(g)
    print()
    if bad:
        print("\n".join(bad))
        return 1
    print(f"{len(g)} modules: rl never imports rerank, the layers {' <- '.join(LAYERS)} hold, no cycle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
