"""The actor pool on Ray: the same actors as :mod:`sb3_ald.actor_pool`, as Ray actors on a cluster.

Each Ray actor holds an :class:`~sb3_ald.actor.ActorLoop` and answers ``rollout`` calls; the pool
keeps two calls in flight per actor, so an actor steps again while its last trajectory travels.
A parameter broadcast is one ``ray.put``; each call carries the reference (boxed in a list, so Ray
does not fetch it for every call) and the actor fetches it only when the version changed.
An actor whose env raised reports the steps it loses and closes its env; one killed from outside
cannot, so its partial trajectory is missing from ``lost_steps``. The pool asks every actor to close
its env before it kills it.
"""

from __future__ import annotations

import contextlib
import importlib.util
import time
from collections import deque
from typing import Any

import torch as th

from sb3_ald.actor import ActorFailure, ActorLoop, ActorSpec, Trajectory
from sb3_ald.actor_pool import ActorPool

_IN_FLIGHT = 2
_TRAJECTORIES_PER_CALL = 4  # each call costs the driver about a millisecond
_STOP_TIMEOUT_S = 10.0
_CLOSE_TIMEOUT_S = 10.0
_INSTALL_HINT = "actors='ray' needs Ray, which is the optional extra sb3-ald[ray]: pip install 'sb3-ald[ray]'"


def check_ray_installed() -> None:
    """Raise a clear ImportError, before anything starts, if Ray is missing."""
    if importlib.util.find_spec("ray") is None:
        raise ImportError(_INSTALL_HINT)


class RayActor:
    """The body of a Ray actor (made remote by the pool, so this module imports without Ray)."""

    def __init__(self, spec: ActorSpec, actor_id: int, seed: int, incarnation: int) -> None:
        th.set_num_threads(1)  # the paper's actors are single-threaded processes
        self.actor = ActorLoop(spec, actor_id, seed, incarnation)
        self._closed = False

    def rollout(self, params: list[Any], version: int, count: int) -> list[Trajectory | ActorFailure]:
        """``count`` trajectories, or those before a failure and then the failure."""
        import ray

        trajectories: list[Trajectory | ActorFailure] = []
        try:
            if version != self.actor.version:
                self.actor.load(ray.get(params[0]), version)
            for _ in range(count):
                trajectories.append(self.actor.rollout())
        except Exception:
            trajectories.append(self.actor.failure())
            with contextlib.suppress(Exception):  # a broken env may not close either: its error is reported
                self.close()  # the pool replaces a failed actor
        return trajectories

    def close(self) -> None:
        """Close the env, once (a failed actor closes it itself; the pool asks the others at stop)."""
        if not self._closed:
            self._closed = True
            self.actor.close()


class RayActorPool(ActorPool):
    """Actors as Ray actors on the connected cluster (``ray.init()`` by the user, or ``address="auto"``).

    Each actor asks for ``min(1, cluster CPUs / n_actors)`` CPUs, so every actor fits on a small
    cluster (a whole CPU each would deadlock a 2-CPU one).
    """

    def start(self, params: dict[str, th.Tensor], version: int) -> None:
        import ray

        if not ray.is_initialized():
            try:
                ray.init(address="auto")
            except ConnectionError as error:
                raise RuntimeError(
                    "actors='ray' needs a Ray cluster: call ray.init() before learn(), or start one with "
                    "`ray start --head`"
                ) from error
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        self._remote = ray.remote(num_cpus=min(1.0, cpus / self.n_actors), max_restarts=0)(RayActor)
        self._handles: list[Any] = [None] * self.n_actors
        self._in_flight: dict[Any, tuple[int, int]] = {}  # call -> (actor id, incarnation)
        self._ready: deque[Trajectory] = deque()
        self.publish(params, version)
        for actor_id in range(self.n_actors):
            self._replace(actor_id)

    def publish(self, params: dict[str, th.Tensor], version: int) -> None:
        import ray

        self._params = [ray.put({k: v.detach().cpu().numpy() for k, v in params.items()})]
        self._version = version

    def _replace(self, actor_id: int) -> None:
        import ray

        if self._handles[actor_id] is not None:
            ray.kill(self._handles[actor_id], no_restart=True)
        self._handles[actor_id] = self._remote.remote(
            self.spec, actor_id, self._actor_seed(actor_id), self._incarnations[actor_id]
        )
        for _ in range(_IN_FLIGHT):
            self._call(actor_id)

    def _call(self, actor_id: int) -> None:
        call = self._handles[actor_id].rollout.remote(self._params, self._version, _TRAJECTORIES_PER_CALL)
        self._in_flight[call] = (actor_id, self._incarnations[actor_id])

    def next(self, timeout: float) -> Trajectory | None:
        import ray

        if self._ready:
            return self._ready.popleft()
        ready, _ = ray.wait(list(self._in_flight), num_returns=1, timeout=timeout)
        if not ready:
            return None
        actor_id, incarnation = self._in_flight.pop(ready[0])
        if incarnation != self._incarnations[actor_id]:
            return None  # a call to an actor already replaced
        try:
            messages = ray.get(ready[0])
        except ray.exceptions.RayActorError as error:  # killed, or its process died
            messages = [ActorFailure(actor_id, f"the Ray actor died: {error}", 0, incarnation)]
        self._ready.extend(m for m in messages if isinstance(m, Trajectory))
        if isinstance(messages[-1], ActorFailure):
            self._failed(actor_id, messages[-1].error, messages[-1].lost_steps)
        else:
            self._call(actor_id)
        return self._ready.popleft() if self._ready else None

    def stop(self) -> None:
        """Close every actor's env (after its calls in flight), kill every actor, and wait until Ray
        reports each one dead (``ray.kill`` only asks)."""
        import ray

        handles = [h for h in getattr(self, "_handles", []) if h is not None]
        closes = [handle.close.remote() for handle in handles]
        ray.wait(closes, num_returns=len(closes), timeout=_CLOSE_TIMEOUT_S)  # then kill, closed or not
        for handle in handles:
            ray.kill(handle, no_restart=True)
        deadline = time.monotonic() + _STOP_TIMEOUT_S
        for handle in handles:
            while time.monotonic() < deadline:
                try:
                    ray.get(handle.__ray_ready__.remote(), timeout=_STOP_TIMEOUT_S)
                except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                    break
                time.sleep(0.01)
        self._handles = [None] * self.n_actors
        self._in_flight = {}
        self._ready = deque()

    @property
    def handles(self) -> list[Any]:
        """The Ray actor handles (tests kill one)."""
        return list(self._handles)
