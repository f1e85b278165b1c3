"""Interrupting a command run as a real subprocess on an observed event (a line of its progress
bar, rows in its result log), never after a delay; and what it said besides its progress bars."""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

HANG_GUARD_S = 900  # how long a test waits for its event at most: far above a loaded machine's minutes


def start(cmd: list[str], stdout: Path) -> subprocess.Popen:
    """``cmd`` in its own session (so a signal to its group reaches the command and its workers,
    as Ctrl-C in a terminal does, and nothing else), stderr piped, stdout to the file ``stdout``."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(stdout, "wb") as fh:
        return subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.PIPE, start_new_session=True)


def send(proc: subprocess.Popen, sig: int, group: bool) -> None:
    """``sig`` to the command's process group (Ctrl-C's way) or to the command alone (``kill PID``'s)."""
    if group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)


def signal_on_stderr(proc: subprocess.Popen, ready: Callable[[str], bool], sig: int, group: bool) -> tuple[str, str]:
    """Read ``proc``'s stderr until the text so far satisfies ``ready``, then send ``sig``; returns
    the stderr read by then and all of it once the command has exited."""
    data = b""
    deadline = time.monotonic() + HANG_GUARD_S
    while not ready(data.decode(errors="replace")):
        readable, _, _ = select.select([proc.stderr], [], [], max(0.0, deadline - time.monotonic()))
        chunk = os.read(proc.stderr.fileno(), 65536) if readable else b""
        if not chunk:
            proc.kill()
            proc.wait()
            raise AssertionError(
                f"the command ended (or the hang guard ran out) before the event: {data.decode(errors='replace')[-3000:]}"
            )
        data += chunk
    at_signal = data.decode(errors="replace")
    send(proc, sig, group)
    _, rest = proc.communicate(timeout=HANG_GUARD_S)
    return at_signal, (data + rest).decode(errors="replace")


def signal_when(proc: subprocess.Popen, ready: Callable[[], bool], sig: int, group: bool) -> str:
    """Poll ``ready`` (a file's content, say) until it holds, then send ``sig``; returns all of stderr."""
    deadline = time.monotonic() + HANG_GUARD_S
    while not ready():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            _, err = proc.communicate()
            raise AssertionError(
                f"the command ended (or the hang guard ran out) before the event: {err.decode(errors='replace')[-3000:]}"
            )
        time.sleep(0.02)
    send(proc, sig, group)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    return err.decode(errors="replace")


def said(stderr: str, *bars: str) -> list[str]:
    """The non-empty lines of ``stderr`` that are no drawing of a progress bar named in ``bars``
    (tqdm redraws its line after a carriage return)."""
    return [line for line in re.split(r"[\r\n]", stderr) if line.strip() and not line.startswith(tuple(f"{b}:" for b in bars))]


def bar_count(text: str, total: int) -> int:
    """The last count a tqdm bar of ``total`` drew in ``text`` (0 before it drew one)."""
    counts = re.findall(rf"(\d+)/{total} \[", text)
    return int(counts[-1]) if counts else 0


SIGNALS = [(signal.SIGINT, True), (signal.SIGTERM, False)]  # Ctrl-C reaches the whole group; kill PID the command alone
SIGNAL_IDS = ["SIGINT-to-the-group", "SIGTERM-to-the-command"]
