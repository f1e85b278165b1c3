"""``rerank-improve``'s run folder: where round ``k``'s stages write, their done markers
(``round_k/<stage>.json``) and the event log (``events.jsonl``); :func:`sha256`, the short content
hash a run records of its checkpoints."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any


class RunFolder:
    """Where round ``k``'s stages write, and their done markers."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def round(self, k: int) -> Path:
        return self.root / f"round_{k}"

    def data(self, k: int) -> Path:
        return self.round(k) / "data"

    def policy(self, k: int) -> Path:
        return self.round(k) / "policy" / "policy.pt"

    def critic(self, k: int) -> Path:
        return self.round(k) / "critic" / "critic.pt"

    def eval(self, k: int) -> Path:
        return self.round(k) / "eval"

    def marker(self, k: int, stage: str) -> Path:
        return self.round(k) / f"{stage}.json"

    def done(self, k: int, stage: str) -> dict | None:
        path = self.marker(k, stage)
        return json.loads(path.read_text()) if path.exists() else None

    def log(self, event: str, k: int, stage: str, **extra: Any) -> None:
        """Append a stage event to ``events.jsonl`` (flushed and synced: a kill loses none)."""
        import os

        line = json.dumps({"event": event, "round": k, "stage": stage, "time": time.time(), **extra})
        with open(self.root / "events.jsonl", "a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def events(self) -> list[dict]:
        path = self.root / "events.jsonl"
        if not path.exists():
            return []
        out = []
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a torn last line
                pass
        return out


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
