"""Batched receding-horizon rollouts that record whole episodes at step and decision level.

Every ``replan_every`` steps (or when its chunk runs out) a slot asks the policy for a chunk
``[T, D]`` and executes its first ``k`` steps, one per control step, through the env's
pose-to-joint transform. The policy is called once per decision step for all slots deciding
together. When a slot's episode ends, its rows are cut out and handed to ``on_episode``, and
the slot starts the next episode spec, so all slots stay busy.

Why not torchrl's collectors and ``MultiStepActorWrapper``: they deliver fixed-size frame
batches, while our unit of commit is a whole episode with decision-level rows (the full sampled
chunk, its executed length, per-decision diagnostics, the simulator state for branching).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict

from rl import keys
from rl.data.decisions import decision_rows
from rl.data.returns import discounted_return_to_go
from rl.data.rollout_slots import Slots
from rl.envs.env import TaskEnv
from rl.envs.gym_env import GymTaskEnv
from rl.envs.registry import task_class
from rl.envs.specs import check_start_echo
from rl.seeding import mix

OBS_NAMES = ("state", "pose", "joints")  # recorded where the env observes them (gym envs: state only)


@dataclass
class EpisodeSpec:
    """Which episode to run: its id, the variant and seed of its initial state, and optionally
    a saved simulator state to start from instead (branched evaluation)."""

    episode: int
    variant: int
    seed: int
    state: np.ndarray | None = None
    first_chunk: torch.Tensor | None = None  # [T, D]: execute this chunk at the first decision
    #: keys the policy's noise in place of ``episode`` (``None``: the episode id). Branched
    #: rollouts of one state give it one value per replicate for all candidates, so candidates
    #: meet the same continuation noise (common random numbers).
    noise_key: int | None = None


def _noise_id(spec: EpisodeSpec) -> int:
    return spec.episode if spec.noise_key is None else int(spec.noise_key)


def episode_spec(task: str, variant_set: str, seed: int, episode: int) -> EpisodeSpec:
    """The fixed initial condition of episode ``episode`` of a run: its variant and seed come from
    ``SeedSequence([seed, episode])``, so they do not depend on which episodes ran before."""
    variants = task_class(task).variants(variant_set)
    s = np.random.SeedSequence([seed, episode]).generate_state(2)
    return EpisodeSpec(episode=episode, variant=variants[int(s[0]) % len(variants)].id, seed=int(s[1]))


@dataclass
class EpisodeRecord:
    """A finished episode: its rows, its outcome, and the digest of the state it started from.

    ``episode_return`` is the undiscounted sum of rewards (the environment's own scale, as
    gymnasium and SB3 report returns); ``discounted_return`` is ``sum_t gamma^t r_t``, the
    return-to-go at ``t = 0``.
    """

    episode: int
    variant: int
    success: bool
    steps: TensorDict
    decisions: TensorDict
    episode_return: float
    discounted_return: float = 0.0
    start_digest: str = ""
    extras: dict = field(default_factory=dict)


def start_digest(env, slot: int) -> str:
    """A digest of slot ``slot``'s current simulator state (a gym env without one: of its observation).

    Two episodes started from the same state have the same digest; evaluation compares them
    across arms instead of assuming that equal seeds gave equal starts.
    """
    base = _task_env(env)
    if getattr(base, "supports_sim_state", True):
        return state_digest(base.get_state(slot))
    data = np.ascontiguousarray(base.observation()[keys.STATE][slot].numpy())
    return hashlib.sha256(data.tobytes()).hexdigest()[:16]


def state_digest(state: np.ndarray) -> str:
    """The digest of a simulator state vector (``TaskSim.get_state()``), as :func:`start_digest` records it."""
    return hashlib.sha256(np.ascontiguousarray(state, dtype=np.float64).tobytes()).hexdigest()[:16]


def _task_env(env) -> TaskEnv | GymTaskEnv:
    base = getattr(env, "base_env", env)
    if not isinstance(base, (TaskEnv, GymTaskEnv)):
        raise TypeError(f"rollouts need a TaskEnv (optionally transformed) or a GymTaskEnv, got {type(base).__name__}")
    return base


class RolloutRunner:
    """Runs episode specs on a batched env with a chunk policy.

    ``policy.sample(obs, 1)`` is called with the observations of the deciding slots. If the
    policy exposes ``last_decision_info`` (a TensorDict with the deciding slots' batch size)
    after sampling, its entries are recorded in the decision rows (rerankers use this for their
    diagnostics).

    With ``align_decisions``, a slot whose episode ended starts its next episode only at the
    next global step that is a multiple of ``replan_every`` (it is held, without physics, until
    then), so every slot decides at the same steps and the policy is called once per
    ``replan_every`` steps for the whole batch instead of about once per step for scattered
    subsets. Episodes themselves are unchanged (same specs, same decision rule); a policy call
    costs milliseconds whatever its batch, so this is what lets collection keep up with the
    physics, at the price of a slot idling ``replan_every / 2`` steps per episode on average.
    Slots with no episode left are held too (``"step_mask"``, see :mod:`rl.envs.env`).

    Every reset asks for the spec's seed and variant and checks the env's echo of them
    (:func:`rl.envs.specs.check_start_echo`): an env that ignored the request raises before a
    step is taken. At each decision the observation handed to the policy carries
    ``"noise_seed"`` = ``mix(noise_seed, episode, seed, t)`` per row (:mod:`rl.policies.noise`;
    a spec's ``noise_key``, where set, in place of ``episode``), so an episode's draws depend on its spec and ``noise_seed`` alone, not on the batch it ran in:
    resumed collections, other worker counts and other backends record the same episodes.
    ``noise_seed=None`` leaves the policy to its own generator.
    """

    def __init__(
        self,
        env,
        policy,
        replan_every: int = 8,
        gamma: float = 0.99,
        record_sim_state: bool = True,
        align_decisions: bool = False,
        noise_seed: int | None = 0,
    ):
        self.env = env
        self.noise_seed = None if noise_seed is None else int(noise_seed)
        self.align_decisions = bool(align_decisions)
        self.task_env = _task_env(env)
        self.policy = policy
        self.replan_every = int(replan_every)
        self.gamma = float(gamma)
        # envs without simulator state (a GymTaskEnv of a non-MuJoCo gym env) record none
        self.record_sim_state = record_sim_state and getattr(self.task_env, "supports_sim_state", True)
        if self.replan_every < 1:
            raise ValueError(f"replan_every must be >= 1, got {replan_every}")
        #: the policy reads each deciding slot's simulator state ("sim_state") from its observation
        self.policy_reads_state = bool(getattr(policy, "reads_sim_state", False))
        if self.policy_reads_state and not getattr(self.task_env, "supports_sim_state", True):
            raise ValueError(f"{type(policy).__name__} plans from the simulator state, which this env does not expose")
        if self.replan_every > policy.chunk_len:
            raise ValueError(f"replan_every={replan_every} exceeds the policy's chunk length {policy.chunk_len}")
        self.env_steps = 0

    def run(self, specs: Iterable[EpisodeSpec], on_episode: Callable[[EpisodeRecord], None]) -> None:
        """Run every spec, handing each finished episode to ``on_episode``."""
        for rec in self.episodes(specs):
            on_episode(rec)

    def episodes(self, specs: Iterable[EpisodeSpec]) -> Iterator[EpisodeRecord]:
        """Run every spec, yielding each episode as it finishes (in order of finishing)."""
        env, tenv = self.env, self.task_env
        b = tenv.num_envs
        slots = Slots.of(iter(specs), b, ring=tenv.task_cls.max_steps + 2)
        self._start(slots, list(range(b)))
        self.policy.reset(b)
        obs = tenv.observation()
        obs_names = [k for k in OBS_NAMES if k in obs[keys.OBS].keys()]
        pose_space = hasattr(env, "transform")
        k_align = self.replan_every
        waiting: list[int] = []  # align_decisions: ended slots waiting for the next aligned step
        while True:
            if waiting:
                if slots.idle():  # nothing in flight: skip straight to the aligned step
                    slots.g = -(-slots.g // k_align) * k_align
                if slots.g % k_align == 0:
                    self._start(slots, waiting)
                    waiting = []
                    obs = tenv.observation()
            if slots.idle():
                break
            active = slots.active()
            deciding = [i for i in active if slots.chunk_pos[i] >= self.replan_every]
            if deciding:
                self._decide(slots, obs, deciding)
            td, target = self._action(slots, obs, obs_names, pose_space)
            nxt = env.step(td).get("next")
            self._record_step(slots, obs, nxt, obs_names, target)
            slots.g += 1
            self.env_steps += len(active)
            slots.chunk_pos[active] += 1
            slots.t[active] += 1
            obs = nxt.select(keys.OBS)
            done_mask = nxt["done"].reshape(b).numpy()
            done_slots = [i for i in active if done_mask[i]]
            for i in done_slots:
                yield self._finish(slots.spec[i], slots.cut(i), slots.decisions[i], slots.digest[i])
            if done_slots and self.align_decisions:
                for i in done_slots:
                    slots.spec[i] = None  # held until the next aligned step
                waiting.extend(done_slots)
            elif done_slots:
                self._start(slots, done_slots)
                obs = tenv.observation()

    # ------------------------------------------------------------------ the steps of a rollout
    def _start(self, slots: Slots[EpisodeSpec], which: list[int]) -> list[int]:
        """Give each slot of ``which`` the next spec (``None`` once they run out) and reset the slots that
        got one, in one env reset whose echo is checked; returns those slots."""
        tenv = self.task_env
        started = []
        for i in which:
            spec = next(slots.queue, None)
            slots.spec[i] = spec
            slots.decisions[i] = []
            slots.t[i] = 0
            slots.g0[i] = slots.g
            slots.chunk_pos[i] = self.replan_every  # forces a decision
            if spec is not None:
                started.append(i)
        if started:
            b = tenv.num_envs
            mask = torch.zeros(b, 1, dtype=torch.bool)
            mask[started] = True
            seeds = torch.tensor([s.seed if s else 0 for s in slots.spec], dtype=torch.int64)
            variants = torch.tensor([s.variant if s else tenv.variants[0].id for s in slots.spec], dtype=torch.int64)
            request = TensorDict({keys.RESET: mask, keys.RESET_SEED: seeds, keys.RESET_VARIANT: variants}, batch_size=[b])
            check_start_echo(self.env.reset(request), started, seeds, variants)
            for i in started:
                if slots.spec[i].state is not None:
                    tenv.set_state(i, slots.spec[i].state)
                slots.digest[i] = start_digest(self.env, i)
        return started

    def _decide(self, slots: Slots[EpisodeSpec], obs: TensorDict, deciding: list[int]) -> None:
        """One policy call for the deciding slots: their new chunks (a spec's ``first_chunk`` at its first
        decision) and a decision row each."""
        tenv = self.task_env
        sub = obs[deciding] if len(deciding) < tenv.num_envs else obs
        states = None
        if self.record_sim_state or self.policy_reads_state:
            states = {i: torch.as_tensor(tenv.get_state(i)) for i in deciding}
        if self.policy_reads_state:  # a policy that plans from the simulator (rl.policies.lookahead)
            sub = sub.copy()
            sub.set(keys.SIM_STATE, torch.stack([states[i] for i in deciding]))
        if self.noise_seed is not None:
            sub = sub.copy()
            sub.set(
                keys.NOISE_SEED,
                torch.tensor(
                    [mix(self.noise_seed, _noise_id(slots.spec[i]), slots.spec[i].seed, int(slots.t[i])) for i in deciding],
                    dtype=torch.int64,
                ),
            )
        new = self.policy.sample(sub, 1)[:, 0]
        info = getattr(self.policy, "last_decision_info", None)
        if slots.chunk is None:
            slots.chunk = torch.zeros(tenv.num_envs, *new.shape[1:])
        new = new.clone()  # the decision rows keep views of it
        for j, i in enumerate(deciding):
            spec = slots.spec[i]
            if slots.t[i] == 0 and spec.first_chunk is not None:
                new[j] = spec.first_chunk.to(new.dtype)
        slots.chunk[deciding] = new
        slots.chunk_pos[deciding] = 0
        for j, i in enumerate(deciding):
            row = {keys.CHUNK: new[j], keys.DECISION_T: int(slots.t[i])}
            if info is not None:
                row[keys.DECISION_INFO] = info[j]
            if self.record_sim_state:
                row[keys.SIM_STATE] = states[i]
            slots.decisions[i].append(row)

    def _action(
        self, slots: Slots[EpisodeSpec], obs: TensorDict, obs_names: list[str], pose_space: bool
    ) -> tuple[TensorDict, torch.Tensor]:
        """This step's input to ``env.step`` and its targets ``[B, D]``: each slot's next chunk step, a
        slot without an episode holding still (its current pose or joints, and masked out)."""
        b = self.task_env.num_envs
        chunk = slots.chunk
        idx = torch.as_tensor(slots.chunk_pos.clip(0, chunk.shape[1] - 1))
        target = chunk[torch.arange(b), idx]
        inactive = [i for i in range(b) if slots.spec[i] is None]
        td = obs.copy()
        if chunk.shape[-1] == keys.POSE_DIM and pose_space:
            if inactive:
                target[inactive] = obs[keys.POSE][inactive]
            td.set(keys.POSE_ACTION, target)
        else:
            if inactive and "joints" in obs_names:  # (a GymTaskEnv ignores finished slots' actions)
                target[inactive] = obs[keys.JOINTS][inactive]
            td.set(keys.ACTION, target)
        if inactive:  # no episode left for these slots: hold them (no physics, no DIK)
            held = torch.ones(b, 1, dtype=torch.bool)
            held[inactive] = False
            td.set(keys.STEP_MASK, held)
        return td, target

    def _record_step(
        self, slots: Slots[EpisodeSpec], obs: TensorDict, nxt: TensorDict, obs_names: list[str], target: torch.Tensor
    ) -> None:
        """The step's batch-wide columns into the ring buffers (the step rows of every slot at once)."""
        for name in obs_names:
            slots.record("obs." + name, obs[keys.OBS, name])
            slots.record("next.obs." + name, nxt[keys.OBS, name])
        slots.record(keys.TARGET, target)
        for name in ("reward", "done", "terminated", "truncated", "success"):
            slots.record("next." + name, nxt[name])
        for name in (keys.JOINT_COMMAND, keys.DIK_POSITION_ERROR, keys.DIK_ORIENTATION_ERROR):
            if name in nxt.keys():
                slots.record(name, nxt[name])

    # ------------------------------------------------------------------ episode assembly
    def _finish(self, spec: EpisodeSpec, cut: dict[str, torch.Tensor], decisions: list[dict], digest: str) -> EpisodeRecord:
        n = cut[keys.TARGET].shape[0]
        obs_of = lambda prefix: TensorDict({k: cut[f"{prefix}.{k}"] for k in OBS_NAMES if f"{prefix}.{k}" in cut}, batch_size=[n])  # noqa: E731
        nxt = TensorDict(
            {
                keys.OBS: obs_of("next.obs"),
                **{k: cut["next." + k] for k in ("reward", "done", "terminated", "truncated", "success")},
            },
            batch_size=[n],
        )
        rewards = nxt["reward"].reshape(n)
        rtg = discounted_return_to_go(rewards, self.gamma)
        success = bool(nxt["success"].any())
        ep = torch.full((n,), spec.episode, dtype=torch.int64)
        steps = TensorDict(
            {
                keys.OBS: obs_of("obs"),
                keys.TARGET: cut[keys.TARGET],
                keys.ACTION: cut[keys.JOINT_COMMAND] if keys.JOINT_COMMAND in cut else cut[keys.TARGET],
                "next": nxt,
                keys.EPISODE: ep,
                keys.STEP: torch.arange(n, dtype=torch.int64),
                keys.VARIANT: torch.full((n,), spec.variant, dtype=torch.int64),
                keys.RETURN_TO_GO: rtg,
            },
            batch_size=[n],
        )
        if keys.DIK_POSITION_ERROR in cut:
            steps.set(keys.DIK_POSITION_ERROR, cut[keys.DIK_POSITION_ERROR])
            steps.set(keys.DIK_ORIENTATION_ERROR, cut[keys.DIK_ORIENTATION_ERROR])
        extras = {
            name: torch.stack([d[name] for d in decisions])
            for name in (keys.SIM_STATE, keys.DECISION_INFO)
            if decisions and name in decisions[0]
        }
        dec = decision_rows(
            obs_of("obs"),
            nxt[keys.OBS],
            rewards,
            nxt["terminated"].reshape(n),
            rtg,
            [d[keys.DECISION_T] for d in decisions],
            torch.stack([d[keys.CHUNK] for d in decisions]),
            success=success,
            episode=spec.episode,
            variant=spec.variant,
            gamma=self.gamma,
            extras=extras,
        )
        return EpisodeRecord(
            spec.episode,
            spec.variant,
            success,
            steps,
            dec,
            episode_return=float(rewards.double().sum()),
            discounted_return=float(rtg[0]) if n else 0.0,
            start_digest=digest,
        )
