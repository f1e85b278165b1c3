"""docs/architecture.md lists every module: the tree in its first code block against the files.

The tree's format: a folder is a line ``<indent>name/``, the entries under it are indented two
spaces more, and an entry line's names (one or several, single-space separated, e.g.
``collect.py train.py``) end at the first run of two or more spaces, where its description
starts; a line indented deeper than one level below the entry before it continues that entry's
description. A name counts only in its own folder's block: ``sim.py`` listed under ``policies/``
is ``rl/policies/sim.py``, which does not exist, and leaves ``rl/envs/sim.py`` unlisted.

Checked: every ``*.py`` of ``rl/``, ``rerank/`` and ``tools/`` except ``__init__.py``, and every
subpackage as ``name/``, is listed once, in its folder's block; every path the tree lists under
them exists; ``examples/``'s entry names each example script and no other. A module added, split,
moved or removed without the doc fails here, naming it."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
CHECKED = ("rl", "rerank", "tools")  # every module listed; benchmarks/ is listed as a folder only
NAME = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*(/|\.[A-Za-z0-9]+)")  # a folder/ or a file with an extension
ENTRY = re.compile(r"(\S+(?: \S+)*)(?: {2,}(.*))?")  # names, single-space separated; two spaces, the description


def tree_block(text: str) -> list[str]:
    """The lines of the one fenced code block whose tree starts with ``rl/`` at column 0."""
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S)
    trees = [b for b in blocks if re.search(r"^rl/ ", b, flags=re.M)]
    assert len(trees) == 1, f"{DOC}: expected one code block with the tree starting 'rl/', found {len(trees)}"
    return trees[0].splitlines()


def parse_tree(lines: list[str]) -> tuple[dict[str, int], dict[str, str]]:
    """(path -> line number of every listed path, folder path -> its entry's whole description)."""
    listed: dict[str, int] = {}
    described: dict[str, str] = {}
    stack: list[tuple[int, str]] = []  # (indent, folder path) of the open folders
    last_indent = -2
    current: list[str] = []  # the paths of the entry whose description continues
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip(" "))
        if indent > last_indent + 2:  # a continuation of the last entry's description
            for path in current:
                described[path] = described.get(path, "") + " " + line.strip()
            continue
        assert indent % 2 == 0, f"{DOC} tree line {number}: an entry's indent must be even: {line!r}"
        names_part, description = ENTRY.fullmatch(line.strip()).groups()
        names = names_part.split(" ")
        bad = [n for n in names if not NAME.fullmatch(n)]
        assert not bad, f"{DOC} tree line {number}: not a file or folder name: {bad} in {line!r}"
        while stack and stack[-1][0] >= indent:
            stack.pop()
        assert indent == (stack[-1][0] + 2 if stack else 0), f"{DOC} tree line {number}: indented past its folder: {line!r}"
        parent = stack[-1][1] if stack else ""
        current = []
        for name in names:
            path = parent + name
            assert path not in listed, f"{DOC} tree line {number}: {path} is already listed on line {listed[path]}"
            listed[path] = number
            current.append(path)
            described[path] = (description or "").strip()
        if len(names) == 1 and names[0].endswith("/"):
            stack.append((indent, parent + names[0]))
        last_indent = indent
    return listed, described


def modules_on_disk(root: str) -> set[str]:
    """Every module (``*.py`` but ``__init__.py``) and every subpackage (``name/``) under root."""
    found = set()
    for path in (ROOT / root).rglob("*"):
        rel = path.relative_to(ROOT).as_posix()
        if "__pycache__" in path.parts:
            continue
        if path.is_file() and path.suffix == ".py" and path.name != "__init__.py":
            found.add(rel)
        elif path.is_dir() and (path / "__init__.py").exists():
            found.add(rel + "/")
    return found


@pytest.fixture(scope="module")
def tree():
    return parse_tree(tree_block(DOC.read_text(encoding="utf-8")))


def test_every_module_is_listed_in_its_folder(tree):
    listed, _ = tree
    missing = sorted(m for root in CHECKED for m in modules_on_disk(root) if m not in listed)
    assert not missing, (
        f"not listed in {DOC.relative_to(ROOT)} (add each under its folder, with one line on what it does): {missing}"
    )


def test_every_listed_path_exists(tree):
    listed, _ = tree
    stale = sorted(p for p in listed if p.split("/")[0] in CHECKED and not (ROOT / p).exists())
    assert not stale, (
        f"listed in {DOC.relative_to(ROOT)} but not in the tree (removed, moved or in the wrong folder's block): {stale}"
    )


def test_the_top_level_folders_exist(tree):
    listed, _ = tree
    for root in (*CHECKED, "benchmarks", "examples"):
        assert root + "/" in listed or any(p.startswith(root + "/") for p in listed), f"{root}/ is not in the tree"
    stale = sorted(p for p in listed if p.count("/") == 1 and p.endswith("/") and not (ROOT / p).is_dir())
    assert not stale, f"folders listed but absent: {stale}"


def test_examples_entry_names_every_example(tree):
    _, described = tree
    named = set(re.findall(r"[A-Za-z0-9_]+\.py", described.get("examples/", "")))
    on_disk = {p.name for p in (ROOT / "examples").glob("*.py")}
    assert named == on_disk, (
        f"examples/ in {DOC.relative_to(ROOT)}: unlisted {sorted(on_disk - named)}, stale {sorted(named - on_disk)}"
    )


# the parser itself: strict about folders, continuations and malformed lines


def test_parser_places_names_in_their_folder_and_skips_continuations():
    lines = [
        "rl/                        top",
        "  keys.py                  keys",
        "                           more keys.py text",
        "  collect.py train.py      two at once",
        "  envs/",
        "    sim.py   the sim",
        "  late.py                  back at rl/",
        "tools/x.py                 a tool",
    ]
    listed, described = parse_tree(lines)
    assert set(listed) == {
        "rl/",
        "rl/keys.py",
        "rl/collect.py",
        "rl/train.py",
        "rl/envs/",
        "rl/envs/sim.py",
        "rl/late.py",
        "tools/x.py",
    }
    assert "more keys.py text" in described["rl/keys.py"]


def test_parser_refuses_a_duplicate_and_a_line_past_its_folder():
    with pytest.raises(AssertionError, match="already listed"):
        parse_tree(["rl/", "  a.py   x", "  a.py   y"])
    with pytest.raises(AssertionError, match="not a file or folder name"):
        parse_tree(["rl/", "  a.py, b.py   x"])
