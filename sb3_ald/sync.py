"""Thread coordination between the learner and the distill workers: DpRL pacing and consistent snapshots.

:class:`Pacer` holds the ratio of agent steps distilled to agent steps learned (the paper's DpRL)
at a target: whoever is ahead waits on one condition variable, and is woken by the other's
progress, never by polling. :class:`SharedExclusiveLock` lets the HOGWILD! workers update the
actor concurrently (shared) while a save or a published snapshot sees no update half-applied
(exclusive). :func:`join_all` waits for worker threads through a Ctrl-C.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager


class Pacer:
    """Two counters (agent steps learned and distilled) and a target ratio distilled / learned.

    ``target=None`` paces nothing: distill workers only wait for the first data. Waits return
    False once :meth:`close` was called, so no thread stays blocked when training stops.

    :param target: the DpRL to hold, or None.
    """

    def __init__(self, target: float | None) -> None:
        self.target = target
        self._condition = threading.Condition()
        self.learned = 0
        self.distilled = 0
        self._has_data = False
        self._closed = False

    @property
    def ratio(self) -> float:
        """Agent steps distilled per agent step learned (inf before the first update)."""
        return self.distilled / self.learned if self.learned else float("inf")

    def open(self) -> None:
        """Let waits block again (at the start of a ``learn()``)."""
        with self._condition:
            self._closed = False

    def close(self) -> None:
        """Wake every waiter; waits return False until :meth:`open`."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    def data_arrived(self) -> None:
        """The replay holds trajectories: distillation may begin."""
        with self._condition:
            if not self._has_data:
                self._has_data = True
                self._condition.notify_all()

    def add_learned(self, steps: int) -> None:
        with self._condition:
            self.learned += steps
            self._condition.notify_all()

    def add_distilled(self, steps: int) -> None:
        with self._condition:
            self.distilled += steps
            self._condition.notify_all()

    def distill_behind(self) -> bool:
        """Whether distillation is below the target (the learner should wait for it)."""
        return self.target is not None and self.ratio < self.target

    def steps_behind(self, step_size: int) -> int:
        """Distill steps of ``step_size`` agent steps each until :meth:`distill_behind` turns False."""
        if self.target is None or not self.learned:
            return 0
        steps, distilled = 0, self.distilled
        while distilled / self.learned < self.target:  # the ratio's own arithmetic, so the count is exact
            steps, distilled = steps + 1, distilled + step_size
        return steps

    def _may_distill(self) -> bool:
        if not self._has_data:
            return False
        return self.target is None or self.distilled < self.target * self.learned

    def wait_to_distill(self, timeout: float | None = None) -> bool:
        """Block until a distill step keeps the ratio at most a step over the target; False if closed
        (or ``timeout`` passed)."""
        with self._condition:
            return self._condition.wait_for(lambda: self._closed or self._may_distill(), timeout) and not (
                self._closed
            )

    def wait_for_distillation(self, timeout: float | None = None) -> bool:
        """Block the learner until distillation has caught up with the target; False if closed (or
        ``timeout`` passed)."""
        with self._condition:
            return self._condition.wait_for(
                lambda: self._closed or not self.distill_behind(), timeout
            ) and not (self._closed)


class SharedExclusiveLock:
    """Many holders of the shared side at once, or one thread of the exclusive side (re-entrant).

    A waiting exclusive holder bars new shared holders, so a save is not starved by workers that
    keep stepping.
    """

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._shared = 0
        self._owner: int | None = None  # the thread holding the exclusive side
        self._depth = 0
        self._exclusive_waiting = 0

    @contextmanager
    def shared(self) -> Iterator[None]:
        with self._condition:
            self._condition.wait_for(lambda: self._owner is None and not self._exclusive_waiting)
            self._shared += 1
        try:
            yield
        finally:
            with self._condition:
                self._shared -= 1
                if self._shared == 0:
                    self._condition.notify_all()

    @contextmanager
    def exclusive(self) -> Iterator[None]:
        me = threading.get_ident()
        with self._condition:
            if self._owner != me:
                self._exclusive_waiting += 1
                try:
                    self._condition.wait_for(lambda: self._owner is None and not self._shared)
                finally:
                    self._exclusive_waiting -= 1
                self._owner = me
            self._depth += 1
        try:
            yield
        finally:
            with self._condition:
                self._depth -= 1
                if self._depth == 0:
                    self._owner = None
                    self._condition.notify_all()


def join_all(threads: Iterable[threading.Thread]) -> None:
    """Wait for every thread through one Ctrl-C, then raise it; a second one raises at once.

    The threads are told to stop before this is called and do so after their current step. Leaving them
    behind on the Ctrl-C that follows the one which stopped training would let the interpreter exit while
    they are inside torch, which aborts the process ("terminate called without an active exception");
    a further Ctrl-C is the user insisting, so it is not held up by a worker that does not stop.
    """
    interrupted: KeyboardInterrupt | None = None
    for thread in threads:
        while True:
            try:
                thread.join()
                break
            except KeyboardInterrupt as error:
                if interrupted is not None:
                    raise
                interrupted = error
    if interrupted is not None:
        raise interrupted
