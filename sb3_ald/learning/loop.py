"""The learner loop VMPO and ALD share: a runner pass per rollout, then updates on full batches.

Rollouts arrive in production order; `prepare` (the learner runner) sees each one once, in that
order, so it can carry per-env state across them. Prepared trajectories are batched to exactly
`batch_size` and each batch goes to `update`. The same object runs inline (synchronous learning,
deterministic) or in a thread fed by a bounded queue (asynchronous: acting and learning overlap).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from sb3_ald.buffers import TrajectoryAccumulator, TrajectoryBatch
from sb3_ald.stats import Throughput
from sb3_ald.sync import join_all

_POLL_S = 0.05


class LearnerError(RuntimeError):
    """The learner thread failed; the original exception is the cause."""


class LearnerLoop:
    """Batches prepared rollouts and runs `update` on them, inline or in its own thread.

    :param prepare: the runner pass over one rollout, in production order.
    :param update: one learner update on a batch of `batch_size` trajectories.
    :param batch_size: trajectories per update.
    :param queue_size: rollouts the queue holds before producers block (asynchronous mode).
    :param after_update: called after each update, outside the timed work (e.g. to pace against
        other workers); its time is counted apart, in ``paced``.
    :param clock: the clock the time accounting reads (tests pass a fake one).
    """

    def __init__(
        self,
        prepare: Callable[[TrajectoryBatch], TrajectoryBatch],
        update: Callable[[TrajectoryBatch], None],
        batch_size: int,
        queue_size: int,
        after_update: Callable[[], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._prepare = prepare
        self._update = update
        self._after_update = after_update
        self._clock = clock
        self._accumulator = TrajectoryAccumulator(batch_size)
        self._queue: queue.Queue[TrajectoryBatch] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.work = Throughput()  # agent steps trained, and time spent preparing and updating
        self.starved = Throughput()  # time the thread waited on an empty queue: idle for want of data
        self.paced = Throughput()  # time spent in after_update

    # Inline use
    def feed(self, rollout: TrajectoryBatch) -> None:
        """Prepare a rollout and run every update it completes, in the caller's thread."""
        clock = self._clock
        began = clock()
        self._accumulator.add(self._prepare(rollout))
        self.work.add(clock() - began)
        while (batch := self._accumulator.pop()) is not None:
            began = clock()
            self._update(batch)
            self.work.add(clock() - began, batch.n_steps * batch.n_trajectories)
            if self._after_update is not None:
                began = clock()
                self._after_update()
                self.paced.add(clock() - began)

    # Threaded use
    def start(self) -> None:
        self._stop.clear()
        self.error = None
        self._thread = threading.Thread(target=self._run, name="sb3-ald-learner", daemon=True)
        self._thread.start()

    def put(self, rollout: TrajectoryBatch) -> float:
        """Queue a rollout for the learner thread; returns the seconds spent blocked on a full queue.

        Raises :class:`LearnerError` as soon as the learner thread has failed.
        """
        began = time.perf_counter()
        while True:
            self.check()
            try:
                self._queue.put(rollout, timeout=_POLL_S)
                return time.perf_counter() - began
            except queue.Full:
                continue

    def check(self) -> None:
        """Re-raise the learner thread's exception in the caller."""
        if self.error is not None:
            raise LearnerError(f"the learner thread failed: {self.error!r}") from self.error

    def drain(self) -> None:
        """Wait until the thread has trained on every queued rollout (or failed: then raise).

        ``learn()`` counts a rollout's env steps when it is queued, so it drains before returning:
        otherwise those steps would never be trained on, and the runner's memory of their envs would
        skip them.
        """
        queued = self._queue
        with queued.all_tasks_done:
            while queued.unfinished_tasks and self._thread is not None and self._thread.is_alive():
                queued.all_tasks_done.wait(_POLL_S)  # woken by task_done; the timeout re-checks liveness
        self.check()

    def stop(self) -> None:
        """Stop the thread after its current update and wait for it; rollouts still queued are dropped."""
        self._stop.set()
        thread, self._thread = self._thread, None
        try:
            join_all([] if thread is None else [thread])
        finally:
            while not self._queue.empty():
                self._queue.get_nowait()
                self._queue.task_done()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                began = self._clock()
                try:
                    rollout = self._queue.get(timeout=_POLL_S)
                except queue.Empty:
                    continue
                finally:
                    self.starved.add(self._clock() - began)
                try:
                    self.feed(rollout)
                finally:
                    self._queue.task_done()
        except BaseException as error:  # re-raised in the main thread by check()
            self.error = error

    # Exact resume
    def state_dict(self) -> dict[str, Any]:
        """The trajectories waiting for a full batch (the queue is drained by then)."""
        return {"pending": self._accumulator.pending()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._accumulator = TrajectoryAccumulator(self._accumulator.batch_size)
        for batch in state["pending"]:
            self._accumulator.add(batch)
