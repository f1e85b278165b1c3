"""TensorDict keys: the contract between the parts.

Every part of the toolkit (tasks, policies, collectors, datasets, critics, rerankers) reads and
writes these keys and nothing else, in torchrl's conventions.

Step level (one row per control step)::

    ("observation", "state")   float32 [S]      flat task state (layout named by the task)
    ("observation", "pose")    float32 [16]     camera-frame pose of both tools, see rl.robot.pose
    ("observation", "joints")  float32 [12]     measured joint positions, left arm then right arm
    "action"                   float32 [12]     joint position command sent to the actuators
    ("next", "reward")         float32 [1]
    ("next", "done" | "terminated" | "truncated" | "success")  bool [1]
    "episode", "step"          int64

Decision level (one row per chunk decision, the critic's unit)::

    ("observation", ...)       as above, at the decision step t
    "chunk"                    float32 [T, 16]  the full sampled chunk of pose targets
    "k"                        int64            how many of its steps were executed
    "return_to_go"             float32          sum_{j>=t} gamma^(j-t) r_j
    "reward_k"                 float32          sum_{j<k} gamma^j r_{t+j}  (reward over the executed steps)
    ("next_obs", ...)          observation at t+k (what the critic's TD backup bootstraps from)
    "done_k"                   bool             the episode ended within the executed steps
    "success"                  bool             the episode's outcome
    "episode", "t", "variant"  int64

Requests and their echoes (one value per batch row)::

    "_reset"                   bool [1]         which slots to reset (torchrl's partial-reset key)
    "reset_seed"               int64            the seed of the slot's initial state; a reset
                                                writes back the seed each slot started from
    "reset_variant"            int64            the variant id of the slot's initial state, likewise
    "step_mask"                bool [1]         in a step request: the slots to step (others are held)
    "pose_action"              float32 [16]     a pose target, turned into "action" by DIK
    "noise_seed"               int64            in an observation given to a policy: the seed of
                                                that row's random draws (see rl.policies.noise)

Written by the pose-to-joint transform into a step's ``"next"``::

    "joint_command"            float32 [12]     the command DIK produced
    "dik_position_error"       float32 [2]      per arm, metres
    "dik_orientation_error"    float32 [2]      per arm, radians
"""

from __future__ import annotations

OBS = "observation"
STATE = (OBS, "state")
POSE = (OBS, "pose")
JOINTS = (OBS, "joints")
ACTION = "action"
REWARD = ("next", "reward")
DONE = ("next", "done")
TERMINATED = ("next", "terminated")
TRUNCATED = ("next", "truncated")
SUCCESS_NEXT = ("next", "success")
EPISODE = "episode"
STEP = "step"

TARGET = "target"

# decision level
CHUNK = "chunk"
EXEC_LEN = "k"
RETURN_TO_GO = "return_to_go"
REWARD_K = "reward_k"
NEXT_OBS = "next_obs"
NEXT_STATE = (NEXT_OBS, "state")
NEXT_POSE = (NEXT_OBS, "pose")
NEXT_JOINTS = (NEXT_OBS, "joints")
DONE_K = "done_k"
SUCCESS = "success"
DECISION_T = "t"
VARIANT = "variant"
SIM_STATE = "sim_state"
SOURCE = "source"
DECISION_INFO = "info"

# requests (and their echoes)
RESET = "_reset"
RESET_SEED = "reset_seed"
RESET_VARIANT = "reset_variant"
START_REQUEST = (RESET_SEED, RESET_VARIANT)
STEP_MASK = "step_mask"
POSE_ACTION = "pose_action"
NOISE_SEED = "noise_seed"

# written by the pose-to-joint transform
JOINT_COMMAND = "joint_command"
DIK_POSITION_ERROR = "dik_position_error"
DIK_ORIENTATION_ERROR = "dik_orientation_error"

POSE_DIM = 16
JOINT_DIM = 12
ARM_POSE_DIM = 8
ARM_JOINT_DIM = 6
