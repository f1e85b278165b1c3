"""Where a command writes (the config's ``out`` folder when it sets one, else Hydra's run folder),
and what it writes there: strict JSON (no NaN literals; ``null`` for a missing number)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def run_dir(cfg: Any) -> Path:
    """The command's output folder (created): the typed config's ``out`` when set, else Hydra's run folder."""
    if cfg.out:
        out = Path(cfg.out).expanduser().resolve()
    else:
        from hydra.core.hydra_config import HydraConfig

        out = Path(HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, (np.floating, np.integer)):
        return json_safe(obj.item())
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as strict JSON at ``path`` (non-finite numbers as ``null``; unknown types as strings)."""
    Path(path).write_text(json.dumps(json_safe(obj), indent=2, default=str, allow_nan=False))
