"""Build the API reference from the docstrings with pdoc: ``python tools/build_api_docs.py``.

Writes static HTML for the packages ``rl`` and ``rerank`` to ``docs/api/`` (``--out DIR``
elsewhere); open ``index.html`` from disk. Docstrings are written in reStructuredText-ish
markdown, which pdoc renders as markdown (``--docformat``). Importing the modules is part of
building them, so a module that fails to import fails the build.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("rl", "rerank")


def module_names() -> list[str]:
    """Every module of the packages, named explicitly: pdoc follows a package's ``__all__``, which
    in the lazily loading packages (``rl.critics``, ``rl.data``, ``rl.policies``) names no submodule."""
    import importlib
    import pkgutil

    names = []
    for top in MODULES:
        pkg = importlib.import_module(top)
        names.append(top)
        names += [m.name for m in pkgutil.walk_packages(pkg.__path__, prefix=f"{top}.") if not m.name.startswith("rl.configs")]
    return names


def build(out: Path) -> list[Path]:
    """Render every module of :data:`MODULES` into ``out``; return the HTML files written."""
    import pdoc
    import pdoc.render

    pdoc.render.configure(docformat="restructuredtext", show_source=False, footer_text="chunk-rerank")
    out.mkdir(parents=True, exist_ok=True)
    pdoc.pdoc(*module_names(), output_directory=out)
    pages = sorted(out.rglob("*.html"))
    if not pages:
        raise RuntimeError(f"pdoc wrote no pages into {out}")
    return pages


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "api", help="output folder (default docs/api)")
    args = ap.parse_args(argv)
    pages = build(args.out)
    print(f"API reference: {len(pages)} pages in {args.out} (open {args.out / 'index.html'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
