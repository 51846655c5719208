"""Thread-safe counters between the learner thread (which records) and the SB3 logger (main thread)."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable


class MetricMeans:
    """Means of scalar metrics recorded since the last `pop`; SB3's logger is not thread-safe.

    Each recorded dict is also handed to every function in ``listeners`` (in the recording thread), for
    those who want every update's values and not only the means between two log dumps.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sums: dict[str, float] = defaultdict(float)
        self._counts: dict[str, int] = defaultdict(int)
        self.listeners: list[Callable[[dict[str, float]], None]] = []

    def record(self, values: dict[str, float]) -> None:
        for listener in self.listeners:
            listener(values)
        with self._lock:
            for key, value in values.items():
                self._sums[key] += float(value)
                self._counts[key] += 1

    def pop(self) -> dict[str, float]:
        with self._lock:
            means = {key: self._sums[key] / self._counts[key] for key in self._sums}
            self._sums.clear()
            self._counts.clear()
        return means


class Throughput:
    """Seconds spent working and items processed since the last `pop`, against wall time.

    ``rate`` is items per second of working time, ``busy`` the fraction of wall time spent working;
    ``total_items`` and ``total_seconds`` count everything ever added.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._seconds = 0.0
        self._items = 0
        self.total_items = 0
        self.total_seconds = 0.0
        self._since = time.perf_counter()

    def add(self, seconds: float, items: int = 0) -> None:
        with self._lock:
            self._seconds += seconds
            self._items += items
            self.total_items += items
            self.total_seconds += seconds

    def pop(self) -> tuple[float, float, float]:
        """(items per working second, items per wall second, busy fraction) since the last pop."""
        now = time.perf_counter()
        with self._lock:
            seconds, items, wall = self._seconds, self._items, max(now - self._since, 1e-9)
            self._seconds, self._items, self._since = 0.0, 0, now
        return items / max(seconds, 1e-9), items / wall, min(seconds / wall, 1.0)


class ActorRates:
    """Env steps per second of each actor's own time since the last `pop`: their mean and their sum.

    Used by the main thread only, as trajectories arrive.
    """

    def __init__(self) -> None:
        self._steps: dict[int, int] = defaultdict(int)
        self._seconds: dict[int, float] = defaultdict(float)

    def add(self, actor_id: int, seconds: float, steps: int) -> None:
        self._steps[actor_id] += steps
        self._seconds[actor_id] += seconds

    def pop(self) -> tuple[float, float]:
        """(mean, sum) over the actors heard from of their env steps per second."""
        rates = [self._steps[a] / max(self._seconds[a], 1e-9) for a in self._steps]
        self._steps.clear()
        self._seconds.clear()
        return (sum(rates) / len(rates), sum(rates)) if rates else (0.0, 0.0)
