"""The evaluation's episode log: finished episodes' rows appended to a JSONL file, what a rerun
skips (the resume point)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from rl import interrupts


class ResultLog:
    """Append-only JSONL of finished episodes; a torn last line (a kill mid-write) is ignored, and
    an interrupt (:mod:`rl.interrupts`) waits for the line being written."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict] = []
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    self.rows.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
            # rewrite without a torn tail so later appends start on a fresh line
            path.write_text("".join(json.dumps(r) + "\n" for r in self.rows))
        self._fh = open(path, "a")

    def done(self, key: str) -> set[int]:
        return {r["episode"] for r in self.rows if r["key"] == key}

    def append(self, row: dict) -> None:
        line = json.dumps(row) + "\n"
        with interrupts.deferred():
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self.rows.append(row)

    def close(self) -> None:
        self._fh.close()
