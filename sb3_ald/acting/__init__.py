"""Acting: who produces the learner's trajectory batches, behind one interface, made from ``actors=``.

``actors="vecenv"`` steps a VecEnv in the main process with the acting copy, batched over its envs
(:class:`~sb3_ald.acting.vecenv.VecEnvActing`); ``"processes"`` and ``"ray"`` run an actor pool, each
actor at batch 1 with its own copy (:class:`~sb3_ald.acting.pool.PoolActing`). The shell starts a source
with each ``learn()``, asks it for one batch per iteration and stops it at the end; the learner, runner,
replay and distill workers cannot tell which source produced a batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv

from sb3_ald.acting.pool import PoolActing, pool_env
from sb3_ald.acting.vecenv import VecEnvActing
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import ParameterChannel, Published
from sb3_ald.non_finite import NonFiniteWarning
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.stats import Throughput

if TYPE_CHECKING:
    from sb3_ald.actor import ActorSpec
    from sb3_ald.algorithm import LearnerAlgorithm

__all__ = ["Acting", "PoolActing", "VecEnvActing", "main_env", "make_acting"]


class Acting(Protocol):
    """A producer of trajectory batches for the learner, started and stopped with each ``learn()``."""

    #: acting time and env steps: the window since the last log (``pop``) and the run's totals
    time: Throughput

    def n_streams(self, env: VecEnv, n_actors: int) -> int:
        """How many trajectory streams it produces (envs or actors): the runner carries a memory for each."""
        ...

    def reset(self, n_streams: int) -> None:
        """Start every stream's memory afresh."""
        ...

    def start(self, env: VecEnv, n_actors: int, published: Published) -> None:
        """Begin acting for a ``learn()``, with the acting copy's parameters (version, state dict)."""
        ...

    def collect(self, algo: LearnerAlgorithm, callback: BaseCallback, n_steps: int) -> TrajectoryBatch | None:
        """The next batch, with every env step counted on ``algo`` and passed through the callbacks;
        None if a callback stopped training."""
        ...

    def stop(self) -> None:
        """Stop acting (idempotent; nothing it started outlives it)."""
        ...

    def record(self, logger: Logger) -> None:
        """Log the acting rates since the last call (``time/actor_sps`` and what the source adds)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """What an exact resume needs to carry on acting as if it had never stopped."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def make_acting(
    actors: str,
    policy: RecurrentSequencePolicy,
    device: th.device,
    channel: ParameterChannel,
    check: Callable[[], None],
    spec: Callable[[VecEnv], ActorSpec],
    max_restarts: int,
    seed: int | None,
    ray_actor_options: dict[str, Any] | None = None,
    noise_hold: int = 1,
) -> Acting:
    """The acting source for ``actors``.

    :param actors: ``"vecenv"``, ``"processes"`` or ``"ray"``.
    :param policy: the acting copy (batched acting runs it; a pool starts its actors from its parameters).
    :param device: where batches go (the learner's device).
    :param channel: where the newest acting parameters are published (a pool broadcasts them).
    :param check: re-raises what failed in the learner's threads (a pool calls it while it waits).
    :param spec: what each actor is made of, for the main env a ``learn()`` runs on.
    :param max_restarts: replacements of dead actors a pool allows before it raises.
    :param seed: the pool's seed.
    :param ray_actor_options: Ray's options of each Ray actor (None: spread over the nodes).
    :param noise_hold: env steps batched acting holds each Gaussian noise draw for (a pool's actors take
        theirs from ``spec``).
    """
    non_finite = NonFiniteWarning()  # a warning at the first non-finite reward or observation
    if actors == "vecenv":
        return VecEnvActing(policy, device, non_finite, noise_hold)
    return PoolActing(actors, device, non_finite, channel, check, spec, max_restarts, seed, ray_actor_options)


def main_env(actors: str, env: GymEnv | str, n_actors: int, seed: int | None) -> tuple[GymEnv | str, int]:
    """The env the main process keeps for ``actors`` (an actor pool leaves one env there, for the spaces,
    ``get_env()`` and the callbacks), and the number of actors (as many as a VecEnv's envs)."""
    if actors == "vecenv":
        return env, n_actors
    return pool_env(env, actors, n_actors, seed)
