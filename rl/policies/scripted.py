"""Scripted stochastic chunk policies, one per task.

Each is a Markov phase machine read off the observation (no memory), so a critic can judge its
chunks from the state alone. At every decision it draws, per sample, the parameters that decide
success: grasp offsets, heights, yaw and timing, scaled by ``noise``. A chunk is a short
kinematic rollout of the phase machine: a virtual tool moves towards the current waypoint at a
bounded speed and advances phase on arrival, so one chunk can cover "descend, close, lift".

All samples of all environments are generated at once as tensors ``[B, n, ...]``.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.envs.lift_cube import LiftCubeSim
from rl.envs.reach import ReachSim
from rl.policies.scripted_base import ScriptedBase, state_block
from rl.policies.scripted_fold import ScriptedFoldTowel


class ScriptedReach(ScriptedBase):
    """Moves the left tool towards the target plus a per-sample offset (std 1.5 cm × noise)."""

    task_name = "reach"

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        self._check_obs(obs, ReachSim.state_dim())
        b = obs.batch_size[0]
        target = state_block(ReachSim, obs[keys.STATE].to(torch.float64), "target")[:, None].expand(b, n, 3)
        goal = target + 0.015 * self.noise * self._noise(obs).randn(n, 3, dtype=torch.float64)
        tool = self._tool_world(obs)[:, None].expand(b, n, 3)
        steps = torch.arange(1, self.chunk_len + 1, dtype=torch.float64)
        delta = goal - tool
        dist = delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        travel = torch.minimum(steps[None, None, :, None] * self.speed, dist[..., None, :])
        pos = tool[..., None, :] + delta[..., None, :] / dist[..., None, :] * travel
        yaw = torch.zeros(b, n, self.chunk_len, dtype=torch.float64)
        grip = torch.ones_like(yaw)
        return self._assemble(obs, pos, yaw, grip)


# lift_cube phases
APPROACH, DESCEND, CLOSE, LIFT = 0, 1, 2, 3


class ScriptedLiftCube(ScriptedBase):
    """Approach above the cube, descend, close, lift; noise in grasp offset, height, yaw, timing."""

    task_name = "lift_cube"
    pregrasp_height = 0.05
    lift_height = 0.08
    close_steps = 6
    # Every approach commits to the grasp it drew (the radius exceeds any drawn offset), and it
    # commits as soon as the tool reaches the pre-grasp height, i.e. at the end of the decision
    # that approached. A smaller radius let far draws "retry" unseen at the next decision, so
    # the approaching chunk's offsets no longer decided the outcome (held-out AUROC 0.53 at t=0).
    commit_radius = 0.10
    #: the grasp commits once the tool is within this height above the pre-grasp (m)
    commit_height_margin = 0.01
    # The approach to the pre-grasp fits inside the executed part of one chunk, so the decision
    # that approaches is the one that commits to the grasp (and its value is visible in it).
    approach_speed = 0.014
    #: standard deviations at noise=1: grasp xy offset (m), grasp height (m), yaw (rad),
    #: close duration (steps), speed (fraction)
    noise_scales = {"xy": 0.022, "z": 0.0136, "yaw": 0.68, "close": 5.4, "speed": 0.68}

    def _tool_yaw(self, obs: TensorDictBase) -> torch.Tensor:
        """Yaw about world z of the left tool's jaw axis (local x)."""
        from rl.robot.pose import quat_to_matrix

        r_c = quat_to_matrix(obs[keys.POSE][:, 3:7].to(torch.float64))
        x_w = torch.as_tensor(self.r_wc, dtype=torch.float64) @ r_c[..., :, 0:1]
        return torch.atan2(x_w[:, 1, 0], x_w[:, 0, 0])

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        self._check_obs(obs, LiftCubeSim.state_dim())
        state = obs[keys.STATE].to(torch.float64)
        b, T = state.shape[0], self.chunk_len
        cube = state_block(LiftCubeSim, state, "cube_pos")[:, None].expand(b, n, 3)
        cq = state_block(LiftCubeSim, state, "cube_quat")
        h = state_block(LiftCubeSim, state, "cube_half_size")[:, None].expand(b, n, 1)[..., 0]
        cube_yaw = 2 * torch.atan2(cq[:, 3], cq[:, 0])
        yaw0 = torch.remainder(cube_yaw + math.pi / 4, math.pi / 2) - math.pi / 4  # nearest face pair
        tool = self._tool_world(obs)[:, None].expand(b, n, 3)
        grip_meas = obs[keys.POSE][:, 7].to(torch.float64)[:, None].expand(b, n)
        above = self._committed(tool, cube)
        waypoints, yaw, close_steps, speed = self._plan(obs, n, cube, tool, yaw0, above)
        closed = grip_meas < 0.6
        holding = closed & ((cube - tool).norm(dim=-1) < h + 0.015)
        phase = self._phase(tool, waypoints[1], above, closed, holding)
        grip = torch.where(closed & ~holding, torch.ones_like(grip_meas), grip_meas).clone()
        pos_t, grip_t = self._rollout(tool.clone(), grip, phase, waypoints, close_steps, speed)
        yaw_t = yaw[..., None].expand(b, n, T)
        return self._assemble(obs, pos_t, yaw_t, grip_t)

    def _committed(self, tool: torch.Tensor, cube: torch.Tensor) -> torch.Tensor:
        """``[B, n]``: where the tool has reached the pre-grasp band above the cube, so the grasp is committed."""
        # Committed descent: once the tool is within commit_radius of the cube and has reached
        # the pre-grasp height, the grasp point is the tool's own xy and yaw, not a fresh draw.
        # The approach chunk's offsets then decide the grasp, so what a chunk does is visible in
        # (state, chunk), as with a real policy that commits to a grasp, and a critic can judge it.
        xy_to_cube = (tool[..., :2] - cube[..., :2]).norm(dim=-1)
        return (xy_to_cube < self.commit_radius) & (
            tool[..., 2] < cube[..., 2] + self.pregrasp_height + self.commit_height_margin
        )

    def _plan(
        self, obs: TensorDictBase, n: int, cube: torch.Tensor, tool: torch.Tensor, yaw0: torch.Tensor, above: torch.Tensor
    ) -> tuple:
        """The per-sample draws that decide success, and the waypoints (pre-grasp, grasp, lift) they place."""
        b = tool.shape[0]
        # per-sample parameters that decide success. Noise enters only where a grasp is planned
        # (the approach); a committed grasp is executed as planned.
        ns = self.noise_scales
        e = self.noise * (~above).to(torch.float64)
        rng, f64 = self._noise(obs), torch.float64
        offset_xy = ns["xy"] * e[..., None] * rng.randn(n, 2, dtype=f64)
        offset_z = ns["z"] * e * rng.randn(n, dtype=f64)
        yaw = yaw0[:, None] + ns["yaw"] * e * rng.randn(n, dtype=f64)
        close_steps = (self.close_steps + torch.round(ns["close"] * e * rng.randn(n, dtype=f64))).clamp(2, 12)
        speed = self.speed * (1 + ns["speed"] * e * rng.randn(n, dtype=f64)).clamp(0.5, 1.6)

        tool_yaw = self._tool_yaw(obs)[:, None].expand(b, n)
        approach_xy = cube[..., :2] + offset_xy
        grasp_xy = torch.where(above[..., None], tool[..., :2], approach_xy)
        yaw = torch.where(above, tool_yaw, yaw)
        grasp = torch.cat([grasp_xy, (cube[..., 2] + offset_z).clamp_min(0.008)[..., None]], -1)
        pregrasp = grasp.clone()
        pregrasp[..., 2] = cube[..., 2] + self.pregrasp_height
        lift = grasp.clone()
        lift[..., 2] = cube[..., 2] + self.lift_height
        return (pregrasp, grasp, lift), yaw, close_steps, speed

    @staticmethod
    def _phase(
        tool: torch.Tensor, grasp: torch.Tensor, above: torch.Tensor, closed: torch.Tensor, holding: torch.Tensor
    ) -> torch.Tensor:
        """``[B, n]``: each sample's phase, read off the observation (the policy keeps no memory)."""
        at_grasp = above & ((tool[..., 2] - grasp[..., 2]).abs() < 0.008)
        phase = torch.full(above.shape, APPROACH, dtype=torch.long)
        phase = torch.where(~closed & above, torch.full_like(phase, DESCEND), phase)
        phase = torch.where(~closed & at_grasp, torch.full_like(phase, CLOSE), phase)
        return torch.where(holding, torch.full_like(phase, LIFT), phase)

    def _rollout(
        self,
        pos: torch.Tensor,
        grip: torch.Tensor,
        phase: torch.Tensor,
        waypoints: tuple,
        close_steps: torch.Tensor,
        speed: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk: the phase machine run ahead on a virtual tool, ``[B, n, T, 3]`` positions and ``[B, n, T]`` grip."""
        pregrasp, grasp, lift = waypoints
        hold = torch.zeros(phase.shape, dtype=torch.float64)
        out_pos, out_grip = [], []
        for _ in range(self.chunk_len):
            goal = torch.where((phase == APPROACH)[..., None], pregrasp, grasp)
            goal = torch.where((phase == LIFT)[..., None], lift, goal)
            delta = goal - pos
            dist = delta.norm(dim=-1, keepdim=True)
            v = torch.where(phase == APPROACH, speed * (self.approach_speed / self.speed), speed)
            step = torch.minimum(v[..., None], dist)
            moving = (phase != CLOSE)[..., None]
            pos = torch.where(moving, pos + delta / dist.clamp_min(1e-9) * step, pos)
            arrived = (goal - pos).norm(dim=-1) < 1e-3
            # gripper: open while approaching, ramp closed over close_steps, stay closed
            grip = torch.where(phase <= DESCEND, torch.ones_like(grip), grip)
            hold = torch.where(phase == CLOSE, hold + 1, hold)
            grip = torch.where(phase == CLOSE, (1 - hold / close_steps).clamp_min(0.0), grip)
            grip = torch.where(phase == LIFT, torch.zeros_like(grip), grip)
            nxt = phase.clone()
            nxt = torch.where((phase == APPROACH) & arrived, DESCEND, nxt)
            nxt = torch.where((phase == DESCEND) & arrived, CLOSE, nxt)
            nxt = torch.where((phase == CLOSE) & (hold >= close_steps + 2), LIFT, nxt)
            phase = nxt
            out_pos.append(pos)
            out_grip.append(grip)
        return torch.stack(out_pos, -2), torch.stack(out_grip, -1)


SCRIPTED: dict[str, type[ScriptedBase]] = {"reach": ScriptedReach, "lift_cube": ScriptedLiftCube, "fold_towel": ScriptedFoldTowel}


def make_scripted(task_name: str, noise: float = 1.0, seed: int = 0, chunk_len: int = 16, **kw) -> ScriptedBase:
    """The scripted chunk policy of a task (Meta-World's: its expert run ahead, :mod:`rl.policies.lookahead`)."""
    if str(task_name).split(":")[0] == "metaworld":
        from rl.policies.lookahead import metaworld_expert

        task_id = kw.pop("task_id", None) or (task_name.split(":", 1)[1] if ":" in task_name else None)
        return metaworld_expert(task_id=task_id, noise=noise, chunk_len=chunk_len, seed=seed, **kw)
    kw.pop("task_id", None)  # the robot tasks' scripted policies are one per task name
    if kw.pop("noise_hold", None) not in (None, 1):
        raise ValueError(
            "policy.noise_hold applies to Meta-World's experts (task=metaworld); the robot tasks' "
            "scripted policies draw their noise per plan (rl.policies.scripted)"
        )
    if task_name not in SCRIPTED:
        raise ValueError(f"no scripted policy for task {task_name!r}; available: {sorted(SCRIPTED)}")
    return SCRIPTED[task_name](noise=noise, chunk_len=chunk_len, seed=seed, **kw)
