"""Conditional flow-matching chunk policy, by concern: its configuration, network, pose-chunk
helpers, the policy with its checkpoint, and behaviour-cloning training."""

from rl.policies.flow.chunks import POSITION_IDX, QUAT_SLICES, canonicalize_pose_chunk, mean_pairwise_distance
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.policy import FlowChunkPolicy, check_layout
from rl.policies.flow.train import train_flow

__all__ = ["FlowChunkPolicy", "FlowConfig", "POSITION_IDX", "QUAT_SLICES", "canonicalize_pose_chunk", "check_layout",
           "mean_pairwise_distance", "train_flow"]
