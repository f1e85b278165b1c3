"""The input vectors of a learned model of chunks (a critic, a flow policy): observation and chunk.

Critics score ``(x_obs, x_chunk)``; a learned policy generates ``x_chunk`` given ``x_obs`` and maps
it back with :meth:`FeatureBuilder.chunk_from_features`. For an observation ``o`` (state,
optionally the 16D pose and the 12D joints) and a chunk ``c [T, D]`` the model sees two
standardised vectors::

    x_obs   = N_obs([state, pose?, joints?])                       [O]
    x_chunk = N_chunk(flatten(frame(c, pose)))                     [T * D]

where ``N_obs`` and ``N_chunk`` are :class:`~rl.normalize.RunningNormalizer` fitted on the
training rows (``N_chunk`` per ``(t, d)`` entry, since in the relative frame the spread grows with
``t``) and ``frame`` is one of

* ``absolute``: the chunk as stored, camera-frame pose targets;
* ``relative``: per arm, the target positions minus the arm's *current* tool position,
  ``c[t, 8a:8a+3] - pose[8a:8a+3]`` for ``a`` in {left, right}; quaternions and gripper as is;
* ``object``: per arm, the target positions minus an object's position read from the state
  block named ``object_block`` (which must be in the chunk's frame, the policy camera frame):
  ``c[t, 8a:8a+3] - state[object_block]``. Where an interaction's success is decided by where
  the tool goes relative to the object (a grasp offset of a centimetre), this puts exactly that
  quantity in the input instead of asking the network to subtract two inputs it sees through
  separate weights.

Why relative helps (seed 000, lesson 2, "delta actions were the main missed training choice";
seed 003, appendix D.1 and G, relative actions beat absolute ones): in the absolute frame a chunk's
value depends on where it goes *relative to where the tool is*, which the network must rebuild by
subtracting two inputs it sees only through separate weights, and it has to memorise that for
every place in the workspace where an interaction happened. In the relative frame "how far and
which way this chunk moves the tool" is the input itself: the input distribution is narrower (the
chunks of all states overlap), the same displacement means the same thing everywhere, and the
critic extrapolates better to variants whose objects sit elsewhere (the unseen split). It matters
most for precise grasps, where a centimetre decides success. Quaternions are left absolute because
the 16D contract keeps them sign-continuous and unit already, and a difference of quaternions is
not a rotation; the gripper command is already a relative quantity (open..closed).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from rl import keys
from rl.policies.base import all_finite, require_observation
from rl.policies.layout import ObsLayout
from rl.normalize import RunningNormalizer
from rl.frames import ChunkFrame  # noqa: F401  (re-exported; it lives torch-free, for the config schemas)


#: an observation group: ``td["observation"]`` or a dict with "state" (and "pose", "joints")
ObsGroup = TensorDictBase | Mapping[str, torch.Tensor]

#: indices of the tool positions inside the 16D pose ``[x, y, z, qw, qx, qy, qz, g] x (left, right)``
POSITION_INDEX = (0, 1, 2, keys.ARM_POSE_DIM + 0, keys.ARM_POSE_DIM + 1, keys.ARM_POSE_DIM + 2)


class FeatureBuilder(nn.Module):
    """Observation and chunk features of one model, with their normalisers.

    Args:
        layout: the training data's layout.
        chunk_frame: ``"absolute"``, ``"relative"`` (needs a 16D pose chunk and the pose) or
            ``"object"`` (needs a 16D pose chunk and ``object_block``).
        object_block: for ``"object"``: the state block holding the object position, as named
            in the layout's ``state_names`` (``"<block>[0]"`` .. ``"<block>[2]"``).
        use_pose, use_joints: append pose / joints to the state when the layout has them.
    """

    position_mask: torch.Tensor

    def __init__(
        self,
        layout: ObsLayout,
        *,
        chunk_frame: str = "absolute",
        use_pose: bool = True,
        use_joints: bool = False,
        object_block: str | None = None,
    ) -> None:
        super().__init__()
        if chunk_frame not in ("absolute", "relative", "object"):
            raise ValueError(f"chunk_frame must be 'absolute', 'relative' or 'object', got {chunk_frame!r}")
        self.object_index: list[int] | None = None
        if chunk_frame == "object":
            names = list(layout.state_names or [])
            wanted = [f"{object_block}[{i}]" for i in range(3)]
            if object_block is None or not all(w in names for w in wanted):
                raise ValueError(
                    f"chunk_frame='object' needs object_block naming a 3D state block; got {object_block!r}, "
                    f"state blocks here: {sorted({n.split('[')[0] for n in names})}"
                )
            if layout.action_dim != keys.POSE_DIM:
                raise ValueError(f"chunk_frame='object' needs 16D pose chunks; this dataset has action_dim={layout.action_dim}")
            self.object_index = [names.index(w) for w in wanted]
        if chunk_frame == "relative" and not (layout.has_pose and layout.action_dim == keys.POSE_DIM):
            raise ValueError(
                "chunk_frame='relative' subtracts the current tool positions from the chunk's, so it "
                f"needs ('observation', 'pose') and 16D pose chunks; this dataset has "
                f"has_pose={layout.has_pose}, action_dim={layout.action_dim}. Use chunk_frame='absolute'."
            )
        self.layout = layout
        self.chunk_frame = chunk_frame
        self.use_pose = bool(use_pose and layout.has_pose)
        self.use_joints = bool(use_joints and layout.has_joints)
        self.needs_pose = self.use_pose or chunk_frame == "relative"
        self.object_block = object_block
        self.obs_dim = layout.state_dim + (keys.POSE_DIM if self.use_pose else 0) + (keys.JOINT_DIM if self.use_joints else 0)
        self.chunk_dim = layout.chunk_len * layout.action_dim
        mask = torch.zeros(max(layout.action_dim, keys.POSE_DIM))
        mask[list(POSITION_INDEX)] = 1.0
        self.register_buffer("position_mask", mask[: layout.action_dim].clone(), persistent=False)
        self.obs_norm = RunningNormalizer(self.obs_dim)
        self.chunk_norm = RunningNormalizer(self.chunk_dim)

    # ----------------------------------------------------------------------------- raw features
    def raw_obs(self, group: ObsGroup) -> torch.Tensor:
        """``[state, pose?, joints?]`` of an observation group (``td["observation"]`` or a dict), ``[B, O]``."""
        parts = [group.get("state")]
        if self.use_pose:
            parts.append(group.get("pose"))
        if self.use_joints:
            parts.append(group.get("joints"))
        return (torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]).float()

    def raw_chunk(self, chunks: torch.Tensor, offset: torch.Tensor | None) -> torch.Tensor:
        """Chunks ``[B, ..., T, D]`` in the configured frame, flattened to ``[B, ..., T * D]``.

        ``offset [B, D]`` is :meth:`pose_of`'s reference (positions in the position slots, zeros
        elsewhere), ``None`` in the absolute frame."""
        if self.chunk_frame != "absolute":
            assert offset is not None  # checked by the caller
            chunks = chunks - offset.view(offset.shape[0], *([1] * (chunks.dim() - 2)), offset.shape[-1])
        return chunks.flatten(-2).float()

    # ----------------------------------------------------------------------------------- inputs
    def read(self, obs: TensorDictBase, device: torch.device, who: str, finite: bool = False) -> dict[str, torch.Tensor]:
        """The tensors of ``obs["observation"]`` these features use, checked against the layout and
        moved to ``device`` as float32: state ``[B, S]`` always, pose ``[B, 16]`` / joints ``[B, 12]``
        where the features use them. ``finite``: NaN or inf is an error too (what a policy must not act on)."""
        require_observation(obs, who)
        try:
            group = obs.get(keys.OBS)
            state = group.get("state")
        except KeyError:
            raise ValueError(
                f"{who} needs {keys.STATE} [B, S]; the observation has keys {sorted(map(str, obs.keys(include_nested=True)))}"
            ) from None
        lay = self.layout
        if state.dim() != 2 or state.shape[-1] != lay.state_dim:
            raise ValueError(
                f"observation state has shape {list(state.shape)}, but this model was trained on "
                f"state_dim={lay.state_dim} (task {lay.task!r}): expected [B, {lay.state_dim}]"
            )
        out = {"state": state}
        for name, needed, dim in (("pose", self.needs_pose, keys.POSE_DIM), ("joints", self.use_joints, keys.JOINT_DIM)):
            if not needed:
                continue
            value = group.get(name, None)
            if value is None:
                raise ValueError(f"{who} uses ('observation', {name!r}) [B, {dim}], which the observation lacks")
            if tuple(value.shape) != (state.shape[0], dim):
                raise ValueError(f"('observation', {name!r}) must be [{state.shape[0]}, {dim}], got {list(value.shape)}")
            out[name] = value
        if finite:
            for name, value in out.items():
                if not all_finite(value):
                    rows = (~torch.isfinite(value).all(-1)).nonzero().flatten()[:8].tolist()
                    raise ValueError(f"('observation', {name!r}) holds NaN or inf in rows {rows}; the observation must be finite")
        return {k: v.to(device=device, dtype=torch.float32) for k, v in out.items()}

    # ------------------------------------------------------------------------ normalised features
    def obs(self, group: ObsGroup) -> torch.Tensor:
        """Standardised observation vector ``[B, O]``."""
        return self.obs_norm(self.raw_obs(group))

    def chunk(self, chunks: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        """Standardised chunk vector ``[B, ..., T * D]``."""
        return self.chunk_norm(self.raw_chunk(chunks, pose))

    def chunk_from_features(self, features: torch.Tensor, offset: torch.Tensor | None) -> torch.Tensor:
        """Inverse of :meth:`chunk`: ``[B, ..., T * D]`` standardised -> chunks ``[B, ..., T, D]``."""
        flat = self.chunk_norm.denormalize(features)
        chunks = flat.unflatten(-1, (self.layout.chunk_len, self.layout.action_dim))
        if self.chunk_frame != "absolute":
            assert offset is not None
            chunks = chunks + offset.view(offset.shape[0], *([1] * (chunks.dim() - 2)), offset.shape[-1])
        return chunks

    def pose_of(self, group: ObsGroup) -> torch.Tensor | None:
        """The reference the chunk frame subtracts, ``[B, D]`` (positions, zeros elsewhere), or ``None``.

        ``relative``: the current tool positions; ``object``: the object position in both arms'
        position slots."""
        if self.chunk_frame == "relative":
            return group.get("pose") * self.position_mask
        if self.chunk_frame == "object":
            obj = group.get("state")[:, self.object_index]  # [B, 3]
            offset = torch.zeros(obj.shape[0], self.layout.action_dim, dtype=obj.dtype, device=obj.device)
            offset[:, 0:3] = obj
            offset[:, keys.ARM_POSE_DIM : keys.ARM_POSE_DIM + 3] = obj
            return offset
        return None

    # ------------------------------------------------------------------------------------ fitting
    @torch.no_grad()
    def fit(self, td: TensorDictBase) -> None:
        """Accumulate the normalisers' statistics over decision rows ``[N]``."""
        group = td.get(keys.OBS)
        self.obs_norm.update(self.raw_obs(group).float())
        self.chunk_norm.update(self.raw_chunk(td.get(keys.CHUNK).float(), self.pose_of(group)))

    def decision_features(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_obs [N, O], x_chunk [N, T*D])`` of decision rows ``[N]`` (each row's own chunk)."""
        group = td.get(keys.OBS)
        return self.obs(group), self.chunk(td.get(keys.CHUNK), self.pose_of(group))


def task_frame(task: str) -> dict[str, Any]:
    """``{"chunk_frame", "object_block"}`` of the task's config (``configs/task/<task>.yaml``, the
    package ``rl.configs``); empty for a task without one (gym tasks: their chunks are actions)."""
    from importlib import resources

    from omegaconf import OmegaConf

    path = resources.files("rl.configs") / "task" / f"{'gym' if task.startswith('gym:') else task}.yaml"
    if not path.is_file():
        return {}
    values = OmegaConf.to_container(OmegaConf.create(path.read_text()))
    return {k: values[k] for k in ("chunk_frame", "object_block") if values.get(k) is not None}


def with_task_frame(cfg, task_frame: Mapping[str, Any] | None):
    """The dataclass ``cfg`` (a critic's or a flow policy's config) with ``chunk_frame`` /
    ``object_block`` left ``None`` taken from the task's setting (``{"chunk_frame",
    "object_block"}`` of its task config), else ``"absolute"``."""
    frame = dict(task_frame or {})
    if cfg.chunk_frame is not None:
        return cfg
    chosen = frame.get("chunk_frame") or "absolute"
    block = cfg.object_block if cfg.object_block is not None else frame.get("object_block")
    return replace(cfg, chunk_frame=chosen, object_block=block if chosen == "object" else cfg.object_block)
