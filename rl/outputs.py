"""Where a command writes: the config's ``out`` folder when it sets one, else Hydra's run folder."""

from __future__ import annotations

from pathlib import Path


def run_dir(cfg: dict) -> Path:
    """The command's output folder (created): ``out`` when the config sets it, else Hydra's run folder."""
    if cfg.get("out"):
        out = Path(cfg["out"]).expanduser().resolve()
    else:
        from hydra.core.hydra_config import HydraConfig

        out = Path(HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out
