"""Batched differential inverse kinematics: 16D camera-frame targets to 12D joint commands.

Per arm, damped least squares on the weighted 6D error with a short line search:

    e   = [ p* − p(q) ;  w · log(R* R(q)ᵀ) ]                 (position m, rotation vector rad)
    J_w = [ J_p ; w · J_ω ]                                   (geometric Jacobian, camera frame)
    Δq  = (J_wᵀ J_w + λ² I)⁻¹ J_wᵀ e
    q  ← clip(q + α Δq, q_min, q_max),  α = argmin_{α ∈ {0} ∪ alphas} ‖e(clip(q + α Δq))‖²

A 5-DoF arm cannot reach every orientation, so ``w`` (metres per radian) trades orientation
against position; with ``α = 0`` among the candidates the weighted error never grows, and the
clip keeps every iterate inside the joint limits. An unreachable target therefore yields the
best reachable command found, with its residual, never NaN. The gripper entry ``g ∈ [0, 1]``
maps linearly onto the gripper joint's range (clipped).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rl.robot.kinematics import DualArmKinematics
from rl.robot.pose import matrix_log, quat_to_matrix


@dataclass
class DIKConfig:
    """Solver settings. Defaults were chosen on the round-trip check (``rerank-dik-check``)."""

    orientation_weight: float = 0.2  # metres of position error worth one radian of orientation error
    damping: float = 1e-4  # λ in (JᵀJ + λ²I)
    iterations: int = 12
    alphas: tuple[float, ...] = (1.0, 0.5, 0.25)
    max_step: float = 0.5  # rad, the largest joint change of one iteration (per joint)
    stall_tolerance: float = 1e-3  # stop a row whose step improved its error by less than this fraction
    tolerance: float = 1e-13  # stop once every weighted squared error is below this
    on_nonfinite: str = "raise"  # "raise": ValueError; "hold": keep the current joints for that row

    def __post_init__(self):
        if self.orientation_weight < 0 or self.damping < 0 or self.iterations < 1 or not self.alphas:
            raise ValueError(f"invalid DIKConfig {self}: weights and damping must be >= 0, iterations >= 1, alphas non-empty")
        if self.on_nonfinite not in ("raise", "hold"):
            raise ValueError(f"on_nonfinite must be 'raise' or 'hold', got {self.on_nonfinite!r}")


@dataclass
class DIKResult:
    joints: torch.Tensor  # [..., 12] joint commands, inside limits
    position_error: torch.Tensor  # [..., 2] m, per arm, at the returned joints
    orientation_error: torch.Tensor  # [..., 2] rad, per arm
    nonfinite: torch.Tensor  # [...] bool: rows whose input was not finite (only with on_nonfinite="hold")


class DifferentialIK:
    """Solves many 16D targets at once (all candidates of all environments in one call)."""

    def __init__(self, kinematics: DualArmKinematics | None = None, config: DIKConfig | None = None):
        self.kin = kinematics if kinematics is not None else DualArmKinematics()
        self.config = config if config is not None else DIKConfig()

    def _check(self, target: torch.Tensor, joints: torch.Tensor) -> tuple[torch.Size, torch.Tensor]:
        if target.shape[-1:] != (16,):
            raise ValueError(f"DIK target must be [..., 16] (per arm x,y,z,qw,qx,qy,qz,g); got {tuple(target.shape)}")
        if joints.shape[-1:] != (12,):
            raise ValueError(f"DIK current joints must be [..., 12] (left 6, right 6); got {tuple(joints.shape)}")
        try:
            shape = torch.broadcast_shapes(target.shape[:-1], joints.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"target leading shape {tuple(target.shape[:-1])} and joints leading shape "
                f"{tuple(joints.shape[:-1])} do not broadcast"
            ) from err
        bad = ~(torch.isfinite(target).all(-1).expand(shape) & torch.isfinite(joints).all(-1).expand(shape))
        if bad.any() and self.config.on_nonfinite == "raise":
            raise ValueError(
                f"DIK got non-finite input in {int(bad.sum())} of {bad.numel()} rows; "
                "pass finite targets and joints, or use DIKConfig(on_nonfinite='hold')"
            )
        return shape, bad

    def solve(self, target: torch.Tensor, joints: torch.Tensor) -> DIKResult:
        """Joint commands reaching ``target [..., 16]`` from current ``joints [..., 12]``."""
        shape, bad = self._check(target, joints)
        out_dtype = target.dtype if target.is_floating_point() else torch.float64
        tgt = target.to(torch.float64).expand(*shape, 16).reshape(-1, 16)
        q0 = joints.to(torch.float64).expand(*shape, 12).reshape(-1, 12)
        badf = bad.reshape(-1)
        if badf.any():
            tgt = torch.where(badf[:, None], torch.zeros_like(tgt), tgt)
            tgt[badf, 3] = 1.0  # identity quaternion placeholders (both arms); those rows are replaced below
            tgt[badf, 11] = 1.0
            q0 = torch.where(badf[:, None], torch.nan_to_num(q0), q0)
        t_arms = tgt.reshape(-1, 2, 8)
        quat = t_arms[..., 3:7]
        peak = quat.abs().amax(-1, keepdim=True)  # scale first: |q|^2 overflows float64 above ~1e154
        norm = peak * (quat / peak.clamp_min(1e-300)).norm(dim=-1, keepdim=True)
        if (norm < 1e-6).any():
            raise ValueError("DIK target quaternion has (near) zero norm; quaternions must be unit [w,x,y,z]")
        quat = quat / norm  # non-unit quaternions are normalised, as documented
        q_arms = q0.reshape(-1, 2, 6)[..., :5]
        n = q0.shape[0]
        if self.kin.arms_share_chain:  # both arms as rows of one batch
            root = self.kin.root_positions.repeat(n, 1)
            q_sol, pe, re = self._solve_rows(0, t_arms[..., :3].reshape(-1, 3), quat.reshape(-1, 4), q_arms.reshape(-1, 5), root)
            q_sol, pe, re = q_sol.reshape(n, 2, 5), pe.reshape(n, 2), re.reshape(n, 2)
        else:
            sols = [self._solve_rows(a, t_arms[:, a, :3], quat[:, a], q_arms[:, a], None) for a in range(2)]
            q_sol = torch.stack([x[0] for x in sols], 1)
            pe = torch.stack([x[1] for x in sols], 1)
            re = torch.stack([x[2] for x in sols], 1)
        cmd = q0.clone()
        cmd[:, 0:5], cmd[:, 6:11] = q_sol[:, 0], q_sol[:, 1]
        pos_err, rot_err = pe, re
        cmd[:, [5, 11]] = self.kin.gripper_to_joint(tgt[:, [7, 15]])
        if badf.any():  # "hold": keep the (clipped) current joints, report infinite residual
            held = torch.clamp(q0, self.kin.lower, self.kin.upper)
            cmd = torch.where(badf[:, None], held, cmd)
            pos_err[badf] = float("inf")
            rot_err[badf] = float("inf")
        return DIKResult(
            joints=cmd.reshape(*shape, 12).to(out_dtype),
            position_error=pos_err.reshape(*shape, 2).to(out_dtype),
            orientation_error=rot_err.reshape(*shape, 2).to(out_dtype),
            nonfinite=badf.reshape(shape),
        )

    def _error(self, arm: int, q: torch.Tensor, p_t: torch.Tensor, r_t: torch.Tensor, jac: bool, root: torch.Tensor | None):
        """Weighted 6D error (and weighted Jacobian) at joints ``q``."""
        w = self.config.orientation_weight
        res = self.kin.arm_fk(arm, q, with_jacobian=jac, root_pos=root)
        pos, rot = res[0], res[1]
        rotvec = matrix_log(r_t @ rot.transpose(-1, -2))
        e = torch.cat([p_t - pos, w * rotvec], -1)
        if not jac:
            return e
        j = res[2].clone()
        j[..., 3:, :] *= w
        return e, j

    def _solve_rows(self, arm: int, p_t: torch.Tensor, quat_t: torch.Tensor, q0: torch.Tensor, root: torch.Tensor | None):
        """Solve rows of one arm's chain (``root`` optionally overrides each row's base position)."""
        cfg = self.config
        c = self.kin.chains[arm]
        lo, hi = c.lower, c.upper
        r_t = quat_to_matrix(quat_t)
        q = torch.clamp(q0, lo, hi)
        alphas = torch.tensor(cfg.alphas, dtype=torch.float64)
        eye = torch.eye(q.shape[-1], dtype=torch.float64)
        e, j = self._error(arm, q, p_t, r_t, jac=True, root=root)
        cost = (e * e).sum(-1)
        active = torch.arange(q.shape[0])
        boost = torch.ones_like(cost)  # per-row damping multiplier, raised where a step failed
        settled = torch.zeros_like(cost, dtype=torch.bool)  # stalled at the best reachable command
        for _ in range(cfg.iterations):
            # Iterate only rows not yet converged: most targets converge in 2-4 steps, and a target
            # the 5-DoF arm cannot match exactly stalls at its best reachable command instead.
            active = active[(cost[active] >= cfg.tolerance) & ~settled[active]]
            if active.numel() == 0:
                break
            qa, ea, ja, ca = q[active], e[active], j[active], cost[active]
            pa, ra = p_t[active], r_t[active]
            rt = None if root is None else root[active]
            jt = ja.transpose(-1, -2)
            # Damping grows with the error (Levenberg-Marquardt style): near a singularity a
            # fixed tiny λ makes huge steps that the line search must reject, far from one it
            # vanishes as the error does, keeping quadratic convergence.
            lam2 = (cfg.damping**2 + 1e-3 * ca) * boost[active]
            dq = torch.linalg.solve(jt @ ja + lam2[:, None, None] * eye, (jt @ ea[..., None])).squeeze(-1)
            dq = dq.clamp(-cfg.max_step, cfg.max_step)
            cand = torch.clamp(qa[None] + alphas[:, None, None] * dq[None], lo, hi)  # [A,B,5]
            e_c = self._error(arm, cand, pa[None], ra[None], jac=False, root=None if rt is None else rt[None])
            cost_c = (e_c * e_c).sum(-1)  # [A,B]
            best = cost_c.argmin(0)
            best_cost = cost_c.gather(0, best[None]).squeeze(0)
            improve = best_cost < ca
            q_new = cand.gather(0, best[None, :, None].expand(1, *qa.shape)).squeeze(0)
            qa = torch.where(improve[:, None], q_new, qa)
            ea, ja = self._error(arm, qa, pa, ra, jac=True, root=rt)
            q[active], e[active], j[active] = qa, ea, ja
            new_cost = (ea * ea).sum(-1)
            cost[active] = new_cost
            # no step helped: damp that row harder next time (towards gradient descent)
            new_boost = torch.where(improve, (boost[active] / 4).clamp_min(1.0), boost[active] * 100)
            boost[active] = new_boost
            gain = (ca - new_cost) / ca.clamp_min(1e-300)
            settled[active] = (improve & (gain < cfg.stall_tolerance)) | (new_boost > 1e8)
        pos, rot = self.kin.arm_fk(arm, q, root_pos=root)
        pos_err = (p_t - pos).norm(dim=-1)
        rot_err = matrix_log(r_t @ rot.transpose(-1, -2)).norm(dim=-1)
        return q, pos_err, rot_err
