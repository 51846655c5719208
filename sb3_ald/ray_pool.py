"""The actor pool on Ray: the same actors as :mod:`sb3_ald.actor_pool`, as Ray actors on a cluster.

Each Ray actor holds an :class:`~sb3_ald.actor.ActorLoop` and answers ``rollout`` calls, each a Ray
streaming generator of ``TRAJECTORIES_PER_CALL`` trajectories: every trajectory leaves for the driver
the moment it is done, so an actor that dies, its node with it, loses only the one it was stepping
(fewer than ``n_steps`` env steps), while the driver pays for one call per four. The pool keeps two
calls in flight per actor, so an actor steps again while its last trajectory travels, and takes
each actor's messages from its oldest call only, so they arrive in the order the actor sent them.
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
from collections import Counter, deque
from collections.abc import Iterator
from typing import Any

import torch as th

from sb3_ald.actor import ActorFailure, ActorLoop, ActorSpec, Trajectory
from sb3_ald.actor_pool import ActorPool, ActorPoolError

_IN_FLIGHT = 2
TRAJECTORIES_PER_CALL = 4  # each call costs the driver about a millisecond
_STOP_TIMEOUT_S = 10.0
_CLOSE_TIMEOUT_S = 10.0
_UNPLACED_S = 5.0  # how long nothing may arrive before the pool asks whether a node can host an actor
_INSTALL_HINT = "actors='ray' needs Ray, which is the optional extra sb3-ald[ray]: pip install 'sb3-ald[ray]'"


def check_ray_installed() -> None:
    """Raise a clear ImportError, before anything starts, if Ray is missing."""
    if importlib.util.find_spec("ray") is None:
        raise ImportError(_INSTALL_HINT)


def payload(params: dict[str, th.Tensor]) -> dict[str, Any]:
    """What one parameter publish puts in Ray's object store: the state dict as numpy arrays."""
    return {k: v.detach().cpu().numpy() for k, v in params.items()}


class RayActor:
    """The body of a Ray actor (made remote by the pool, so this module imports without Ray)."""

    def __init__(self, spec: ActorSpec, actor_id: int, seed: int, incarnation: int) -> None:
        th.set_num_threads(1)  # the paper's actors are single-threaded processes
        self.actor = ActorLoop(spec, actor_id, seed, incarnation)
        self._closed = False

    def node_id(self) -> str:
        """The id of the Ray node this actor runs on."""
        import ray

        return ray.get_runtime_context().get_node_id()

    def rollout(self, params: list[Any], version: int, count: int) -> Iterator[Trajectory | ActorFailure]:
        """``count`` trajectories, each yielded when done, or those before a failure and then the failure."""
        import ray

        try:
            if version != self.actor.version:
                self.actor.load(ray.get(params[0]), version)
            for _ in range(count):
                yield self.actor.rollout()
        except Exception:
            failure = self.actor.failure()
            with contextlib.suppress(Exception):  # a broken env may not close either: its error is reported
                self.close()  # before the report, so the replacement never runs beside an open env
            yield failure

    def close(self) -> None:
        """Close the env, once (a failed actor closes it itself; the pool asks the others at stop)."""
        if not self._closed:
            self._closed = True
            self.actor.close()


class RayActorPool(ActorPool):
    """Actors as Ray actors on the connected cluster (``ray.init()`` by the user, or ``address="auto"``).

    Unless ``options`` name a ``scheduling_strategy``, the pool places the actors itself, evenly: each
    goes to the host (a live node with a CPU and the ``resources`` the options name) that holds the
    fewest of them, pinned there, and reserves no CPU unless ``num_cpus`` says. Ray's own ``"SPREAD"``
    is best-effort (3 / 1 over two nodes, seen), and a CPU reserved per actor would leave no room for
    the replacements of a lost node's actors on the nodes that remain, or for more actors than a
    labelled node has CPUs (Ray reserves one per actor once any resource is named). An actor whose node
    is lost dies with it and is replaced on the hosts that remain; when no host is left, :meth:`next`
    raises rather than wait.

    :param options: Ray's actor options of each actor, such as ``resources`` (None: none).
    """

    def __init__(
        self,
        spec: ActorSpec,
        n_actors: int,
        max_restarts: int,
        seed: int | None,
        options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(spec, n_actors, max_restarts, seed)
        self.options = dict(options or {})
        self._hostless = False  # set once no live node can host an actor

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
        self._remote = ray.remote(RayActor)
        # what a host has: a CPU at least (or the CPUs each actor reserves) and the resources named
        cpus = float(self.options.get("num_cpus") or 1.0)
        self._demand = {"CPU": cpus, **self.options.get("resources", {})}
        self._waiting_since = time.monotonic()
        self._handles: list[Any] = [None] * self.n_actors
        self._nodes: list[str | None] = [None] * self.n_actors  # the node each actor was sent to
        self._hostless = False
        self._calls: list[deque[Any]] = [deque() for _ in range(self.n_actors)]  # in flight, oldest first
        self._ready: deque[Trajectory] = deque()
        self.publish(params, version)
        for actor_id in range(self.n_actors):
            self._replace(actor_id)

    def publish(self, params: dict[str, th.Tensor], version: int) -> None:
        import ray

        self._params = [ray.put(payload(params))]
        self._version = version

    def _replace(self, actor_id: int) -> None:
        import ray

        if self._handles[actor_id] is not None:
            ray.kill(self._handles[actor_id], no_restart=True)
        options = {"max_restarts": 0, **self.options, **self._spread(actor_id)}
        self._handles[actor_id] = self._remote.options(**options).remote(
            self.spec, actor_id, self._actor_seed(actor_id), self._incarnations[actor_id]
        )
        self._calls[actor_id] = deque()  # the dead actor's calls are dropped
        for _ in range(_IN_FLIGHT):
            self._call(actor_id)

    def _spread(self, actor_id: int) -> dict[str, Any]:
        """The options that pin an actor to the host holding the fewest of the others (an actor sent to a
        node that dies first fails and is replaced); none where the user named a strategy, or no host is
        live (Ray waits for a node, and :meth:`_check_placeable` raises in time)."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        hosts = [] if "scheduling_strategy" in self.options else self._hosts()
        if not hosts:
            return {}
        held = Counter(node for other, node in enumerate(self._nodes) if other != actor_id)
        node = self._nodes[actor_id] = min(hosts, key=lambda host: held[host])
        return {
            "num_cpus": self.options.get("num_cpus", 0),
            "scheduling_strategy": NodeAffinitySchedulingStrategy(node, soft=False),
        }

    def _hosts(self) -> list[str]:
        """The ids of the live nodes with what one actor asks for (a CPU, the resources it names)."""
        import ray

        return [
            node["NodeID"]
            for node in ray.nodes()
            if node.get("Alive")
            and all(node.get("Resources", {}).get(k, 0.0) >= v for k, v in self._demand.items())
        ]

    def _call(self, actor_id: int) -> None:
        call = self._handles[actor_id].rollout.remote(self._params, self._version, TRAJECTORIES_PER_CALL)
        self._calls[actor_id].append(call)

    def next(self, timeout: float) -> Trajectory | None:
        import ray

        if not self._ready:
            # only each actor's oldest call: its trajectories, and then its failure, arrive in order
            oldest = {calls[0]: actor_id for actor_id, calls in enumerate(self._calls) if calls}
            if not ray.wait(list(oldest), num_returns=1, timeout=timeout)[0]:
                self._check_placeable()
                return None
            self._waiting_since = time.monotonic()
            # every call with a message waiting, in one pass: one fetch for all costs the driver less
            waiting = ray.wait(list(oldest), num_returns=len(oldest), timeout=0)[0]
            self._take({call: oldest[call] for call in waiting})
        return self._ready.popleft() if self._ready else None

    def _take(self, calls: dict[Any, int]) -> None:
        """The next message of each of these calls (each its actor's oldest): trajectories are kept; a
        call's end makes the actor's next call, a failure its replacement."""
        import ray

        refs = {}
        for call, actor_id in calls.items():
            try:
                refs[actor_id] = next(call)
            except StopIteration:
                self._calls[actor_id].popleft()
                self._call(actor_id)
        try:
            messages = ray.get(list(refs.values()))
        except ray.exceptions.RayError:  # one by one, to tell whose it was
            messages = [self._fetch(actor_id, ref) for actor_id, ref in refs.items()]
        for actor_id, message in zip(refs, messages, strict=True):
            if isinstance(message, ActorFailure):
                self._failed(actor_id, message.error, message.lost_steps)
            else:
                self._ready.append(message)

    def _fetch(self, actor_id: int, ref: Any) -> Trajectory | ActorFailure:
        """A call's message, or the failure its actor's death (or its node's) makes of it."""
        import ray

        incarnation = self._incarnations[actor_id]
        try:
            return ray.get(ref)
        except ray.exceptions.RayActorError as error:  # killed, or its process or node died
            return ActorFailure(actor_id, f"the Ray actor died: {error}", 0, incarnation)
        except ray.exceptions.ObjectLostError as error:  # a trajectory done, but lost with its node
            return ActorFailure(actor_id, f"a trajectory was lost: {error}", self.spec.n_steps, incarnation)

    def _check_placeable(self) -> None:
        """Raise once nothing has arrived for a while and no live node has what one actor asks for (the
        last nodes that could host actors are gone): the replacements would wait for a node forever."""
        import ray

        if time.monotonic() - self._waiting_since < _UNPLACED_S or self._hosts():
            return
        nodes = [node.get("Resources", {}) for node in ray.nodes() if node.get("Alive")]
        self._hostless = True  # no actor left has an env to close
        raise ActorPoolError(
            f"no live node of the Ray cluster can host an actor (each asks for {self._demand}; "
            f"{len(nodes)} live node(s) have {nodes}): the nodes that held the actors are gone"
        )

    def placement(self, timeout: float = 60.0) -> dict[int, str]:
        """The Ray node id that each live actor runs on, by actor id (a dead one, awaiting its replacement,
        is left out). Each actor answers after the calls it has in flight; an actor not placed on a node
        within ``timeout`` seconds raises TimeoutError."""
        import ray

        calls = {handle.node_id.remote(): actor_id for actor_id, handle in enumerate(self._handles)}
        ready, pending = ray.wait(list(calls), num_returns=len(calls), timeout=timeout)
        if pending:
            unplaced = sorted(calls[call] for call in pending)
            raise TimeoutError(
                f"actors {unplaced} did not answer within {timeout} s: no node with what they ask for "
                f"({self._demand}) has taken them"
            )
        placed = {}
        for call in ready:
            with contextlib.suppress(ray.exceptions.RayActorError):
                placed[calls[call]] = ray.get(call)
        return dict(sorted(placed.items()))

    def stop(self) -> None:
        """Close every actor's env (after its calls in flight), kill every actor, and wait until Ray
        reports each one dead (``ray.kill`` only asks)."""
        import ray

        handles = [h for h in getattr(self, "_handles", []) if h is not None]
        if not self._hostless:  # an actor waiting for a node would answer no close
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
        self._calls = [deque() for _ in range(self.n_actors)]
        self._ready = deque()

    @property
    def handles(self) -> list[Any]:
        """The Ray actor handles (tests kill one)."""
        return list(self._handles)
