"""The runner: the target model over each rollout, in production order, carrying its memory per env.

The target is the learner's lagged copy. Its logits are V-trace's pi_target and the trust region's anchor,
its values are distillation's teacher, and where a time limit cut an episode its value of the final
observation bootstraps the return. :meth:`Runner.prepare` returns a new batch with these outputs and
changes nothing it is given; the sinks it was handed (ALD's replay) receive each prepared batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import torch as th

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.observations import assign_obs, index_obs, map_obs
from sb3_ald.policies import RecurrentSequencePolicy, SequenceOutput, cat_states, index_state

Sink = Callable[[TrajectoryBatch], None]


class Runner:
    """The target model's pass over rollouts, with the state it carries per env between them.

    :param target: the target model, a frozen copy the owner refreshes.
    :param whole_state: the target carries its whole state (ALD's learner, which never acts); else only
        the part the acting model lacks (the Asymmetric critic's memory), joined each rollout to the
        acting state the rollout started from.
    :param enabled: whether to run the pass at all (a VMPO without V-trace and without a critic memory has
        no use for it, and gets its rollouts back as they are).
    :param sinks: called with each prepared batch, in order.
    """

    def __init__(
        self,
        target: RecurrentSequencePolicy,
        whole_state: bool,
        enabled: bool = True,
        sinks: Sequence[Sink] = (),
    ) -> None:
        self.target = target
        self.whole_state = whole_state
        self.enabled = enabled
        self.sinks = list(sinks)
        self.states: list[Any] = []  # the carried state of each env, batch 1

    def reset(self, n_envs: int) -> None:
        """Start every env's memory afresh."""
        state = self.target.initial_state(n_envs)
        carried = state if self.whole_state else self.target.split_state(state)[1]
        self.states = [index_state(carried, slice(i, i + 1)) for i in range(n_envs)]

    @property
    def n_envs(self) -> int:
        return len(self.states)

    def prepare(self, rollout: TrajectoryBatch) -> TrajectoryBatch:
        """The rollout with the target's outputs; each env's carried state moves on past it."""
        if not self.enabled:
            return rollout
        ids = rollout.env_ids.tolist()
        carried = cat_states([self.states[i] for i in ids])
        start = carried if self.whole_state else self.target.join_state(rollout.initial_state, carried)
        with th.no_grad():
            out, truncation_values = self._pass(rollout, start)
        final = out.state if self.whole_state else self.target.split_state(out.state)[1]
        for column, env_id in enumerate(ids):
            self.states[env_id] = index_state(final, slice(column, column + 1))
        prepared = dataclasses.replace(
            rollout,
            learner_state=carried,
            target_logits=out.logits,
            target_values=self.target.value_net.unnormalise(out.values),
            truncation_values=truncation_values,
        )
        for sink in self.sinks:
            sink(prepared)
        return prepared

    def start_state(self, model: RecurrentSequencePolicy, batch: TrajectoryBatch) -> Any:
        """The state ``model`` (the target, or the online model it lags) starts a prepared batch from."""
        if self.whole_state:
            return batch.learner_state
        return model.join_state(batch.initial_state, batch.learner_state)

    def _pass(self, rollout: TrajectoryBatch, state: Any) -> tuple[SequenceOutput, th.Tensor]:
        """The target over the rollout, and the truncation values with its own where a time limit cut.

        Those values come from one more call over the cut episodes' columns, each with its final
        observation in place of the step after the cut: causal models give it the memory of the
        episode up to the cut, and the call costs less than splitting the sequence at every cut.
        """
        target, steps = self.target, rollout.n_steps
        out = target.forward_sequence(
            index_obs(rollout.observations, slice(steps)), rollout.episode_starts[:steps], state
        )
        truncation_values = rollout.truncation_values
        cut = th.nonzero(rollout.truncations)
        if len(cut):
            t, b, k = cut[:, 0], cut[:, 1], th.arange(len(cut))
            length = int(t.max()) + 2
            observations = map_obs(lambda x: x[:length, b].clone(), rollout.observations)
            episode_starts = rollout.episode_starts[:length, b].clone()
            assign_obs(observations, (t + 1, k), index_obs(rollout.final_observations, (t, b)))
            episode_starts[t + 1, k] = 0.0
            values = target.forward_sequence(observations, episode_starts, index_state(state, b)).values
            truncation_values = truncation_values.clone()
            truncation_values[t, b] = target.value_net.unnormalise(values[t + 1, k])
        return out, truncation_values

    def state_dict(self) -> list[Any]:
        return self.states

    def load_state_dict(self, states: list[Any]) -> None:
        self.states = states
