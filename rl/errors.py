"""Errors that mean this machine lacks something a command needs, not a bug and not bad input.

A :class:`SetupError` names what is missing and how to get it (the Debian packages); every
command prints it as one line (:mod:`rl.cli`), like a bad argument.
"""

from __future__ import annotations


class SetupError(RuntimeError):
    """A system library or program a command needs is missing; the message says how to install it."""
