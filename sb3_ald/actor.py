"""One actor at batch 1: its own env and its own copy of the acting model (the paper's figure 2).

An actor process or a Ray actor runs an :class:`ActorLoop`: it steps its env ``n_steps`` at a time
and returns a :class:`Trajectory` of numpy arrays (cheap to pickle), which the main process turns
into the learner's :class:`~sb3_ald.buffers.TrajectoryBatch` with :func:`trajectory_batch`.
Parameters arrive as whole state dicts, tagged with a version, and are swapped in between
trajectories, never during one.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from stable_baselines3.common.monitor import Monitor

from sb3_ald.actor_runtimes import RuntimeFactory, make_runtime
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.distributions import env_actions
from sb3_ald.noise import HeldNoise
from sb3_ald.observations import (
    Obs,
    assign_obs,
    index_obs,
    map_obs,
    numpy_obs_zeros,
    obs_as_tensor,
    stack_obs,
    transposer,
)
from sb3_ald.policies import RecurrentSequencePolicy, cat_states, numpy_state, torch_state

__all__ = ["ActorLoop", "ActorSpec", "Trajectory", "numpy_state", "torch_state", "trajectory_batch"]


@dataclass(frozen=True)
class ActorSpec:
    """What an actor needs to build itself in another process: the env and the acting model."""

    env_spec: EnvSpec
    policy_class: type[RecurrentSequencePolicy]
    policy_kwargs: dict[str, Any]
    observation_space: spaces.Space
    action_space: spaces.Space
    n_steps: int
    runtime: str | RuntimeFactory = "auto"  # what acts: see sb3_ald.actor_runtimes
    noise_hold: int = 1  # env steps each Gaussian noise draw is held for: see sb3_ald.noise


@dataclass
class Trajectory:
    """``n_steps`` of one actor, with the observation and episode start that follow the last step."""

    actor_id: int
    version: int  # of the parameters that acted
    observations: Obs  # [T + 1, *obs], or a dict of those
    episode_starts: np.ndarray  # [T + 1]
    actions: np.ndarray  # [T, *action_shape], unclipped
    rewards: np.ndarray  # [T]
    terminations: np.ndarray  # [T]
    truncations: np.ndarray  # [T]
    truncation_values: np.ndarray  # [T], the actor's value of the final observation at a time limit
    behaviour_logits: np.ndarray  # [T, P], the action distribution's parameters
    initial_state: Any  # the actor's recurrent state before step 0, batch 1, as numpy arrays
    infos: list[dict[str, Any]]  # as a VecEnv gives them: terminal_observation, TimeLimit.truncated
    cpu_seconds: float  # the actor's CPU time for the T steps (acting and env)
    incarnation: int = 0  # which start of this actor id produced it (replacements count up)

    @property
    def n_steps(self) -> int:
        return len(self.actions)

    @property
    def dones(self) -> np.ndarray:
        return self.terminations | self.truncations


@dataclass
class ActorFailure:
    """An actor's last message: the error that ended it, and the env steps it took but never sent."""

    actor_id: int
    error: str
    lost_steps: int
    incarnation: int = 0


@dataclass
class ActorLoop:
    """An env and an acting model at batch 1, stepped ``n_steps`` at a time.

    ``policy`` holds the parameters (loaded whole between trajectories); ``runtime``, made from it
    by ``spec.runtime``, acts (:mod:`sb3_ald.actor_runtimes`).
    """

    spec: ActorSpec
    actor_id: int
    seed: int
    incarnation: int = 0
    version: int = field(default=-1, init=False)

    def __post_init__(self) -> None:
        th.manual_seed(self.seed)
        self.env = Monitor(gym.make(self.spec.env_spec))
        self.policy = self.spec.policy_class(
            self.spec.observation_space, self.spec.action_space, _no_schedule, **self.spec.policy_kwargs
        ).requires_grad_(False)
        self.policy.optimizer = None  # type: ignore[assignment]
        self.runtime = make_runtime(self.spec.runtime, self.policy, self.seed)
        # SB3 transposes channel-last images for the policy (VecTransposeImage); the actor does it here
        self._to_policy = transposer(self.env.observation_space, self.spec.observation_space)
        self._obs = self._policy_obs(self.env.reset(seed=self.seed)[0])
        self._start = True
        self._state = self.runtime.initial_state(1)
        hold = self.spec.noise_hold
        self._noise = HeldNoise(hold, self.policy.action_dist) if hold > 1 else None
        self.partial_steps = 0  # env steps of the trajectory under way

    def load(self, state_dict: dict[str, Any], version: int) -> None:
        """Swap in a whole state dict (between trajectories)."""
        # shared-memory tensors from a process pool, read-only numpy arrays from Ray (copied)
        tensors = {k: v if isinstance(v, th.Tensor) else th.tensor(v) for k, v in state_dict.items()}
        self.policy.load_state_dict(tensors)
        self.runtime.refresh()
        self.version = version

    def _policy_obs(self, obs: Obs) -> Obs:
        return obs if self._to_policy is None else self._to_policy(obs)

    def rollout(self, on_step: Callable[[], None] | None = None) -> Trajectory:
        """Step ``n_steps``; ``on_step`` runs after each env step (a shared step counter, say)."""
        steps, env, runtime = self.spec.n_steps, self.env, self.runtime
        dist = self.policy.action_dist
        obs_buf = numpy_obs_zeros(self.spec.observation_space, (steps + 1,))
        starts = np.zeros(steps + 1, np.float32)
        actions = np.zeros(
            (steps, *dist.action_shape), np.float32 if dist.action_dtype.is_floating_point else np.int64
        )
        rewards, truncation_values = np.zeros((2, steps), np.float32)
        terminations, truncations = np.zeros((2, steps), bool)
        logits_buf = np.zeros((steps, dist.n_params), np.float32)
        infos: list[dict[str, Any]] = []
        initial_state, state = numpy_state(self._state), self._state
        began = time.thread_time()
        self.partial_steps = 0
        start = np.ones(1, np.float32)
        for t in range(steps):
            assign_obs(obs_buf, t, self._obs)
            starts[t] = self._start
            logits, state = runtime.forward(
                index_obs(obs_buf, slice(t, t + 1)), state, start if self._start else None
            )
            action = self._sample(logits)
            env_action = env_actions(self.spec.action_space, action)
            obs, reward, terminated, truncated, info = env.step(
                env_action.item() if action.ndim == 0 else env_action
            )
            self.partial_steps += 1
            if on_step is not None:
                on_step()
            logits_buf[t], actions[t], rewards[t] = logits[0], action, reward
            terminations[t], truncations[t] = terminated, truncated and not terminated
            self._start = terminated or truncated
            if self._start:
                # as a VecEnv under SB3's VecTransposeImage gives it: in the policy's layout
                terminal = self._policy_obs(obs)
                info = {**info, "terminal_observation": terminal, "TimeLimit.truncated": truncations[t]}
                if truncations[t]:
                    final = map_obs(lambda x: np.asarray(x)[None], terminal)
                    truncation_values[t] = runtime.values(final, state)[0]
                obs, _ = env.reset()
            infos.append(info)
            self._obs = self._policy_obs(obs)
        assign_obs(obs_buf, steps, self._obs)
        starts[steps] = self._start
        self._state = state
        return Trajectory(
            self.actor_id,
            self.version,
            obs_buf,
            starts,
            actions,
            rewards,
            terminations,
            truncations,
            truncation_values,
            logits_buf,
            initial_state,
            infos,
            time.thread_time() - began,
            self.incarnation,
        )

    def _sample(self, logits: np.ndarray) -> np.ndarray:
        """The step's action for ``logits`` [1, P]: the runtime's draw, or with the noise held."""
        if self._noise is None:
            return self.runtime.sample(logits)[0]
        start = th.ones(1) if self._start else None
        return self._noise.sample(th.from_numpy(logits), start).numpy()[0]

    def failure(self) -> ActorFailure:
        """The message for the exception being handled."""
        return ActorFailure(self.actor_id, traceback.format_exc(), self.partial_steps, self.incarnation)

    def close(self) -> None:
        self.env.close()


def _no_schedule(_: float) -> float:
    return 0.0  # actors never step an optimizer


def trajectory_batch(trajectories: list[Trajectory], device: th.device) -> TrajectoryBatch:
    """Trajectories of distinct actors side by side, as the learner's time-major batch."""

    def stack(name: str, dtype: th.dtype | None = None) -> th.Tensor:
        array = np.stack([getattr(t, name) for t in trajectories], axis=1)
        return th.as_tensor(array, dtype=dtype, device=device)

    return TrajectoryBatch(
        observations=obs_as_tensor(stack_obs([t.observations for t in trajectories], 1), device),
        episode_starts=stack("episode_starts"),
        actions=stack("actions"),
        rewards=stack("rewards"),
        terminations=stack("terminations"),
        truncations=stack("truncations"),
        truncation_values=stack("truncation_values"),
        final_observations=obs_as_tensor(
            stack_obs([_final_observations(t) for t in trajectories], 1), device
        ),
        behaviour_logits=stack("behaviour_logits"),
        initial_state=cat_states([torch_state(t.initial_state, device) for t in trajectories]),
        env_ids=th.as_tensor([t.actor_id for t in trajectories]),
    )


def _final_observations(trajectory: Trajectory) -> Obs:
    """[T, *obs]: the final observation where a time limit cut the episode, zeros elsewhere."""
    final = map_obs(lambda x: np.zeros_like(x[:-1]), trajectory.observations)
    for t in np.flatnonzero(trajectory.truncations):
        assign_obs(final, t, trajectory.infos[t]["terminal_observation"])
    return final
