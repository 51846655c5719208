"""The actor pool: ``n_actors`` actors at batch 1, each in its own process, feeding the learner.

:class:`ProcessActorPool` runs them as local processes (forkserver, else spawn); the Ray pool in
:mod:`sb3_ald.ray_pool` runs the same :class:`~sb3_ald.actor.ActorLoop` as Ray actors. Both hand
the main process one :class:`~sb3_ald.actor.Trajectory` at a time and take parameters as whole
state dicts with a version.

Nothing an actor holds can block the main process when it dies at any moment (kill -9): each actor
has its own pipe, its own credits (a semaphore: at most ``_MAX_IN_FLIGHT`` trajectories sent and not
yet taken; waiting on it costs no CPU), its own lock on the shared parameters (which the writer stops
waiting for once the actor is dead) and a step counter; a replacement gets new ones. A dead actor is
reported and replaced, up to ``max_restarts`` replacements in all. An actor stops by itself when the
main process is gone, and closes its env whenever it ends but for kill -9.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from traceback import format_exc
from typing import Any

import numpy as np
import torch as th

from sb3_ald.actor import ActorFailure, ActorLoop, ActorSpec, Trajectory
from sb3_ald.processes import UNGUARDED_EXIT, UnguardedMainError, exit_if_reimporting_main

logger = logging.getLogger("sb3_ald")

ACTOR_KINDS = ("vecenv", "processes", "ray")
_MAX_IN_FLIGHT = 2
_CREDIT_WAIT_S = 0.2
_LOCK_WAIT_S = 0.2
_STOP_GRACE_S = 5.0


class ActorPoolError(RuntimeError):
    """Actors kept dying: more replacements than ``max_actor_restarts`` allow."""


class ActorPool(ABC):
    """Starts, feeds and replaces actors; counts what failures cost.

    :param spec: how each actor builds its env and model.
    :param n_actors: actors to run.
    :param max_restarts: replacements allowed over the pool's life before :meth:`next` raises.
    :param seed: actor ``i`` seeds its env and sampling with ``seed + i`` (replacements shift it).
    """

    def __init__(self, spec: ActorSpec, n_actors: int, max_restarts: int, seed: int | None) -> None:
        self.spec = spec
        self.n_actors = n_actors
        self.max_restarts = max_restarts
        self.seed = int(np.random.default_rng().integers(2**31)) if seed is None else seed
        self.restarts = 0
        self.lost_steps = 0  # env steps actors took that never reached the learner
        self._incarnations = [0] * n_actors

    def _actor_seed(self, actor_id: int) -> int:
        return self.seed + actor_id + 7919 * self._incarnations[actor_id]

    @abstractmethod
    def start(self, params: dict[str, th.Tensor], version: int) -> None:
        """Start every actor with these parameters."""

    @abstractmethod
    def publish(self, params: dict[str, th.Tensor], version: int) -> None:
        """Make a whole state dict the actors' next parameters."""

    @abstractmethod
    def next(self, timeout: float) -> Trajectory | None:
        """The next trajectory from any actor, or None after ``timeout`` seconds without one.

        Replaces actors that died meanwhile; raises :class:`ActorPoolError` when they may not be.
        """

    @abstractmethod
    def stop(self) -> None:
        """End every actor; nothing of the pool survives this."""

    @abstractmethod
    def _replace(self, actor_id: int) -> None:
        """Start a new actor in the slot of a dead one (its incarnation is already counted up)."""

    def _failed(self, actor_id: int, error: str, lost_steps: int) -> None:
        """Report a dead actor, count its loss, and replace it while restarts remain."""
        self.lost_steps += lost_steps
        logger.warning("sb3-ald actor %d died (%d env steps lost): %s", actor_id, lost_steps, error.strip())
        if self.restarts >= self.max_restarts:
            raise ActorPoolError(
                f"actor {actor_id} died and max_actor_restarts={self.max_restarts} replacements are used up; "
                f"its error: {error.strip()}"
            )
        self.restarts += 1
        self._incarnations[actor_id] += 1
        self._replace(actor_id)


class SharedParameters:
    """A state dict in shared memory: the main process writes it, each actor reads it under its own lock.

    The writer copies holding every live reader's lock, and a reader loads holding its own: locks are
    POSIX semaphores, which order memory on any CPU, so a reader never keeps a half-written state dict.
    Outside the lock the version is only a hint, read once per trajectory: a stale one delays a swap by
    a trajectory. The writer gives up the lock of a reader that died (perhaps holding it); the pool
    gives a reader's replacement a new lock.
    """

    def __init__(self, params: dict[str, th.Tensor], version: int, ctx: Any) -> None:
        self.tensors = {k: v.detach().cpu().clone().share_memory_() for k, v in params.items()}
        self._version = ctx.RawValue("q", version)

    def write(
        self, params: dict[str, th.Tensor], version: int, readers: list[tuple[Any, Callable[[], bool]]]
    ) -> None:
        """Copy in a whole state dict; ``readers`` are each reader's lock and whether it is alive."""
        held = [lock for lock, alive in readers if _acquire(lock, alive)]
        try:
            for name, tensor in self.tensors.items():
                tensor.copy_(params[name])
            self._version.value = version
        finally:
            for lock in held:
                lock.release()

    def read_into(self, actor: ActorLoop, lock: Any) -> None:
        """Load the newest parameters into the actor if it has older ones; while a write holds the lock
        for long, try again after the next trajectory (so a main process killed mid-write blocks nothing)."""
        if self._version.value != actor.version and lock.acquire(timeout=_LOCK_WAIT_S):
            try:
                actor.load(self.tensors, self._version.value)
            finally:
                lock.release()


def _acquire(lock: Any, alive: Callable[[], bool]) -> bool:
    """Take a reader's lock, waiting as long as the reader lives; False once it is dead without it."""
    while not lock.acquire(timeout=_LOCK_WAIT_S):
        if not alive():
            return False
    return True


class _Control:
    """Shared without locks: a stop flag and each actor's count of env steps stepped."""

    def __init__(self, n_actors: int, ctx: Any) -> None:
        self.stop = ctx.RawValue("b", 0)
        self.stepped = ctx.RawArray("q", n_actors)


def start_method_server() -> None:
    """Start the forkserver now rather than in the first ``learn()`` (it imports torch, about 2 s, once
    per Python process); benchmarks call it so that no method's wall-clock pays for it."""
    if process_context().get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def process_context() -> Any:
    """forkserver where the platform has it: actors and SubprocVecEnv workers fork from a server that
    imported torch and SB3 once (else each imports them itself: seconds and hundreds of MB apiece)."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        # building a policy's optimizer imports torch._dynamo (about 1 s): do it once, in the server
        ctx.set_forkserver_preload(
            ["sb3_ald.actor_pool", "torch._dynamo", "stable_baselines3.common.vec_env.subproc_vec_env"]
        )
        return ctx
    return mp.get_context("spawn")


def preloaded_start_method() -> str:
    """The start method of :func:`process_context`, with its preload set, for SB3's SubprocVecEnv."""
    return process_context().get_start_method()


def _actor_main(
    spec: ActorSpec,
    actor_id: int,
    incarnation: int,
    seed: int,
    params: SharedParameters,
    lock: Any,
    control: _Control,
    credits: Any,
    conn: Connection,
) -> None:
    """An actor process: step, and send when it has a credit (the main process returns them)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    th.set_num_threads(1)  # the paper's actors are single-threaded processes
    actor: ActorLoop | None = None
    stepped = control.stepped

    def count_step() -> None:
        stepped[actor_id] += 1

    # The process that started it, also under forkserver (not the server it forks from); its sentinel is
    # a pipe whose other end only that process holds: unlike its pid, not fooled by a zombie or reuse.
    main = mp.parent_process()
    assert main is not None

    def running() -> bool:
        return not control.stop.value and main.is_alive()  # a killed main process leaves no orphans

    try:
        actor = ActorLoop(spec, actor_id, seed, incarnation)
        while running():
            params.read_into(actor, lock)
            trajectory = actor.rollout(count_step)
            while not credits.acquire(timeout=_CREDIT_WAIT_S):
                if not running():
                    return
            conn.send(trajectory)
    except Exception:
        if actor is not None:
            failure = actor.failure()
        else:  # it could not be built: nothing was stepped
            failure = ActorFailure(actor_id, format_exc(), 0, incarnation)
        try:
            conn.send(failure)
        except OSError:
            pass
    finally:
        conn.close()
        if actor is not None:
            actor.close()


class ProcessActorPool(ActorPool):
    """Actors as local processes, one env and one actor copy each, parameters in shared memory."""

    def start(self, params: dict[str, th.Tensor], version: int) -> None:
        exit_if_reimporting_main()
        self._ctx = process_context()
        self._params = SharedParameters(params, version, self._ctx)
        self._control = _Control(self.n_actors, self._ctx)
        self._processes: list[Any] = [None] * self.n_actors
        self._conns: list[Connection | None] = [None] * self.n_actors
        self._credits: list[Any] = [None] * self.n_actors
        self._locks: list[Any] = [None] * self.n_actors
        self._received = np.zeros(self.n_actors, np.int64)  # env steps taken from each slot
        self._ready: deque[Trajectory] = deque()
        for actor_id in range(self.n_actors):
            self._launch(actor_id)

    @property
    def pids(self) -> list[int]:
        """The ids of the actor processes alive now (tests and the soak kill one)."""
        return [p.pid for p in self._processes if p is not None and p.is_alive()]

    def _launch(self, actor_id: int) -> None:
        reader, writer = self._ctx.Pipe(duplex=False)
        self._credits[actor_id] = self._ctx.Semaphore(_MAX_IN_FLIGHT)  # a fresh one: the dead held some
        self._locks[actor_id] = self._ctx.Lock()  # a fresh one: the dead may have held it
        process = self._ctx.Process(
            target=_actor_main,
            args=(
                self.spec,
                actor_id,
                self._incarnations[actor_id],
                self._actor_seed(actor_id),
                self._params,
                self._locks[actor_id],
                self._control,
                self._credits[actor_id],
                writer,
            ),
            name=f"sb3-ald-actor-{actor_id}",
            daemon=True,
        )
        process.start()
        writer.close()  # the child holds the only write end: its death closes the pipe
        self._processes[actor_id], self._conns[actor_id] = process, reader

    def _replace(self, actor_id: int) -> None:
        # _receive has reaped the dead actor. What it stepped but never sent is lost; its successor
        # starts the count afresh.
        self._received[actor_id] = self._control.stepped[actor_id]
        self._launch(actor_id)

    def _reap(self, actor_id: int) -> int | None:
        process, conn = self._processes[actor_id], self._conns[actor_id]
        if conn is not None:
            conn.close()
        if process is None:
            return None
        process.join(timeout=1.0)
        if process.is_alive():
            process.kill()
            process.join()
        self._processes[actor_id] = self._conns[actor_id] = None
        return process.exitcode

    def publish(self, params: dict[str, th.Tensor], version: int) -> None:
        readers = [
            (lock, p.is_alive) for lock, p in zip(self._locks, self._processes, strict=True) if p is not None
        ]
        self._params.write(params, version, readers)

    def next(self, timeout: float) -> Trajectory | None:
        if not self._ready:
            conns = [c for c in self._conns if c is not None]
            for conn in wait(conns, timeout):
                self._receive(self._conns.index(conn))
        return self._ready.popleft() if self._ready else None

    def _receive(self, actor_id: int) -> None:
        conn = self._conns[actor_id]
        assert conn is not None
        try:
            message = conn.recv()
        except (EOFError, OSError):
            message = None  # it died without a word (killed)
        if not isinstance(message, Trajectory):
            exitcode = self._reap(actor_id)
            if exitcode == UNGUARDED_EXIT:
                raise UnguardedMainError()
            error = f"the actor process ended with exit code {exitcode}" if message is None else message.error
            # the step counter also covers a process killed mid-trajectory, which sends nothing
            self._failed(actor_id, error, self._control.stepped[actor_id] - int(self._received[actor_id]))
            return
        self._credits[actor_id].release()
        self._received[actor_id] += message.n_steps
        self._ready.append(message)

    def stop(self) -> None:
        """Ask every actor to stop after its trajectory, then end those that do not in time."""
        control = getattr(self, "_control", None)
        if control is None:
            return
        control.stop.value = 1
        deadline = time.monotonic() + _STOP_GRACE_S
        for actor_id, process in enumerate(self._processes):
            if process is None:
                continue
            while process.is_alive() and time.monotonic() < deadline:
                conn = self._conns[actor_id]
                if conn is not None and conn.poll(0.01):  # an actor blocked in send needs a reader
                    try:
                        conn.recv()
                    except (EOFError, OSError):
                        pass
                process.join(timeout=0.01)
            self._reap(actor_id)
        self._ready.clear()
        del self._control
