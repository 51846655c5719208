"""How many threads each torch op may use while ``learn()`` runs, and whether the learner gets a thread of its
own: decided from the machine's cores.

Torch's default is one intra-op thread per core. The learner side here is many small ops (a rollout of a
few hundred agent steps through a small GTrXL), and on two cores splitting each op over two threads costs
more than it gains: side by side on an AMD EPYC with 2 cores (``experiments/wallclock.py``, medians of 2),
20k env steps of CartPoleNoVel-v1's CPU entry took ALD 148 s with two intra-op threads and 70 s with one,
and VMPO-LSTM 65.5 s against 28.6 s (``experiments/results/wallclock``). The learner, the distill
workers and the acting thread also run side by side, each wanting the cores. So ``"auto"`` gives each
torch op one thread unless there are more than twice as many cores as threads working at once, and then
an equal share of the cores.

The learner's own thread overlaps acting and learning, but on two cores the acting thread, the learner's and
ALD's distill worker take turns on the interpreter lock, and a small update's ops are too short to let go of
it for long. Side by side on an AMD EPYC with 2 cores (2026-12-25,
``experiments/results/wallclock/threaded-default/``), learning inline took ALD's CPU entries 0.75x the
thread's time on CartPoleNoVel-v1 (160 agent steps an update), 0.64x on PendulumNoVel-v1 (320) and 0.79x on
RepeatPreviousEasy (160), and VMPO-LSTM's 0.70x, 0.89x and 1.00x; on I-Maze 9 (640 agent steps an update)
the thread reached 0.9 success in 0.94x the time.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch as th

AUTO = "auto"


def intra_op_threads(working_threads: int, cores: int | None = None) -> int:
    """The intra-op threads ``"auto"`` picks for ``working_threads`` threads running torch at once."""
    cores = (os.cpu_count() or 1) if cores is None else cores
    if cores <= 2 * working_threads:
        return 1
    return cores // working_threads


#: agent steps an update below which ``async_learner="auto"`` learns inline on two CPU cores
INLINE_BELOW = 512


def learner_thread_pays(actors: str, device: th.device, update_steps: int, cores: int | None = None) -> bool:
    """Whether ``async_learner="auto"`` learns in a thread: not where updates of fewer than
    :data:`INLINE_BELOW` agent steps share two CPU cores (or fewer) with batched acting in the same process,
    where learning inline was the faster; elsewhere (bigger updates, more cores, a GPU, actors in processes
    of their own) the thread, as the paper's learner."""
    cores = (os.cpu_count() or 1) if cores is None else cores
    small = update_steps < INLINE_BELOW and cores <= 2 and device.type == "cpu"
    return not (small and actors == "vecenv")


def check_async_learner(async_learner: bool | str) -> None:
    """Refuse what ``async_learner`` cannot be, naming what it takes."""
    if async_learner != AUTO and async_learner not in (True, False):  # 0 and 1 read as the bools they equal
        raise ValueError(f"async_learner must be True, False or 'auto', got {async_learner!r}")


def check_torch_threads(torch_threads: int | str) -> None:
    """Refuse what ``torch_threads`` cannot be, naming what it takes."""
    if torch_threads != AUTO and not (isinstance(torch_threads, int) and torch_threads >= 1):
        raise ValueError(f"torch_threads must be 'auto' or an int >= 1, got {torch_threads!r}")


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Torch's intra-op threads at ``n`` (threads started inside inherit it), restored on exit."""
    before = th.get_num_threads()
    th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(before)
