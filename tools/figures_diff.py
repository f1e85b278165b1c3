"""The README's figures, recomputed at toy sizes by two versions of the code, compared exactly.

    python tools/figures_diff.py run --source DIR --out FIGS.json      # DIR's code (a checkout or a copy)
    python tools/figures_diff.py run --rev REV --out FIGS.json         # a commit of this repository
    python tools/figures_diff.py diff BEFORE.json AFTER.json           # exit 1 when they differ
    python tools/figures_diff.py both --rev REV [--out-dir D]          # REV, then this working tree, then diff

Progress goes to stderr, one line per command; the diff's JSON to stdout.

Issue #26 asks for every README figure, before and after a refactor, on the same seeds, identical.

**What runs.** The README's commands, in a fresh working folder, at the toy sizes CI uses: the
run sections, ``TOY`` word mapping, ``EXTRA`` overrides and helpers of ``tests/test_readme_runs.py``
(imported from this checkout, so both versions run exactly the same commands, the ones of this
checkout's README). Two sections CI leaves out run too, each in its own folder, with this script's
own toy table on top of CI's (``MORE_TOY``, ``SCRIPT_OPTIONS``): "Reproduce" (lift_cube and
fold_towel, scripted and flow bases) and "An SB3 agent as the base" (SAC on Reacher-v5 and
Hopper-v5, 300 steps); each of their commands takes well under a minute at these sizes on a quiet
machine. Not covered: "Install" (nothing to measure), "Self-improvement" (``rerank-improve``
rounds; its parts, collect, train and eval, are covered, it runs at toy size in
``.ci/installed_package``, and it would lengthen a run that already takes about 40 minutes on a
loaded 2-core machine) and "Scaling up" (a Ray cluster).

**Which code.** Every command is the venv's console script (or its ``python`` for the README's
scripts, taken from the source) with the source first on ``PYTHONPATH``. The source is a throwaway
copy (``--source``: its git-listed files, tracked and untracked, as they are at the start;
``--rev``: a detached ``git worktree``, removed afterwards) in which ``rl/configs`` links to ``configs`` (pyproject maps ``configs/`` to ``rl.configs``; without
the link the editable install would serve this checkout's configs). A ``sitecustomize`` beside it
drops the editable install's import finder, so a module missing from the source fails instead of
coming from ``/work/main``; the script prints where ``rl``, ``rl.configs`` and ``rerank`` were
imported from and stops unless that is inside the copy.

**What is compared.** Every ``*.json`` file the commands wrote (reports, metrics, manifests,
summaries, a shard's ``meta.json``); the contents of every TensorDict memmap table (a dataset's
shards, an evaluation's recorded decisions) as a sha256 per tensor of its dtype, shape and bytes;
the tensors and settings inside every ``*.pt`` checkpoint (critics, flows) and in the ``policy.pth``
of every SB3 ``*.zip``, loaded with torch; the lines of every ``*.jsonl`` result log and
``*.csv`` training curve; and the JSON a command prints (a benchmark's result, SB3's training
result, a within-state estimate).
A file is named by its path under the working folder; a shard, whose name carries its worker and a
random or clock suffix, by the episode ids it holds; a decision cache by its columns and sources.
Numbers are compared exactly: the claim is "identical", not "close".

**What is normalised, and why.** Only what differs between two runs of the same code: a scalar
(or a list of them) under a key naming a clock reading, a duration or a rate (``NORMALISED_KEY_WORDS``:
``*_s``, ``per_s``, ``seconds``, ``elapsed``, ``wall``, ``throughput``, ``timestamp``, ``date``,
``created``, ...; a key that is just ``time``), a host, a process id, an installed package's
version (``torch_version``; a format's ``schema_version`` stays), or a hash over a dataset's
manifest, which holds the collection's wall time (``RUN_DEPENDENT_HASH_KEYS``: ``dataset_hash``, a
decision cache's key and folder name, a report's ``hashes`` of its critic files; the manifest, the
table and the critic they identify are compared themselves); in every string (and path), the
temporary folders (``<work>``, ``<src>``, ``<tmp>``), this machine's host name, date-times such as
Hydra's run folder names, and object addresses (``0x...``). A tensor or a dict is never normalised
as a whole. The keys normalised are listed in the output (``meta.normalised_keys``), so a reviewer
can see that no figure hides among them. A result log's lines are compared in a canonical order.

**Cut short, it resumes.** A run lives in its state folder (``--state``, default ``OUT.state``): the
source copy, the working folder, the commands' logs, and a checkpoint of the working folder after
each finished command. The same command again (a kill, a failed command fixed) puts the working
folder back as the last finished command left it and goes on from the next one; the folder's path
is the same, so a resumed run records what an uninterrupted one does. ``--restart`` discards it;
at the end it is removed (``--keep`` keeps it). ``both`` with the same ``--out-dir`` resumes too.

**Not compared.** Videos, images, HTML and Markdown reports (rendered from the JSON that is
compared), Hydra's ``.hydra/*.yaml`` and logs, and text a command prints that is not JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import importlib.util
import io
import json
import math
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the console scripts installed beside this interpreter (the venv)
MAX_DIFFERENCES = 50
COMMAND_TIMEOUT_S = 1800  # one toy command on a loaded 2-core machine takes up to a few minutes

#: README sections run beyond CI's (tests/test_readme_runs.py RUN), each in a folder of its own
MORE_SECTIONS = {"Reproduce": "reproduce", "An SB3 agent as the base": "sb3_base"}
#: CI's folder for its run sections
README_FOLDER = "readme"
#: whole words of those sections' commands -> toy size, before CI's TOY and EXTRA apply
MORE_TOY = {"n=[2,4,8,16,32]": "n=[2]", "episodes=500": "episodes=4", "episodes=400": "episodes=4"}
#: the README's python scripts in those sections: option -> toy value (replaced, or appended when absent)
SCRIPT_OPTIONS = {
    "tools/estimate_within_state.py": {"--states": "2", "--rollouts": "1"},
    "benchmarks/flow_vs_data.py": {"--states": "8", "--n": "4"},
}

#: a scalar under a key holding any of these words (split at '_', '-', '.', ' ' and camelCase) is run-dependent:
#: a clock reading, a duration or a rate (``train_time_s``, ``samples_per_s``, ``collect_seconds``), or
#: where it ran (``hostname``, ``pid``). "time" alone is not among them: a flow's ``time_dim``, its
#: ``net.time_proj`` weights and LeRobot's per-frame ``timestamp`` statistics are results.
NORMALISED_KEY_WORDS = frozenset({
    "seconds", "sec", "secs", "s", "ms", "hz", "elapsed", "wall", "clock", "throughput", "timestamp", "date", "created",
    "duration", "host", "hostname", "pid", "pids"
})  # fmt: skip
#: ...and the keys that are only that word
NORMALISED_KEYS = frozenset({"time", "times"})
#: what was installed: ``<package>_version`` (``torch_version``, ``minari_version``), or a ``version`` that is
#: a string (pyarrow's); a format's own version number stays compared, and so do these
KEPT_VERSION_KEYS = frozenset({"schema_version", "format_version", "codebase_version"})
#: hashes over a dataset's manifest, which records its collection's wall time (``collect_seconds``,
#: rl.data.dataset.EpisodeDataset.hash), so that every run gets new ones: a ``dataset_hash``, a
#: decision cache's ``key`` (and folder name), an evaluation's ``hashes`` of its critic files (which
#: hold the dataset hash). What they identify (the manifest, the table, the critic) is compared itself.
RUN_DEPENDENT_HASH_KEYS = frozenset({"dataset_hash", "critic_dataset", "key"})
HASHES = "hashes"
HASH16 = re.compile(r"^[0-9a-f]{16}$")
PLACEHOLDER = "<normalised>"
DATETIME = re.compile(r"\d{4}-\d{2}-\d{2}[_T ]\d{2}[-:]\d{2}[-:]\d{2}(?:\.\d+)?")
ADDRESS = re.compile(r"0x[0-9a-fA-F]{6,}")


# ---------------------------------------------------------------- the commands


@dataclass(frozen=True)
class Command:
    section: str
    folder: str  # under the working folder
    line: str  # as the README writes it
    argv: list[str]  # as run, at toy size, with this checkout's paths (retargeted to the source when run)


def readme_tables() -> ModuleType:
    """tests/test_readme_runs.py of this checkout: CI's run sections, toy tables and helpers."""
    path = ROOT / "tests" / "test_readme_runs.py"
    spec = importlib.util.spec_from_file_location("figures_diff_readme_runs", path)
    assert spec and spec.loader, path
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _script_options(argv: list[str]) -> list[str]:
    """A README script's options at toy size (``SCRIPT_OPTIONS``)."""
    script = next((s for s in SCRIPT_OPTIONS if argv[1].endswith(s)), None)
    if script is None:
        return argv
    argv = list(argv)
    for option, value in SCRIPT_OPTIONS[script].items():
        if option in argv:
            argv[argv.index(option) + 1] = value
        else:
            argv += [option, value]
    return argv


def _more_toy(readme: ModuleType, line: str) -> list[str]:
    words = [MORE_TOY.get(w, w) for w in shlex.split(line)]
    argv = readme._toy(shlex.join(words))
    return _script_options(argv) if Path(argv[0]) == Path(sys.executable) else argv


def plan(sections: list[str] | None = None) -> list[Command]:
    """Every command run, in order: CI's run sections (one folder), then ``MORE_SECTIONS``."""
    readme = readme_tables()
    text = readme._sections()
    commands = [
        Command(title, README_FOLDER, line, readme._toy(line)) for title in readme.RUN for line in readme._commands(text[title])
    ]
    commands += [
        Command(title, folder, line, _more_toy(readme, line))
        for title, folder in MORE_SECTIONS.items()
        for line in readme._commands(text[title])
    ]
    known = {c.section for c in commands}
    unknown = set(sections or ()) - known
    if unknown:
        raise SystemExit(f"figures_diff: no such section {sorted(unknown)}; sections: {sorted(known)}")
    return [c for c in commands if sections is None or c.section in sections]


def retarget(argv: list[str], src: Path) -> list[str]:
    """A README script (``python examples/...``, made absolute by ``_toy``) taken from the source."""
    if argv[0] != sys.executable or not Path(argv[1]).is_relative_to(ROOT):
        return argv
    return [argv[0], str(src / Path(argv[1]).relative_to(ROOT)), *argv[2:]]


# ---------------------------------------------------------------- the source


GUARD = '''"""figures_diff: drop the editable install's finder, so only the source on PYTHONPATH is imported."""
import sys
sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
sys.path_hooks[:] = [h for h in sys.path_hooks if not getattr(h, "__module__", "").startswith("__editable__")]
sys.path_importer_cache.clear()
'''


def _link_configs(src: Path) -> None:
    """``rl/configs`` as the package ``rl.configs`` (pyproject maps ``configs/`` there)."""
    if not (src / "rl" / "configs").exists():
        (src / "rl" / "configs").symlink_to(Path("..") / "configs", target_is_directory=True)


#: a source folder's top-level entries that are not source (a venv, the commands' outputs)
NOT_SOURCE = frozenset({".git", ".venv", "data", "runs", "outputs", "multirun", "build"})


def _not_source(source: Path, folder: str, names: list[str]) -> set[str]:
    top = Path(folder).resolve() == source
    return {n for n in names if n == "__pycache__" or (top and n in NOT_SOURCE)}


def _copy_tree(source: Path, dest: Path) -> None:
    """A git work tree's tracked and untracked-but-not-ignored files (as they are now), else the folder."""
    listed = subprocess.run(
        ["git", "-C", str(source), "ls-files", "-co", "--exclude-standard", "-z"], capture_output=True, text=True
    )
    if listed.returncode != 0:
        shutil.copytree(
            source, dest, symlinks=True, dirs_exist_ok=True, ignore=lambda folder, names: _not_source(source, folder, names)
        )
        return
    for name in filter(None, listed.stdout.split("\0")):
        path = source / name
        if path.is_file() or path.is_symlink():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / name, follow_symlinks=False)


def resolve_rev(rev: str) -> str:
    """The commit ``rev`` names in this repository."""
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"figures_diff: {rev!r} is not a commit of {ROOT}: {r.stderr.strip()}")
    return r.stdout.strip()


def make_source(src: Path, source: Path | None, commit: str | None) -> None:
    """``src``: a worktree of ``commit`` or a copy of ``source`` (made once: a resumed run keeps it),
    with ``rl/configs`` linked."""
    if commit is not None:
        if _commit(src) != commit:
            remove_source(src, worktree=True)
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(src), commit], check=True, capture_output=True
            )
    elif not src.exists():
        assert source is not None
        tmp = src.with_name(src.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        _copy_tree(source.resolve(), tmp)
        tmp.rename(src)  # whole or absent: a copy cut short is made again
    _link_configs(src)


def remove_source(src: Path, worktree: bool) -> None:
    if worktree:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(src)], capture_output=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
    shutil.rmtree(src, ignore_errors=True)


def command_env(src: Path, guard: Path) -> dict[str, str]:
    """The commands' environment: the venv's scripts first on PATH, the source then the guard on PYTHONPATH."""
    (guard / "sitecustomize.py").write_text(GUARD)
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": f"{src}{os.pathsep}{guard}"}


def check_imports(src: Path, env: dict[str, str]) -> dict[str, str]:
    """Where the commands import ``rl``, ``rl.configs`` and ``rerank`` from: inside ``src``, or stop."""
    probe = (
        "import json, rl, rl.configs, rerank; "
        "print(json.dumps({'rl': rl.__file__, 'rl.configs': list(rl.configs.__path__)[0], 'rerank': rerank.__file__}))"
    )
    r = subprocess.run([sys.executable, "-c", probe], env=env, cwd=src.parent, capture_output=True, text=True, check=True)
    found = json.loads(r.stdout)
    print(f"figures_diff: imports from {found}", file=sys.stderr)
    for name, path in found.items():
        if not Path(path).resolve().is_relative_to(src.resolve()):
            raise SystemExit(f"figures_diff: {name} imports from {path}, outside the source copy {src}")
    return found


# ---------------------------------------------------------------- running


def _stdout_json(text: str) -> Any:
    """The JSON a command printed: all of its output when that is JSON (a benchmark's indented
    object), else its lines that are JSON objects (``train_sb3_agent.py``'s result line, the
    estimate ``estimate_within_state.py`` prints); None when there is none."""
    with contextlib.suppress(ValueError):
        return json.loads(text)
    found = []
    for line in text.splitlines():
        with contextlib.suppress(ValueError):
            if line.startswith("{") and isinstance(obj := json.loads(line), dict):
                found.append(obj)
    return found or None


def run_command(i: int, c: Command, total: int, src: Path, work: Path, logs: Path, env: dict[str, str]) -> tuple[float, Any]:
    """Run command ``i`` in its folder under ``work``: (its seconds, the JSON it printed or None)."""
    argv = retarget(c.argv, src)
    cwd = work / c.folder
    cwd.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    r = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
    took = time.monotonic() - start
    log = logs / f"{i:03d}.log"
    log.write_text(f"$ {shlex.join(argv)}\n--- stdout\n{r.stdout}\n--- stderr\n{r.stderr}")
    print(f"[{i}/{total}] {c.section}: {shown(c)}  ({took:.0f} s, rc {r.returncode})", file=sys.stderr, flush=True)
    if r.returncode != 0:
        raise SystemExit(f"figures_diff: [{c.section}] {c.line}\n  failed (rc {r.returncode}); log {log}\n{r.stderr[-3000:]}")
    return took, _stdout_json(r.stdout)


def shown(c: Command) -> str:
    """A command as the output names it (this checkout's paths relative)."""
    return shlex.join([Path(c.argv[0]).name, *c.argv[1:]]).replace(f"{ROOT}{os.sep}", "")


# ---------------------------------------------------------------- the state folder (a run resumes)

#: <state>/checkpoint holds the working folder as the last finished command left it, and progress.json
CHECKPOINT = "checkpoint"


@dataclass
class Progress:
    """What a run has done so far (``<state>/checkpoint/progress.json``)."""

    identity: dict[str, Any]  # the source (or commit) and the commands: a resumed run must match it
    done: int = 0  # commands finished
    seconds: float = 0.0  # their time, over every resume
    printed: dict[str, Any] | None = None  # the JSON they printed, by name
    resumes: int = 0


def _snapshot(work: Path, previous: Path | None, dest: Path) -> None:
    """Copy ``work`` to ``dest``; a file unchanged since ``previous`` (same size and mtime; copies
    keep the mtime) is a hard link to its copy there, so a checkpoint costs what changed."""
    for path in sorted(work.rglob("*")):
        rel = path.relative_to(work)
        target = dest / rel
        if path.is_symlink():
            target.parent.mkdir(parents=True, exist_ok=True)
            target.symlink_to(os.readlink(path))
        elif path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            old = previous / rel if previous else None
            st = path.stat()
            if (
                old
                and old.is_file()
                and not old.is_symlink()
                and (o := old.stat()).st_size == st.st_size
                and o.st_mtime_ns == st.st_mtime_ns
            ):
                os.link(old, target)
            else:
                shutil.copy2(path, target)


def save_checkpoint(state: Path, work: Path, progress: Progress) -> None:
    """The working folder and ``progress`` as one checkpoint, switched in by renames (a kill at any
    moment leaves the previous checkpoint or this one)."""
    current, new, old = state / CHECKPOINT, state / f"{CHECKPOINT}.new", state / f"{CHECKPOINT}.old"
    shutil.rmtree(new, ignore_errors=True)
    new.mkdir()
    _snapshot(work, current / "work" if current.exists() else None, new / "work")
    (new / "progress.json").write_text(json.dumps(progress.__dict__, indent=1))
    shutil.rmtree(old, ignore_errors=True)
    if current.exists():
        current.rename(old)
    new.rename(current)
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(state: Path, work: Path, identity: dict[str, Any]) -> Progress:
    """The progress of the run in ``state`` (its working folder put back as it was), or a fresh one."""
    found = next((state / n for n in (CHECKPOINT, f"{CHECKPOINT}.old") if (state / n / "progress.json").is_file()), None)
    shutil.rmtree(work, ignore_errors=True)
    if found is None:
        return Progress(identity, printed={})
    progress = Progress(**json.loads((found / "progress.json").read_text()))
    if progress.identity != identity:
        raise SystemExit(f"figures_diff: {state} holds a run of other code or commands: pass --restart (or delete it)")
    shutil.copytree(found / "work", work, symlinks=True)
    progress.resumes += 1
    print(f"figures_diff: resuming {state} after {progress.done} commands", file=sys.stderr)
    return progress


STATE_MARK = "figures_diff.state"  # a file in every state folder: --restart deletes only such a folder


def prepare_state(state: Path, restart: bool) -> None:
    if state.exists() and not (state / STATE_MARK).is_file():
        raise SystemExit(f"figures_diff: {state} exists and is not a figures_diff state folder")
    if restart and state.exists():
        remove_source(state / "src", worktree=True)
        shutil.rmtree(state)
    state.mkdir(parents=True, exist_ok=True)
    (state / STATE_MARK).write_text("the state of a tools/figures_diff.py run: rerun its command to resume it\n")


# ---------------------------------------------------------------- normalising


TENSOR_DIGEST = re.compile(r"^\S+ \[[\d, ]*\] sha256:[0-9a-f]+$")  # what tensor_digest writes


def _scalar_like(value: Any) -> bool:
    """A number, a string (not a tensor's digest), None, or a list of them."""
    if isinstance(value, list):
        return all(_scalar_like(v) for v in value)
    if isinstance(value, str):
        return not TENSOR_DIGEST.match(value)
    return value is None or isinstance(value, (bool, int, float))


@dataclass
class Normaliser:
    """Replaces what legitimately differs between two runs of the same code (module docstring)."""

    prefixes: dict[str, str]  # absolute path -> its placeholder
    host: str = socket.gethostname()
    masked: set[str] | None = None  # the keys normalised, collected

    def key_is_run_dependent(self, key: str, value: Any = 0.0, parent: str | None = None) -> bool:
        """Whether ``value`` under ``key`` (in a dict under ``parent``) is a clock reading, a duration, a
        rate, a host, a process id, an installed version or a hash over a dataset's manifest (the tables
        above). Only scalars (and lists of them) are: a tensor's digest, or a dict, is a result, whose
        own keys are judged."""
        if not _scalar_like(value):
            return False
        if isinstance(value, str) and HASH16.match(value) and (key in RUN_DEPENDENT_HASH_KEYS or parent == HASHES):
            return True
        spaced = re.sub(r"([a-z0-9])([A-Z])", r"\1_\2", key).lower()
        words = set(re.split(r"[_\-.\s/]+", spaced)) - {""}
        if words & NORMALISED_KEY_WORDS or spaced in NORMALISED_KEYS:
            return True
        if words & {"version", "versions"} and spaced not in KEPT_VERSION_KEYS:
            return len(words) > 1 or isinstance(value, str)
        return False

    def text(self, s: str) -> str:
        for prefix, placeholder in sorted(self.prefixes.items(), key=lambda kv: -len(kv[0])):
            s = s.replace(prefix, placeholder)
        if self.host and len(self.host) > 3:
            s = s.replace(self.host, "<host>")
        return ADDRESS.sub("<address>", DATETIME.sub("<datetime>", s))

    def value(self, obj: Any, parent: str | None = None) -> Any:
        """``obj`` (JSON-like) normalised; ``parent``: the key of the dict ``obj`` is."""
        if isinstance(obj, dict):
            out = {}
            for k, v in obj.items():
                key = self.text(str(k))
                if self.key_is_run_dependent(str(k), v, parent):
                    if self.masked is not None:
                        self.masked.add(f"{parent}.{k}" if parent == HASHES else str(k))
                    out[key] = PLACEHOLDER
                else:
                    out[key] = self.value(v, str(k))
            return out
        if isinstance(obj, (list, tuple)):
            return [self.value(v) for v in obj]
        if isinstance(obj, str):
            return self.text(obj)
        if isinstance(obj, float) and math.isnan(obj):
            return "NaN"  # NaN == NaN is False; its name compares
        if isinstance(obj, float) and math.isinf(obj):
            return "Infinity" if obj > 0 else "-Infinity"
        return obj


# ---------------------------------------------------------------- recording


def tensor_digest(t: Any) -> str:
    """``dtype shape sha256`` of a tensor's (or array's) contents: equal exactly when the values are."""
    import numpy as np
    import torch

    if isinstance(t, torch.Tensor):
        t = t.detach().cpu().contiguous()
        dtype, shape = str(t.dtype).removeprefix("torch."), list(t.shape)
        data = t.numpy().tobytes() if t.dtype == torch.bool else t.reshape(-1).view(torch.uint8).numpy().tobytes()
    else:
        a = np.ascontiguousarray(t)
        dtype, shape, data = str(a.dtype), list(a.shape), a.tobytes()
    return f"{dtype} {shape} sha256:{hashlib.sha256(data).hexdigest()[:32]}"


def _key_order(key: str | tuple[str, ...]) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def structure(obj: Any) -> Any:
    """A checkpoint's contents as JSON: tensors and arrays as digests, objects by their repr."""
    import numpy as np
    import torch
    from tensordict import TensorDictBase

    if isinstance(obj, (torch.Tensor, np.ndarray)):
        return tensor_digest(obj)
    if isinstance(obj, TensorDictBase):  # a table inside a checkpoint (branched candidates' states)
        return {
            "batch_size": list(obj.batch_size),
            **{
                ".".join(k) if isinstance(k, tuple) else k: structure(obj.get(k))
                for k in sorted(obj.keys(include_nested=True, leaves_only=True), key=_key_order)
            },
        }
    if isinstance(obj, dict):
        return {str(k): structure(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [structure(v) for v in obj]
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, (np.generic,)):
        return obj.item()
    return f"<{type(obj).__name__}> {obj!r}"


def memmap_table(folder: Path) -> dict[str, Any]:
    """A TensorDict memmap folder: its batch size and each leaf tensor's digest, by its key."""
    from tensordict import TensorDict

    return structure(TensorDict.load_memmap(folder))


def is_memmap_table(folder: Path) -> bool:
    """A folder TensorDict.memmap wrote (its meta.json names the TensorDict type)."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return "TensorDict" in str(json.loads((folder / "meta.json").read_text()).get("_type", ""))
    return False


def top_tables(work: Path) -> list[Path]:
    """The memmap tables under ``work``, not those nested in another (a table's sub-TensorDicts)."""
    tables = {p.parent for p in work.rglob("meta.json") if is_memmap_table(p.parent)}
    return sorted(t for t in tables if not is_memmap_table(t.parent))


def shard_name(shard: Path) -> str:
    """A shard by the episodes it holds, not by its name (a worker id and a random or clock suffix)."""
    episodes = sorted(json.loads((shard / "meta.json").read_text()).get("episodes") or [])
    if not episodes:
        return f"shard({shard.name})"
    listed = ",".join(map(str, episodes))
    return f"shard[{listed if len(listed) <= 60 else hashlib.sha256(listed.encode()).hexdigest()[:16]}]"


def cache_name(cache: Path) -> str:
    """A decision cache by its columns and source datasets, not by its key (a hash over the
    dataset's manifest, with its wall time: ``RUN_DEPENDENT_HASH_KEYS``)."""
    about = json.loads((cache / "cache.json").read_text())
    columns = json.dumps(about.get("columns"), sort_keys=True)
    sources = "+".join(Path(s).name for s in about.get("sources") or [])
    return f"decisions[{len(about.get('columns') or [])} columns {hashlib.sha256(columns.encode()).hexdigest()[:8]}; {sources}]"


def record_path(path: Path, work: Path) -> str:
    """``path`` under ``work``, with each shard named by its episodes (:func:`shard_name`) and each
    decision cache by what it holds (:func:`cache_name`)."""
    parts = list(path.relative_to(work).parts)
    for i in range(len(parts) - 1):
        folder = work.joinpath(*parts[: i + 2])
        if parts[i] == "shards" and (folder / "meta.json").is_file() and not is_memmap_table(folder):
            parts[i + 1] = shard_name(folder)
        elif parts[i] == "cache" and parts[i + 1].startswith("decisions-") and (folder / "cache.json").is_file():
            parts[i + 1] = cache_name(folder)
    return "/".join(parts)


def _number(cell: str) -> Any:
    for kind in (int, float):
        with contextlib.suppress(ValueError):
            return kind(cell)
    return cell


def _load_pt(path: Path) -> Any:
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)


def _is_sb3_zip(path: Path) -> bool:
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as z:
        return "policy.pth" in z.namelist()


def _load_sb3_zip(path: Path) -> Any:
    import torch

    with zipfile.ZipFile(path) as z:
        return {
            name: torch.load(io.BytesIO(z.read(name)), map_location="cpu", weights_only=False)
            for name in sorted(z.namelist())
            if name.endswith(".pth")
        }


def record(work: Path, norm: Normaliser) -> dict[str, Any]:
    """Every result file under ``work``, normalised, by its normalised path (module docstring)."""
    files: dict[str, Any] = {}
    tables = top_tables(work)
    for table in tables:
        name = norm.text(record_path(table, work)) + "/"
        assert name not in files, f"two tables recorded as {name}"
        files[name] = norm.value(memmap_table(table))
    for path in sorted(work.rglob("*")):
        if not path.is_file() or any(path.is_relative_to(t) for t in tables):
            continue
        if path.suffix == ".json":
            content: Any = json.loads(path.read_text())
        elif path.suffix == ".jsonl":  # a result log: its lines in a canonical order (workers append as they finish)
            content = sorted(
                (json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()),
                key=lambda o: json.dumps(o, sort_keys=True),
            )
        elif path.suffix == ".csv":  # a training curve (the csv logger: step, value)
            content = [[_number(cell) for cell in row] for row in csv.reader(io.StringIO(path.read_text()))]
        elif path.suffix == ".pt":
            content = structure(_load_pt(path))
        elif path.suffix == ".zip" and _is_sb3_zip(path):
            content = structure(_load_sb3_zip(path))
        else:
            continue
        name = norm.text(record_path(path, work))
        assert name not in files, f"two files recorded as {name}"
        files[name] = norm.value(content)
    return files


def count_values(obj: Any) -> int:
    if isinstance(obj, dict):
        return sum(count_values(v) for v in obj.values())
    if isinstance(obj, list):
        return sum(count_values(v) for v in obj)
    return 1


def run(
    source: Path | None,
    rev: str | None,
    out: Path,
    sections: list[str] | None = None,
    keep: bool = False,
    state: Path | None = None,
    restart: bool = False,
) -> dict[str, Any]:
    """Run the commands with the source's code in the state folder (default ``<out>.state``; a run
    cut short resumes there, from its last finished command); write and return the figures JSON."""
    commands = plan(sections)
    commit = resolve_rev(rev) if rev is not None else None
    state = (state or out.with_name(out.name + ".state")).resolve()
    prepare_state(state, restart)
    src, work, guard, logs = state / "src", state / "work", state / "guard", state / "logs"
    identity = {"source": str(source.resolve()) if source else None, "commit": commit, "commands": [c.argv for c in commands]}
    progress = load_checkpoint(state, work, identity)
    make_source(src, source, commit)
    guard.mkdir(exist_ok=True)
    logs.mkdir(exist_ok=True)
    env = command_env(src, guard)
    imports = check_imports(src, env)
    printed = progress.printed if progress.printed is not None else {}
    try:
        for i, c in enumerate(commands[progress.done :], progress.done + 1):
            took, out_json = run_command(i, c, len(commands), src, work, logs, env)
            if out_json is not None:
                name = f"{c.folder}/stdout of {shown(c)}"
                printed[name if name not in printed else f"{name} #{i}"] = out_json
            progress.done, progress.seconds, progress.printed = i, progress.seconds + took, printed
            save_checkpoint(state, work, progress)
    except BaseException:
        print(f"figures_diff: stopped after {progress.done} commands; the same command resumes from {state}", file=sys.stderr)
        raise
    norm = Normaliser({str(work): "<work>", str(src): "<src>", str(state): "<tmp>"}, masked=set())
    files = record(work, norm)
    files.update({k: norm.value(v) for k, v in printed.items()})
    figures = {"meta": _meta(source, rev, commit, norm, imports, progress, commands, files), "files": files}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(figures, indent=1, sort_keys=True))
    meta = figures["meta"]
    print(f"figures_diff: {meta['files']} files, {meta['values']} values; commands {meta['wall_s']} s -> {out}", file=sys.stderr)
    if keep:
        print(f"figures_diff: kept {state}", file=sys.stderr)
    else:
        remove_source(src, worktree=commit is not None)
        shutil.rmtree(state)
    return figures


def _meta(
    source: Path | None,
    rev: str | None,
    commit: str | None,
    norm: Normaliser,
    imports: dict[str, str],
    progress: Progress,
    commands: list[Command],
    files: dict[str, Any],
) -> dict[str, Any]:
    """What ran, where from, and what was normalised (not compared)."""
    return {
        "source": str(source) if source else None, "rev": rev, "commit": commit, "imports": norm.value(imports),
        "wall_s": round(progress.seconds, 1), "resumes": progress.resumes,
        "commands": [{"section": c.section, "folder": c.folder, "line": c.line,
                      "argv": [a.replace(str(ROOT) + os.sep, "") for a in c.argv[1:]]} for c in commands],
        "normalised_keys": sorted(norm.masked or ()), "files": len(files), "values": count_values(files),
    }  # fmt: skip


def _commit(src: Path) -> str | None:
    r = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 and (src / ".git").exists() else None


# ---------------------------------------------------------------- diffing


def differences(before: Any, after: Any, key: str = "") -> Iterator[tuple[str, Any, Any]]:
    """Every (key path, before, after) where the two differ; a missing side is ``"<missing>"``."""
    if isinstance(before, dict) and isinstance(after, dict):
        for k in sorted(set(before) | set(after)):
            yield from differences(before.get(k, "<missing>"), after.get(k, "<missing>"), f"{key}.{k}" if key else str(k))
    elif isinstance(before, list) and isinstance(after, list) and len(before) == len(after):
        for i, (b, a) in enumerate(zip(before, after)):
            yield from differences(b, a, f"{key}[{i}]")
    elif type(before) is not type(after) or before != after:  # 1 == 1.0 == True would hide a changed type
        yield key, before, after


def _commands(figures: dict[str, Any]) -> list[Any]:
    return [[c["section"], c["folder"], c["argv"]] for c in figures.get("meta", {}).get("commands", [])]


def diff(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """The two runs' files compared value by value (``differences`` lists the first ``MAX_DIFFERENCES``);
    ``same_commands`` says whether both ran the same commands (else a difference may be the commands')."""
    files_before, files_after = before["files"], after["files"]
    names = sorted(set(files_before) | set(files_after))
    found = [
        {"file": name, "key": key, "before": x, "after": y}
        for name in names
        for key, x, y in differences(files_before.get(name, "<missing>"), files_after.get(name, "<missing>"))
    ]
    by_file: dict[str, int] = {}
    for item in found:
        by_file[item["file"]] = by_file.get(item["file"], 0) + 1
    return {
        "identical": not found,
        "files": len(names),
        "values": count_values(files_before),
        "same_commands": _commands(before) == _commands(after),
        "differences_total": len(found),
        "differing_files": by_file,
        "differences": found[:MAX_DIFFERENCES],
    }


def print_diff(before: Path, after: Path) -> int:
    result = diff(json.loads(before.read_text()), json.loads(after.read_text()))
    print(json.dumps(result, indent=1))
    return 0 if result["identical"] else 1


# ---------------------------------------------------------------- the command line


def _terminated(signum: int, _frame: Any) -> None:
    raise SystemExit(f"figures_diff: terminated (signal {signum})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the README's commands at toy sizes with one version of the code")
    which = r.add_mutually_exclusive_group(required=True)
    which.add_argument("--source", type=Path, help="a checkout (its git-listed files are copied) or a folder")
    which.add_argument("--rev", help="a commit of this repository (a temporary git worktree)")
    r.add_argument("--out", type=Path, required=True, help="the figures JSON to write")
    d = sub.add_parser("diff", help="compare two figures JSON files; exit 1 when they differ")
    d.add_argument("before", type=Path)
    d.add_argument("after", type=Path)
    b = sub.add_parser("both", help="run REV, then this working tree, and diff")
    b.add_argument("--rev", required=True)
    b.add_argument(
        "--out-dir", type=Path, default=None, help="where before.json and after.json go (default: a new temporary folder)"
    )
    r.add_argument("--state", type=Path, default=None, help="the run's folder (default OUT.state); a run cut short resumes there")
    for p in (r, b):
        p.add_argument(
            "--section", action="append", dest="sections", help="only this README section (repeatable; for a quick look)"
        )
        p.add_argument("--keep", action="store_true", help="keep the state folder (commands' logs and outputs) at the end")
        p.add_argument("--restart", action="store_true", help="discard a state folder left by an earlier run")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, _terminated)  # a kill stops the running command; the checkpoint stays, to resume
    if not (BIN / "rerank-collect").exists():
        raise SystemExit(f"figures_diff: no rerank-collect beside {sys.executable}: run it with the venv's python")
    if args.cmd == "run":
        run(args.source, args.rev, args.out, args.sections, args.keep, args.state, args.restart)
        return 0
    if args.cmd == "diff":
        return print_diff(args.before, args.after)
    out_dir = args.out_dir or Path(tempfile.mkdtemp(prefix="figures_diff_out_"))
    for side, source, rev in (("before", None, args.rev), ("after", ROOT, None)):
        if args.restart or not (out_dir / f"{side}.json").is_file():  # rerun `both` with this --out-dir: it resumes
            run(source, rev, out_dir / f"{side}.json", args.sections, args.keep, None, args.restart)
    print(f"figures_diff: before {out_dir / 'before.json'}, after {out_dir / 'after.json'}", file=sys.stderr)
    return print_diff(out_dir / "before.json", out_dir / "after.json")


if __name__ == "__main__":
    sys.exit(main())
