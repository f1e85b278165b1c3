"""One checkpoint convention for everything the toolkit saves (critics, chunk policies).

A checkpoint is one ``.pt`` file holding a dict of tensors and builtins only, so that
``torch.load(weights_only=True)`` reads it safely::

    {"format": "chunk-rerank/<kind>", "format_version": int, "torch_version": str, ...body}

:func:`write` saves it atomically (a temporary file renamed into place: a killed writer never
leaves a torn checkpoint); :func:`read` checks the kind and version and says what it found.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import torch

PREFIX = "chunk-rerank/"


def write(path: str | os.PathLike[str], kind: str, version: int, body: dict[str, Any]) -> Path:
    """Save ``body`` as a ``kind`` checkpoint of ``version``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt = {"format": PREFIX + kind, "format_version": int(version), "torch_version": str(torch.__version__), **body}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path


def read(path: str | os.PathLike[str], kind: str, version: int, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The dict of a ``kind`` checkpoint of ``version``; a clear error for anything else."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no {kind} checkpoint at {path!r}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # a torn file, a pickle with code in it, not a torch file at all
        raise unreadable(path, kind, e) from e
    found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
    if found != PREFIX + kind:
        raise ValueError(f"{path!r} is not a {kind} checkpoint (format {found!r}, expected {PREFIX + kind!r})")
    if ckpt.get("format_version") != version:
        raise ValueError(
            f"{path!r} is {kind} checkpoint version {ckpt.get('format_version')!r}; this code reads version {version}"
        )
    return ckpt


def unreadable(path: str, kind: str, error: Exception) -> ValueError:
    """The one-line error for a checkpoint ``torch.load`` could not read.

    :func:`write` saves through ``torch.save``, a zip archive, so a file that is no whole zip
    archive (a copy cut short, a disk that filled up, an interrupted download) is truncated or
    corrupt: torch says so in several lines (``PytorchStreamReader failed reading zip archive``,
    ``[Errno 22] Invalid argument``, ``EOFError``), which say neither which file nor what to do."""
    what = f"{kind.replace('_', ' ')} checkpoint {path}"
    if (
        not zipfile.is_zipfile(path)
        or isinstance(error, (EOFError, OSError, zipfile.BadZipFile))
        or "PytorchStreamReader" in str(error)
    ):
        return ValueError(f"{what} is truncated or corrupt ({os.path.getsize(path)} bytes): retrain it or copy it again")
    first = next((line.strip() for line in str(error).splitlines() if "Unsupported global" in line), None)
    reason = first or (str(error).strip().splitlines() or [type(error).__name__])[0]
    return ValueError(f"{what} is not a readable torch checkpoint: {reason}")
