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

The line search evaluates the error *and* the Jacobian at every candidate in one batched FK,
so an iteration costs one FK call, not two. The maths runs in numpy (torch only at the API
boundary): at rollout batch sizes (tens of rows) torch's per-op dispatch cost several times
the arithmetic, and DIK is hundreds of tiny ops per solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rl.robot.kinematics import DualArmKinematics
from rl.robot.pose import matrix_log_np, quat_to_matrix_np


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
        self._alphas = np.asarray(self.config.alphas, dtype=np.float64)
        self._lower, self._upper = self.kin.lower.numpy(), self.kin.upper.numpy()
        self._roots = self.kin.root_positions.numpy()

    def _check(self, target: np.ndarray, joints: np.ndarray) -> tuple[tuple[int, ...], np.ndarray]:
        if target.shape[-1:] != (16,):
            raise ValueError(f"DIK target must be [..., 16] (per arm x,y,z,qw,qx,qy,qz,g); got {tuple(target.shape)}")
        if joints.shape[-1:] != (12,):
            raise ValueError(f"DIK current joints must be [..., 12] (left 6, right 6); got {tuple(joints.shape)}")
        try:
            shape = np.broadcast_shapes(target.shape[:-1], joints.shape[:-1])
        except ValueError as err:
            raise ValueError(
                f"target leading shape {tuple(target.shape[:-1])} and joints leading shape "
                f"{tuple(joints.shape[:-1])} do not broadcast"
            ) from err
        bad = ~(np.broadcast_to(np.isfinite(target).all(-1), shape) & np.broadcast_to(np.isfinite(joints).all(-1), shape))
        if bad.any() and self.config.on_nonfinite == "raise":
            raise ValueError(
                f"DIK got non-finite input in {int(bad.sum())} of {bad.size} rows; "
                "pass finite targets and joints, or use DIKConfig(on_nonfinite='hold')"
            )
        return shape, bad

    def solve(self, target: torch.Tensor, joints: torch.Tensor) -> DIKResult:
        """Joint commands reaching ``target [..., 16]`` from current ``joints [..., 12]``."""
        out_dtype = target.dtype if target.is_floating_point() else torch.float64
        t_np = np.asarray(target.detach().cpu().numpy(), dtype=np.float64)
        j_np = np.asarray(joints.detach().cpu().numpy(), dtype=np.float64)
        shape, bad = self._check(t_np, j_np)
        tgt = np.broadcast_to(t_np, (*shape, 16)).reshape(-1, 16)
        q0 = np.broadcast_to(j_np, (*shape, 12)).reshape(-1, 12)
        badf = bad.reshape(-1)
        any_bad = bool(badf.any())
        if any_bad:
            tgt = np.where(badf[:, None], 0.0, tgt)
            tgt[badf, 3] = 1.0  # identity quaternion placeholders (both arms); those rows are replaced below
            tgt[badf, 11] = 1.0
            q0 = np.where(badf[:, None], np.nan_to_num(q0), q0)
        t_arms = tgt.reshape(-1, 2, 8)
        quat = t_arms[..., 3:7]
        peak = np.abs(quat).max(-1, keepdims=True)  # scale first: |q|^2 overflows float64 above ~1e154
        norm = peak * np.sqrt(((quat / np.maximum(peak, 1e-300)) ** 2).sum(-1, keepdims=True))
        if (norm < 1e-6).any():
            raise ValueError("DIK target quaternion has (near) zero norm; quaternions must be unit [w,x,y,z]")
        quat = quat / norm  # non-unit quaternions are normalised, as documented
        q_arms = q0.reshape(-1, 2, 6)[..., :5]
        n = q0.shape[0]
        if self.kin.arms_share_chain:  # both arms as rows of one batch
            root = np.broadcast_to(self._roots, (n, 2, 3)).reshape(-1, 3)
            q_sol, pe, re = self._solve_rows(0, t_arms[..., :3].reshape(-1, 3), quat.reshape(-1, 4), q_arms.reshape(-1, 5), root)
            q_sol, pe, re = q_sol.reshape(n, 2, 5), pe.reshape(n, 2), re.reshape(n, 2)
        else:
            sols = [self._solve_rows(a, t_arms[:, a, :3], quat[:, a], q_arms[:, a], None) for a in range(2)]
            q_sol = np.stack([x[0] for x in sols], 1)
            pe = np.stack([x[1] for x in sols], 1)
            re = np.stack([x[2] for x in sols], 1)
        cmd = q0.copy()
        cmd[:, 0:5], cmd[:, 6:11] = q_sol[:, 0], q_sol[:, 1]
        lo, span = self.kin.np_gripper_lower, self.kin.np_gripper_span
        cmd[:, 5] = lo[0] + np.clip(tgt[:, 7], 0.0, 1.0) * span[0]
        cmd[:, 11] = lo[1] + np.clip(tgt[:, 15], 0.0, 1.0) * span[1]
        if any_bad:  # "hold": keep the (clipped) current joints, report infinite residual
            held = np.clip(q0, self._lower, self._upper)
            cmd = np.where(badf[:, None], held, cmd)
            pe[badf] = np.inf
            re[badf] = np.inf
        return DIKResult(
            joints=torch.from_numpy(cmd.reshape(*shape, 12)).to(out_dtype),
            position_error=torch.from_numpy(pe.reshape(*shape, 2)).to(out_dtype),
            orientation_error=torch.from_numpy(re.reshape(*shape, 2)).to(out_dtype),
            nonfinite=torch.from_numpy(badf.reshape(shape).copy()),
        )

    def _error(self, arm: int, q: np.ndarray, p_t: np.ndarray, r_t: np.ndarray, root: np.ndarray | None):
        """Weighted 6D error, weighted Jacobian and the unweighted rotation vector at joints ``q``.

        ``q [..., 5]``; the targets and ``root`` broadcast against its leading shape.
        """
        w = self.config.orientation_weight
        pos, cols, jac = self.kin.arm_fk_np(arm, q, with_jacobian=True, root_pos=root)
        # M = R* R(q)ᵀ, with R(q)[..., :, m] = cols[m]: M[i, j] = Σ_m R*[i, m] cols[m][j]
        m = r_t[..., :, 0, None] * cols[0][..., None, :]
        m = m + r_t[..., :, 1, None] * cols[1][..., None, :]
        m = m + r_t[..., :, 2, None] * cols[2][..., None, :]
        rotvec = matrix_log_np(m)
        e = np.empty((*pos.shape[:-1], 6))
        np.subtract(p_t, pos, out=e[..., :3])
        np.multiply(rotvec, w, out=e[..., 3:])
        jac[..., 3:, :] *= w
        return e, jac, rotvec

    def _solve_rows(self, arm: int, p_t: np.ndarray, quat_t: np.ndarray, q0: np.ndarray, root: np.ndarray | None):
        """Solve rows of one arm's chain (``root`` optionally overrides each row's base position)."""
        cfg = self.config
        c = self.kin.chains[arm]
        lo, hi = c.np_lower, c.np_upper
        r_t = quat_to_matrix_np(quat_t)
        q = np.minimum(np.maximum(q0, lo), hi)
        alphas = self._alphas[:, None, None]
        eye = np.eye(q.shape[-1])
        e, j, rv = self._error(arm, q, p_t, r_t, root)
        cost = (e * e).sum(-1)
        active = np.arange(q.shape[0])
        boost = np.ones_like(cost)  # per-row damping multiplier, raised where a step failed
        settled = np.zeros(cost.shape, dtype=bool)  # stalled at the best reachable command
        for _ in range(cfg.iterations):
            # Iterate only rows not yet converged: most targets converge in 2-4 steps, and a target
            # the 5-DoF arm cannot match exactly stalls at its best reachable command instead.
            active = active[(cost[active] >= cfg.tolerance) & ~settled[active]]
            na = active.size
            if na == 0:
                break
            qa, ea, ja, ca, ba = q[active], e[active], j[active], cost[active], boost[active]
            # Damping grows with the error (Levenberg-Marquardt style): near a singularity a
            # fixed tiny λ makes huge steps that the line search must reject, far from one it
            # vanishes as the error does, keeping quadratic convergence.
            lam2 = (cfg.damping**2 + 1e-3 * ca) * ba
            jt = ja.transpose(0, 2, 1)
            dq = np.linalg.solve(jt @ ja + lam2[:, None, None] * eye, jt @ ea[:, :, None])[..., 0]
            dq = np.minimum(np.maximum(dq, -cfg.max_step), cfg.max_step)
            cand = np.minimum(np.maximum(qa[None] + alphas * dq[None], lo), hi)  # [A,B,5]
            # error and Jacobian at every candidate in one FK call (targets broadcast over A)
            e_c, j_c, rv_c = self._error(arm, cand, p_t[active], r_t[active], None if root is None else root[active])
            cost_c = (e_c * e_c).sum(-1)  # [A,B]
            best = cost_c.argmin(0)
            rows = np.arange(na)
            best_cost = cost_c[best, rows]
            improve = best_cost < ca
            if improve.any():
                upd, b_i, r_i = active[improve], best[improve], rows[improve]
                q[upd] = cand[b_i, r_i]
                e[upd], j[upd], rv[upd] = e_c[b_i, r_i], j_c[b_i, r_i], rv_c[b_i, r_i]
            new_cost = np.where(improve, best_cost, ca)
            cost[active] = new_cost
            # no step helped: damp that row harder next time (towards gradient descent)
            new_boost = np.where(improve, np.maximum(ba / 4, 1.0), ba * 100)
            boost[active] = new_boost
            gain = (ca - new_cost) / np.maximum(ca, 1e-300)
            settled[active] = (improve & (gain < cfg.stall_tolerance)) | (new_boost > 1e8)
        pos_err = np.sqrt((e[:, :3] ** 2).sum(-1))  # e is always the error at the current q
        rot_err = np.sqrt((rv**2).sum(-1))
        return q, pos_err, rot_err
