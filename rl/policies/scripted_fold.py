"""Scripted stochastic chunk policy for ``fold_towel`` (both arms).

Each arm runs the same Markov phase machine, read off the observation (no memory), on its own
side of the cloth: the left arm folds the near-left corner onto the far-left one, the right arm
the near-right onto the far-right.

    APPROACH  above the near corner (+ grasp offset), gripper open
    DESCEND   to the grasp point just above the cloth
    CLOSE     ramp the gripper closed (the sim attaches the corner if the tool is close enough)
    REOPEN    closed but holding nothing (a missed grasp): open and rise, then try again
    LIFT      holding: rise to the fold height, moving a little towards the far corner
    CARRY     at the fold height, over the far corner (+ overshoot)
    LOWER     down to the release height above the far corner
    RELEASE   open the gripper (the sim releases the corner)
    RETREAT   corner folded and gripper open: rise clear

While holding, the tool is steered so that the *held corner* (tool minus the tool-to-corner
offset seen in the observation) goes to the target, so a grasp that pinched the corner off
centre still places it correctly. Per sample and arm, scaled by ``noise``: the grasp offset (a
large one misses the sim's capture radius and costs a re-grasp), the grasp height, the fold
height (too low drags the cloth), the carry overshoot/undershoot of the far corner, the release
height (a high release lets the corner fall back towards the fold) and the closing time.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.envs.fold_towel import FoldTowelSim
from rl.policies.noise import RowNoise
from rl.policies.scripted_base import ScriptedBase, state_block
from rl.robot.pose import make_pose_continuous, tool_down_rotation, world_pose_to_camera

APPROACH, DESCEND, CLOSE, REOPEN, LIFT, CARRY, LOWER, RELEASE, RETREAT = range(9)


@dataclass
class _Scene:
    """What the observation shows, per sample and arm ``[b, n, 2, ...]``: the arm's near corner
    (``own``) and far corner (``target``), whether it holds one and where, its tool, its measured
    opening, the cloth's length."""

    own: torch.Tensor
    target: torch.Tensor
    holding: torch.Tensor
    held_pos: torch.Tensor
    tool: torch.Tensor
    g_meas: torch.Tensor
    length: torch.Tensor


@dataclass
class _Plan:
    """One decision's tool waypoints and drawn parameters, per sample and arm ``[b, n, 2, ...]``; the
    held (or planned) corner now and where it should land (``carry_xy``)."""

    grasp: torch.Tensor
    pregrasp: torch.Tensor
    tool_lift: torch.Tensor
    tool_carry: torch.Tensor
    tool_lower: torch.Tensor
    corner_now: torch.Tensor
    carry_xy: torch.Tensor
    fold_h: torch.Tensor
    close_steps: torch.Tensor
    speed: torch.Tensor


class ScriptedFoldTowel(ScriptedBase):
    """Two-arm fold: grasp the near corners, lift, carry over the far corners, lower, release."""

    task_name = "fold_towel"
    pregrasp_height = 0.04  # m above the corner vertex
    grasp_height = 0.010  # tool site above the corner vertex when closing
    fold_height_ratio = 0.55  # fold height = ratio * cloth length
    release_height = 0.006  # tool site above the far corner (plus the grasp offset) when opening
    retreat_height = 0.07
    close_steps = 5
    release_steps = 3
    folded_tol = 0.025  # a corner this close to its target counts as folded (sim tolerance is 0.03)

    # noise scales (multiplied by ``noise``)
    sigma_grasp_xy = 0.011
    sigma_grasp_z = 0.004
    sigma_fold_height = 0.024
    sigma_overshoot = 0.015
    sigma_release = 0.024
    sigma_close_steps = 2.6
    sigma_speed = 0.3

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        self._check_obs(obs, FoldTowelSim.state_dim())
        pose = obs[keys.POSE].to(torch.float64)
        scene = self._scene(obs, n)
        plan = self._plan(scene, self._noise(obs), n)
        pos_t, grip_t = self._rollout(scene, plan, self._phase(scene, plan))
        return self._assemble_both(pose, pos_t, grip_t)

    def _scene(self, obs: TensorDictBase, n: int) -> _Scene:
        """The observation's corners, held corners, cloth length, tools and openings, one copy per sample."""
        state = obs[keys.STATE].to(torch.float64)
        pose = obs[keys.POSE].to(torch.float64)
        b = state.shape[0]
        corners = state_block(FoldTowelSim, state, "corners").reshape(b, 4, 3)
        held = state_block(FoldTowelSim, state, "held").round().long()  # [b,2] 0 none, 1 + corner
        length = state_block(FoldTowelSim, state, "cloth_size")[:, 1]
        tool = torch.stack([self._tool_world(obs, 0), self._tool_world(obs, 1)], 1)  # [b,2,3]
        g_meas = pose[:, [7, 15]]  # [b,2]

        ex = lambda x: x[:, None].expand(b, n, *x.shape[1:])  # noqa: E731
        held_idx = (held - 1).clamp_min(0)
        return _Scene(
            own=ex(corners[:, 0:2]),  # near-left for the left arm, near-right for the right arm
            target=ex(corners[:, 2:4]),  # far corners
            holding=ex(held > 0),
            held_pos=ex(torch.gather(corners, 1, held_idx[..., None].expand(b, 2, 3))),
            tool=ex(tool),
            g_meas=ex(g_meas),
            length=length[:, None, None].expand(b, n, 2),
        )

    def _plan(self, scene: _Scene, rng: RowNoise, n: int) -> _Plan:
        """Draw the per-sample, per-arm parameters that decide success (in a fixed order: grasp offset,
        grasp height, fold height, overshoot, release height, closing time, speed), then the waypoints."""
        eps, f64 = self.noise, torch.float64
        own, target, holding, held_pos, tool = scene.own, scene.target, scene.holding, scene.held_pos, scene.tool
        draw = lambda *tail: rng.randn(n, 2, *tail, dtype=f64)  # noqa: E731
        grasp_off = self.sigma_grasp_xy * eps * draw(2)
        grasp_dz = (self.grasp_height + self.sigma_grasp_z * eps * draw()).clamp_min(0.004)
        fold_h = (self.fold_height_ratio * scene.length + self.sigma_fold_height * eps * draw()).clamp(0.02, 0.10)
        overshoot = self.sigma_overshoot * eps * draw(2)
        release_dz = self.release_height + (self.sigma_release * eps * draw()).abs()
        close_steps = (self.close_steps + torch.round(self.sigma_close_steps * eps * draw())).clamp(2, 10)
        speed = self.speed * (1 + self.sigma_speed * eps * draw()).clamp(0.5, 1.6)

        grasp = torch.cat([own[..., :2] + grasp_off, (own[..., 2] + grasp_dz)[..., None]], -1)
        pregrasp = grasp.clone()
        pregrasp[..., 2] = own[..., 2] + self.pregrasp_height

        # corner-to-tool offset: observed while holding, planned (grasp - corner) otherwise
        offset = torch.where(holding[..., None], tool - held_pos, grasp - own)
        corner_now = torch.where(holding[..., None], held_pos, own)
        carry_xy = target[..., :2] + overshoot  # where the corner should land
        tool_carry = torch.cat([carry_xy + offset[..., :2], fold_h[..., None]], -1)
        tool_lower = torch.cat([carry_xy + offset[..., :2], (target[..., 2] + offset[..., 2] + release_dz)[..., None]], -1)
        lift_xy = corner_now[..., :2] + 0.3 * (carry_xy - corner_now[..., :2]) + offset[..., :2]
        tool_lift = torch.cat([lift_xy, fold_h[..., None]], -1)
        return _Plan(
            grasp=grasp,
            pregrasp=pregrasp,
            tool_lift=tool_lift,
            tool_carry=tool_carry,
            tool_lower=tool_lower,
            corner_now=corner_now,
            carry_xy=carry_xy,
            fold_h=fold_h,
            close_steps=close_steps,
            speed=speed,
        )

    def _phase(self, scene: _Scene, plan: _Plan) -> torch.Tensor:
        """Each sample's and arm's phase ``[b, n, 2]``, read off the observation (the machine keeps no memory)."""
        tool, holding, g_meas, grasp, tool_lower, fold_h = (
            scene.tool,
            scene.holding,
            scene.g_meas,
            plan.grasp,
            plan.tool_lower,
            plan.fold_h,
        )
        d_corner = (plan.corner_now[..., :2] - plan.carry_xy).norm(dim=-1)
        past_half = (plan.corner_now[..., 1] - scene.target[..., 1]) > -0.5 * scene.length
        folded = (scene.own - scene.target).norm(dim=-1) < self.folded_tol
        opened = g_meas > 0.6
        closed = g_meas < 0.3
        xy_err = (tool[..., :2] - grasp[..., :2]).norm(dim=-1)
        at_grasp = (xy_err < 0.008) & ((tool[..., 2] - grasp[..., 2]).abs() < 0.008)

        phase = torch.full(holding.shape, APPROACH, dtype=torch.long)
        setp = lambda mask, p: torch.where(mask, torch.full_like(phase, p), phase)  # noqa: E731
        free = ~holding
        phase = setp(free & opened & (xy_err < 0.01), DESCEND)
        phase = setp(free & ~closed & at_grasp, CLOSE)
        phase = setp(free & closed, REOPEN)
        phase = setp(free & folded & (opened | closed), RETREAT)
        phase = setp(holding & ~past_half & (tool[..., 2] < fold_h - 0.015), LIFT)
        phase = setp(holding & ~past_half & (tool[..., 2] >= fold_h - 0.015), CARRY)
        phase = setp(holding & past_half & (d_corner > 0.025), CARRY)
        phase = setp(holding & past_half & (d_corner <= 0.025), LOWER)
        return setp(holding & past_half & (d_corner <= 0.025) & (tool[..., 2] < tool_lower[..., 2] + 0.003), RELEASE)

    def _rollout(self, scene: _Scene, plan: _Plan, phase: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk: the phase machine run ahead ``chunk_len`` steps on a virtual tool (bounded speed,
        phase advanced on arrival); tool positions ``[b,n,T,2,3]`` and openings ``[b,n,T,2]``."""
        pos = scene.tool.clone()
        grip = scene.g_meas.clone()
        hold = torch.zeros(phase.shape, dtype=torch.float64)
        # a close in progress continues from the measured opening
        hold = torch.where(phase == CLOSE, (1 - scene.g_meas.clamp(0, 1)) * plan.close_steps, hold)
        reopen_goal = torch.cat([pos[..., :2], (scene.own[..., 2] + self.pregrasp_height)[..., None]], -1)
        retreat_goal = torch.cat([pos[..., :2], torch.full_like(pos[..., :1], self.retreat_height)], -1)
        out_pos, out_grip = [], []
        for _ in range(self.chunk_len):
            goal = plan.pregrasp
            for p, g in (
                (DESCEND, plan.grasp),
                (CLOSE, pos),
                (REOPEN, reopen_goal),
                (LIFT, plan.tool_lift),
                (CARRY, plan.tool_carry),
                (LOWER, plan.tool_lower),
                (RELEASE, pos),
                (RETREAT, retreat_goal),
            ):
                goal = torch.where((phase == p)[..., None], g, goal)
            delta = goal - pos
            dist = delta.norm(dim=-1, keepdim=True)
            step = torch.minimum(plan.speed[..., None], dist)
            pos = pos + delta / dist.clamp_min(1e-9) * step
            arrived = (goal - pos).norm(dim=-1) < 1e-3
            low_enough = pos[..., 2] < plan.tool_lower[..., 2] + 0.003
            hold = torch.where((phase == CLOSE) | (phase == RELEASE), hold + 1, hold)
            grip = self._grip(phase, grip, hold, plan.close_steps)
            nxt = self._next_phase(phase, arrived, low_enough, hold, plan.close_steps)
            hold = torch.where((nxt != phase) & ((nxt == CLOSE) | (nxt == RELEASE)), torch.zeros_like(hold), hold)
            phase = nxt
            out_pos.append(pos)
            out_grip.append(grip)
        return torch.stack(out_pos, 2), torch.stack(out_grip, 2)

    @staticmethod
    def _grip(phase: torch.Tensor, grip: torch.Tensor, hold: torch.Tensor, close_steps: torch.Tensor) -> torch.Tensor:
        """The commanded opening in each phase: open, ramping closed over ``close_steps``, or closed."""
        grip = torch.where(
            (phase <= DESCEND) | (phase == REOPEN) | (phase == RELEASE) | (phase == RETREAT), torch.ones_like(grip), grip
        )
        grip = torch.where(phase == CLOSE, (1 - hold / close_steps).clamp_min(0.0), grip)
        return torch.where((phase >= LIFT) & (phase <= LOWER), torch.zeros_like(grip), grip)

    def _next_phase(
        self, phase: torch.Tensor, arrived: torch.Tensor, low_enough: torch.Tensor, hold: torch.Tensor, close_steps: torch.Tensor
    ) -> torch.Tensor:
        """The phase after one virtual step: each phase's exit condition met, the next phase."""
        nxt = phase.clone()
        nxt = torch.where((phase == APPROACH) & arrived, DESCEND, nxt)
        nxt = torch.where((phase == DESCEND) & arrived, CLOSE, nxt)
        nxt = torch.where((phase == CLOSE) & (hold >= close_steps + 2), LIFT, nxt)
        nxt = torch.where((phase == REOPEN) & arrived, APPROACH, nxt)
        nxt = torch.where((phase == LIFT) & arrived, CARRY, nxt)
        nxt = torch.where((phase == CARRY) & arrived, LOWER, nxt)
        nxt = torch.where((phase == LOWER) & (arrived | low_enough), RELEASE, nxt)
        return torch.where((phase == RELEASE) & (hold >= self.release_steps), RETREAT, nxt)

    def _assemble_both(self, pose: torch.Tensor, pos_w: torch.Tensor, grip: torch.Tensor) -> torch.Tensor:
        """World tool positions ``[b,n,T,2,3]`` (tools pointing down) and openings to 16D camera-frame chunks."""
        rot = tool_down_rotation(torch.zeros(pos_w.shape[:-1], dtype=torch.float64))
        pos_c, quat_c = world_pose_to_camera(self.r_wc, self.o_wc, pos_w, rot)
        chunk = torch.cat([pos_c, quat_c, grip[..., None]], -1).flatten(-2)  # [b,n,T,16]
        ref = pose[:, None, :].expand(-1, chunk.shape[1], -1)
        return make_pose_continuous(chunk, dim=-2, reference=ref).to(torch.float32)
