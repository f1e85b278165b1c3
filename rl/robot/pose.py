"""The 16D pose contract: quaternion maths, the camera frame, and sign continuity.

Per arm the pose is ``[x, y, z, qw, qx, qy, qz, g]`` in the *policy camera frame*, left arm
then right arm. The policy camera frame has x to the right of the image, y down the image and
z into the scene. MuJoCo cameras look along their own -z with y up, so the policy frame is the
MuJoCo camera frame turned half a turn about its x axis:

    R_world_policy = R_world_mjcam @ diag(1, -1, -1)

``g`` is the gripper opening normalised to [0, 1] (0 closed, 1 fully open).
Quaternions are ``[w, x, y, z]`` (MuJoCo's order), unit norm.

``quat_to_matrix_np``, ``matrix_to_quat_np`` and ``matrix_log_np`` are the numpy twins of their
torch namesakes (same formulas), for DIK's inner loop and the observation path, where a numpy
op on tens of rows costs ~1 µs against torch's ~5 µs dispatch.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

MJCAM_TO_POLICY = np.diag([1.0, -1.0, -1.0])


def camera_frame(model: mujoco.MjModel, camera: int | str = "top") -> tuple[np.ndarray, np.ndarray]:
    """World pose of the policy camera frame: ``(R_world_policy [3,3], origin_world [3])``.

    Uses ``cam_pos``/``cam_quat`` of a camera fixed to the world body, so no ``mj_forward`` is
    needed (and the result cannot depend on joint positions).
    """
    cam = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        raise ValueError(f"camera {camera!r} not in model")
    if model.cam_bodyid[cam] != 0:
        raise ValueError("the policy camera must be fixed to the world body")
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, model.cam_quat[cam])
    return r.reshape(3, 3) @ MJCAM_TO_POLICY, model.cam_pos[cam].copy()


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``[..., 4]`` (w, x, y, z) to rotation matrix ``[..., 3, 3]``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def quat_to_matrix_np(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[N, 4]`` (w, x, y, z) to rotation matrices ``[N, 3, 3]`` (as :func:`quat_to_matrix`)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(r: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``[..., 3, 3]`` to unit quaternion ``[..., 4]`` with ``w >= 0``.

    Shepperd's method: take the square root of the largest of ``4w², 4x², 4y², 4z²`` (all
    computed from the trace and diagonal), then the other components from off-diagonal sums,
    which is well conditioned for every rotation.
    """
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    cands = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = cands.argmax(-1, keepdim=True)
    s = torch.sqrt(cands.gather(-1, best).clamp_min(1e-12)).squeeze(-1) * 2  # s = 4 * |largest|
    b = best.squeeze(-1)
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    q = torch.stack(
        [
            torch.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
            torch.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
            torch.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
            torch.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
        ],
        -2,
    )
    q = q.gather(-2, b[..., None, None].expand(*b.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_quat_np(r: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_quat` in numpy (Shepperd's method, unit, ``w >= 0``)."""
    lead = r.shape[:-2]
    m = r.reshape(-1, 9).T.copy()  # [9, M]: each entry contiguous over the rows
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    cands = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22])
    best = cands.argmax(0)
    rows = np.arange(best.size)
    s = np.sqrt(np.maximum(cands[best, rows], 1e-12)) * 2  # 4 |largest|
    d21, d02, d10 = m21 - m12, m02 - m20, m10 - m01
    s01, s02, s12 = m01 + m10, m02 + m20, m12 + m21
    a, b0, b1, b2, c0, c1, c2 = s / 4, d21 / s, d02 / s, d10 / s, s01 / s, s02 / s, s12 / s
    q = np.stack([a, b0, b1, b2, b0, a, c0, c1, b1, c0, a, c2, b2, c1, c2, a]).reshape(4, 4, -1)
    q = q[best, :, rows]  # [M, 4]: the row of the largest component
    q = q / np.sqrt((q * q).sum(-1, keepdims=True))
    return np.where(q[:, :1] < 0, -q, q).reshape(*lead, 4)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of quaternions ``[..., 4]``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle between the rotations of unit quaternions: ``2 acos(|<a, b>|)`` in radians.

    Computed as ``2 atan2(|vec(a* ⊗ b)|, |w(a* ⊗ b)|)``, which keeps full precision near zero
    (where ``acos`` of a value near 1 loses half the digits).
    """
    d = quat_mul(quat_conj(a), b)
    return 2 * torch.atan2(d[..., 1:].norm(dim=-1), d[..., 0].abs())


def quat_log(q: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis * angle, angle in [0, π]) of unit quaternions ``[..., 4]``."""
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    vn = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(vn, q[..., :1])
    # angle / sin(angle/2) -> 2 as vn -> 0
    scale = torch.where(vn > 1e-12, angle / vn.clamp_min(1e-12), torch.full_like(vn, 2.0))
    return v * scale


def matrix_log(r: torch.Tensor) -> torch.Tensor:
    """Rotation vector of rotation matrices ``[..., 3, 3]`` without a quaternion detour.

    With ``v = vee(R − Rᵀ) / 2 = sinθ·u`` and ``cosθ = (tr R − 1) / 2``, ``θ = atan2(|v|, cosθ)``
    and the rotation vector is ``θ / |v| · v``. That is exact and cheap for ``θ < π``; near
    ``θ = π`` (``|v| → 0`` with an ill-defined axis) those rows go through the quaternion.
    """
    v = torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1) / 2
    cos = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    vn = v.norm(dim=-1)
    theta = torch.atan2(vn, cos)
    scale = torch.where(vn > 1e-12, theta / vn.clamp_min(1e-12), torch.ones_like(vn))
    out = v * scale[..., None]
    near_pi = cos < -0.9
    if bool(near_pi.any()):
        out = torch.where(near_pi[..., None], quat_log(matrix_to_quat(r)), out)
    return out


def matrix_log_np(r: np.ndarray) -> np.ndarray:
    """:func:`matrix_log` in numpy; rows near θ = π go through the torch version."""
    v = np.empty(r.shape[:-1])
    np.subtract(r[..., 2, 1], r[..., 1, 2], out=v[..., 0])
    np.subtract(r[..., 0, 2], r[..., 2, 0], out=v[..., 1])
    np.subtract(r[..., 1, 0], r[..., 0, 1], out=v[..., 2])
    v /= 2
    cos = np.minimum(np.maximum((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1) / 2, -1.0), 1.0)
    vn = np.sqrt((v * v).sum(-1))
    theta = np.arctan2(vn, cos)
    scale = np.where(vn > 1e-12, theta / np.maximum(vn, 1e-12), 1.0)
    out = v * scale[..., None]
    near_pi = cos < -0.9
    if near_pi.any():
        out[near_pi] = matrix_log(torch.from_numpy(np.ascontiguousarray(r[near_pi]))).numpy()
    return out


def make_continuous(quats: torch.Tensor, dim: int = -2, reference: torch.Tensor | None = None) -> torch.Tensor:
    """Flip quaternion signs along a time axis so that ``<q_t, q_{t+1}> >= 0``.

    ``quats`` is ``[..., 4]`` with time on ``dim`` (default: the axis before the quaternion).
    With ``reference`` (``[..., 4]`` without the time axis), the first element is also aligned
    to it, which is how a chunk is made continuous with the current pose.
    """
    q = quats.movedim(dim, 0).clone()
    prev = reference
    for t in range(q.shape[0]):
        if prev is not None:
            flip = (q[t] * prev).sum(-1, keepdim=True) < 0
            q[t] = torch.where(flip, -q[t], q[t])
        prev = q[t]
    return q.movedim(0, dim)


def pose_quats(pose16: torch.Tensor) -> torch.Tensor:
    """The two arms' quaternions of ``[..., 16]`` poses as ``[..., 2, 4]``."""
    return pose16.reshape(*pose16.shape[:-1], 2, 8)[..., 3:7]


def make_pose_continuous(poses: torch.Tensor, dim: int = -2, reference: torch.Tensor | None = None) -> torch.Tensor:
    """Sign continuity of both arms' quaternions in a ``[..., T, 16]`` pose sequence."""
    p = poses.reshape(*poses.shape[:-1], 2, 8).clone()
    d = dim if dim >= 0 else dim - 1  # one more trailing axis now
    ref = None if reference is None else reference.reshape(*reference.shape[:-1], 2, 8)[..., 3:7]
    p[..., 3:7] = make_continuous(p[..., 3:7], dim=d, reference=ref)
    return p.reshape(poses.shape)


def tool_down_rotation(yaw: torch.Tensor | float) -> torch.Tensor:
    """World rotation of a tool pointing straight down, turned by ``yaw`` about world z.

    The tool frame has its approach axis along local +y and the jaws opening along local x, so
    "down" maps local y to −z_world and local x to (cos yaw, sin yaw, 0).
    """
    yaw = torch.as_tensor(yaw, dtype=torch.float64)
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    # columns: local x, local y, local z = x × y
    x_axis = torch.stack([c, s, z], -1)
    y_axis = torch.stack([z, z, -o], -1)
    z_axis = torch.linalg.cross(x_axis, y_axis, dim=-1)
    return torch.stack([x_axis, y_axis, z_axis], -1)


def world_pose_to_camera(
    r_wc: np.ndarray, o_wc: np.ndarray, pos_w: torch.Tensor, rot_w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World position ``[...,3]`` and rotation ``[...,3,3]`` to the policy camera frame (position, unit quaternion)."""
    r_cw = torch.as_tensor(r_wc.T, dtype=torch.float64)
    o = torch.as_tensor(o_wc, dtype=torch.float64)
    p_c = ((pos_w.to(torch.float64) - o)[..., None, :] * r_cw).sum(-1)
    return p_c, matrix_to_quat(r_cw @ rot_w.to(torch.float64))


def camera_to_world_position(r_wc: np.ndarray, o_wc: np.ndarray, pos_c: torch.Tensor) -> torch.Tensor:
    """Policy-camera-frame positions ``[..., 3]`` to world positions."""
    r = torch.as_tensor(r_wc, dtype=torch.float64)
    return (pos_c.to(torch.float64)[..., None, :] * r).sum(-1) + torch.as_tensor(o_wc, dtype=torch.float64)
