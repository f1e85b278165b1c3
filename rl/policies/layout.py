"""What a learned model (a critic, a flow policy) was trained on: the layout saved in its checkpoint.

Such a model is only meaningful for inputs laid out as in its training data. The layout is saved with
the weights and checked twice: at load time against what the caller expects (``expect_layout``),
and at every ``score`` call against the tensors' shapes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from tensordict import TensorDictBase

from rl import keys


@dataclass(frozen=True)
class ObsLayout:
    """Shapes and names of a critic's inputs.

    Attributes:
        task: task name (``"reach"``, ``"lift_cube"``, a gym id, ...); ``"unknown"`` if not given.
        state_dim: ``S`` of ``("observation", "state")``.
        chunk_len: ``T`` of ``chunk [T, D]``.
        action_dim: ``D`` of ``chunk [T, D]`` (16 for the robot's pose chunks).
        has_pose: the dataset had ``("observation", "pose")`` [16].
        has_joints: the dataset had ``("observation", "joints")`` [12].
        state_names: names of the ``S`` state entries, if the task named them.
    """

    task: str
    state_dim: int
    chunk_len: int
    action_dim: int
    has_pose: bool
    has_joints: bool
    state_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.state_names is not None:
            names = tuple(str(n) for n in self.state_names)
            if len(names) != self.state_dim:
                raise ValueError(f"state_names has {len(names)} entries but state_dim is {self.state_dim}")
            object.__setattr__(self, "state_names", names)

    @classmethod
    def from_decisions(
        cls,
        td: TensorDictBase,
        *,
        task: str = "unknown",
        state_names: Sequence[str] | None = None,
    ) -> ObsLayout:
        """Read the layout off a decision-level TensorDict of batch ``[N]``."""
        if td.batch_dims != 1:
            raise ValueError(f"expected a decision TensorDict with batch size [N], got {list(td.batch_size)}")
        missing = [k for k in (keys.STATE, keys.CHUNK) if k not in td.keys(include_nested=True)]
        if missing:
            raise ValueError(f"decision TensorDict lacks required key(s) {missing}")
        state = td.get(keys.STATE)
        chunk = td.get(keys.CHUNK)
        if state.dim() != 2:
            raise ValueError(f"{keys.STATE} must be [N, S], got shape {list(state.shape)}")
        if chunk.dim() != 3:
            raise ValueError(f"{keys.CHUNK!r} must be [N, T, D], got shape {list(chunk.shape)}")
        nested = td.keys(include_nested=True)
        return cls(
            task=str(task),
            state_dim=int(state.shape[-1]),
            chunk_len=int(chunk.shape[1]),
            action_dim=int(chunk.shape[2]),
            has_pose=keys.POSE in nested,
            has_joints=keys.JOINTS in nested,
            state_names=None if state_names is None else tuple(state_names),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain builtins, for the checkpoint."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["state_names"] = None if self.state_names is None else list(self.state_names)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ObsLayout:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown layout field(s) {unknown}; valid fields are {sorted(known)}")
        names = values.get("state_names")
        return cls(**{**dict(values), "state_names": None if names is None else tuple(names)})

    def differences(self, expected: Mapping[str, Any] | ObsLayout) -> list[str]:
        """``"field: saved X, expected Y"`` for every field of ``expected`` that differs.

        ``expected`` may name only some fields; those it leaves out are not compared.
        """
        if isinstance(expected, ObsLayout):
            expected = expected.to_dict()
        known = {f.name for f in fields(self)}
        unknown = sorted(set(expected) - known)
        if unknown:
            raise ValueError(f"expect_layout has unknown field(s) {unknown}; valid fields are {sorted(known)}")
        saved = self.to_dict()
        out = []
        for name, want in expected.items():
            have = saved[name]
            if name == "state_names" and want is not None:
                want = list(want)
            if have != want:
                out.append(f"{name}: saved {have!r}, expected {want!r}")
        return out

    def check(self, expected: Mapping[str, Any] | ObsLayout, *, what: str = "checkpoint") -> None:
        """Raise ``ValueError`` listing every differing field, saved vs expected."""
        diffs = self.differences(expected)
        if diffs:
            raise ValueError(f"{what} layout does not match the expected layout: " + "; ".join(diffs))
