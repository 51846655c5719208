"""How many threads each torch op may use while ``learn()`` runs: decided from the machine's cores.

Torch's default is one intra-op thread per core. The learner side here is many small ops (a rollout of a
few hundred agent steps through a small GTrXL), and on two cores splitting each op over two threads costs
more than it gains: side by side on an AMD EPYC with 2 cores (``experiments/wallclock.py``, medians of 2),
20k env steps of CartPoleNoVel-v1's CPU entry took ALD 148 s with two intra-op threads and 70 s with one,
and VMPO-LSTM 65.5 s against 28.6 s (``experiments/results/wallclock``). The learner, the distill
workers and the acting thread also run side by side, each wanting the cores. So ``"auto"`` gives each
torch op one thread unless there are more than twice as many cores as threads working at once, and then
an equal share of the cores.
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
