"""Batched acting: the acting copy steps a VecEnv for ``n_steps`` per env and returns one TrajectoryBatch.

It is the acting source of ``actors="vecenv"``, beside the actor pool's (:mod:`sb3_ald.acting.pool`). It
holds the acting copy's recurrent state from one rollout to the next; the envs' last observations, their
episode starts and the env-step count stay on the algorithm, where SB3 keeps them and its callbacks read
them.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import Published
from sb3_ald.distributions import env_actions
from sb3_ald.noise import HeldNoise
from sb3_ald.non_finite import NonFiniteWarning
from sb3_ald.observations import assign_obs, index_obs, obs_as_tensor, obs_zeros
from sb3_ald.policies import RecurrentSequencePolicy, index_state
from sb3_ald.stats import Throughput

ENV_DIED = (EOFError, BrokenPipeError, ConnectionResetError)  # what a dead env subprocess raises


class VecEnvActing:
    """The acting copy over a VecEnv, batched: one forward pass per step for every env.

    :param policy: the acting copy (its owner swaps in new parameters between rollouts).
    :param device: where the rollout's tensors go (the learner's device).
    :param non_finite: warns at the first NaN or inf reward or observation.
    :param noise_hold: env steps each Gaussian noise draw is held for (:mod:`sb3_ald.noise`; 1: a fresh
        draw each step).
    """

    def __init__(
        self,
        policy: RecurrentSequencePolicy,
        device: th.device,
        non_finite: NonFiniteWarning,
        noise_hold: int = 1,
    ) -> None:
        self.policy, self.device, self.non_finite = policy, device, non_finite
        self.noise = HeldNoise(noise_hold, policy.action_dist) if noise_hold > 1 else None
        self.time = Throughput()  # acting time and env steps (``time/actor_sps``)
        self.state: Any = None  # the acting copy's recurrent state over the envs, carried across rollouts

    def n_streams(self, env: VecEnv, n_actors: int) -> int:
        """One stream per env."""
        return env.num_envs

    def reset(self, n_streams: int) -> None:
        """Start every env's memory afresh."""
        self.state = self.policy.initial_acting_state(n_streams)

    def start(self, env: VecEnv, n_actors: int, published: Published) -> None:
        """Nothing to start: the envs are the algorithm's, and the acting copy is refreshed before each
        rollout."""

    def stop(self) -> None:
        """Nothing to stop: the envs outlive ``learn()`` (``close()`` closes them)."""

    def record(self, logger: Logger) -> None:
        logger.record("time/actor_sps", self.time.pop()[0])

    def state_dict(self) -> dict[str, Any]:
        noise = None if self.noise is None else self.noise.state_dict()
        return {"acting_state": self.state, "noise": noise}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.state = state["acting_state"]
        if self.noise is not None and state.get("noise") is not None:  # saved with the same noise_hold
            self.noise.load_state_dict(state["noise"])

    def collect(
        self, algo: OnPolicyAlgorithm, callback: BaseCallback, n_steps: int
    ) -> TrajectoryBatch | None:
        """Step the envs for ``n_steps``, firing the callbacks each step; None if one stopped training."""
        env, n_rollout_steps = algo.env, n_steps
        assert env is not None
        policy, device, n_envs = self.policy, self.device, env.num_envs
        dist, space = policy.action_dist, algo.observation_space
        observations = obs_zeros(space, (n_rollout_steps + 1, n_envs), device)
        episode_starts = th.zeros((n_rollout_steps + 1, n_envs), device=device)
        logits = th.zeros((n_rollout_steps, n_envs, dist.n_params), device=device)
        actions = th.zeros(
            (n_rollout_steps, n_envs, *dist.action_shape), dtype=dist.action_dtype, device=device
        )
        reward_buf, truncation_values = th.zeros((2, n_rollout_steps, n_envs))
        final_observations = obs_zeros(space, (n_rollout_steps, n_envs))
        done_buf, truncation_buf = np.zeros((2, n_rollout_steps, n_envs), dtype=bool)
        state = initial_state = self.state
        callback.on_rollout_start()
        acting_s = 0.0
        for t in range(n_rollout_steps):
            began = time.perf_counter()
            assign_obs(observations, t, algo._last_obs)
            episode_starts[t] = th.as_tensor(algo._last_episode_starts)
            # no state to reset on most steps: skip the masking then
            starts = episode_starts[t] if algo._last_episode_starts.any() else None
            with th.no_grad():
                logits[t], state = policy.act(index_obs(observations, t), starts, state)
                if self.noise is None:
                    actions[t] = dist.sample(logits[t])
                else:
                    actions[t] = self.noise.sample(logits[t], starts)
            try:
                new_obs, rewards, dones, infos = env.step(
                    env_actions(algo.action_space, actions[t].cpu().numpy())
                )
            except ENV_DIED as error:
                close_env(env)
                raise RuntimeError(f"an environment subprocess died: {error!r}") from error
            algo.num_timesteps += n_envs
            self.non_finite.check(rewards, new_obs, algo.num_timesteps, "env {}")
            acting_s += time.perf_counter() - began
            reward_buf[t] = th.as_tensor(rewards)
            done_buf[t] = dones
            if dones.any():
                truncation_buf[t] = [
                    done and info.get("TimeLimit.truncated", False)
                    for done, info in zip(dones, infos, strict=True)
                ]
            if truncation_buf[t].any():
                for i in np.flatnonzero(truncation_buf[t]):
                    assign_obs(final_observations, (t, i), infos[i]["terminal_observation"])
                truncation_values[t] = self._truncation_values(
                    index_obs(final_observations, t), truncation_buf[t], state
                )

            callback.update_locals(locals())
            if not callback.on_step():
                # The envs moved on and this partial rollout is not trained on: carry on from where the
                # envs are, and restart every memory there (acting, runner, learner) so none of them
                # spans the steps that were dropped.
                algo._last_obs, algo._last_episode_starts = new_obs, np.ones_like(dones)
                self.state = state
                return None
            algo._update_info_buffer(infos, dones)
            algo._last_obs, algo._last_episode_starts = new_obs, dones
        assign_obs(observations, -1, algo._last_obs)
        episode_starts[-1] = th.as_tensor(algo._last_episode_starts)
        self.state = state
        self.time.add(acting_s, n_rollout_steps * n_envs)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return TrajectoryBatch(
            observations=observations,
            episode_starts=episode_starts,
            actions=actions,
            rewards=reward_buf.to(device),
            terminations=th.as_tensor(done_buf & ~truncation_buf, device=device),
            truncations=th.as_tensor(truncation_buf, device=device),
            truncation_values=truncation_values.to(device),
            final_observations=obs_as_tensor(final_observations, device),
            behaviour_logits=logits,
            initial_state=initial_state,
            env_ids=th.arange(n_envs),
        )

    def _truncation_values(
        self, final_observations: th.Tensor, truncated: np.ndarray, state: Any
    ) -> th.Tensor:
        """The acting copy's value of the final observation of each episode a time limit cut (the
        runner pass replaces them with the target network's, where it runs)."""
        idx = th.as_tensor(np.flatnonzero(truncated))
        values = th.zeros(len(truncated))
        with th.no_grad():
            values[idx] = self.policy.terminal_values(
                obs_as_tensor(index_obs(final_observations, idx), self.device), index_state(state, idx)
            ).cpu()
        return values


def close_env(env: VecEnv) -> None:
    """Close a VecEnv whose worker died: closing politely fails then, so terminate what is left."""
    try:
        env.close()
    except Exception:
        for process in getattr(env.unwrapped, "processes", []):
            process.terminate()
            process.join(timeout=5)
