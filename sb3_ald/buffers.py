"""Trajectory batches: what actors produce and the learner consumes, and the batching between them."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import torch as th

from sb3_ald.policies import cat_states, index_state

# Fields indexed [T(+1), B, ...] (batch on axis 1), and those indexed [B] (axis 0).
_TIME_MAJOR = (
    "observations",
    "episode_starts",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "truncation_values",
    "behaviour_logits",
    "target_logits",
    "target_values",
)
_STATES = ("initial_state", "learner_state")


@dataclass
class TrajectoryBatch:
    """`T` steps of `B` trajectories, time-major, with the actor's recurrent state before step 0.

    ``observations`` and ``episode_starts`` hold ``T + 1`` steps: the last is the observation after
    the last action, whose value bootstraps the returns (it starts the next trajectory of that env).
    ``truncation_values`` is the acting model's value of the final observation at steps where a time
    limit cut the episode (0 elsewhere). The learner runner may fill the ``learner_state`` it
    carries per env and the target model's ``target_logits`` / ``target_values``.
    """

    observations: th.Tensor
    episode_starts: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    terminations: th.Tensor
    truncations: th.Tensor
    truncation_values: th.Tensor
    behaviour_logits: th.Tensor
    initial_state: Any
    env_ids: th.Tensor
    learner_state: Any = None
    target_logits: th.Tensor | None = None
    target_values: th.Tensor | None = None

    @property
    def n_steps(self) -> int:
        return self.actions.shape[0]

    @property
    def n_trajectories(self) -> int:
        return self.actions.shape[1]

    def select(self, index: th.Tensor | slice) -> TrajectoryBatch:
        """The trajectories (columns) `index`."""
        fields: dict[str, Any] = {name: _index(getattr(self, name), index) for name in _TIME_MAJOR}
        fields.update({name: index_state(getattr(self, name), index) for name in _STATES})
        return TrajectoryBatch(env_ids=self.env_ids[index], **fields)

    @staticmethod
    def cat(batches: list[TrajectoryBatch]) -> TrajectoryBatch:
        """One batch holding the trajectories of all `batches` side by side."""
        if len(batches) == 1:
            return batches[0]
        fields: dict[str, Any] = {name: _cat([getattr(b, name) for b in batches]) for name in _TIME_MAJOR}
        fields.update({name: cat_states([getattr(b, name) for b in batches]) for name in _STATES})
        return TrajectoryBatch(env_ids=th.cat([b.env_ids for b in batches]), **fields)


def _index(x: th.Tensor | None, index: th.Tensor | slice) -> th.Tensor | None:
    return None if x is None else x[:, index]


def _cat(xs: list[th.Tensor | None]) -> th.Tensor | None:
    return None if xs[0] is None else th.cat(xs, dim=1)


class TrajectoryAccumulator:
    """Gathers trajectories from rollouts of any width into learner batches of exactly `batch_size`.

    Not thread-safe: it belongs to whoever runs the learner (its thread, or the main thread when
    learning is synchronous).
    """

    def __init__(self, batch_size: int) -> None:
        self.batch_size = batch_size
        self._pending: list[TrajectoryBatch] = []
        self._count = 0

    def __len__(self) -> int:
        """Trajectories waiting."""
        return self._count

    def add(self, batch: TrajectoryBatch) -> None:
        self._pending.append(batch)
        self._count += batch.n_trajectories

    def pop(self) -> TrajectoryBatch | None:
        """A batch of `batch_size` trajectories, oldest first, or None while too few are waiting."""
        if self._count < self.batch_size:
            return None
        whole = TrajectoryBatch.cat(self._pending)
        batch = whole.select(slice(0, self.batch_size))
        rest = self._count - self.batch_size
        self._pending = [whole.select(slice(self.batch_size, None))] if rest else []
        self._count = rest
        return batch


class ReplayBuffer:
    """FIFO of the most recent `capacity` trajectories, sampled uniformly; safe across threads.

    It holds rollouts as the learner runner left them (with the target model's logits and values),
    and evicts whole rollouts, oldest first, once more than `capacity` trajectories are held.
    """

    def __init__(self, capacity: int, seed: int | None = None) -> None:
        self.capacity = capacity
        self._rollouts: deque[TrajectoryBatch] = deque()
        self._count = 0
        self._lock = threading.Lock()
        self._generator = th.Generator()
        if seed is not None:
            self._generator.manual_seed(seed)

    def __len__(self) -> int:
        return self._count

    def add(self, rollout: TrajectoryBatch) -> None:
        with self._lock:
            self._rollouts.append(rollout)
            self._count += rollout.n_trajectories
            while self._count - self._rollouts[0].n_trajectories >= self.capacity:
                self._count -= self._rollouts.popleft().n_trajectories

    def sample(self, n: int) -> TrajectoryBatch | None:
        """`n` trajectories drawn uniformly with replacement, or None while the buffer is empty."""
        with self._lock:
            if self._count == 0:
                return None
            picks = th.randint(self._count, (n,), generator=self._generator).sort().values.tolist()
            rollouts = list(self._rollouts)
        parts, start, i = [], 0, 0
        for rollout in rollouts:
            end = start + rollout.n_trajectories
            columns = []
            while i < n and picks[i] < end:
                columns.append(picks[i] - start)
                i += 1
            if columns:
                parts.append(rollout.select(th.tensor(columns)))
            start = end
        return TrajectoryBatch.cat(parts)
