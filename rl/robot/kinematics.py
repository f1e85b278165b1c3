"""Forward kinematics of the dual arm in the policy camera frame, batched in torch.

The chain is read from the compiled MuJoCo model, so FK agrees with MuJoCo by construction
(tested to 1e-6). For each arm, with body offsets ``(p_i, R_i)`` in the parent frame and hinge
axes ``a_i`` in the body frame, the tool pose is

    T_tool = T_cam_base · Π_i [ Trans(p_i) · Rot(R_i) · Rot(a_i, q_i) ] · T_site

where ``T_cam_base`` maps the arm's fixed base into the policy camera frame. The gripper joint
moves only the fingers, so it never affects the tool pose; it passes through as ``g``.

``arm_fk`` is the torch version (any leading shape, the reference); ``arm_fk_np`` is the same
chain in numpy, which DIK iterates on: at the batch sizes of a rollout step (tens of rows) a
numpy op costs ~1 µs against torch's ~5 µs dispatch, and FK is a few dozen tiny ops.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from rl.robot import model as robot_model
from rl.robot.pose import camera_frame, matrix_to_quat, matrix_to_quat_np

N_ARM_JOINTS = len(robot_model.ARM_JOINTS)


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for stacks of 3x3 matrices."""
    return a @ b


def _mv(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``a @ v`` for stacks of 3x3 matrices and 3-vectors."""
    return (a @ v.unsqueeze(-1)).squeeze(-1)


def _quat_np_to_mat(q: np.ndarray) -> np.ndarray:
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, q)
    return r.reshape(3, 3)


@dataclass
class ArmChain:
    """One arm's kinematic chain, expressed so that its root is the policy camera frame."""

    root_rot: torch.Tensor  # [3,3] camera <- arm base body
    root_pos: torch.Tensor  # [3]
    offsets_rot: torch.Tensor  # [J,3,3] body frame in parent frame
    offsets_pos: torch.Tensor  # [J,3]
    joint_pos: torch.Tensor  # [J,3] hinge anchor in body frame
    axes: torch.Tensor  # [J,3] unit hinge axis in body frame
    site_rot: torch.Tensor  # [3,3]
    site_pos: torch.Tensor  # [3]
    lower: torch.Tensor  # [J]
    upper: torch.Tensor  # [J]

    def __post_init__(self):
        eye = torch.eye(3, dtype=torch.float64)
        k = torch.zeros(len(self.axes), 3, 3, dtype=torch.float64)
        a = self.axes
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 0] = -a[:, 2], a[:, 1], a[:, 2]
        k[:, 1, 2], k[:, 2, 0], k[:, 2, 1] = -a[:, 0], -a[:, 1], a[:, 0]
        self.skew, self.skew2 = k, k @ k  # Rodrigues: R = I + sinθ K + (1 − cosθ) K²
        self.rot_is_identity = [bool(torch.allclose(r, eye, atol=1e-15)) for r in self.offsets_rot]
        self.anchor_is_origin = [bool((p == 0).all()) for p in self.joint_pos]
        # (k, ±1) when the hinge axis is ±e_k, else (-1, 0)
        self.axis_index = []
        for ax in self.axes:
            hit = [(k, float(torch.sign(ax[k]))) for k in range(3) if abs(abs(float(ax[k])) - 1) < 1e-12]
            self.axis_index.append(hit[0] if hit else (-1, 0.0))
        # numpy copies for arm_fk_np, and the non-zero entries of each constant vector (adding
        # a zero term, or multiplying by one, is exact, so skipping them changes no bit)
        n = lambda t: t.numpy().copy()  # noqa: E731
        self.np_root_rot, self.np_root_pos = n(self.root_rot), n(self.root_pos)
        self.np_offsets_rot, self.np_skew, self.np_skew2 = n(self.offsets_rot), n(self.skew), n(self.skew2)
        self.np_lower, self.np_upper = n(self.lower), n(self.upper)
        sparse = lambda v: [(m, float(v[m])) for m in range(3) if float(v[m]) != 0.0]  # noqa: E731
        self.sp_offsets_pos = [sparse(v) for v in self.offsets_pos]
        self.sp_joint_pos = [sparse(v) for v in self.joint_pos]
        self.sp_axes = [sparse(v) for v in self.axes]
        self.sp_site_pos = sparse(self.site_pos)
        self.np_site_rot = n(self.site_rot)
        self.site_rot_is_identity = bool(torch.equal(self.site_rot, eye))


def _apply_np(cols: list[np.ndarray], v: list[tuple[int, float]]) -> np.ndarray | None:
    """``rot @ v`` for a constant sparse 3-vector ``v`` (None when ``v`` is zero)."""
    out = None
    for m, vm in v:
        term = cols[m] if vm == 1.0 else cols[m] * vm
        out = term if out is None else out + term
    return out


class DualArmKinematics:
    """Batched FK (and geometric Jacobians) for the 12D joint vector.

    All maths runs in float64; inputs of any float dtype are accepted and outputs come back in
    the input's dtype.
    """

    def __init__(self, model: mujoco.MjModel | None = None):
        model = model if model is not None else mujoco.MjModel.from_xml_path(str(robot_model.ROBOT_XML))
        self.index = robot_model.RobotIndex.from_model(model)
        r_wc, o_wc = camera_frame(model, robot_model.CAMERA_NAME)
        r_cw = r_wc.T
        self.camera_rotation, self.camera_origin = r_wc, o_wc  # world <- policy camera frame
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.chains: list[ArmChain] = []
        for arm, site_name in zip(robot_model.ARMS, robot_model.TOOL_SITES):
            jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{arm}_{j}") for j in robot_model.ARM_JOINTS]
            bodies = [int(model.jnt_bodyid[j]) for j in jids]
            for parent, child in zip(bodies[:-1], bodies[1:]):
                if model.body_parentid[child] != parent:
                    raise ValueError(f"{arm} arm joints are not a serial chain of single-joint bodies")
            for j, b in zip(jids, bodies):
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or model.body_jntnum[b] != 1:
                    raise ValueError(f"{arm} arm: every arm body must hold exactly one hinge")
            site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
            site_body = int(model.site_bodyid[site])
            if site_body != bodies[-1]:
                raise ValueError(f"{site_name} must sit on the last arm body")
            base = int(model.body_parentid[bodies[0]])  # fixed to the world
            r_wb = data.xmat[base].reshape(3, 3)
            p_wb = data.xpos[base]
            t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
            self.chains.append(
                ArmChain(
                    root_rot=t(r_cw @ r_wb),
                    root_pos=t(r_cw @ (p_wb - o_wc)),
                    offsets_rot=t(np.stack([_quat_np_to_mat(model.body_quat[b]) for b in bodies])),
                    offsets_pos=t(np.stack([model.body_pos[b] for b in bodies])),
                    joint_pos=t(np.stack([model.jnt_pos[j] for j in jids])),
                    axes=t(np.stack([model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j]) for j in jids])),
                    site_rot=t(_quat_np_to_mat(model.site_quat[site])),
                    site_pos=t(model.site_pos[site]),
                    lower=t(model.jnt_range[jids, 0]),
                    upper=t(model.jnt_range[jids, 1]),
                )
            )
        a, b = self.chains
        # Mirror-image arms share every chain parameter but the base position: then both arms
        # run as one stacked batch (half the torch calls), see ``both_arms_fk``.
        self.arms_share_chain = all(
            torch.equal(getattr(a, f), getattr(b, f))
            for f in ("root_rot", "offsets_rot", "offsets_pos", "joint_pos", "axes", "site_rot", "site_pos", "lower", "upper")
        )
        self.root_positions = torch.stack([a.root_pos, b.root_pos])  # [2, 3]
        gid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{a}_{robot_model.GRIPPER_JOINT}") for a in robot_model.ARMS]
        self.gripper_lower = torch.as_tensor(model.jnt_range[gid, 0], dtype=torch.float64)
        self.gripper_upper = torch.as_tensor(model.jnt_range[gid, 1], dtype=torch.float64)
        self.np_gripper_lower = self.gripper_lower.numpy()
        self.np_gripper_span = (self.gripper_upper - self.gripper_lower).numpy()
        self.lower = torch.as_tensor(self.index.lower, dtype=torch.float64)
        self.upper = torch.as_tensor(self.index.upper, dtype=torch.float64)

    # ------------------------------------------------------------------ single arm
    def arm_fk(self, arm: int, q: torch.Tensor, with_jacobian: bool = False, root_pos: torch.Tensor | None = None):
        """Tool pose of one arm from its 5 joint angles ``q [..., 5]`` (float64).

        Returns ``(pos [...,3], rot [...,3,3])`` and, with ``with_jacobian``, the geometric
        Jacobian ``[..., 6, 5]`` (rows: linear then angular velocity, camera frame):
        ``J_i = [a_i × (p_tool − o_i); a_i]`` for hinge ``i`` with world axis ``a_i`` at ``o_i``.
        """
        c = self.chains[arm]
        shape = q.shape[:-1]
        # The rotation is carried as its three columns [..., 3]: a hinge about a body axis e_k
        # then only mixes two columns, (col_i, col_j) <- (c col_i + s col_j, −s col_i + c col_j),
        # which is far cheaper than a batched 3x3 product.
        cols = [c.root_rot[:, m].expand(*shape, 3) for m in range(3)]
        pos = c.root_pos.expand(*shape, 3) if root_pos is None else root_pos.expand(*shape, 3)
        sin, cos = torch.sin(q), torch.cos(q)
        axes_w, origins_w = [], []

        def apply(v: torch.Tensor) -> torch.Tensor:  # rot @ v for a constant 3-vector v
            return cols[0] * v[0] + cols[1] * v[1] + cols[2] * v[2]

        for i in range(N_ARM_JOINTS):
            pos = pos + apply(c.offsets_pos[i])
            if not c.rot_is_identity[i]:
                o = c.offsets_rot[i]
                cols = [cols[0] * o[0, k] + cols[1] * o[1, k] + cols[2] * o[2, k] for k in range(3)]
            anchor = pos if c.anchor_is_origin[i] else pos + apply(c.joint_pos[i])
            if with_jacobian:
                axes_w.append(apply(c.axes[i]))
                origins_w.append(anchor)
            s_i, c_i = sin[..., i, None], cos[..., i, None]
            k, sign = c.axis_index[i]
            if k >= 0:
                a, b = (k + 1) % 3, (k + 2) % 3
                s_i = s_i * sign
                ca, cb = cols[a], cols[b]
                cols = list(cols)
                cols[a], cols[b] = c_i * ca + s_i * cb, c_i * cb - s_i * ca
            else:  # general axis: Rodrigues, R = I + sinθ K + (1 − cosθ) K²
                r_joint = torch.eye(3, dtype=torch.float64) + s_i[..., None] * c.skew[i] + (1 - c_i[..., None]) * c.skew2[i]
                cols = [
                    cols[0] * r_joint[..., 0, k2, None]
                    + cols[1] * r_joint[..., 1, k2, None]
                    + cols[2] * r_joint[..., 2, k2, None]
                    for k2 in range(3)
                ]
            if not c.anchor_is_origin[i]:  # rotating about an offset anchor moves the origin too
                pos = anchor - apply(c.joint_pos[i])
        tool_pos = pos + apply(c.site_pos)
        sr = c.site_rot
        tool_rot = torch.stack([cols[0] * sr[0, k] + cols[1] * sr[1, k] + cols[2] * sr[2, k] for k in range(3)], -1)
        if not with_jacobian:
            return tool_pos, tool_rot
        a = torch.stack(axes_w, -1)  # [...,3,J]
        o = torch.stack(origins_w, -1)
        jp = torch.linalg.cross(a, tool_pos[..., :, None] - o, dim=-2)
        return tool_pos, tool_rot, torch.cat([jp, a], dim=-2)

    def arm_fk_np(self, arm: int, q: np.ndarray, with_jacobian: bool = False, root_pos: np.ndarray | None = None):
        """:meth:`arm_fk` in numpy (float64 ``q [..., 5]``), for DIK's inner loop.

        Returns ``(pos [...,3], cols, jac [...,6,5] | None)`` where ``cols`` are the tool
        rotation's three columns (``rot[..., :, m] == cols[m]``; a column no joint turns may
        come back as a constant ``[3]``). ``root_pos`` broadcasts against ``q``'s leading shape.
        """
        c = self.chains[arm]
        shape = q.shape[:-1]
        # constant columns stay [3] until a joint mixes them with a [...,1] sine/cosine
        cols = [c.np_root_rot[:, 0], c.np_root_rot[:, 1], c.np_root_rot[:, 2]]
        pos = c.np_root_pos if root_pos is None else root_pos
        sin, cos = np.sin(q), np.cos(q)
        if with_jacobian:
            jac = np.empty((*shape, 6, N_ARM_JOINTS))
            origins = np.empty((*shape, 3, N_ARM_JOINTS))
        for i in range(N_ARM_JOINTS):
            d = _apply_np(cols, c.sp_offsets_pos[i])
            if d is not None:
                pos = pos + d
            if not c.rot_is_identity[i]:
                o = c.np_offsets_rot[i]
                cols = [cols[0] * o[0, k] + cols[1] * o[1, k] + cols[2] * o[2, k] for k in range(3)]
            anchor = pos
            if not c.anchor_is_origin[i]:
                anchor = pos + _apply_np(cols, c.sp_joint_pos[i])
            if with_jacobian:
                jac[..., 3:, i] = _apply_np(cols, c.sp_axes[i])
                origins[..., i] = anchor
            s_i, c_i = sin[..., i, None], cos[..., i, None]
            k, sign = c.axis_index[i]
            if k >= 0:
                a, b = (k + 1) % 3, (k + 2) % 3
                if sign < 0:
                    s_i = -s_i
                ca, cb = cols[a], cols[b]
                cols = list(cols)
                cols[a], cols[b] = c_i * ca + s_i * cb, c_i * cb - s_i * ca
            else:  # general axis: Rodrigues, R = I + sinθ K + (1 − cosθ) K²
                r_joint = np.eye(3) + s_i[..., None] * c.np_skew[i] + (1 - c_i[..., None]) * c.np_skew2[i]
                cols = [
                    cols[0] * r_joint[..., 0, k2, None]
                    + cols[1] * r_joint[..., 1, k2, None]
                    + cols[2] * r_joint[..., 2, k2, None]
                    for k2 in range(3)
                ]
            if not c.anchor_is_origin[i]:
                pos = anchor - _apply_np(cols, c.sp_joint_pos[i])
        d = _apply_np(cols, c.sp_site_pos)
        tool_pos = pos if d is None else pos + d
        if tool_pos.shape != (*shape, 3):
            tool_pos = np.broadcast_to(tool_pos, (*shape, 3))
        if not c.site_rot_is_identity:
            sr = c.np_site_rot
            cols = [cols[0] * sr[0, k] + cols[1] * sr[1, k] + cols[2] * sr[2, k] for k in range(3)]
        if not with_jacobian:
            return tool_pos, cols, None
        r = tool_pos[..., :, None] - origins
        a0, a1, a2 = jac[..., 3, :], jac[..., 4, :], jac[..., 5, :]
        r0, r1, r2 = r[..., 0, :], r[..., 1, :], r[..., 2, :]
        jac[..., 0, :] = a1 * r2 - a2 * r1
        jac[..., 1, :] = a2 * r0 - a0 * r2
        jac[..., 2, :] = a0 * r1 - a1 * r0
        return tool_pos, cols, jac

    def both_arms_fk(self, q: torch.Tensor, with_jacobian: bool = False):
        """Both arms at once: ``q [..., 2, 5]`` gives tool poses ``[..., 2, 3]``, ``[..., 2, 3, 3]`` (and Jacobians)."""
        if self.arms_share_chain:
            return self.arm_fk(0, q, with_jacobian, root_pos=self.root_positions)
        res = [self.arm_fk(arm, q[..., arm, :], with_jacobian) for arm in range(2)]
        dims = (-2, -3, -3)  # stack the arm axis in front of each output's own trailing axes
        return tuple(torch.stack([r[i] for r in res], dim=dims[i]) for i in range(len(res[0])))

    # ------------------------------------------------------------------ 12D <-> 16D
    def fk(self, joints: torch.Tensor) -> torch.Tensor:
        """12D joints ``[..., 12]`` to the 16D camera-frame pose ``[..., 16]`` (``qw >= 0``)."""
        if joints.shape[-1] != 12:
            raise ValueError(f"fk expects joints [..., 12] (left 6, right 6); got shape {tuple(joints.shape)}")
        dtype = joints.dtype if joints.is_floating_point() else torch.float64
        q = joints.to(torch.float64).reshape(*joints.shape[:-1], 2, 6)
        pos, rot = self.both_arms_fk(q[..., :5])
        quat = matrix_to_quat(rot)
        g = (q[..., 5] - self.gripper_lower) / (self.gripper_upper - self.gripper_lower)
        return torch.cat([pos, quat, g[..., None]], -1).reshape(*joints.shape[:-1], 16).to(dtype)

    def pose_from_sites(self, site_xpos: np.ndarray, site_xmat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """The 16D pose ``[B, 16]`` (float64, as :meth:`fk`) from MuJoCo's own tool-site poses.

        ``site_xpos [B, 2, 3]`` and ``site_xmat [B, 2, 9]`` are the two tool sites' world poses
        (current after ``mj_kinematics``/``mj_forward``), ``gripper [B, 2]`` the gripper joints.
        MuJoCo has already run the chain, so this is two rigid transforms and a quaternion: it
        equals ``fk(joints)`` to ~1e-15 (tested) at a fraction of the cost.
        """
        r_cw, o = self.camera_rotation.T, self.camera_origin
        pos = (site_xpos - o) @ r_cw.T  # [B,2,3]: R_cw (p - o)
        rot = r_cw @ site_xmat.reshape(*site_xmat.shape[:-1], 3, 3)  # [B,2,3,3]
        quat = matrix_to_quat_np(rot)
        g = (gripper - self.np_gripper_lower) / self.np_gripper_span
        return np.concatenate([pos, quat, g[..., None]], -1).reshape(*site_xpos.shape[:-2], 16)

    def gripper_to_joint(self, g: torch.Tensor) -> torch.Tensor:
        """Normalised gripper openings ``[..., 2]`` in [0, 1] to joint values (clipped)."""
        g = g.to(torch.float64).clamp(0.0, 1.0)
        return self.gripper_lower + g * (self.gripper_upper - self.gripper_lower)
