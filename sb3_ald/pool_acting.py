"""Acting through an actor pool: VMPO's (and so ALD's) second producer of trajectory batches.

VMPO acts in one of two ways: over a VecEnv in the main process (SB3's ``collect_rollouts``, which
keeps SB3's acting state: ``_last_obs``, the callbacks' ``locals``), or through a :class:`PoolActing`
made for one ``learn()``. It owns the pool and all of its state; the algorithm hands it the newest
published parameters and a hook that counts each trajectory's env steps through SB3's callbacks.
Both ways give the learner the same :class:`~sb3_ald.buffers.TrajectoryBatch`, so the learner,
runner, replay and distill workers cannot tell who produced a batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecMonitor, VecTransposeImage

from sb3_ald.actor import ActorSpec, Trajectory, trajectory_batch
from sb3_ald.actor_pool import ActorPool, ProcessActorPool
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import Published
from sb3_ald.ray_pool import RayActorPool
from sb3_ald.stats import ActorRates, MetricMeans

_POLL_S = 0.05



class PoolActing:
    """An actor pool, started with the acting parameters, that yields batches of whole trajectories.

    :param spec: what each actor is made from (env spec, policy, rollout length, runtime).
    :param actors: ``"processes"`` or ``"ray"``.
    :param n_actors: actors in the pool; a batch holds at most one trajectory of each.
    :param max_restarts: replacements of dead actors allowed before the pool raises.
    :param seed: the pool's seed (each actor's env and sampling derive from it).
    :param device: where batches are put for the learner.
    """

    def __init__(
        self,
        spec: ActorSpec,
        actors: str,
        n_actors: int,
        max_restarts: int,
        seed: int | None,
        device: th.device,
    ) -> None:
        pool_class = ProcessActorPool if actors == "processes" else RayActorPool
        self.pool: ActorPool = pool_class(spec, n_actors, max_restarts, seed)
        self.n_actors = n_actors
        self.device = device
        self.version = 0  # of the parameters the actors were last sent
        self.rates = ActorRates()  # env steps per CPU second of each actor: the paper's actor SPS
        self.stats = MetricMeans()
        self._carry: Trajectory | None = None  # arrived, but its actor already is in the group

    def start(self, published: Published) -> None:
        """Start the actors with these parameters (CPU tensors travel to processes and Ray)."""
        version, params = published
        self.pool.start({k: v.cpu() for k, v in params.items()}, version)
        self.version = version

    def publish(self, published: Published | None) -> None:
        """Send the actors newer parameters, as one whole state dict; a version sent already is skipped."""
        if published is not None and published[0] != self.version:
            self.pool.publish(published[1], published[0])
            self.version = published[0]

    def collect(
        self,
        newest: Callable[[], Published | None],
        on_trajectory: Callable[[Trajectory], bool],
        check: Callable[[], None],
    ) -> TrajectoryBatch | None:
        """The next trajectories, at most one per actor, as one batch; None if ``on_trajectory`` said stop.

        The group closes when every actor has sent one or when an actor sends again (its next
        trajectory opens the next group), so the learner runner still sees each actor's
        trajectories in order. ``newest`` gives the parameters to broadcast while waiting,
        ``on_trajectory`` counts each trajectory as it arrives (SB3's callbacks), and ``check``
        re-raises what failed in the learner's threads.
        """
        group: list[Trajectory] = []
        while len(group) < self.n_actors:
            self.publish(newest())
            trajectory, self._carry = self._carry, None
            if trajectory is None:
                trajectory = self.pool.next(_POLL_S)
                check()
                if trajectory is None:
                    continue
            if any(t.actor_id == trajectory.actor_id for t in group):
                self._carry = trajectory
                break
            group.append(trajectory)
            self.rates.add(trajectory.actor_id, trajectory.cpu_seconds, trajectory.n_steps)
            self.stats.record({"train/policy_lag": self.version - trajectory.version})
            if not on_trajectory(trajectory):
                return None
        return trajectory_batch(group, self.device)

    def stop(self) -> None:
        """Stop every actor (idempotent)."""
        self.pool.stop()


def env_spec(env: GymEnv | str, actors: str) -> gym.envs.registration.EnvSpec:
    """The spec each actor makes its env from: an id's, or that of an env made by ``gym.make``.

    Raises a ValueError for what the spec cannot carry to the actors, which would otherwise run on
    a different env than the one given: a VecEnv wrapper, or a gymnasium wrapper gym.make cannot remake.
    """
    if isinstance(env, str):
        return gym.spec(env)
    wrapped = env
    while isinstance(wrapped, VecEnvWrapper):
        # VecMonitor only repeats what each actor's own Monitor does; actors transpose images themselves
        if not isinstance(wrapped, (VecMonitor, VecTransposeImage)):
            raise ValueError(
                f"actors={actors!r} cannot carry {type(wrapped).__name__} to the actor processes: use "
                "actors='vecenv', or apply a gymnasium wrapper inside the env constructor (wrapper_class / "
                "env_kwargs)"
            )
        wrapped = wrapped.venv
    spec = env.get_attr("spec", [0])[0] if isinstance(env, VecEnv) else env.spec
    if spec is None:
        raise ValueError(
            f"actors={actors!r} needs an env id or an env made by gym.make (each actor makes its own env "
            f"from the spec), got {env!r} with no spec"
        )
    # SB3's Monitor cannot be remade from a spec; each actor wraps its env in its own
    wrappers = tuple(w for w in spec.additional_wrappers if w.name != Monitor.__name__)
    spec = dataclasses.replace(spec, additional_wrappers=wrappers)
    lost = _unrecorded_wrappers(spec)
    if lost:
        raise ValueError(
            f"actors={actors!r} cannot remake the wrapper {', '.join(lost)} in the actor processes: it must "
            "subclass gymnasium.utils.RecordConstructorArgs (so that the env's spec records its arguments) "
            "or be applied by a registered env's entry point; or use actors='vecenv'"
        )
    return spec


def _unrecorded_wrappers(spec: gym.envs.registration.EnvSpec) -> list[str]:
    """The wrappers in ``spec`` with no recorded arguments that gym.make would have to remake."""
    if all(w.kwargs is not None for w in spec.additional_wrappers):
        return []
    # gym.make skips those the entry point applies itself: make the bare env to count them
    probe = gym.make(dataclasses.replace(spec, additional_wrappers=()))
    assert probe.spec is not None
    own = len(probe.spec.additional_wrappers)
    probe.close()
    return [w.name for w in spec.additional_wrappers[own:] if w.kwargs is None]


def pool_env(env: GymEnv | str, actors: str, n_actors: int, seed: int | None) -> tuple[GymEnv, int]:
    """The env an actor pool leaves in the main process (spaces, ``get_env()``, what callbacks see: one
    env), and the number of actors: ``n_actors``, or as many as a VecEnv's envs."""
    spec = env_spec(env, actors)  # refuses an env the actors could not make
    if isinstance(env, VecEnv):
        if env.num_envs == 1:
            return env, n_actors
        n_actors = env.num_envs
    elif not isinstance(env, str):
        return env, n_actors
    return make_vec_env(lambda: gym.make(spec), n_envs=1, seed=seed, vec_env_cls=DummyVecEnv), n_actors
