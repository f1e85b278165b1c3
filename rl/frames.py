"""The frames a chunk's positions can be expressed in (:class:`ChunkFrame`), on their own.

The feature builder (:mod:`rl.policies.features`) implements the frames; this module holds only
the choice, so that config schemas (:mod:`rl.critics.config`, :mod:`rl.policies.flow.config`,
:mod:`rl.schemas`) can name it without importing torch: a command's ``--help`` or a config error
then answers in a fraction of a second instead of after the whole stack has loaded.
"""

from __future__ import annotations

from enum import StrEnum


class ChunkFrame(StrEnum):
    """The frame of a chunk's positions: as stored, minus the current tool positions, or minus an
    object's position (see :mod:`rl.policies.features`)."""

    absolute = "absolute"
    relative = "relative"
    object = "object"
