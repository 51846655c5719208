"""A warning, once, when an env returns a NaN or inf reward or observation.

The learner skips each update that such a value poisons and counts it (``train/skipped_updates``),
which a user reading the log can easily miss; the warning names the env and the step where the first
one came in.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np


def non_finite_envs(rewards: Any, observations: Any) -> np.ndarray:
    """The indices along the first axis (the env, or the step) of a non-finite reward or observation."""
    bad = ~np.isfinite(np.asarray(rewards, dtype=np.float64)).reshape(len(rewards), -1).all(axis=1)
    for leaf in observations.values() if isinstance(observations, dict) else [observations]:
        leaf = np.asarray(leaf)
        if np.issubdtype(leaf.dtype, np.floating):
            bad |= ~np.isfinite(leaf.reshape(len(leaf), -1)).all(axis=1)
    return np.flatnonzero(bad)


class NonFiniteWarning:
    """Warns the first time a reward or observation is NaN or inf; later ones are only counted."""

    def __init__(self) -> None:
        self.warned = False

    def check(self, rewards: Any, observations: Any, step: int, env: str) -> None:
        """``rewards`` and ``observations`` of one env step over envs, or of one actor's steps.

        :param step: the env step (``num_timesteps``) they came in at.
        :param env: which env they came from, for the message, with ``{}`` for the index found.
        """
        if self.warned:
            return
        found = non_finite_envs(rewards, observations)
        if len(found):
            self.warned = True
            warnings.warn(
                f"{env.format(int(found[0]))} returned a NaN or inf reward or observation at env step "
                f"{step:,}; the learner skips the updates it reaches (train/skipped_updates counts them), "
                "and further ones are not warned about",
                RuntimeWarning,
                stacklevel=2,
            )
