"""The parameter channel: whole state dicts handed from the threads that train to the acting copy.

Publishing puts a new version of the parameters on the channel; the acting side swaps in the newest
between two rollouts (batched acting) or sends it to its actors (a pool). A state dict is published
whole and never changed after, so a reader never sees one half-written.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import torch as th
from torch import nn

Published = tuple[int, dict[str, th.Tensor]]  # (version, whole state dict)


def snapshot(model: nn.Module) -> dict[str, th.Tensor]:
    """A copy of the model's whole state dict, detached: what a publish hands over."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


class ParameterChannel:
    """The newest published parameters; versions are unique and increasing, whichever threads publish."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.latest: Published | None = None

    def publish(self, take_snapshot: Callable[[], dict[str, th.Tensor]]) -> int:
        """Make a new snapshot the newest parameters and return its version.

        The snapshot is taken under the channel's lock, so a newer version always holds newer parameters.
        """
        with self._lock:
            snapshot = take_snapshot()
            version = 1 if self.latest is None else self.latest[0] + 1
            self.latest = (version, snapshot)
        return version

    def refresh(self, model: nn.Module, version: int) -> int:
        """Load the newest parameters into ``model``, which holds ``version``, if they are another version;
        the version it holds after."""
        latest = self.latest
        if latest is None or latest[0] == version:
            return version
        model.load_state_dict(latest[1])
        return latest[0]
