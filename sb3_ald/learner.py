"""The learner loop shared by VMPO and ALD: a runner pass per rollout, then updates on full batches.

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

from sb3_ald.buffers import TrajectoryAccumulator, TrajectoryBatch
from sb3_ald.stats import Throughput

_POLL_S = 0.05


class LearnerError(RuntimeError):
    """The learner thread failed; the original exception is the cause."""


class Learner:
    """Batches prepared rollouts and runs `update` on them, inline or in its own thread.

    :param prepare: the runner pass over one rollout, in production order.
    :param update: one learner update on a batch of `batch_size` trajectories.
    :param batch_size: trajectories per update.
    :param queue_size: rollouts the queue holds before producers block (asynchronous mode).
    :param after_update: called after each update, outside the timed work (e.g. to pace against
        other workers); its time is counted apart, in ``paced``.
    """

    def __init__(
        self,
        prepare: Callable[[TrajectoryBatch], TrajectoryBatch],
        update: Callable[[TrajectoryBatch], None],
        batch_size: int,
        queue_size: int,
        after_update: Callable[[], None] | None = None,
    ) -> None:
        self._prepare = prepare
        self._update = update
        self._after_update = after_update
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
        began = time.perf_counter()
        self._accumulator.add(self._prepare(rollout))
        self.work.add(time.perf_counter() - began)
        while (batch := self._accumulator.pop()) is not None:
            began = time.perf_counter()
            self._update(batch)
            self.work.add(time.perf_counter() - began, batch.n_steps * batch.n_trajectories)
            if self._after_update is not None:
                began = time.perf_counter()
                self._after_update()
                self.paced.add(time.perf_counter() - began)

    # Threaded use
    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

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

    def stop(self) -> None:
        """Stop the thread after its current update and wait for it; queued rollouts are dropped."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        while not self._queue.empty():
            self._queue.get_nowait()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                began = time.perf_counter()
                try:
                    rollout = self._queue.get(timeout=_POLL_S)
                except queue.Empty:
                    continue
                finally:
                    self.starved.add(time.perf_counter() - began)
                self.feed(rollout)
        except BaseException as error:  # re-raised in the main thread by check()
            self.error = error
