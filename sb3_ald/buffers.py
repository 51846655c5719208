"""Trajectory batches: what actors produce and the learner consumes, and the batching between them."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch as th

from sb3_ald.observations import Obs, assign_obs, cat_obs, map_obs
from sb3_ald.policies import assign_state, cat_states, index_state, map_state

# Fields indexed [T(+1), B, ...] (batch on axis 1), and those indexed [B] (axis 0).
_TIME_MAJOR = (
    "observations",
    "episode_starts",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "truncation_values",
    "final_observations",
    "behaviour_logits",
    "target_logits",
    "target_values",
)
_STATES = ("initial_state", "learner_state")


@dataclass
class TrajectoryBatch:
    """`T` steps of `B` trajectories, time-major, with the actor's recurrent state before step 0.

    Observations are a tensor, or a dict of tensors for a ``Dict`` space (every helper indexes them
    key by key). ``observations`` and ``episode_starts`` hold ``T + 1`` steps: the last is the
    observation after the last action, whose value bootstraps the returns (it starts the next
    trajectory of that env). ``final_observations`` holds the final observation at steps where a
    time limit cut the episode
    (zeros elsewhere), and ``truncation_values`` its unnormalised value, bootstrapped by the acting
    model and replaced by the target model's in the learner runner pass. The runner may also fill
    the ``learner_state`` it carries per env and the target model's ``target_logits`` and
    (unnormalised) ``target_values``.
    """

    observations: Obs
    episode_starts: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    terminations: th.Tensor
    truncations: th.Tensor
    truncation_values: th.Tensor
    final_observations: Obs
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


def _index(x: Obs | None, index: th.Tensor | slice) -> Obs | None:
    return None if x is None else map_obs(lambda v: v[:, index], x)


def _cat(xs: list[Obs | None]) -> Obs | None:
    return None if xs[0] is None else cat_obs(xs, dim=1)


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

    def pending(self) -> list[TrajectoryBatch]:
        """The trajectories waiting, as added."""
        return list(self._pending)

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


class ReplaySample(NamedTuple):
    """What distillation needs of `n` trajectories: the actor's inputs and the learner's targets."""

    observations: Obs  # [T, n, *obs], or a dict of those
    episode_starts: th.Tensor  # [T, n]
    initial_state: Any  # the actor's recurrent state before step 0
    target_logits: th.Tensor  # [T, n, A]
    target_values: th.Tensor  # [T, n], unnormalised: the actor normalises them with its current statistics

    def select(self, index: th.Tensor) -> ReplaySample:
        """The trajectories ``index``: one gather per field."""
        index = index.to(self.episode_starts.device)
        tensors = [map_obs(lambda x: x.index_select(1, index), x) for x in (*self[:2], *self[3:])]
        return ReplaySample(
            tensors[0], tensors[1], index_state(self.initial_state, index), tensors[2], tensors[3]
        )

    def share_memory_(self) -> ReplaySample:
        """Move every tensor into shared memory, in place (a no-op for those already there)."""
        for field in (*self[:2], *self[3:]):
            map_obs(lambda x: x.share_memory_(), field)
        map_state(self.initial_state, lambda x: x.share_memory_())
        return self


class ReplayBuffer:
    """FIFO of the most recent `capacity` trajectories with the learner runner's targets; thread-safe.

    A ring of preallocated tensors, so that sampling is one gather per field however many
    rollouts the sample spans (distill workers sample constantly).
    """

    def __init__(self, capacity: int, seed: int | None = None) -> None:
        self.capacity = capacity
        self._storage: ReplaySample | None = None
        self._next = 0
        self._count = 0
        self._lock = threading.Lock()
        self._generator = th.Generator()
        if seed is not None:
            self._generator.manual_seed(seed)

    def __len__(self) -> int:
        return self._count

    def add(self, rollout: TrajectoryBatch) -> None:
        """Keep the rollout's trajectories (the runner must have set its target logits and values)."""
        steps = rollout.n_steps
        fields = ReplaySample(
            map_obs(lambda x: x[:steps], rollout.observations),
            rollout.episode_starts[:steps],
            rollout.initial_state,
            rollout.target_logits,
            rollout.target_values,
        )
        n = rollout.n_trajectories
        if n > self.capacity:
            keep = th.arange(n - self.capacity, n)
            fields, n = fields.select(keep), self.capacity
        with self._lock:
            if self._storage is None:
                self._storage = fields.select(th.zeros(self.capacity, dtype=th.long))
            slots = (self._next + th.arange(n)) % self.capacity
            for stored, new in zip(
                self._storage[:2] + self._storage[3:], fields[:2] + fields[3:], strict=True
            ):
                assign_obs(stored, (slice(None), slots), new)
            assign_state(self._storage.initial_state, slots, fields.initial_state)
            self._next = (self._next + n) % self.capacity
            self._count = min(self._count + n, self.capacity)

    def state_dict(self) -> dict[str, Any]:
        """What an exact resume needs: the stored trajectories, the ring's position and the sampler."""
        with self._lock:
            return {
                "storage": self._storage,
                "next": self._next,
                "count": self._count,
                "generator": self._generator.get_state(),
            }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["storage"] is not None and state["storage"].target_values.shape[1] != self.capacity:
            raise ValueError(
                f"the saved replay holds {state['storage'].target_values.shape[1]} trajectories, "
                f"this one {self.capacity}: replay_size must match"
            )
        with self._lock:
            self._storage, self._next, self._count = state["storage"], state["next"], state["count"]
            self._generator.set_state(state["generator"])

    def sample(self, n: int) -> ReplaySample | None:
        """`n` trajectories drawn uniformly with replacement, or None while the buffer is empty."""
        with self._lock:
            if self._storage is None:
                return None
            return self._storage.select(self._draw(n))

    def sample_index(self, n: int) -> th.Tensor | None:
        """Where :meth:`sample` would take its `n` trajectories from (it draws the same), or None while the
        buffer is empty: a process that shares :meth:`shared_storage` gathers the sample itself."""
        with self._lock:
            return None if self._storage is None else self._draw(n)

    def shared_storage(self) -> ReplaySample | None:
        """The ring itself, moved into shared memory, or None while the buffer is empty. Adds write into it
        in place; :meth:`load_state_dict` replaces it."""
        with self._lock:
            return None if self._storage is None else self._storage.share_memory_()

    def _draw(self, n: int) -> th.Tensor:
        return th.randint(self._count, (n,), generator=self._generator)
