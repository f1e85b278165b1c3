"""Conditional flow-matching chunk policy, by concern: its configuration, network, pose-chunk
helpers, the policy with its checkpoint, and behaviour-cloning training (LeRobot keeps
``configuration``, ``modeling`` and training apart the same way)."""

from rl.policies.flow.chunks import canonicalize_pose_chunk, mean_pairwise_distance
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.policy import FlowChunkPolicy
from rl.policies.flow.train import train_flow

__all__ = ["FlowChunkPolicy", "FlowConfig", "canonicalize_pose_chunk", "mean_pairwise_distance", "train_flow"]
