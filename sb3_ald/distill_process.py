"""A distill worker in a process of its own, so that its small ops do not take turns with the learner's.

Two threads of one Python process share its interpreter lock, and each of a distill step's and a learner
update's thousands of small ops holds it while it is dispatched: beside a thread of distill steps, an
update on two cores takes 1.4-1.5x as long as alone, beside a process 1.0-1.05x
(experiments/results/learner/README.md). So :class:`DistillProcess` runs the distill steps beside each
update in a child process. The actor's parameters and Adam moments, and the replay's ring, are in shared
memory, which both processes read and write in place; what crosses the pipe is which trajectories each
step takes (drawn by the caller's replay, in the order its own steps would draw them) and, back, what each
step did (:class:`~sb3_ald.distill.StepOutcome`), for the caller to count. The caller never touches the
actor while the child works: it sends the steps, updates the learner, and waits for them.

A step due to publish (every ``actor_update_interval`` applied steps) takes the learner's PopArt statistics
after the update, as a publish inline does. The caller sends them once per request, as soon as the update
has moved them (or at its end), and the child waits for them at such a step only: it rescales the actor's
value layer there and hands back the snapshot to publish, so the steps after it need not wait for the update.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from contextlib import nullcontext
from multiprocessing.connection import Connection, wait
from traceback import format_exc
from typing import Any

import numpy as np
import torch as th

from sb3_ald.actor_pool import process_context
from sb3_ald.buffers import ReplaySample
from sb3_ald.channel import snapshot
from sb3_ald.distill import DistillError, DistillStep, HogwildAdam, StepOutcome
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.processes import UNGUARDED_EXIT, UnguardedMainError, exit_if_reimporting_main

_STOP_GRACE_S = 5.0
_PARENT_CHECK_S = 1.0  # how often a waiting child looks whether its parent is still there

#: a PopArt layer's statistics as a publish takes them: (mu, nu, count)
Statistics = tuple[th.Tensor, th.Tensor, th.Tensor]
#: what one requested step did, and the snapshot to publish after it (None: no publish was due)
ChildStep = tuple[StepOutcome, dict[str, th.Tensor] | None]


class _Stopped(Exception):
    """The child was told to stop, or its parent is gone."""


def share_actor(actor: RecurrentSequencePolicy, optimizer: HogwildAdam) -> None:
    """Move the actor's parameters and buffers and its optimizer's state into shared memory, in place."""
    actor.share_memory()
    for state in optimizer.state.values():
        for value in state.values():
            if isinstance(value, th.Tensor):
                value.share_memory_()


class DistillProcess:
    """A child process that runs distill steps on the caller's request, one request in flight at a time.

    :param actor: the actor, whose optimizer is a :class:`~sb3_ald.distill.HogwildAdam`.
    :param policy_coef: alpha_pi.
    :param value_coef: alpha_V.
    """

    def __init__(self, actor: RecurrentSequencePolicy, policy_coef: float, value_coef: float) -> None:
        self.actor, self.policy_coef, self.value_coef = actor, policy_coef, value_coef
        self._process: Any = None
        self._conn: Connection | None = None
        self._sent_storage: ReplaySample | None = None
        self._in_flight = False
        self._statistics_sent = False
        self.steps_run = 0  # distill steps the child has run and reported, over every start

    def start(self) -> None:
        """Start the child with the actor in shared memory and torch's current intra-op threads."""
        exit_if_reimporting_main()
        assert isinstance(self.actor.optimizer, HogwildAdam), "the actor's optimizer must be a HogwildAdam"
        share_actor(self.actor, self.actor.optimizer)
        ctx = process_context()
        conn, child_conn = ctx.Pipe()
        self._process = ctx.Process(
            target=_distill_main,
            args=(self.actor, self.policy_coef, self.value_coef, th.get_num_threads(), child_conn),
            name="sb3-ald-distill-process",
            daemon=True,
        )
        self._process.start()
        child_conn.close()
        self._conn, self._sent_storage, self._in_flight = conn, None, False

    @property
    def pid(self) -> int | None:
        """The child's process id while it runs (tests kill it)."""
        return None if self._process is None else self._process.pid

    @property
    def in_flight(self) -> bool:
        """Whether steps were submitted and their outcomes not yet taken."""
        return self._in_flight

    @property
    def statistics_sent(self) -> bool:
        """Whether the request in flight has had its statistics (:meth:`send_statistics`)."""
        return self._statistics_sent

    def submit(
        self,
        storage: ReplaySample,
        indices: list[list[int]],
        learning_rate: float,
        steps: int,
        publish_interval: int,
    ) -> None:
        """Ask for one distill step per entry of ``indices``, each on those trajectories of ``storage``
        (the replay's shared ring), at ``learning_rate``, after ``steps`` applied ones, a publish due at
        each multiple of ``publish_interval``; :meth:`outcomes` waits for them, and the request needs
        :meth:`send_statistics` once before."""
        assert self._conn is not None and not self._in_flight, "start() first, one request at a time"
        ring = None if storage is self._sent_storage else storage  # the ring crosses once, as handles
        self._send(("steps", (ring, indices, learning_rate, steps, publish_interval)))
        self._sent_storage, self._in_flight, self._statistics_sent = storage, True, False

    def send_statistics(self, statistics: Statistics) -> None:
        """The learner's PopArt statistics for the publishes of the request in flight (once a request)."""
        assert self._in_flight and not self._statistics_sent, "once per submitted request"
        self._send(("statistics", tuple(value.detach().numpy().copy() for value in statistics)))
        self._statistics_sent = True

    def outcomes(self) -> list[ChildStep]:
        """Wait for what the submitted steps did; the child's error, or its death, raises DistillError."""
        process, conn = self._process, self._conn  # stop() from another thread may clear them meanwhile
        assert conn is not None and self._in_flight, "submit() first"
        assert self._statistics_sent, "send_statistics() first: a step due to publish waits for them"
        self._in_flight = False
        try:
            wait([conn, process.sentinel])
            kind, payload = conn.recv()
        except (EOFError, OSError):
            kind, payload = "died", None
        if kind == "done":
            self.steps_run += len(payload)
            return [(outcome, _tensors(published)) for outcome, published in payload]
        if kind == "error":
            raise DistillError(f"the distill process failed:\n{payload}")
        raise _death(process)

    def stop(self) -> None:
        """End the child (after its current request) and wait for it; nothing of it outlives this."""
        process, conn, self._process, self._conn = self._process, self._conn, None, None
        if process is None:
            return
        assert conn is not None
        try:
            conn.send(("stop", None))
        except OSError:
            pass  # it is gone already
        process.join(timeout=_STOP_GRACE_S)
        if process.is_alive():
            process.kill()
            process.join()
        conn.close()

    def _send(self, message: tuple) -> None:
        assert self._conn is not None
        try:
            self._conn.send(message)
        except OSError as error:
            raise _death(self._process) from error


def _death(process: Any) -> Exception:
    """The error for a child that is gone: the unguarded script it re-ran, or its exit code."""
    process.join(timeout=_STOP_GRACE_S)
    if process.exitcode == UNGUARDED_EXIT:
        return UnguardedMainError()
    return DistillError(f"the distill process ended with exit code {process.exitcode}")


def _distill_main(
    actor: RecurrentSequencePolicy, policy_coef: float, value_coef: float, n_threads: int, conn: Connection
) -> None:
    """The child: run the requested steps on the shared actor until told to stop or the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    th.set_num_threads(n_threads)
    # the process that started this one (under forkserver too: not the server it forked from)
    parent = mp.parent_process()
    assert parent is not None
    try:
        step = DistillStep(actor, actor.optimizer, policy_coef, value_coef)
        storage: ReplaySample | None = None
        while True:
            ring, indices, learning_rate, count, interval = _receive(conn, parent, "steps")
            storage = ring if ring is not None else storage
            assert storage is not None, "the first request carries the replay's ring"
            statistics: Statistics | None = None
            done: list[ChildStep] = []
            for index in indices:
                outcome = step(storage.select(th.tensor(index)), learning_rate, nullcontext)
                published = None
                count += int(outcome.applied)
                if outcome.applied and count % interval == 0:
                    statistics = statistics or _receive(conn, parent, "statistics")
                    actor.value_net.set_statistics(*(th.from_numpy(value) for value in statistics))
                    published = {key: value.numpy() for key, value in snapshot(actor).items()}
                done.append((outcome, published))
            if statistics is None:
                _receive(conn, parent, "statistics")  # the request's, unused: none was due to publish
            conn.send(("done", done))
    except (EOFError, OSError, _Stopped):
        return  # told to stop, or the parent closed the pipe or is gone
    except Exception:
        try:
            conn.send(("error", format_exc()))
        except OSError:
            pass
    finally:
        conn.close()


def _tensors(arrays: dict[str, np.ndarray] | None) -> dict[str, th.Tensor] | None:
    """A snapshot back from the arrays it crossed the pipe as (tensors would cross as shared-memory
    handles, ~0.3 ms each, where arrays are copied at ~1 GB/s)."""
    return None if arrays is None else {key: th.from_numpy(value) for key, value in arrays.items()}


def _receive(conn: Connection, parent: Any, expected: str) -> Any:
    """The payload of the parent's next message, which is ``expected``; _Stopped at a stop or without a
    parent."""
    while not conn.poll(_PARENT_CHECK_S):
        if not parent.is_alive():
            raise _Stopped
    kind, payload = conn.recv()
    if kind == "stop":
        raise _Stopped
    assert kind == expected, f"the child expected {expected!r}, got {kind!r}"
    return payload
