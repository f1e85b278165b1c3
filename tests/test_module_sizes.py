"""Modules and functions stay small enough to read (issue #26): every module of ``rl`` and
``rerank`` is at most :data:`MAX_MODULE_LINES` lines, and every function or method at most
:data:`MAX_FUNCTION_LINES`, counted from its ``def`` line through the last line of its body
(decorators excluded; a nested function counts on its own and inside its parent).

A module past the limit is split by concern, a function into named steps; there is no list of
exceptions. The scans read the source (``ast``); a failure lists each offender as ``path:line``
with its length.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rl", "rerank")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _modules(root: Path = ROOT) -> list[tuple[str, Path]]:
    """``(path relative to root, path)`` of every module of ``rl`` and ``rerank`` under ``root``."""
    return sorted((str(p.relative_to(root)), p) for pkg in PACKAGES for p in (root / pkg).rglob("*.py"))


def long_modules(root: Path = ROOT, limit: int = MAX_MODULE_LINES) -> list[str]:
    """``path:1: N lines`` for every module longer than ``limit`` lines."""
    found = []
    for rel, path in _modules(root):
        lines = len(path.read_text().splitlines())
        if lines > limit:
            found.append(f"{rel}:1: {lines} lines (at most {limit})")
    return found


def long_functions(root: Path = ROOT, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``path:line: name N lines`` for every function or method longer than ``limit`` lines."""
    found = []
    for rel, path in _modules(root):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1  # node.lineno is the def line, after any decorators
                if lines > limit:
                    found.append((rel, node.lineno, f"{rel}:{node.lineno}: {node.name} {lines} lines (at most {limit})"))
    return [line for _, _, line in sorted(found)]


def test_the_scans_find_what_they_look_for(tmp_path):
    """The scans are not vacuous: a long module and a long (decorated, nested) function are found,
    at their lengths, and what is just within the limits is not."""
    (tmp_path / "rl").mkdir()
    (tmp_path / "rerank").mkdir()
    body = "".join(f"    x{i} = {i}\n" for i in range(4))  # four lines of a body
    nested = body.replace("    ", "        ")
    (tmp_path / "rl" / "probe.py").write_text(
        "@staticmethod\ndef long():\n" + body + "    def inner():\n" + nested + "def short():\n    return 1\n"
    )  # 13 lines
    (tmp_path / "rerank" / "ok.py").write_text("def f():\n" + body)  # 5 lines
    assert long_modules(tmp_path, limit=5) == ["rl/probe.py:1: 13 lines (at most 5)"]
    assert long_functions(tmp_path, limit=5) == ["rl/probe.py:2: long 10 lines (at most 5)"]
    assert long_functions(tmp_path, limit=4) == [
        "rerank/ok.py:1: f 5 lines (at most 4)",
        "rl/probe.py:2: long 10 lines (at most 4)",
        "rl/probe.py:7: inner 5 lines (at most 4)",
    ]


@pytest.mark.parametrize("scan", [long_modules, long_functions])
def test_library_code_has_none(scan):
    found = scan()
    assert not found, f"{len(found)} past the limit (split them):\n" + "\n".join(found)
