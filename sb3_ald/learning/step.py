"""One guarded gradient step, shared by every objective: backward, clipping, the non-finite guard, the lock.

An objective computes its loss; :class:`GuardedStep` applies it. A step whose loss, gradients or next
PopArt statistics are not finite is skipped and counted (a reward of 1e30 must not poison the model), and
after ``MAX_SKIPPED_IN_A_ROW`` in a row training stops with the batch's statistics. The optimizers step
under the lock that saves and snapshots take, together with PopArt's statistics, so nobody reads a
half-updated model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch as th
from torch import nn

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.losses import MAX_SKIPPED_IN_A_ROW, NonFiniteError, all_finite
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.stats import MetricMeans


class GuardedStep:
    """Applies an objective's loss to the model (and the objective's own parameters, such as duals).

    :param model: the model trained; its ``optimizer`` and ``value_net`` (PopArt) step here.
    :param max_grad_norm: clip the model's gradient norm to this (None: no clipping).
    :param on_step: called under ``lock`` right after a step is applied.
    :param after_step: called after each applied step, outside the lock.
    :param lock: held while the parameters change (saves and snapshots take it too).
    """

    def __init__(
        self,
        model: RecurrentSequencePolicy,
        max_grad_norm: float | None,
        on_step: Callable[[], None] | None = None,
        after_step: Callable[[], None] | None = None,
        lock: AbstractContextManager[Any] | None = None,
    ) -> None:
        self.model, self.max_grad_norm = model, max_grad_norm
        self.on_step, self.after_step = on_step, after_step
        self.lock: AbstractContextManager[Any] = lock if lock is not None else nullcontext()
        self.stats = MetricMeans()  # the logged means of the steps since the last pop
        self.skipped = 0  # steps skipped for a non-finite value
        self._skipped_in_a_row = 0

    def apply(
        self,
        loss: th.Tensor,
        stats: dict[str, float],
        optimizers: Sequence[tuple[th.optim.Optimizer, float]],
        batch: TrajectoryBatch,
        checked_targets: th.Tensor,
        statistics: th.Tensor | None,
    ) -> bool:
        """Step every optimizer at its rate (the model's first) on ``loss``; False if it was skipped.

        :param checked_targets: value targets whose PopArt update must stay finite for the step to apply.
        :param statistics: the value targets PopArt's statistics take after the step (None: none).
        """
        model = self.model
        for optimizer, rate in optimizers:
            for group in optimizer.param_groups:
                group["lr"] = rate
            optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm is not None:
            stats["train/grad_norm"] = nn.utils.clip_grad_norm_(model.parameters(), self.max_grad_norm).item()
        groups = [group for optimizer, _ in optimizers for group in optimizer.param_groups]
        params = [p for group in groups for p in group["params"]]
        if not self._finite(loss, params, checked_targets, batch, stats):
            return False
        with self.lock:
            for optimizer, _ in optimizers:
                optimizer.step()
            if statistics is not None:
                model.value_net.update(statistics)
            if self.on_step is not None:
                self.on_step()
        stats.update(
            {
                "train/loss": loss.item(),
                "train/learning_rate": optimizers[0][1],
                "train/popart_mean": model.value_net.mean.item(),
                "train/popart_std": model.value_net.std.item(),
            }
        )
        self.stats.record(stats)
        if self.after_step is not None:
            self.after_step()
        return True

    def _finite(
        self,
        loss: th.Tensor,
        params: list[th.Tensor],
        value_targets: th.Tensor,
        batch: TrajectoryBatch,
        stats: dict[str, float],
    ) -> bool:
        """Whether the loss, the gradients and PopArt's next statistics are finite; else the step is
        skipped and counted, and after ``MAX_SKIPPED_IN_A_ROW`` in a row training stops with the
        batch's statistics."""
        if all_finite([loss, *(p.grad for p in params)]) and self.model.value_net.update_stays_finite(
            value_targets
        ):
            self._skipped_in_a_row = 0
            return True
        self.skipped += 1
        self._skipped_in_a_row += 1
        if self._skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW:
            rewards = batch.rewards
            losses = ", ".join(f"{key.split('/')[-1]} {value:.4g}" for key, value in stats.items())
            raise NonFiniteError(
                f"{self._skipped_in_a_row} learner updates in a row had a non-finite loss, gradient or "
                f"PopArt statistic; the last batch: rewards in "
                f"[{rewards.min().item()}, {rewards.max().item()}] "
                f"(mean {rewards.mean().item()}, {int((~th.isfinite(rewards)).sum())} non-finite), value "
                f"targets in [{value_targets.min().item()}, {value_targets.max().item()}], "
                f"losses {losses}"
            )
        return False
